"""Agent-side speed and memory: updates, env steps (render default vs fast), end-to-end, replay, RSS.

Run: `python bench/agent.py [--quick] [--device cpu|cuda] [--only env allocator]`. Prints a table and writes
bench/results/agent.json (`--only` measures some sections and writes bench/results/agent-only.json).
Update timings come from bench/update_speed.py (`measure_updates`: the plain reference layout
measured side by side in the same process).
Targets (issue 2): fast render <= 5 ms a frame; replay <= 21.2 KB per pixel transition; on CPU at
batch 256, pixel update >= 2x the reference layout in fp32 and >= 4x in bf16, states update <= 45 ms.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from agents.config import AgentConfig, Budget, EnvConfig, RunConfig, SeedStreams  # noqa: E402
from agents.envs import Env, ensure_gl_backend  # noqa: E402
from agents.replay import ReplayBuffer  # noqa: E402
from bench import machine  # noqa: E402

# drqv2: stacked obs + action + reward + discount (walker)
REFERENCE_BYTES_PER_STEP = 9 * 84 * 84 + 4 * 6 + 4 + 4
RESULTS = Path(__file__).resolve().parent / "results" / "agent.json"
SECTIONS = ("replay", "env", "end_to_end", "updates", "allocator")


def update_rows(quick: bool, device: str) -> list[dict[str, Any]]:
    """ms per update at batch 256 and 64, pixels and states (bench/update_speed.py's measure_updates).

    A states update is far cheaper than a pixel one, so it gets 4x the repeats: with as few as a
    pixel update's, its median wandered between runs by more than the differences it is for.
    """
    from bench.update_speed import measure_updates

    rows = []
    for mode, repeats in (("pixels", 5), ("states", 20)):
        rows += measure_updates(modes=(mode,), batch_sizes=(256, 64), precisions=("fp32", "bf16"),
                                repeats=2 if quick else repeats, warmup=1 if quick else 2, device=device)
    return rows


def allocator_rows(quick: bool) -> list[dict[str, Any]]:
    """Pixel updates (batch 256, fp32) under glibc's defaults and under the training worker's
    `varstudy.allocator.keep_freed_memory`, each in a fresh process (bench/allocator_probe.py: the
    setting is process-wide), ours and the reference layout under the same setting."""
    import subprocess

    probe = Path(__file__).resolve().parent / "allocator_probe.py"
    rows = []
    for mode in ("default", "keep"):
        out = subprocess.run([sys.executable, str(probe), mode, "--updates", "2" if quick else "5"],
                             capture_output=True, text=True, check=True)
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    return rows


def update_targets(rows: list[dict[str, Any]]) -> dict[str, bool]:
    """Issue 2's update targets at batch 256 on CPU, from the side-by-side rows."""
    def row(mode: str, precision: str) -> dict[str, Any] | None:
        return next((r for r in rows if r["mode"] == mode and r["batch_size"] == 256 and r["impl"] == "ours"
                     and r["precision"] == precision and r["device"] == "cpu"), None)

    checks = {"pixels_fp32_speedup>=2": (row("pixels", "fp32"), lambda r: r["speedup"] >= 2.0),
              "pixels_bf16_speedup>=4": (row("pixels", "bf16"), lambda r: r["speedup"] >= 4.0),
              "states_fp32_ms<=45": (row("states", "fp32"), lambda r: r["ms"] <= 45.0)}
    return {name: bool(test(r)) for name, (r, test) in checks.items() if r is not None}


def env_rows(steps: int) -> list[dict[str, Any]]:
    """Agent steps per second (action repeat 2) on walker_walk: states, pixels default, pixels fast."""
    rows = []
    frames: dict[bool, list[np.ndarray]] = {}
    for label, config in (("states (no render)", EnvConfig(obs="states")),
                          ("pixels, default render", EnvConfig(fast_render=False)),
                          ("pixels, fast render", EnvConfig(fast_render=True))):
        env = Env(config, seed=0)
        env.reset()
        actions = np.random.default_rng(0).uniform(-1, 1, (steps, env.action_dim)).astype(np.float32)
        seen = []
        start = time.perf_counter()
        for action in actions:
            seen.append(env.step(action).frame)
        seconds = time.perf_counter() - start
        if config.obs.value == "pixels":
            frames[config.fast_render] = seen
        wall_ms, cpu_ms = _render_ms(env) if config.obs.value == "pixels" else (None, None)
        rows.append(
            {
                "env": label,
                "agent_steps_per_s": steps / seconds,
                "ms_per_agent_step": 1000 * seconds / steps,
                "render_ms_per_frame": wall_ms,
                "render_cpu_ms_per_frame": cpu_ms,
            }
        )
        env.close()
    diff = float(
        np.mean(
            [np.abs(a.astype(np.int16) - b).mean() for a, b in zip(frames[False], frames[True], strict=False)]
        )
    )
    rows[-1]["mean_abs_pixel_diff_vs_default"] = diff
    return rows


def _render_ms(env: Env, repeats: int = 50) -> tuple[float, float]:
    """Wall and process-CPU ms of one frame of `Env.render` alone: the path `Env.step` pays.

    The CPU figure is what the render costs the machine; the wall figure depends on how busy the
    machine is, since Mesa's threads compete with everything else running.
    """
    env.render()  # the first render makes the GL context and the env's camera
    start, cpu = time.perf_counter(), time.process_time()
    for _ in range(repeats):
        env.render()
    return 1000 * (time.perf_counter() - start) / repeats, 1000 * (time.process_time() - cpu) / repeats


def end_to_end_rows(quick: bool) -> list[dict[str, Any]]:
    """Frames per second of tiny training runs (real DrQV2Agent, CPU)."""
    from agents.loop import train

    rows = []
    small = dict(batch_size=64, hidden_dim=256, replay_capacity=100_000, device="cpu")
    episode = 500 if quick else None  # quick: shorter episodes, so the frame-0 evaluation is shorter too
    for label, env, frames, seed_frames in (
        ("states walker_walk, hidden 256, batch 64", EnvConfig(obs="states", episode_frames=episode),
         4000 if quick else 8000, 2000),
        ("pixels walker_walk 84px fast render, hidden 256, batch 64",
         EnvConfig(fast_render=True, episode_frames=episode), 2200 if quick else 3000, 2000),
    ):
        agent = AgentConfig(num_seed_frames=seed_frames, num_expl_steps=seed_frames // 2, **small)
        config = RunConfig(
            agent=agent,
            env=env,
            budget=Budget(frames=frames, eval_every_frames=10**9, eval_episodes=1),
            seeds=SeedStreams(seed=0),
        )
        summary = train(config, lambda record: None, trace_every_updates=10**9)
        rows.append(
            {
                "run": label,
                "frames": frames,
                "seed_frames": seed_frames,
                "wall_s": summary.wall_seconds,
                "frames_per_s": summary.frames_per_second,
            }
        )
    return rows


def replay_row() -> dict[str, Any]:
    """Bytes of one stored 500-step walker pixel episode, per time step and per transition."""
    buffer = ReplayBuffer(capacity=1_000_000, nstep=3, discount=0.99, frame_stack=3)
    buffer.add_first(np.zeros((3, 84, 84), np.uint8))
    for t in range(500):
        buffer.add(np.zeros(6, np.float32), 1.0, 1.0, np.zeros((3, 84, 84), np.uint8), last=t == 499)
    return {"bytes_per_time_step": buffer.nbytes() / 501, "bytes_per_transition": buffer.nbytes() / 500,
            "reference_bytes_per_time_step": REFERENCE_BYTES_PER_STEP,
            "ratio_vs_reference": REFERENCE_BYTES_PER_STEP / (buffer.nbytes() / 501)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats (a smoke run)")
    parser.add_argument("--device", default="cpu", help="device of the update timings (cpu or cuda)")
    parser.add_argument("--skip-updates", action="store_true", help="leave out the update timings")
    parser.add_argument(
        "--only", nargs="+", choices=SECTIONS, help="measure only these sections (env: the render)"
    )
    args = parser.parse_args()
    global RESULTS
    if args.only:
        RESULTS = RESULTS.with_name("agent-only.json")  # a partial run leaves the full results alone
    ensure_gl_backend()
    from rich.console import Console

    status = Console(stderr=True)
    results: dict[str, Any] = {"device": args.device, "machine": machine.capabilities()}
    sections = (("replay", replay_row), ("env", lambda: env_rows(60 if args.quick else 200)),
                ("end_to_end", lambda: end_to_end_rows(args.quick)),
                ("updates", lambda: "skipped" if args.skip_updates else update_rows(args.quick, args.device)),
                ("allocator", lambda: "skipped" if args.skip_updates or args.device != "cpu"
                 else allocator_rows(args.quick)))
    for name, measure in sections:
        if args.only and name not in args.only:
            continue
        with status.status(f"measuring {name}"):
            results[name] = measure()
        _write(results)  # partial results survive an interrupted run
    results["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    results["load_average"] = os.getloadavg()  # the machine is shared: timings scale with its load
    results["targets"] = {}
    if "env" in results:
        results["targets"]["fast_render_ms_per_frame<=5"] = results["env"][-1]["render_ms_per_frame"] <= 5.0
    if "replay" in results:
        results["targets"]["replay_bytes_per_time_step<=21200"] = (
            results["replay"]["bytes_per_time_step"] <= 21_200
        )
    if isinstance(results.get("updates"), list):
        results["targets"].update(update_targets(results["updates"]))
    _write(results)
    print_tables(results)


def _write(results: dict[str, Any]) -> None:
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(results, indent=2, default=float))


def print_tables(results: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    console.print(machine.header())
    for title, rows in (("updates (ms)", results.get("updates")), ("environment", results.get("env")),
                        ("end to end", results.get("end_to_end")),
                        ("pixel update by allocator (separate processes)", results.get("allocator")),
                        ("replay (pixels, walker)", [results["replay"]] if "replay" in results else None)):
        if rows is None:
            continue
        if isinstance(rows, str):
            console.print(f"[bold]{title}[/bold]: {rows}")
            continue
        table = Table(title=title)
        columns = [k for k in rows[0] if k != "ms_all"]
        for row in rows[1:]:
            columns += [k for k in row if k not in columns and k != "ms_all"]
        for column in columns:
            table.add_column(column)
        for row in rows:
            table.add_row(*(_fmt(row.get(c)) for c in columns))
        console.print(table)
    console.print(f"peak RSS: {results['peak_rss_mb']:.0f} MB; targets: {results['targets']}")
    console.print(f"wrote {RESULTS}")


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.3g}" if abs(value) < 1000 else f"{value:.0f}"
    return "" if value is None else str(value)


if __name__ == "__main__":
    main()
