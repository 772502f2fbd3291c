"""Milliseconds per DrQ-v2 update: agents/drqv2.py against the plain reference layout, side by side.

`measure_updates` times one update (augmentation included) of our agent as the training loop runs
it (`kernels: auto`, agents/kernels.py: the cpu kernels on a CPU; `--kernels auto plain` adds the
plain modules; fp32 and opt-in bf16) and of `tests/reference_drqv2.py` (NCHW, grid_sample shift,
drqv2's structure) on the same synthetic batch, interleaved repeat by repeat so that load from other
processes hits all alike, and reports medians. `bench/agent.py` imports it; run this file to print
a table and write bench/results/update_speed.json.
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch

# `python bench/update_speed.py` from anywhere
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from agents.config import AgentConfig, ObsMode  # noqa: E402
from agents.drqv2 import BatchLike, DrQV2Agent  # noqa: E402
from bench import machine  # noqa: E402
from tests.reference_drqv2 import PlainDrQV2  # noqa: E402

PIXEL_SHAPE = (9, 84, 84)
STATE_SHAPE = (24,)  # walker's proprioceptive vector
ACTION_DIM = 6


def make_batch(mode: str, batch_size: int, device: torch.device, seed: int = 0) -> BatchLike:
    """A synthetic batch shaped like the replay's (uint8 stacks for pixels, float vectors for states)."""
    g = torch.Generator().manual_seed(seed)
    if mode == "pixels":
        obs, next_obs = (torch.randint(0, 256, (batch_size, *PIXEL_SHAPE), generator=g, dtype=torch.uint8)
                         for _ in range(2))
    else:
        obs, next_obs = (torch.randn(batch_size, *STATE_SHAPE, generator=g) for _ in range(2))
    action = torch.rand(batch_size, ACTION_DIM, generator=g) * 2 - 1
    reward = torch.rand(batch_size, 1, generator=g)
    discount = torch.full((batch_size, 1), 0.99**3)
    return BatchLike(*(t.to(device) for t in (obs, action, reward, discount, next_obs)))


def _ours(
    mode: str, precision: str, device: torch.device, kernels: str = "auto"
) -> Callable[[BatchLike, torch.Generator], Any]:
    """Our update on `kernels` (agents/kernels.py; auto: as the training loop runs it by default)."""
    config = AgentConfig(precision=precision)  # type: ignore[arg-type]
    shape = PIXEL_SHAPE if mode == "pixels" else STATE_SHAPE
    agent = DrQV2Agent(
        config,
        shape,
        ACTION_DIM,
        obs_mode=ObsMode(mode),
        init_generator=torch.Generator().manual_seed(0),
        device=device,
        kernels=kernels,
    )
    return lambda batch, g: agent.update(batch, 10_000, g, trace=False)


def _reference(mode: str, device: torch.device) -> Callable[[BatchLike, torch.Generator], Any]:
    shape = PIXEL_SHAPE if mode == "pixels" else STATE_SHAPE
    agent = PlainDrQV2(shape, ACTION_DIM, mode == "pixels", torch.Generator().manual_seed(0))
    for module in (agent.encoder, agent.actor, agent.critic, agent.critic_target):
        module.to(device)
    return lambda b, g: agent.update(b.obs, b.action, b.reward, b.discount, b.next_obs, g)


def _time_once(fn: Callable[[BatchLike, torch.Generator], Any], batch: BatchLike, g: torch.Generator,
               device: torch.device) -> tuple[float, float]:
    """(wall ms, process CPU ms) of one update; CPU time is less hurt by other processes' load."""
    if device.type == "cuda":
        torch.cuda.synchronize()
    start, cpu = time.perf_counter(), time.process_time()
    fn(batch, g)
    if device.type == "cuda":
        torch.cuda.synchronize()
    return (time.perf_counter() - start) * 1000.0, (time.process_time() - cpu) * 1000.0


def measure_updates(modes: Sequence[str] = ("pixels", "states"), batch_sizes: Sequence[int] = (256, 64),
                    precisions: Sequence[str] = ("fp32", "bf16"), repeats: int = 5, warmup: int = 2,
                    device: str | torch.device = "cpu",
                    kernels: Sequence[str] = ("auto",)) -> list[dict[str, Any]]:
    """Median ms per update for each (mode, batch, implementation); the reference runs in fp32.

    Returns rows: mode, batch_size, impl ("reference" | "ours" | "ours (plain)": `kernels` other than
    auto are named), kernels (what ran: plain or cpu), precision, device, ms (median wall),
    cpu_ms (median process CPU time, both threads), ms_all, speedup and cpu_speedup (reference
    median / this median; 1.0 for the reference).
    """
    device = torch.device(device)
    rows: list[dict[str, Any]] = []
    for mode in modes:
        for batch_size in batch_sizes:
            batch = make_batch(mode, batch_size, device)
            impls = {("reference", "fp32"): _reference(mode, device)}
            for precision in precisions:
                for k in kernels:
                    name = "ours" if k == "auto" else f"ours ({k})"
                    impls[(name, precision)] = _ours(mode, precision, device, k)
            rows.extend(_interleaved(impls, batch, mode, device, warmup, repeats))
    return rows


def _interleaved(impls: dict[tuple[str, str], Callable[[BatchLike, torch.Generator], Any]], batch: BatchLike,
                 mode: str, device: torch.device, warmup: int, repeats: int) -> list[dict[str, Any]]:
    times: dict[tuple[str, str], list[tuple[float, float]]] = {key: [] for key in impls}
    g = torch.Generator().manual_seed(1)
    for i in range(warmup + repeats):
        for key, fn in impls.items():  # interleaved: every repeat times each implementation
            measured = _time_once(fn, batch, g, device)
            if i >= warmup:
                times[key].append(measured)
    base = statistics.median(w for w, _ in times[("reference", "fp32")])
    base_cpu = statistics.median(c for _, c in times[("reference", "fp32")])
    rows = []
    for (impl, precision), values in times.items():
        wall = statistics.median(w for w, _ in values)
        cpu = statistics.median(c for _, c in values)
        rows.append({"mode": mode, "batch_size": batch.obs.shape[0], "impl": impl, "precision": precision,
                     "device": device.type, "ms": wall, "cpu_ms": cpu, "ms_all": [w for w, _ in values],
                     "speedup": base / wall, "cpu_speedup": base_cpu / cpu})
    return rows


def _table(rows: list[dict[str, Any]]) -> str:
    lines = [f"{'mode':7} {'batch':>5} {'impl':12} {'prec':5} {'wall ms':>9} {'speedup':>8} {'cpu ms':>9} "
             f"{'speedup':>8}"]
    for r in rows:
        lines.append(f"{r['mode']:7} {r['batch_size']:>5} {r['impl']:12} {r['precision']:5} "
                     f"{r['ms']:>9.1f} {r['speedup']:>7.2f}x {r['cpu_ms']:>9.1f} {r['cpu_speedup']:>7.2f}x")
    return "\n".join(lines)


def main() -> None:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--modes", nargs="+", default=["pixels", "states"])
    parser.add_argument("--batch-sizes", nargs="+", type=int, default=[256, 64])
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    parser.add_argument("--kernels", nargs="+", default=["auto"], choices=["auto", "plain", "cpu"],
                        help="our update's kernels, each timed beside the reference (default: auto)")
    parser.add_argument("--precisions", nargs="+", default=["fp32", "bf16"], choices=["fp32", "bf16"])
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "update_speed.json"))
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    rows = measure_updates(modes=args.modes, batch_sizes=args.batch_sizes, repeats=args.repeats,
                           device=args.device, kernels=args.kernels, precisions=args.precisions)
    print(machine.header())
    print(_table(rows))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    meta = {"torch": torch.__version__, "threads": torch.get_num_threads(), "device": args.device,
            "machine": machine.capabilities()}
    out.write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
