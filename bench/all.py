"""Run every benchmark (agent, store, scheduler, report) and gather their results into one JSON file.

Each benchmark is its own script that prints a table and writes bench/results/NAME.json; this one
runs them one after another (never in parallel: they would measure each other), records the
machine and its load, and writes bench/results/latest.json.

    python bench/all.py            # full scale (long: the store benchmark writes 14M rows)
    python bench/all.py --quick    # reduced sizes, a few minutes
    python bench/all.py --only store   # rerun one; the others' entries in latest.json are kept
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
sys.path.insert(0, str(HERE.parent))  # bench.machine

# name -> (arguments at full scale, arguments with --quick)
BENCHMARKS: dict[str, tuple[list[str], list[str]]] = {
    "agent": ([], ["--quick"]),
    "store": ([], ["--runs", "50", "--per-row-runs", "5"]),
    "scheduler": ([], ["--runs", "100", "--queue", "2000", "--repeats", "1"]),
    "report": (["--store"], ["--runs", "200", "--store"]),
}


def machine() -> dict[str, object]:
    from bench import machine as capabilities  # imports torch: only when a benchmark is about to run

    return {
        "host": platform.node(), "cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
        "python": platform.python_version(), "load_average": os.getloadavg(),
        "capabilities": capabilities.capabilities(),
    }


def run_one(name: str, args: list[str]) -> dict[str, object]:
    started = time.time()
    env = {**os.environ, "PYTHONPATH": str(HERE.parent), "RAY_USAGE_STATS_ENABLED": "0"}
    env.setdefault("MUJOCO_GL", "egl")
    proc = subprocess.run([sys.executable, str(HERE / f"{name}.py"), *args], env=env, cwd=HERE.parent)
    result: dict[str, object] = {
        "args": args,
        "exit_code": proc.returncode,
        "seconds": round(time.time() - started, 1),
    }
    out = RESULTS / f"{name}.json"
    if proc.returncode == 0 and out.exists() and out.stat().st_mtime >= started:
        result["result"] = json.loads(out.read_text())
    return result


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", action="store_true", help="reduced sizes (minutes instead of hours)")
    parser.add_argument("--only", nargs="+", choices=sorted(BENCHMARKS), help="run only these")
    options = parser.parse_args()
    RESULTS.mkdir(exist_ok=True)
    latest = RESULTS / "latest.json"
    # --only refreshes those entries and keeps the others' (each entry records its own machine and load)
    report: dict[str, object] = json.loads(latest.read_text()) if options.only and latest.exists() else {}
    report.update({"machine": machine(), "quick": options.quick, "started": time.time()})
    for name in options.only or BENCHMARKS:
        full, quick = BENCHMARKS[name]
        print(f"\n=== bench/{name}.py {' '.join(quick if options.quick else full)}", flush=True)
        before = machine()
        report[name] = {**run_one(name, quick if options.quick else full), "machine_before": before,
                        "machine_after": machine(), "quick": options.quick}
        latest.write_text(json.dumps(report, indent=2, default=str))  # what finished survives an interruption
    report["machine_after"] = machine()
    latest.write_text(json.dumps(report, indent=2, default=str))
    ran = options.only or list(BENCHMARKS)
    failed = [name for name in ran if isinstance(report.get(name), dict) and report[name]["exit_code"]]  # type: ignore[index]
    print(f"\nwrote {RESULTS / 'latest.json'}" + (f"; failed: {', '.join(failed)}" if failed else ""))
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
