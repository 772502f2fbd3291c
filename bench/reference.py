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
bench/results/reference.json, with the CPU's capabilities and the load before and after.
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
        env={"PYTHONPATH": str(ROOT), "RAY_USAGE_STATS_ENABLED": "0"},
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
    """varstudy's worker on the reference's budget: the same task, seed frames, updates, one eval episode."""
    import tempfile

    from agents.config import AgentConfig, Budget, EnvConfig, LinearSchedule, ObsMode, RunConfig, SeedStreams
    from agents.records import CheckpointRecord, EpisodeRecord, EvalRecord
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

    def timed(job: Job, on_record):  # type: ignore[no-untyped-def]
        def record(item):  # type: ignore[no-untyped-def]
            if isinstance(item, EvalRecord):
                stamps.setdefault("eval_end", time.perf_counter())
            elif isinstance(item, EpisodeRecord) and item.frame == args.seed_frames:
                stamps["first_update"] = time.perf_counter()  # the episode boundary before the first update
            elif isinstance(item, CheckpointRecord) and item.frame == frames:
                stamps["end"] = time.perf_counter()
            return on_record(item)
        return execute(job, record)

    with tempfile.TemporaryDirectory() as artifacts:
        job = Job("r1-bench", 1, 1, config.to_dict(), artifacts, torch_threads=args.threads)
        started, used = time.perf_counter(), time.process_time()
        finished = [item for batch in stream_attempt(job, timed) for item in batch][-1]
    if getattr(finished, "outcome", None) != "done":
        raise RuntimeError(f"our run ended {finished}")
    return {
        "frames": frames,
        "total_s": time.perf_counter() - started,
        "main_process_cpu_s": time.process_time() - used,
        "seed_phase_s": stamps["first_update"] - stamps["eval_end"],
        "learn_phase_s": stamps["end"] - stamps["first_update"],
        "threads": args.threads,
        "keep_freed_memory": job.keep_freed_memory,
    }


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
    # alternated: a change of load hits both
    for _ in range(args.rounds if args.only in (None, "update") else 0):
        for name, measure in (("reference", lambda: _reference(python, path, "update", args)),
                              ("ours", lambda: _ours("update", args))):
            print(f"update at batch 256: {name} ...", flush=True)
            results["update"][name].append(measure())
            _write(args.out, results)  # what was measured survives an interrupted run
    if args.only in (None, "train"):
        for name, measure in (("ours", lambda: _ours("train", args)),
                              ("reference", lambda: _reference(python, path, "train", args))):
            print(f"training from pixels: {name} ...", flush=True)
            results["train"][name].append(measure())
            _write(args.out, results)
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


def _train_rows(results: dict[str, Any], args: argparse.Namespace) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    if results["train"]["ours"]:
        r, o = results["train"]["reference"][0], results["train"]["ours"][0]
        for phase, frames in (("seed_phase_s", args.seed_frames), ("learn_phase_s", args.learn_frames)):
            label = (
                "seed phase (random acting)"
                if phase == "seed_phase_s"
                else "learning phase (update every 2 steps)"
            )
            rows.append({"what": f"training from pixels, {label}, frames/s", "reference": frames / r[phase],
                         "varstudy": frames / o[phase], "ratio": r[phase] / o[phase]})
        rows.append({"what": "training from pixels, whole run incl. setup and eval, frames/s",
                     "reference": r["frames"] / r["total_s"], "varstudy": o["frames"] / o["total_s"],
                     "ratio": r["total_s"] / o["total_s"]})
        rows.append({"what": "  main process CPU s, whole run (the reference's loader workers not counted)",
                     "reference": r["main_process_cpu_s"], "varstudy": o["main_process_cpu_s"],
                     "ratio": r["main_process_cpu_s"] / o["main_process_cpu_s"]})
    return rows


def show(results: dict[str, Any], rows: list[dict[str, Any]], args: argparse.Namespace) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    console.print(machine.header())
    table = Table(
        title=f"varstudy against facebookresearch/drqv2 at {COMMIT} ({args.threads} torch threads, CPU)"
    )
    for column in ("what", "reference", "varstudy", "reference / varstudy"):
        table.add_column(column, justify="left" if column == "what" else "right")
    for row in rows:
        table.add_row(
            row["what"], f"{row['reference']:.1f}", f"{row['varstudy']:.1f}", f"{row['ratio']:.2f}x"
        )
    console.print(table)
    before, after = results["machine_before"]["load_average"], results["machine_after"]["load_average"]
    console.print(f"load average before {before[0]:.1f}, after {after[0]:.1f}; training budget: "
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
    parser.add_argument("--seed-frames", type=int, default=4000)
    parser.add_argument("--learn-frames", type=int, default=400)
    parser.add_argument("--replay-workers", type=int, default=os.cpu_count() or 1,
                        help="the reference's replay loader worker processes (its config says 4)")
    parser.add_argument("--only", choices=("update", "train"), help="only one of the two measures")
    parser.add_argument("--out", type=Path, default=ROOT / "bench/results/reference.json")
    parser.add_argument("--child", choices=("update", "train"), help=argparse.SUPPRESS)
    args = parser.parse_args()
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
