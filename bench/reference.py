"""varstudy against the reference code itself: facebookresearch/drqv2 at commit c0c650b, side by side.

    python bench/reference.py [--reference DIR] [--reference-python PY] [--threads 2] [--learn-frames 400]

Two measures, each in fresh processes, the reference's and ours alternated, in one run on one machine:

- update: one `update` at batch 256 from pixels (9x84x84 uint8, 6 actions, fp32, CPU, the same torch
  threads): the reference's `DrQV2Agent.update` against ours (median of --repeats after --warmup);
- train: end-to-end training frames per second from pixels on cartpole balance: the reference's
  `train.py` `Workspace` loop with its own ReplayBufferStorage and replay loader (its DataLoader
  with --replay-workers processes) against varstudy's worker (`varstudy.worker.stream_attempt`, the
  Ray task's body, run in-process) on the same budget: --seed-frames of random acting, then
  --learn-frames with an update every 2 steps; one evaluation episode at frame 0 on both sides.
  Reported per phase, timed from the end of that evaluation: the seed phase (acting, rendering,
  storing) and the learning phase (updates dominate).

The reference is never part of this repository: it is fetched outside it (`--reference`, default
$DRQV2_REFERENCE or ../drqv2-ref beside the repository) and run with its own interpreter
(`--reference-python`, default $DRQV2_PYTHON or <reference>/../drqv2-venv/bin/python), since it needs
hydra and numpy < 2 (under numpy 2's promotion rules dm-control's action_scale makes its action spec
float64 and the reference's replay storage refuses it). When either is missing the bench says how to
get it. bench/reference_child.py is what runs in the reference's interpreter. Results:
bench/results/reference.json (reference-train.json or reference-update.json with --only),
with the CPU's capabilities and the load before and after.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from agents.digest import file_sha256  # noqa: E402
from bench import machine  # noqa: E402
from varstudy.scheduler.ray_setup import worker_process_environment  # noqa: E402 - a Ray worker's environment

COMMIT = "c0c650b"
# sha256 of the reference's files at c0c650b: the code measured is that commit's, whatever the checkout
REFERENCE_FILES = {
    "drqv2.py": "e946bf201f6bb3587d0fba20a88b8afca407c5eb6099f7a2283596ae7b6c6273",
    "train.py": "98d7fa9b1dcc00e5842ab2e31518e7d80be03153b03d57da0cef34d3e9a3c7e4",
    "replay_buffer.py": "84e58cd8b7cfd1f92bec078ff2bb25c1033fdb0fbf121da72683160dae2620cd",
    "dmc.py": "53a001201af007b0c258e182804546bc297305f3202807d7aeb74be1d643303f",
}
GET_IT = f"""the reference code is not at {{path}}. Fetch it outside this repository (never commit it):
    git clone https://github.com/facebookresearch/drqv2 {{path}} && git -C {{path}} checkout {COMMIT}
and give it an interpreter of its own (it needs hydra and numpy < 2; torch as ours):
    python3 -m venv {{venv}} && {{venv}}/bin/pip install torch==2.13.0 dm-control==1.0.52 mujoco==4.0.1 \\
        "numpy<2" hydra-core hydra-submitit-launcher omegaconf termcolor imageio tensorboard \\
        "opencv-python-headless<4.11"
then: python bench/reference.py --reference {{path}} --reference-python {{venv}}/bin/python"""


def reference_paths(args: argparse.Namespace) -> tuple[Path, Path]:
    path = Path(args.reference or os.environ.get("DRQV2_REFERENCE") or ROOT.parent / "drqv2-ref").resolve()
    python = Path(
        args.reference_python or os.environ.get("DRQV2_PYTHON") or path.parent / "drqv2-venv/bin/python"
    )
    return path, python


def check_reference(path: Path, python: Path) -> list[str]:
    """Problems with the reference checkout and interpreter (empty: ready); a changed file is one."""
    if not (path / "drqv2.py").is_file() or not (path / "train.py").is_file():
        return [GET_IT.format(path=path, venv=path.parent / "drqv2-venv")]
    problems = [f"{name} differs from the reference's at {COMMIT} (sha256 {digest[:12]}...)"
                for name, digest in REFERENCE_FILES.items()
                if file_sha256(path / name) != digest]
    if not python.exists():
        problems.append(GET_IT.format(path=path, venv=python.parent.parent).split("\n", 2)[2])
    return problems


def _child(command: list[str], env: dict[str, str] | None = None, timeout: float = 1800) -> dict[str, Any]:
    """Run one measuring process; its last stdout line is its JSON result."""
    proc = subprocess.run(command, capture_output=True, text=True, timeout=timeout, cwd=ROOT,
                          env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), **(env or {})})
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(command[:3])} ... failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _reference(python: Path, path: Path, what: str, args: argparse.Namespace) -> dict[str, Any]:
    extra = (["--repeats", str(args.repeats), "--warmup", str(args.warmup)] if what == "update" else
             ["--seed-frames", str(args.seed_frames), "--learn-frames", str(args.learn_frames),
              "--workers", str(args.replay_workers)])
    return _child([str(python), str(ROOT / "bench/reference_child.py"), what, "--reference", str(path),
                   "--threads", str(args.threads), *extra])


def _ours(what: str, args: argparse.Namespace) -> dict[str, Any]:
    return _child(
        [
            sys.executable,
            str(Path(__file__).resolve()),
            "--child",
            what,
            "--threads",
            str(args.threads),
            "--repeats",
            str(args.repeats),
            "--warmup",
            str(args.warmup),
            "--seed-frames",
            str(args.seed_frames),
            "--learn-frames",
            str(args.learn_frames),
        ],
        env={"PYTHONPATH": str(ROOT), "RAY_USAGE_STATS_ENABLED": "0", **worker_process_environment()},
    )


# --- our side, in a fresh process (--child) ---------------------------------------------------

def ours_update(args: argparse.Namespace) -> dict[str, Any]:
    import torch

    from bench.update_speed import ACTION_DIM, PIXEL_SHAPE, _ours, make_batch

    torch.set_num_threads(args.threads)
    device = torch.device("cpu")
    update, batch, g = _ours("pixels", "fp32", device), make_batch("pixels", 256, device), torch.Generator()
    assert tuple(batch.obs.shape[1:]) == PIXEL_SHAPE and batch.action.shape[1] == ACTION_DIM
    times, cpu = [], []
    for i in range(args.warmup + args.repeats):
        start, used = time.perf_counter(), time.process_time()
        update(batch, g)
        if i >= args.warmup:
            times.append(1000 * (time.perf_counter() - start))
            cpu.append(1000 * (time.process_time() - used))
    return {"ms": statistics.median(times), "ms_all": times, "cpu_ms": statistics.median(cpu),
            "threads": torch.get_num_threads()}


def ours_train(args: argparse.Namespace) -> dict[str, Any]:
    """varstudy's worker on the reference's budget: the same task, seed frames, updates, one eval episode.

    Wall-clock stamps (time.time()) around the frame-0 evaluation and the first update, as the
    reference's side takes them; nothing of the run changes."""
    import tempfile

    import agents.loop
    from agents.config import AgentConfig, Budget, EnvConfig, LinearSchedule, ObsMode, RunConfig, SeedStreams
    from agents.drqv2 import DrQV2Agent
    from agents.records import CheckpointRecord
    from varstudy.worker import Job, execute, stream_attempt

    frames = args.seed_frames + args.learn_frames
    config = RunConfig(
        agent=AgentConfig(
            num_seed_frames=args.seed_frames, stddev_schedule=LinearSchedule(1.0, 0.1, 100_000), device="cpu"
        ),
        env=EnvConfig(task="cartpole_balance", obs=ObsMode.pixels),
        budget=Budget(frames=frames, eval_every_frames=10 * frames, eval_episodes=1),
        seeds=SeedStreams(1),
    )
    stamps: dict[str, float] = {}
    evaluate, update = agents.loop.evaluate, DrQV2Agent.update

    def timed_evaluate(*a, **k):  # type: ignore[no-untyped-def]
        stamps.setdefault("eval_start", time.time())
        returns = evaluate(*a, **k)
        stamps.setdefault("eval_end", time.time())
        return returns

    def timed_update(self, *a, **k):  # type: ignore[no-untyped-def]
        stamps.setdefault("first_update", time.time())
        return update(self, *a, **k)

    agents.loop.evaluate, DrQV2Agent.update = timed_evaluate, timed_update  # type: ignore[method-assign]

    def timed(job: Job, on_record):  # type: ignore[no-untyped-def]
        def record(item):  # type: ignore[no-untyped-def]
            if isinstance(item, CheckpointRecord) and item.frame == frames:
                stamps["end"] = time.time()
            return on_record(item)
        return execute(job, record)

    with tempfile.TemporaryDirectory() as artifacts:
        job = Job("r1-bench", 1, 1, config.to_dict(), artifacts, torch_threads=args.threads)
        used = time.process_time()
        finished = [item for batch in stream_attempt(job, timed) for item in batch][-1]
        stamps["finished"] = time.time()  # the attempt's end, as a Ray worker (which lives on) sees it
    if getattr(finished, "outcome", None) != "done":
        raise RuntimeError(f"our run ended {finished}")
    return {"frames": frames, "stamps": stamps, "main_process_cpu_s": time.process_time() - used,
            "threads": args.threads, "keep_freed_memory": job.keep_freed_memory}


def phases(result: dict[str, Any]) -> dict[str, float]:
    """Seconds per phase of one training process, from its stamps and its launch and exit (the
    parent's clock): setup (interpreter, imports, envs, agent) up to the frame-0 evaluation, that
    evaluation, the seed phase, the learning phase, the attempt's end after its last frame (ours
    writes the final checkpoint; the reference's loop just returns), and the process's exit (a
    bench-only cost: a Ray worker process lives on after its attempt)."""
    s = {"finished": result["stamps"]["end"], **result["stamps"], "launch": result["launched"],
         "exit": result["exited"]}
    bounds = (("setup", "launch", "eval_start"), ("evaluation", "eval_start", "eval_end"),
              ("seed phase", "eval_end", "first_update"), ("learning", "first_update", "end"),
              ("final checkpoint", "end", "finished"), ("exit", "finished", "exit"),
              ("whole run", "launch", "exit"))
    return {name: s[stop] - s[start] for name, start, stop in bounds}


# --- the side-by-side run ----------------------------------------------------------------------

def run(args: argparse.Namespace, path: Path, python: Path) -> dict[str, Any]:
    results: dict[str, Any] = {
        "machine_before": machine.capabilities(),
        "reference": str(path),
        "commit": COMMIT,
        "threads": args.threads,
        "update": {"reference": [], "ours": []},
        "train": {"reference": [], "ours": []},
    }
    def measure(what: str, name: str) -> dict[str, Any]:
        return _reference(python, path, what, args) if name == "reference" else _ours(what, args)

    # interleaved repeat by repeat, the order swapped each time: a change of load hits both sides
    schedule = ([("update", args.rounds)] if args.only in (None, "update") else []) + (
        [("train", args.train_repeats)] if args.only in (None, "train") else [])
    for what, repeats in schedule:
        for repeat in range(repeats):
            order = ("reference", "ours") if repeat % 2 == 0 else ("ours", "reference")
            for name in order:
                print(f"{what} {repeat + 1}/{repeats}: {name} ...", flush=True)
                load = os.getloadavg()[0]
                launched = time.time()
                measured = measure(what, name)
                results[what][name].append({**measured, "launched": launched, "exited": time.time(),
                                            "load_before": load, "load_after": os.getloadavg()[0]})
                _write(args.out, results)  # what was measured survives an interrupted run
    results["machine_after"] = machine.capabilities()
    return results


def _write(path: Path, results: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(results, indent=2))


def summary(results: dict[str, Any], args: argparse.Namespace) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    if not results["update"]["ours"]:
        return rows + _train_rows(results, args)
    ref, ours = (statistics.median(r["ms"] for r in results["update"][k]) for k in ("reference", "ours"))
    rows.append({"what": "pixel update, batch 256, fp32 (ms, median)", "reference": ref, "varstudy": ours,
                 "ratio": ref / ours})
    ref, ours = (statistics.median(r["cpu_ms"] for r in results["update"][k]) for k in ("reference", "ours"))
    rows.append(
        {
            "what": "  the same, process CPU ms (less hurt by other load)",
            "reference": ref,
            "varstudy": ours,
            "ratio": ref / ours,
        }
    )
    return rows + _train_rows(results, args)


PHASE_FRAMES = {"seed phase": "seed_frames", "learning": "learn_frames"}


def _train_rows(results: dict[str, Any], args: argparse.Namespace) -> list[dict[str, Any]]:
    """Per phase, the median over repeats of each side's seconds (frames/s for the phases that step
    frames, and the whole run), and the ratio reference / varstudy (above 1: ours faster)."""
    rows: list[dict[str, Any]] = []
    ref, ours = ([phases(r) for r in results["train"][k]] for k in ("reference", "ours"))
    if not ref or not ours:
        return rows
    for phase in ref[0]:
        r, o = (statistics.median(p[phase] for p in side) for side in (ref, ours))
        frames = (getattr(args, PHASE_FRAMES[phase]) if phase in PHASE_FRAMES else
                  args.seed_frames + args.learn_frames if phase == "whole run" else None)
        ratio = r / o if r and o else None  # the reference writes no final checkpoint: no ratio
        rows.append({"what": f"{phase}, s", "reference": r, "varstudy": o, "ratio": ratio,
                     "all": {"reference": [p[phase] for p in ref], "varstudy": [p[phase] for p in ours]}})
        if frames:
            rows.append({"what": f"{phase}, frames/s", "reference": frames / r, "varstudy": frames / o,
                         "ratio": r / o})
    r, o = (statistics.median(x["main_process_cpu_s"] for x in results["train"][k])
            for k in ("reference", "ours"))
    rows.append({"what": "main process CPU s, whole run (the reference's loader workers not counted)",
                 "reference": r, "varstudy": o, "ratio": r / o})
    return rows


def show(results: dict[str, Any], rows: list[dict[str, Any]], args: argparse.Namespace) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console(width=120)
    console.print(machine.header())
    table = Table(
        title=f"varstudy against facebookresearch/drqv2 at {COMMIT} ({args.threads} torch threads, CPU)"
    )
    for column in ("what", "reference", "varstudy", "reference / varstudy"):
        table.add_column(column, justify="left" if column == "what" else "right")
    for row in rows:
        table.add_row(
            row["what"], f"{row['reference']:.1f}", f"{row['varstudy']:.1f}",
            "-" if row["ratio"] is None else f"{row['ratio']:.2f}x",
        )
    console.print(table)
    before, after = results["machine_before"]["load_average"], results["machine_after"]["load_average"]
    loads = [m["load_before"] for side in results["train"].values() for m in side]
    at_starts = f", {min(loads):.1f}-{max(loads):.1f} at the training processes' starts" if loads else ""
    console.print(f"load average before {before[0]:.1f}, after {after[0]:.1f}{at_starts}"
                  + f"; training: {len(results['train']['ours'])} repeat(s) per side, alternated; budget "
                  f"{args.seed_frames} seed + {args.learn_frames} learning frames, cartpole balance, "
                  f"reference replay loader workers {args.replay_workers}")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--reference", help="checkout of facebookresearch/drqv2 at c0c650b (outside this repository)"
    )
    parser.add_argument("--reference-python", help="the reference's interpreter (its own venv)")
    parser.add_argument(
        "--threads", type=int, default=os.cpu_count() or 1, help="torch threads on both sides"
    )
    parser.add_argument("--repeats", type=int, default=5, help="timed updates per process")
    parser.add_argument("--warmup", type=int, default=3, help="untimed updates first")
    parser.add_argument("--rounds", type=int, default=2, help="update processes per side, alternated")
    parser.add_argument("--train-repeats", type=int, default=3,
                        help="training processes per side, alternated repeat by repeat")
    parser.add_argument("--seed-frames", type=int, default=4000)
    parser.add_argument("--learn-frames", type=int, default=400)
    parser.add_argument("--replay-workers", type=int, default=os.cpu_count() or 1,
                        help="the reference's replay loader worker processes (its config says 4)")
    parser.add_argument("--only", choices=("update", "train"), help="only one of the two measures")
    parser.add_argument("--out", type=Path, help="default bench/results/reference.json, or "
                        "reference-MEASURE.json with --only (a train run and an update run keep both)")
    parser.add_argument("--child", choices=("update", "train"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.out is None:
        args.out = ROOT / "bench/results" / (f"reference-{args.only}.json" if args.only else "reference.json")
    if args.child:
        print(json.dumps((ours_update if args.child == "update" else ours_train)(args)))
        return
    path, python = reference_paths(args)
    problems = check_reference(path, python)
    if problems:
        print("error: " + "\n".join(problems), file=sys.stderr)
        sys.exit(1)
    print(machine.header(), flush=True)
    results = run(args, path, python)
    results["summary"] = summary(results, args)
    results["budget"] = {"seed_frames": args.seed_frames, "learn_frames": args.learn_frames,
                         "replay_workers": args.replay_workers, "task": "cartpole_balance"}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2))
    show(results, results["summary"], args)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
