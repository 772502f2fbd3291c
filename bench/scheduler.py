"""What varstudy's scheduler adds per run, against plain Ray tasks doing the same work, in one process.

1. Overhead: N runs that only report a few records (the worker's run function is injected: no
   agent, no environment), through the whole path (claim under a lease, a streaming-generator task,
   record batches written in one transaction each, finish_attempt) on a fresh SQLite file, against N
   plain `@ray.remote` tasks returning the same records with the same resources. Both run after a
   warm-up round (Ray's worker processes started), alternating, `--repeats` times; medians are
   reported. Target: at most 5 ms per run beyond plain Ray.
2. A 10,000-run queue: how long `store.claim` takes (1 and 16 runs per call) and how long the
   status query behind `varstudy status` takes.

    python bench/scheduler.py                 # prints a table, writes bench/results/scheduler.json
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")

from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from agents.config import AgentConfig, Budget, EnvConfig, ObsMode, RunConfig, SeedStreams  # noqa: E402
from agents.records import EpisodeRecord, EvalRecord, RunSummary  # noqa: E402
from bench import machine  # noqa: E402
from varstudy.runspec import RunSpec  # noqa: E402

RECORDS = 5  # what each no-op run reports


def noop_records() -> list:
    episodes = [EpisodeRecord(frame=(i + 1) * 1000, step=(i + 1) * 500, episode=i, reward=1.0, length=1000)
                for i in range(RECORDS - 1)]
    return [*episodes, EvalRecord(frame=RECORDS * 1000, step=RECORDS * 500, episode_returns=(1.0,))]


def noop_run(job, on_record):  # type: ignore[no-untyped-def]
    """The bench's run kind: report a few records, train nothing."""
    for record in noop_records():
        on_record(record)
    return RunSummary(frame=RECORDS * 1000, outcome="done", wall_seconds=0.0, frames_per_second=0.0)


def specs(n: int, offset: int) -> list[RunSpec]:
    config = RunConfig(agent=AgentConfig(num_seed_frames=0), env=EnvConfig(obs=ObsMode.states),
                       budget=Budget(frames=RECORDS * 1000, eval_episodes=1))  # as noop_records
    return [RunSpec(RunConfig(config.agent, config.env, config.budget, SeedStreams(offset + i)), "noop")
            for i in range(n)]


def time_plain(n: int, cpus: float) -> float:
    import ray

    @ray.remote(num_cpus=cpus, max_retries=0)
    def plain() -> list:
        return noop_records()

    start = time.perf_counter()
    ray.get([plain.remote() for _ in range(n)])
    return time.perf_counter() - start


def time_plain_generator(n: int, cpus: float) -> float:
    """Plain Ray streaming generators yielding what a worker yields ([started], [records, finished]):
    the cost of the streaming protocol itself, with no store and no scheduler loop."""
    import ray

    @ray.remote(num_cpus=cpus, max_retries=0, num_returns="streaming")
    def plain_stream():  # type: ignore[no-untyped-def]
        yield ["started"]
        yield [noop_records(), "finished"]

    start = time.perf_counter()
    pending = {plain_stream.remote() for _ in range(n)}
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        for generator in ready:
            try:
                ray.get(next(generator))
            except StopIteration:
                pending.discard(generator)
    return time.perf_counter() - start


class TimedStore:
    """The real store with the time of each scheduler-facing call added up (where a run's ms go)."""

    CALLS = ("claim", "write_records", "finish_attempt", "finish_attempts", "heartbeat", "status")

    def __init__(self, store) -> None:  # type: ignore[no-untyped-def]
        self._store = store
        self.seconds = dict.fromkeys(self.CALLS, 0.0)

    def __getattr__(self, name: str):  # type: ignore[no-untyped-def]
        method = getattr(self._store, name)
        if name not in self.CALLS:
            return method

        def timed(*args, **kwargs):  # type: ignore[no-untyped-def]
            start = time.perf_counter()
            try:
                return method(*args, **kwargs)
            finally:
                self.seconds[name] += time.perf_counter() - start

        return timed


def time_varstudy(n: int, cpus: float, offset: int, workdir: Path, spent: dict | None = None) -> float:
    import ray.cloudpickle

    from varstudy.scheduler import Scheduler, SchedulerOptions
    from varstudy.store import Store

    # workers need not import bench/
    ray.cloudpickle.register_pickle_by_value(sys.modules[noop_run.__module__])
    store = Store.open(f"sqlite:///{workdir / f'bench-{offset}.db'}")
    store.submit(f"bench{offset}", "", specs(n, offset))
    options = SchedulerOptions(artifacts=str(workdir), lease_seconds=60, cpus_per_run=cpus, flush_seconds=1.0)
    timed = TimedStore(store)
    scheduler = Scheduler(timed, options, run=noop_run)
    start = time.perf_counter()
    result = scheduler.run(f"bench{offset}")
    elapsed = time.perf_counter() - start
    assert result.outcomes == {"done": n}, result.outcomes
    store.close()
    if spent is not None:
        for name, seconds in timed.seconds.items():
            spent.setdefault(name, []).append(1000 * seconds / n)
    return elapsed


def overhead(n: int, cpus: float, repeats: int, workdir: Path) -> dict:
    time_plain(n // 5, cpus)  # warm-up: start the worker processes both paths use
    time_varstudy(n // 5, cpus, 10_000_000, workdir)
    plain, streams, ours, spent = [], [], [], {}
    for i in range(repeats):
        plain.append(time_plain(n, cpus))
        streams.append(time_plain_generator(n, cpus))
        ours.append(time_varstudy(n, cpus, i * n, workdir, spent))
    p, v = statistics.median(plain), statistics.median(ours)
    store_ms = {name: statistics.median(values) for name, values in spent.items()}
    return {
        "runs": n,
        "cpus_per_run": cpus,
        "plain_seconds": plain,
        "varstudy_seconds": ours,
        "store_ms_per_run": store_ms,
        "plain_generator_seconds": streams,
        "plain_generator_ms_per_run": 1000 * statistics.median(streams) / n,
        "scheduler_ms_per_run_excluding_store": 1000 * (v - p) / n - sum(store_ms.values()),
        "plain_ms_per_run": 1000 * p / n,
        "varstudy_ms_per_run": 1000 * v / n,
        "overhead_ms_per_run": 1000 * (v - p) / n,
        "plain_runs_per_s": n / p,
        "varstudy_runs_per_s": n / v,
    }


def queue_timings(n: int, workdir: Path, calls: int = 30) -> dict:
    from varstudy.scheduler.status import study_status
    from varstudy.store import Store

    store = Store.open(f"sqlite:///{workdir / 'queue.db'}")
    start = time.perf_counter()
    store.submit("big", "", specs(n, 20_000_000))
    submit_s = time.perf_counter() - start
    out: dict = {"queue_runs": n, "submit_seconds": submit_s}
    for limit in (1, 16):
        times = []
        for _ in range(calls):
            start = time.perf_counter()
            claimed = store.claim("bench", 60, limit=limit)
            times.append(time.perf_counter() - start)
            assert len(claimed) == limit
        out[f"claim_{limit}_ms"] = 1000 * statistics.median(times)
    for name, query in (
        ("status_ms", lambda: store.status("big")),
        ("study_status_ms", lambda: study_status(store, "big")),
    ):
        times = []
        for _ in range(10):
            start = time.perf_counter()
            query()
            times.append(time.perf_counter() - start)
        out[name] = 1000 * statistics.median(times)
    store.close()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=500)
    parser.add_argument("--queue", type=int, default=10_000)
    parser.add_argument("--cpus-per-run", type=float, default=0.25)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "scheduler.json"))
    args = parser.parse_args()
    import ray

    from varstudy.scheduler.ray_setup import RayTarget, connect

    connect(RayTarget(num_cpus=os.cpu_count()))
    with tempfile.TemporaryDirectory() as tmp:
        result = overhead(args.runs, args.cpus_per_run, args.repeats, Path(tmp))
        result.update(queue_timings(args.queue, Path(tmp)))
    ray.shutdown()
    show(result)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    meta = {"cpus": os.cpu_count(), "ray": ray.__version__, "load_average": os.getloadavg(),
            "machine": machine.capabilities()}
    out.write_text(json.dumps({"meta": meta, "result": result}, indent=2))
    print(f"wrote {out}")


def show(r: dict) -> None:
    table = Table(
        title=f"scheduler overhead: {r['runs']} no-op runs, {r['cpus_per_run']:g} CPU each (median)"
    )
    for column in ("path", "ms per run", "runs/s"):
        table.add_column(column, justify="right")
    table.add_row("plain Ray tasks", f"{r['plain_ms_per_run']:.2f}", f"{r['plain_runs_per_s']:.0f}")
    table.add_row("plain Ray streaming generators", f"{r['plain_generator_ms_per_run']:.2f}",
                  f"{1000 / r['plain_generator_ms_per_run']:.0f}")
    table.add_row("varstudy", f"{r['varstudy_ms_per_run']:.2f}", f"{r['varstudy_runs_per_s']:.0f}")
    table.add_row("overhead", f"{r['overhead_ms_per_run']:.2f}", "target <= 5 ms")
    for name, ms in r["store_ms_per_run"].items():
        table.add_row(f"  of which store.{name}", f"{ms:.2f}", "")
    table.add_row(
        "  of which the rest (Ray messages, loop)", f"{r['scheduler_ms_per_run_excluding_store']:.2f}", ""
    )
    queue = Table(title=f"queue of {r['queue_runs']:,} runs (SQLite file)")
    for column in ("operation", "ms"):
        queue.add_column(column, justify="right")
    queue.add_row("submit (all runs)", f"{1000 * r['submit_seconds']:.0f}")
    queue.add_row("claim 1 run", f"{r['claim_1_ms']:.2f}")
    queue.add_row("claim 16 runs", f"{r['claim_16_ms']:.2f}")
    queue.add_row("store.status", f"{r['status_ms']:.2f}")
    queue.add_row("varstudy status (with throughput)", f"{r['study_status_ms']:.2f}")
    console = Console()
    console.print(machine.header())
    console.print(table)
    console.print(queue)


if __name__ == "__main__":
    main()
