"""Time every page of `varstudy serve` over a full-scale 2,000-run study (target: <= 1 s per page).

The study is bench/report.py's (2,000 runs x 101 evaluations x 10 episodes: 2.02M evaluation rows,
written through the store's import), or an existing one (--db URL --study NAME). A real `varstudy
serve` process answers; each page is fetched over HTTP once cold (nothing cached: the server has
just started) and then --repeat times warm (the views the pages poll are cached until a run
changes), and the cold time and the warm median are reported. The study's slow parts (its tables,
outliers and curves) answer at once with what was built last and build on a thread of their own;
"built" is how long the first one took to be ready (asked again every 0.2 s, as a page would).
Prints a rich table and writes bench/results/serve.json with the machine (CPU, cores, load average).

    python bench/serve.py                                   # builds the 2,000-run database first
    python bench/serve.py --db sqlite:////tmp/x.db --study bench
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

from rich.console import Console
from rich.table import Table

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench import machine  # noqa: E402
from bench.report import build_database  # noqa: E402

TARGET_SECONDS = 1.0


def pages(study: str, run_id: str) -> list[str]:
    base = f"/study/{study}"
    return ["/", "/fragment/studies", base, f"{base}/fragment/progress", f"{base}/fragment/tables",
            f"{base}/fragment/outliers", f"{base}/fragment/troubles", f"{base}/fragment/runs",
            f"{base}/curves.json", f"{base}/table/ideas.json", f"{base}/run/{run_id}",
            f"{base}/run/{run_id}/fragment", f"{base}/run/{run_id}/run.json"]


def fetch(address: str, path: str) -> tuple[float, int, int, bool]:
    """(seconds, status, bytes, still being built) of one GET."""
    start = time.perf_counter()
    with urllib.request.urlopen(f"{address}{path}", timeout=120) as response:
        body = response.read()
        status = response.status
    pending = b'data-pending="1"' in body or b'"pending":true' in body
    return time.perf_counter() - start, status, len(body), pending


def ready_after(address: str, path: str) -> float:
    """Seconds until the slow part at `path` is ready."""
    start = time.perf_counter()
    while fetch(address, path)[3]:
        time.sleep(0.2)
    return time.perf_counter() - start


def first_run(url: str, study: str) -> str:
    from varstudy.store import Store

    store = Store.open(url, create=False, read_only=True)
    try:
        return str(store.load_runs(study)["run_id"].iloc[0])
    finally:
        store.close()


def serve(url: str, port: int) -> tuple[subprocess.Popen, str]:
    process = subprocess.Popen([sys.executable, "-m", "varstudy", "serve", "--db", url, "--port", str(port)],
                               cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    line = process.stdout.readline().decode()  # type: ignore[union-attr]
    if not line.startswith("varstudy serve: "):
        process.kill()
        raise SystemExit(f"varstudy serve did not start: {line}{process.stdout.read().decode()}")  # type: ignore[union-attr]
    return process, line.split()[2].rstrip("/")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=2000)
    parser.add_argument("--db", default=None, help="an existing database (default: build one)")
    parser.add_argument("--study", default="bench")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--port", type=int, default=8765)
    args = parser.parse_args()
    built = None
    if args.db is None:
        start = time.perf_counter()
        args.db = build_database(args.runs)
        built = round(time.perf_counter() - start, 1)
    process, address = serve(args.db, args.port)
    results = []
    try:
        for path in pages(args.study, first_run(args.db, args.study)):
            cold, status, size, pending = fetch(address, path)
            ready = round(cold + ready_after(address, path), 3) if pending else None
            size = fetch(address, path)[2] if pending else size
            warm = statistics.median(fetch(address, path)[0] for _ in range(args.repeat))
            results.append({"page": path, "status": status, "bytes": size, "cold_seconds": round(cold, 3),
                            "warm_seconds": round(warm, 3), "built_seconds": ready,
                            "ok": status == 200 and cold <= TARGET_SECONDS and warm <= TARGET_SECONDS})
    finally:
        process.terminate()
        process.wait(timeout=60)
    table = Table(title=f"varstudy serve over {args.db} (study {args.study}); target <= {TARGET_SECONDS:g} s")
    for column in ("page", "status", "KB", "cold s", "warm s", "built s", f"<= {TARGET_SECONDS:g} s"):
        table.add_column(column, justify="left" if column == "page" else "right")
    for row in results:
        table.add_row(row["page"], str(row["status"]), f"{row['bytes'] / 1024:,.0f}",
                      f"{row['cold_seconds']:.3f}",
                      f"{row['warm_seconds']:.3f}",
                      "" if row["built_seconds"] is None else f"{row['built_seconds']:.3f}",
                      "yes" if row["ok"] else "NO")
    console = Console(width=140)
    console.print(machine.header())
    console.print(table)
    out = Path(__file__).parent / "results" / "serve.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({"db": args.db, "study": args.study, "build_seconds": built,
                               "target_seconds": TARGET_SECONDS, "pages": results,
                               "machine": machine.capabilities()}, indent=2) + "\n")


if __name__ == "__main__":
    main()
