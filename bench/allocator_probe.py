"""One process, one malloc setting: pixel updates (batch 256, fp32) timed, with page faults and peak RSS.

The setting (varstudy.allocator.keep_freed_memory) is process-wide, so each setting needs a fresh
process: bench/agent.py (`--only allocator`) runs this file once per setting and reads the JSON
line it prints (tests/test_allocator.py checks the setting itself, on glibc's accounting). The
warm-up updates come first because the kept heap grows over the first few updates
(bench/README-agent-speed.md, "Allocator", has the faults after one and after three).

    python bench/allocator_probe.py keep --updates 5 --warmup 3 --impls reference ours
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from varstudy.allocator import keep_freed_memory  # noqa: E402


def _minor_faults() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt


def _peak_rss_mb() -> float:
    """VmHWM, not ru_maxrss: a child's ru_maxrss starts from the forking parent's peak."""
    with open("/proc/self/status") as status:
        return next(int(line.split()[1]) for line in status if line.startswith("VmHWM")) / 1024


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("malloc", choices=("default", "keep"))
    parser.add_argument("--updates", type=int, default=5)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--impls", nargs="+", choices=("reference", "ours"), default=["reference", "ours"])
    args = parser.parse_args()
    if args.malloc == "keep" and not keep_freed_memory():  # before torch allocates anything
        raise SystemExit("keep_freed_memory: this C library has no mallopt")
    import torch

    from bench.update_speed import _ours, _reference, make_batch

    cpu = torch.device("cpu")
    batch, generator = make_batch("pixels", 256, cpu), torch.Generator().manual_seed(0)
    row: dict[str, object] = {"malloc": "training worker (keep freed memory)" if args.malloc == "keep"
                              else "glibc default"}
    for impl in args.impls:
        update = _reference("pixels", cpu) if impl == "reference" else _ours("pixels", "fp32", cpu)
        for _ in range(args.warmup):
            update(batch, generator)
        times, faults = [], _minor_faults()
        for _ in range(args.updates):
            start = time.perf_counter()
            update(batch, generator)
            times.append(1000 * (time.perf_counter() - start))
        row[f"{impl}_ms"] = statistics.median(times)
        row[f"{impl}_faults_per_update"] = (_minor_faults() - faults) / args.updates
    row["peak_rss_mb"] = _peak_rss_mb()
    print(json.dumps(row))


if __name__ == "__main__":
    main()
