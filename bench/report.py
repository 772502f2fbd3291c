"""Time every report table over a full-scale 2,000-run study (target: <= 3 s per table).

Full scale = 1M frames with an evaluation every 10,000 frames (101 evaluations) of 10 episodes:
2,000 runs x 101 x 10 = 2.02M evaluation rows. The frame is built synthetically in the store's
load_evals layout; with --store the same runs are first written into a fresh SQLite file through the
store (`import_curves`, one transaction) and read back with the store's loaders, and the load time
is reported beside the table times; --db URL --study NAME reads an existing study instead.
Read from a database, the tables are built from what `varstudy report --table` loads (each run's
last evaluation at or before --frame, chosen in SQL), and "end to end" is that load plus the table;
--full-load also times the previous behaviour (every evaluation loaded, selected in pandas) side by
side. Prints a rich table and writes bench/results/report.json.

    python bench/report.py [--runs 2000] [--store | --db sqlite:///x.db --study NAME] [--full-load]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
from rich.console import Console
from rich.table import Table

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench import machine  # noqa: E402
from varstudy.analysis.layouts import FIVE_TASKS, LAYOUTS  # noqa: E402
from varstudy.report.study import TABLES, Options, StudyData  # noqa: E402

METHODS = LAYOUTS["ideas"].methods[:10]
TARGET_SECONDS = 3.0


def synthetic_evals(runs: int, evaluations: int = 101, episodes: int = 10, seed: int = 0) -> pd.DataFrame:
    """`runs` runs (10 methods x 5 tasks x runs/50 seeds), each with `evaluations` x `episodes` returns."""
    rng = np.random.default_rng(seed)
    seeds = runs // (len(METHODS) * len(FIVE_TASKS))
    grid = pd.MultiIndex.from_product([METHODS, FIVE_TASKS, range(seeds)], names=["method", "task", "seed"])
    meta = grid.to_frame(index=False)
    meta["run_id"] = [f"r1-{i:06d}" for i in range(len(meta))]
    rows_per_run = evaluations * episodes
    frame = np.tile(np.repeat(np.arange(evaluations) * 10_000, episodes), len(meta))
    level = np.repeat(rng.uniform(0, 1000, len(meta)), rows_per_run)
    evals = pd.DataFrame({
        "run_id": np.repeat(meta["run_id"].to_numpy(), rows_per_run),
        "method": np.repeat(meta["method"].to_numpy(), rows_per_run),
        "variant": "",
        "task": np.repeat(meta["task"].to_numpy(), rows_per_run),
        "seed": np.repeat(meta["seed"].to_numpy(), rows_per_run),
        "init_seed": np.repeat(meta["seed"].to_numpy(), rows_per_run),
        "data_seed": np.repeat(meta["seed"].to_numpy(), rows_per_run),
        "frame": frame,
        "episode": np.tile(np.arange(episodes), len(meta) * evaluations),
        "episode_return": level * frame / frame.max() + 50 * rng.standard_normal(len(frame)),
        "random_action_prob": 0.0,
    })
    runs_frame = meta.assign(variant="", study="bench", status="done", kind="train", lr=1e-4)
    return evals, runs_frame


BUILD_SECONDS: list[float] = []


def build_database(runs: int) -> str:
    """A fresh SQLite file holding the synthetic runs, written through the store's import."""
    import tempfile

    from varstudy.store import Store
    from varstudy.store.imports import import_curves
    from varstudy.store.session import session_scope

    directory = Path(tempfile.mkdtemp(prefix="bench-report-"))
    evals, _ = synthetic_evals(runs)
    columns = ["method", "task", "seed", "frame", "episode", "episode_return"]
    paths = []  # a file per method: the import caps one CSV's size
    for method, rows in evals[columns].groupby("method", sort=False):
        paths.append(directory / f"curves-{method}.csv")
        rows.to_csv(paths[-1], index=False)
    url = f"sqlite:///{directory / 'bench.db'}"
    start = time.perf_counter()
    store = Store.open(url)
    with session_scope(store.engine, write=True) as session:
        import_curves(session, paths, "bench", None)
    store.close()
    BUILD_SECONDS.append(round(time.perf_counter() - start, 3))
    return url


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=2000)
    parser.add_argument("--db", default=None)
    parser.add_argument("--study", default="bench")
    parser.add_argument(
        "--store", action="store_true", help="write the synthetic runs through the store first"
    )
    parser.add_argument(
        "--full-load", action="store_true", help="also time loading every evaluation (the old path)"
    )
    parser.add_argument(
        "--frame", type=int, default=1_000_000, help="the tables' --frame (default 1,000,000)"
    )
    args = parser.parse_args()
    build_seconds = None
    if args.store:
        args.db = build_database(args.runs)
        build_seconds = BUILD_SECONDS[0]
    full_seconds = None
    if args.db and args.full_load:
        from varstudy.report.study import load_study

        started = time.perf_counter()
        full = load_study(args.study, args.db, episodes=False, traces=False)
        full_seconds = round(time.perf_counter() - started, 3)
        del full
    started = time.perf_counter()
    if args.db:
        from varstudy.report.study import load_study

        data = load_study(
            args.study, args.db, episodes=False, traces=False, final_only=True, frame=args.frame
        )
        source = f"store {args.db}, last evaluations"
    else:
        evals, runs = synthetic_evals(args.runs)
        data = StudyData("bench", runs, evals)
        source = "synthetic frame"
    load_seconds = time.perf_counter() - started
    results = []
    for name, build in TABLES.items():
        start = time.perf_counter()
        build(data, Options(frame=args.frame))
        seconds = time.perf_counter() - start
        total = seconds + (load_seconds if args.db else 0.0)
        results.append({"table": name, "seconds": round(seconds, 3), "end_to_end_seconds": round(total, 3),
                         "ok": total <= TARGET_SECONDS})
    runs_count = data.runs["run_id"].nunique() if data.runs is not None else data.evals["run_id"].nunique()
    title = (
        f"report tables over {runs_count} runs, {len(data.evals):,} eval rows ({source}, loaded in "
        f"{load_seconds:.2f} s" + (f"; every evaluation: {full_seconds:.2f} s" if full_seconds else "") + ")"
    )
    table = Table(title=title)
    for column in ("table", "seconds", "end to end", f"<= {TARGET_SECONDS:g} s"):
        table.add_column(column)
    for row in results:
        table.add_row(row["table"], f"{row['seconds']:.3f}", f"{row['end_to_end_seconds']:.3f}",
                      "yes" if row["ok"] else "NO")
    Console().print(machine.header())
    Console().print(table)
    out = Path(__file__).parent / "results" / "report.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({"runs": int(runs_count), "eval_rows": len(data.evals),
                               "source": source, "load_seconds": round(load_seconds, 3),
                               "full_load_seconds": full_seconds,
                               "store_write_seconds": build_seconds,
                               "target_seconds": TARGET_SECONDS, "tables": results,
                               "machine": machine.capabilities()}, indent=2) + "\n")


if __name__ == "__main__":
    main()
