"""Store benchmark: the records of a full-scale study written in batches, versus one insert per row.

Per run at full scale (1M frames, action repeat 2, an update every 2 steps, a trace every 100
updates): 1,000 training episodes, 100 evaluations of 10 episodes, 5,000 trace rows; 2,000 runs
make 14M rows, laid out as a study is: 5 tasks x 4 methods (the ideas table's baseline, penalty,
both pnorm, layer norm) x 100 seeds, one baseline run in ten failing (returns x 0.05: the outliers).
Written through `Store.write_records` (one transaction per batch, as the scheduler
writes), into SQLite and PostgreSQL (a database of its own, dropped at the end). Then the queries
a report makes are timed over the full database. The one-insert-per-row rate is measured in the
same run on `--per-row-runs` runs (a hundredth of each of their records), both as one transaction
per row (a worker that commits each record) and as one statement per row in one transaction.

The queries: each report request ("table ...", "figure ...", "outliers", ...) is run through the
report itself (`varstudy report`'s builders over a StoreSource) and timed as the loads it makes
(drawing is not counted); "whole table: ..." are the loads of every row, what a researcher who
pulls a whole table into pandas pays; the raw SQL over the views comes last.

    python bench/store.py                 # 2,000 runs (long: run it in the background)
    python bench/store.py --runs 50       # a quick look
"rows/CPU-s" divides by this process's CPU time instead of wall time: on a shared, loaded machine
the wall rate is the CPU rate times the share of a core the process gets.
Targets: >= 100,000 trace rows/s into SQLite, >= 50x the one-insert-per-row rate, and every report
query over the 2,000-run database under a second. Results: bench/results/store.json.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
import uuid
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.progress import Progress
from rich.table import Table
from sqlalchemy import create_engine, text

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.config import AgentConfig, Budget, EnvConfig, Normalization, ObsMode, RunConfig, SeedStreams  # noqa: E402
from agents.records import EpisodeRecord, EvalRecord, Record, TraceRecord  # noqa: E402
from bench import machine  # noqa: E402
from varstudy.analysis.layouts import FIVE_TASKS  # noqa: E402
from varstudy.report import html as html_page  # noqa: E402
from varstudy.report import study as report  # noqa: E402
from varstudy.report.source import StoreSource  # noqa: E402
from varstudy.runspec import RunSpec  # noqa: E402
from varstudy.store import Store  # noqa: E402
from varstudy.store.attempts import write_records  # noqa: E402
from varstudy.store.models import TRACE_METRICS  # noqa: E402
from varstudy.store.session import session_scope  # noqa: E402

PG_SERVER = "postgresql+psycopg://postgres@127.0.0.1:5432"
TABLES = ("episodes", "eval_episodes", "traces")
BATCH = 1000  # records per write_records call (a worker's batch)
PER_ROW_FRACTION = 100  # the one-row-at-a-time writes take this fraction of each run's records
console = Console()


def run_records(seed: int) -> dict[str, list[Record]]:
    """One full-scale run's records (the values are random; only their shapes matter here)."""
    rng = np.random.default_rng(seed)
    episodes = [EpisodeRecord(1000 * (i + 1), 500 * (i + 1), i, float(rng.uniform(0, 1000)), 1000)
                for i in range(1000)]
    evals = [EvalRecord(10_000 * i, 5_000 * i, tuple(float(v) for v in rng.uniform(0, 1000, 10)))
             for i in range(100)]
    metrics = rng.normal(size=(5000, len(TRACE_METRICS)))
    metrics[:, TRACE_METRICS.index("ssl_loss")] = math.nan  # SSL off: NaN, as the baseline records it
    traces = [
        TraceRecord(4000 + 200 * i, 2000 + 100 * i, 100 * i, *map(float, row))
        for i, row in enumerate(metrics)
    ]
    return {"episodes": episodes, "eval_episodes": evals, "traces": traces}


def rows_of(table: str, records: Sequence[Record]) -> int:
    return sum(len(r.episode_returns) for r in records) if table == "eval_episodes" else len(records)  # type: ignore[attr-defined]


METHODS = {"baseline": AgentConfig(), "penalty": AgentConfig(action_penalty=1e-6),
           "both_pnorm": AgentConfig(normalization=Normalization.both_pnorm),
           "layer_norm": AgentConfig(normalization=Normalization.layer_norm)}
FAILING = 10  # every tenth baseline seed fails (its evaluations x 0.05)


def specs(study: str, count: int, first_seed: int) -> list[RunSpec]:
    """`count` runs spread over 5 tasks x 4 methods (seed after seed: 2,000 runs = 100 seeds per cell)."""
    out = []
    for i in range(count):
        task, method = FIVE_TASKS[i % 5], list(METHODS)[i // 5 % 4]
        config = RunConfig(agent=METHODS[method], env=EnvConfig(task=task, obs=ObsMode.states),
                           budget=Budget(frames=1_000_000), seeds=SeedStreams(first_seed + i // 20))
        out.append(RunSpec(config, method))
    return out


def fails(spec: RunSpec) -> bool:
    return spec.method == "baseline" and spec.config.seeds.seed % FAILING == FAILING - 1


def claim_all(store: Store, study: str, count: int, first_seed: int = 0) -> list[tuple[int, bool]]:
    """(attempt id, whether the run fails) of every run of the new study, claimed."""
    runs = {spec.run_id: spec for spec in specs(study, count, first_seed)}
    store.submit(study, f"bench {study}", list(runs.values()))
    attempts: list[tuple[int, bool]] = []
    while claims := store.claim("bench", 3600, limit=200):
        attempts.extend((c.attempt_id, fails(runs[c.run_id])) for c in claims)
    return attempts


def failing(records: dict[str, list[Record]]) -> dict[str, list[Record]]:
    """The same records with every evaluation return x 0.05 (a run that did not learn)."""
    evals = [EvalRecord(r.frame, r.step, tuple(0.05 * v for v in r.episode_returns))  # type: ignore[attr-defined]
             for r in records["eval_episodes"]]
    return {**records, "eval_episodes": evals}


def write_batched(store: Store, attempts: Sequence[tuple[int, bool]],
                  records: dict[str, list[Record]]) -> dict[str, float]:
    seconds: dict[str, float] = defaultdict(float)
    failed = failing(records)
    with Progress(console=console, transient=True) as progress:
        task = progress.add_task(f"batched writes ({len(attempts)} runs)", total=len(attempts))
        for attempt_id, fail in attempts:
            for table in TABLES:
                chunk = (failed if fail else records)[table]
                size = BATCH // 10 if table == "eval_episodes" else BATCH
                start, cpu = time.perf_counter(), time.process_time()
                for i in range(0, len(chunk), size):
                    store.write_records(attempt_id, chunk[i:i + size])
                seconds[table] += time.perf_counter() - start
                seconds[f"{table}:cpu"] += time.process_time() - cpu  # this process only (not the PG server)
            store.finish_attempt(attempt_id, "done")
            progress.advance(task)
    return seconds


def write_per_row(store: Store, attempts: Sequence[tuple[int, bool]], records: dict[str, list[Record]],
                  one_transaction: bool) -> dict[str, float]:
    seconds: dict[str, float] = defaultdict(float)
    for attempt_id, _ in attempts:
        for table in TABLES:
            sample = records[table][: len(records[table]) // PER_ROW_FRACTION]
            start = time.perf_counter()
            if one_transaction:
                with session_scope(store.engine, write=True) as session:
                    for record in sample:
                        write_records(session, attempt_id, [record])
            else:
                for record in sample:
                    store.write_records(attempt_id, [record])
            seconds[table] += time.perf_counter() - start
    return seconds


@dataclass(frozen=True)
class Loaded:
    """What a report request read: rows and seconds summed over its loads (the drawing not counted)."""

    rows: int
    seconds: float
    loads: tuple[str, ...]

    def __len__(self) -> int:
        return self.rows


BENCH_OPTIONS = report.Options(reps=10)  # bootstraps are not loads: as few as the analysis allows


def report_requests(store: Store, study: str) -> dict[str, Callable[[], object]]:
    """Each report request as `varstudy report` makes it, timed as its loads (a fresh source each time)."""
    def request(build: Callable[[report.StudyData], object]) -> Callable[[], object]:
        def run() -> object:
            source = StoreSource(store, study)
            data = report.StudyData(study, source.runs(), source=source)
            try:
                build(data)
            except report.Unsupported as error:  # still timed: what it read before it could tell
                console.print(f"    ({error})")
            except Exception as error:  # noqa: BLE001 - an analysis failure is not the loads' (say it, go on)
                console.print(f"    [red]failed after its loads: {type(error).__name__}: {error}[/red]")
            return Loaded(
                sum(load.rows for load in source.loads),
                sum(load.seconds for load in source.loads),
                tuple(f"{load.kind}: {load.rows:,} rows {load.seconds:.3f} s" for load in source.loads),
            )

        return run

    def table(name: str, frame: int | None = None) -> Callable[[], object]:
        return request(lambda data: report.TABLES[name](data, report.Options(reps=10, frame=frame)))

    def figure(name: str) -> Callable[[], object]:
        return request(lambda data: report.FIGURES[name](data, BENCH_OPTIONS))

    return {
        "table ideas": table("ideas"),
        "table ideas --frame 500000": table("ideas", 500_000),
        "table rel-std": table("rel-std"),
        "table eval-variance": table("eval-variance"),
        "reliability": request(lambda data: report.reliability_grid(data, BENCH_OPTIONS)),
        "seeds-needed": request(lambda data: report.seeds_grid(data, BENCH_OPTIONS)),
        "compare penalty vs baseline": request(
            lambda data: report.compare_grid(data, BENCH_OPTIONS, "penalty", "baseline")
        ),
        "outliers": request(lambda data: report.outliers_grid(data, BENCH_OPTIONS)),
        **{
            f"figure {name}": figure(name)
            for name in (
                "learning-curves",
                "grid",
                "grid-population",
                "sparse-motivation",
                "qstab",
                "qdiff",
                "reseed",
                "correlation-over-time",
                "random-action",
                "many-tasks",
                "perf-profiles",
                "interval-estimates",
            )
        },
        "html page (every table and figure)": request(
            lambda data: html_page.page_sections(data, BENCH_OPTIONS)
        ),
    }


def report_queries(store: Store, study: str) -> dict[str, Callable[[], object]]:
    def sql(query: str) -> Callable[[], object]:
        def run() -> object:
            with store.engine.connect() as connection:
                return connection.execute(text(query), {"study": study}).fetchall()
        return run

    members = "run_id IN (SELECT run_id FROM study_runs WHERE study = :study)"
    return {
        **report_requests(store, study),
        "load_runs(study)": lambda: store.load_runs(study),
        "status(study)": lambda: store.status(study),
        "load_evals(study, last_only)": lambda: store.load_evals(study, last_only=True),
        "whole table: load_eval_means(study)": lambda: store.load_eval_means(study),
        "whole table: load_evals(study)": lambda: store.load_evals(study),
        "whole table: load_episodes(study)": lambda: store.load_episodes(study),
        "whole table: load_traces(study, 3 metrics)": lambda: store.load_traces(
            study, metrics=("actor_grad_norm", "mean_q", "critic_loss")
        ),
        "whole table: load_traces(study)": lambda: store.load_traces(study),
        "sql final_evals: mean per method x task": sql(
            f"SELECT method, task, avg(mean_return), count(*) FROM final_evals WHERE {members} "
            "GROUP BY method, task"
        ),
        "sql final_evals: all rows": sql(f"SELECT * FROM final_evals WHERE {members}"),
        "sql eval_means: curves (all rows)": sql(f"SELECT * FROM eval_means WHERE {members}"),
    }


def time_queries(store: Store, study: str, only: str | None = None) -> dict[str, dict[str, object]]:
    """Each query's time: best of two runs (warm cache), or the one run when it takes over 5 s (wall,
    drawing included). A report request's time is its loads' (`Loaded`), each load listed under it.
    `only`: just the queries whose name holds it."""
    timings: dict[str, dict[str, object]] = {}
    for name, query in report_queries(store, study).items():
        if only is not None and only not in name:
            continue
        runs, result = [], None
        for _ in range(2):
            start = time.perf_counter()
            result = query()
            wall = time.perf_counter() - start
            runs.append(result.seconds if isinstance(result, Loaded) else wall)
            if wall > 5:
                break
        timings[name] = {"seconds": min(runs), "rows": len(result)}  # type: ignore[arg-type]
        console.print(f"  {name}: {len(result):,} rows in {min(runs):.3f} s")  # type: ignore[arg-type]
        if isinstance(result, Loaded):
            timings[name]["loads"] = list(result.loads)
            for line in result.loads:
                console.print(f"      {line}")
    return timings


def database_size(store: Store, path: Path | None) -> int:
    if path is not None:
        return sum(p.stat().st_size for p in path.parent.glob(path.name + "*"))
    with store.engine.connect() as connection:
        return int(connection.execute(text("SELECT pg_database_size(current_database())")).scalar_one())


def bench_backend(url: str, path: Path | None, runs: int, per_row_runs: int,
                  records: dict[str, list[Record]]) -> dict[str, object]:
    store = Store.open(url)
    attempts = claim_all(store, "full", runs)
    batched = write_batched(store, attempts, records)
    per_row_attempts = claim_all(store, "per_row", per_row_runs, first_seed=10**6)
    per_row = write_per_row(store, per_row_attempts[: per_row_runs // 2 or 1], records, one_transaction=False)
    per_row_tx = write_per_row(store, per_row_attempts[per_row_runs // 2:] or per_row_attempts, records,
                               one_transaction=True)
    n_commit = len(per_row_attempts[: per_row_runs // 2 or 1])
    n_tx = len(per_row_attempts[per_row_runs // 2:] or per_row_attempts)
    result: dict[str, object] = {"tables": {}, "queries": time_queries(store, "full"),
                                 "size_bytes": database_size(store, path)}
    for table in TABLES:
        rows = rows_of(table, records[table])
        sample = rows_of(table, records[table][: len(records[table]) // PER_ROW_FRACTION])
        result["tables"][table] = {  # type: ignore[index]
            "rows": rows * runs, "batched_rows_per_s": rows * runs / batched[table],
            "batched_rows_per_cpu_s": rows * runs / batched[f"{table}:cpu"],
            "per_row_commit_rows_per_s": sample * n_commit / per_row[table],
            "per_row_statement_rows_per_s": sample * n_tx / per_row_tx[table]}
    store.close()
    return result


def show(backend: str, result: dict[str, object]) -> None:
    if result["tables"]:
        show_writes(backend, result)
    queries = Table(title=f"{backend}: report queries over the study")
    for column in ("query", "rows", "seconds", "< 1 s"):
        queries.add_column(column, justify="right")
    for name, q in result["queries"].items():  # type: ignore[attr-defined]
        queries.add_row(name, f"{q['rows']:,}", f"{q['seconds']:.3f}", "yes" if q["seconds"] < 1 else "NO")
    console.print(queries)


def show_writes(backend: str, result: dict[str, object]) -> None:
    table = Table(title=f"{backend}: writes (size {result['size_bytes'] / 2**20:,.0f} MiB)")
    for column in ("table", "rows", "batched rows/s", "rows/CPU-s", "per-row commit rows/s", "x",
                   "per-row stmt rows/s", "x"):
        table.add_column(column, justify="right")
    for name, t in result["tables"].items():  # type: ignore[attr-defined]
        batched = t["batched_rows_per_s"]
        table.add_row(name, f"{t['rows']:,}", f"{batched:,.0f}", f"{t.get('batched_rows_per_cpu_s', 0):,.0f}",
                      f"{t['per_row_commit_rows_per_s']:,.0f}",
                      f"{batched / t['per_row_commit_rows_per_s']:,.0f}x",
                      f"{t['per_row_statement_rows_per_s']:,.0f}",
                      f"{batched / t['per_row_statement_rows_per_s']:,.1f}x")
    console.print(table)


def with_postgres(body: Callable[[str], dict[str, object]]) -> dict[str, object]:
    name = f"vs_bench_{uuid.uuid4().hex[:8]}"
    admin = create_engine(f"{PG_SERVER}/test", isolation_level="AUTOCOMMIT")
    with admin.connect() as connection:
        connection.execute(text(f"CREATE DATABASE {name}"))
    try:
        return body(f"{PG_SERVER}/{name}")
    finally:
        with admin.connect() as connection:
            connection.execute(text(f"DROP DATABASE IF EXISTS {name} WITH (FORCE)"))
        admin.dispose()


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--runs", type=int, default=2000, help="runs in the study (default 2,000: full scale)"
    )
    parser.add_argument("--per-row-runs", type=int, default=20, help="runs written one row at a time")
    parser.add_argument("--backends", default="sqlite,postgresql", help="comma-separated: sqlite, postgresql")
    parser.add_argument("--out", type=Path, default=Path(__file__).with_name("results") / "store.json")
    parser.add_argument(
        "--queries-only",
        metavar="URL",
        help="only time the report queries over study 'full' of an existing benchmark database",
    )
    parser.add_argument(
        "--only", metavar="TEXT", help="with --queries-only: just the queries whose name holds TEXT"
    )
    parser.add_argument(
        "--keep",
        type=Path,
        metavar="FILE",
        help="write the SQLite database to FILE (new) and keep it, for later --queries-only runs",
    )
    args = parser.parse_args(argv)
    console.print(machine.header())
    if args.queries_only:
        store = Store.open(args.queries_only)
        timings = time_queries(store, "full", args.only)
        show("queries", {"tables": {}, "queries": timings, "size_bytes": 0})
        args.out.write_text(
            json.dumps(
                {
                    "url": args.queries_only,
                    "queries": timings,
                    "load_average": os.getloadavg(),
                    "machine": machine.capabilities(),
                },
                indent=2,
            )
        )
        return
    records = run_records(0)
    results: dict[str, object] = {
        "runs": args.runs,
        "per_row_runs": args.per_row_runs,
        "batch_records": BATCH,
        "rows_per_run": {t: rows_of(t, records[t]) for t in TABLES},
        "cpus": os.cpu_count(),
        "load_average_at_start": os.getloadavg(),
        "machine": machine.capabilities(),
        "backends": {},
    }
    for backend in args.backends.split(","):
        console.print(f"[bold]{backend}[/bold]: {args.runs} runs")
        if backend == "sqlite" and args.keep is not None:
            result = bench_backend(f"sqlite:///{args.keep}", args.keep, args.runs, args.per_row_runs, records)
        elif backend == "sqlite":
            with tempfile.TemporaryDirectory(dir=os.environ.get("BENCH_TMP")) as folder:
                path = Path(folder) / "bench.db"
                result = bench_backend(f"sqlite:///{path}", path, args.runs, args.per_row_runs, records)
        else:
            result = with_postgres(
                lambda url: bench_backend(url, None, args.runs, args.per_row_runs, records)
            )
        result["load_average_at_end"] = os.getloadavg()
        results["backends"][backend] = result  # type: ignore[index]
        show(backend, result)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(results, indent=2))  # after each backend, so a cut run keeps its part
        console.print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
