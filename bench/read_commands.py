"""Read-command benchmark: how long `varstudy sql`, `status`, `runs` and `validate` take to answer.

A read command on a small database should answer in at most 0.5 s on a quiet machine (issue 22),
which leaves room for little beyond Python, typer, rich and SQLAlchemy: the baseline is
`python -c "import sqlalchemy, typer, rich"`. Each command runs as a user runs it (the console script,
a fresh process, output thrown away) against a small SQLite database made here: the committed smoke
study (tests/store_assets/smoke-done-8ec406a.db, four done runs) upgraded with `varstudy db upgrade`.
The commands and the baseline are interleaved, repeat by repeat, so a change of load touches all of
them alike; the table gives the median wall time, the fastest, the median over the baseline's, and
the median CPU time (user + system) of the process, which a loaded machine inflates much less.

    python bench/read_commands.py                 # 7 repeats
    python bench/read_commands.py --repeats 15    # on a loaded machine, more repeats
    python -X importtime -c "import varstudy.cli" 2>&1 | sort -t'|' -k2 -n | tail   # where it goes

Results: bench/results/read_commands.json (with the CPU, the load and the code version).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path

from rich.console import Console
from rich.table import Table

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench import machine  # noqa: E402

TARGET_S = 0.5
ASSET = ROOT / "tests" / "store_assets" / "smoke-done-8ec406a.db"
BASELINE = "baseline: import sqlalchemy, typer, rich"


def commands(varstudy: str) -> dict[str, list[str]]:
    """Name -> argv; the database comes from $VARSTUDY_DB."""
    return {
        BASELINE: [sys.executable, "-c", "import sqlalchemy, typer, rich"],
        'sql "SELECT count(*) FROM runs"': [varstudy, "sql", "SELECT count(*) FROM runs"],
        "status": [varstudy, "status"],
        "runs": [varstudy, "runs"],
        "validate experiments.yaml": [varstudy, "validate", str(ROOT / "experiments.yaml")],
    }


def small_database(folder: Path, varstudy: str) -> str:
    """The smoke study's database, upgraded to this varstudy's schema; its URL."""
    path = folder / "smoke.db"
    shutil.copy(ASSET, path)
    url = f"sqlite:///{path}"
    subprocess.run([varstudy, "db", "upgrade", "--db", url], check=True, capture_output=True)
    return url


def timed(argv: Sequence[str], env: dict[str, str]) -> tuple[float, float]:
    """(wall seconds, CPU seconds) of one run of `argv`."""
    def cpu() -> float:
        usage = resource.getrusage(resource.RUSAGE_CHILDREN)
        return usage.ru_utime + usage.ru_stime

    cpu_start, start = cpu(), time.perf_counter()
    result = subprocess.run(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=ROOT)
    elapsed, cpu_used = time.perf_counter() - start, cpu() - cpu_start
    if result.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} exited {result.returncode}: {result.stderr.decode()[-500:]}")
    return elapsed, cpu_used


def code_version() -> str:
    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True).stdout.strip()

    return git("rev-parse", "--short", "HEAD") + ("+changes" if git("status", "--porcelain", "--", "varstudy",
                                                                      "agents") else "")


def report(samples: dict[str, list[float]], cpu: dict[str, list[float]]) -> Table:
    base = statistics.median(samples[BASELINE])
    table = Table(title=f"read commands, seconds (median of {len(samples[BASELINE])}; target {TARGET_S} s)",
                  title_justify="left")
    for column in ("command", "median", "fastest", "slowest", "over baseline", "CPU", "target"):
        table.add_column(column, justify="left" if column == "command" else "right")
    for name, times in samples.items():
        median = statistics.median(times)
        verdict = "" if name == BASELINE else ("met" if median <= TARGET_S else "missed")
        table.add_row(name, f"{median:.3f}", f"{min(times):.3f}", f"{max(times):.3f}",
                      "" if name == BASELINE else f"+{median - base:.3f}",
                      f"{statistics.median(cpu[name]):.3f}", verdict)
    return table


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--db", help="a database URL to read instead of the smoke study's")
    default_out = Path(__file__).with_name("results") / "read_commands.json"
    parser.add_argument("--out", type=Path, default=default_out)
    args = parser.parse_args(argv)
    console = Console(width=max(Console().width, 100))
    varstudy = str(Path(sys.executable).with_name("varstudy"))
    console.print(machine.header())
    before = machine.capabilities()
    with tempfile.TemporaryDirectory() as folder:
        url = args.db or small_database(Path(folder), varstudy)
        # as a user runs them: bytecode cached (an environment that forbids writing it compiles every
        # module of varstudy from source at each start, a tenth of a second and more)
        env = {**{k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}, "VARSTUDY_DB": url}
        argvs = commands(varstudy)
        for command in argvs.values():  # once each, untimed: file and bytecode caches warm for each repeat
            timed(command, env)
        samples: dict[str, list[float]] = {name: [] for name in argvs}
        cpu: dict[str, list[float]] = {name: [] for name in argvs}
        for _ in range(args.repeats):
            for name, command in argvs.items():
                wall, used = timed(command, env)
                samples[name].append(wall)
                cpu[name].append(used)
    console.print(report(samples, cpu))
    console.print(machine.header())
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "code_version": code_version(),
        "database": "smoke-done-8ec406a.db, upgraded" if args.db is None else "given by --db",
        "target_s": TARGET_S,
        "machine_before": before,
        "machine_after": machine.capabilities(),
        "seconds": samples,
        "cpu_seconds": cpu,
        "median_s": {name: statistics.median(times) for name, times in samples.items()},
        "median_cpu_s": {name: statistics.median(times) for name, times in cpu.items()},
    }, indent=2) + "\n")
    console.print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
