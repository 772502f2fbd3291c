"""The scheduler's own logic on real Ray and a real SQLite store, with run functions injected.

The run function is the worker's one pluggable part (the bench's no-op runs use it too); here it
stands for runs that raise, report checkpoints, or whose process dies, so each fault path of the
dispatch loop is checked against the rows it leaves in the database. End-to-end runs of the real
agent are in test_scheduler_e2e.py.
"""

from __future__ import annotations

import os
import re
import signal
import sys
import threading
import time

import pytest
import ray.cloudpickle

from agents.config import Budget, RunConfig
from agents.records import CheckpointRecord, EpisodeRecord, EvalRecord, RunSummary
from agents.settings import RunSettings
from tests.scheduler_support import count, rows, tiny_spec
from varstudy.scheduler import Scheduler, SchedulerOptions
from varstudy.scheduler.heartbeat import LeaseHeartbeat
from varstudy.scheduler.ray_setup import WORKER_PROCESS_ENVIRONMENT
from varstudy.store import Store
from varstudy.worker import CheckpointSaved, Finished, Job, RecordBatch, Started, stream_attempt

ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # Ray workers do not import tests/
ONE_EPISODE_EVALS = RunConfig(budget=Budget(eval_episodes=1)).to_dict()  # what the fake runs below evaluate


@pytest.fixture
def store(tmp_path):  # type: ignore[no-untyped-def]
    opened = Store.open(f"sqlite:///{tmp_path / 'varstudy.db'}")
    yield opened
    opened.close()


def episodes(job: Job, on_record, n: int = 3, start: int = 0) -> RunSummary:  # type: ignore[no-untyped-def]
    for i in range(start, n):
        on_record(
            EpisodeRecord(frame=(i + 1) * 1000, step=(i + 1) * 500, episode=i, reward=float(i), length=1000)
        )
    return RunSummary(frame=n * 1000, outcome="done", wall_seconds=0.01, frames_per_second=1.0)


def raise_for_seed_one(job: Job, on_record):  # type: ignore[no-untyped-def]
    if RunConfig.from_dict(job.config).seeds.seed == 1:
        raise RuntimeError("seed one is cursed")
    return episodes(job, on_record)


def fail_where_memory_is_kept(job: Job, on_record):  # type: ignore[no-untyped-def]
    if job.keep_freed_memory:
        raise RuntimeError("the worker got keep_freed_memory=True")
    return episodes(job, on_record, n=1)


def die_once_after_checkpoint(job: Job, on_record):  # type: ignore[no-untyped-def]
    """Attempt 1: two episodes, a resumable checkpoint at frame 2000, then the process dies."""
    if job.attempt_number == 1:
        episodes(job, on_record, n=2)
        on_record(CheckpointRecord(2000, True, {"frame": 2000}))
        # lost with the process
        on_record(EpisodeRecord(frame=3000, step=1500, episode=2, reward=-99.0, length=1000))
        time.sleep(1.0)  # let the scheduler write the batches before the process dies
        os._exit(1)
    assert job.resume_path is not None and job.resume_frame == 2000
    return episodes(job, on_record, n=4, start=2)


# --- heartbeat and worker, no Ray ---

def test_heartbeat_renews_until_stopped_and_survives_errors() -> None:
    calls: list[float] = []

    def renew() -> None:
        calls.append(time.monotonic())
        if len(calls) == 2:
            raise RuntimeError("database is locked")

    beat = LeaseHeartbeat(renew, interval=0.02)
    with beat:
        time.sleep(0.2)
    stopped_at = len(calls)
    time.sleep(0.06)
    assert stopped_at >= 4 and len(calls) == stopped_at  # kept beating past the error, then stopped
    assert isinstance(beat.last_error, RuntimeError) and beat.beats == stopped_at - 1
    assert not any(t.name == "varstudy-heartbeat" for t in threading.enumerate())  # its thread ended
    with pytest.raises(ValueError, match="interval"):
        LeaseHeartbeat(renew, interval=0)


def test_worker_batches_records_and_puts_checkpoints_after_their_records(tmp_path) -> None:  # type: ignore[no-untyped-def]
    def run(job: Job, on_record):  # type: ignore[no-untyped-def]
        for i in range(5):
            on_record(EvalRecord(frame=i, step=i, episode_returns=(1.0,)))
        on_record(CheckpointRecord(4, True, {"frame": 4}))
        on_record(EvalRecord(frame=5, step=5, episode_returns=(2.0,)))
        return RunSummary(frame=5, outcome="done", wall_seconds=0.5, frames_per_second=10.0)

    job = Job("r1-x", 7, 2, ONE_EPISODE_EVALS, str(tmp_path), flush_records=2, flush_seconds=30.0,
              torch_threads=3)
    items = list(stream_attempt(job, run))
    kinds = [[type(m).__name__ for m in item] for item in items]
    assert kinds == [["Started"], ["RecordBatch"], ["RecordBatch"], ["RecordBatch", "CheckpointSaved"],
                     ["RecordBatch", "Finished"]]
    assert [len(item[0].records) for item in items[1:] if isinstance(item[0], RecordBatch)] == [2, 2, 1, 1]
    saved = items[3][1]
    assert isinstance(saved, CheckpointSaved) and saved.path == str(
        tmp_path / "r1-x/attempt-2/frame-4.resume.pt"
    )
    assert os.path.exists(saved.path)
    finished = items[-1][-1]
    assert isinstance(finished, Finished) and finished.outcome == "done"
    assert finished.env["frames_per_second"] == 10.0 and finished.env["code_version"]
    assert isinstance(items[0][0], Started) and items[0][0].env["pid"] == os.getpid()
    # the default, recorded with the attempt's environment
    assert items[0][0].env["keep_freed_memory"] is True
    assert items[0][0].env["torch_threads"] == 3  # bf16 numbers depend on it: recorded with the attempt


def test_worker_reports_a_raising_run_as_failed_with_its_traceback(tmp_path) -> None:  # type: ignore[no-untyped-def]
    job = Job("r1-x", 1, 1, RunConfig().to_dict() | {"seeds": {"seed": 1}}, str(tmp_path))
    finished = list(stream_attempt(job, raise_for_seed_one))[-1][-1]
    assert finished.outcome == "failed"
    assert "Traceback" in finished.error and "seed one is cursed" in finished.error


def test_worker_flushes_a_partial_batch_after_flush_seconds(tmp_path) -> None:  # type: ignore[no-untyped-def]
    def slow(job: Job, on_record):  # type: ignore[no-untyped-def]
        on_record(EvalRecord(frame=0, step=0, episode_returns=(1.0,)))
        time.sleep(0.3)
        return RunSummary(frame=0, outcome="done", wall_seconds=0.3, frames_per_second=0.0)

    job = Job("r1-x", 1, 1, ONE_EPISODE_EVALS, str(tmp_path), flush_records=100, flush_seconds=0.05)
    items = list(stream_attempt(job, slow))
    assert [type(m).__name__ for m in items[1]] == ["RecordBatch"]  # sent before the run ended
    assert [type(m).__name__ for m in items[2]] == ["Finished"]


# --- dispatch on Ray with the real store ---

@pytest.mark.usefixtures("local_ray")
def test_a_raising_run_fails_with_its_traceback_and_the_others_finish(store, tmp_path) -> None:  # type: ignore[no-untyped-def]
    specs = [tiny_spec(seed, frames=3000) for seed in range(3)]  # `episodes`: 3 of 1000 frames
    store.submit("s", "spec", specs, max_attempts=2)
    options = SchedulerOptions(artifacts=str(tmp_path), lease_seconds=5, cpus_per_run=0.5, flush_seconds=0.05)
    result = Scheduler(store, options, run=raise_for_seed_one).run("s")
    assert result.outcomes == {"done": 2, "failed": 2}  # seed 1 fails max_attempts (2) times
    status = dict(rows(store, "SELECT run_id, status FROM runs"))
    assert status[specs[1].run_id] == "failed" and {status[specs[0].run_id], status[specs[2].run_id]} == {
        "done"
    }
    error = rows(store, "SELECT error FROM runs WHERE run_id = :r", r=specs[1].run_id)[0][0]
    assert "Traceback" in error and "seed one is cursed" in error
    assert count(store, "episodes", "run_id = :r", r=specs[0].run_id) == 3
    host, versions, code, threads = rows(
        store, "SELECT host, library_versions, code_version, torch_threads FROM attempts WHERE run_id = :r",
        r=specs[0].run_id)[0]
    assert host.endswith("@127.0.0.2") and '"torch"' in versions and code
    assert threads == 1  # cpus_per_run 0.5: one whole thread


@pytest.mark.usefixtures("local_ray")
def test_a_ray_worker_process_starts_with_the_worker_environment() -> None:
    """libgomp reads GOMP_SPINCOUNT when torch loads: only a variable the process started with counts."""
    import ray

    @ray.remote(num_cpus=0.1)
    def started_with() -> str | None:
        with open("/proc/self/environ", "rb") as environ:
            found = dict(entry.split(b"=", 1) for entry in environ.read().split(b"\0") if b"=" in entry)
        value = found.get(b"GOMP_SPINCOUNT")
        return value.decode() if value is not None else None

    assert ray.get(started_with.remote(), timeout=120) == WORKER_PROCESS_ENVIRONMENT["GOMP_SPINCOUNT"]


@pytest.mark.usefixtures("local_ray")
def test_release_freed_memory_reaches_the_worker(store, tmp_path) -> None:  # type: ignore[no-untyped-def]
    store.submit("s", "spec", [tiny_spec(0)], max_attempts=1)
    options = SchedulerOptions(
        artifacts=str(tmp_path), lease_seconds=5, flush_seconds=0.05, keep_freed_memory=False
    )
    assert Scheduler(store, options, run=fail_where_memory_is_kept).run("s").outcomes == {"done": 1}


@pytest.mark.usefixtures("local_ray")
def test_a_dead_worker_is_retried_and_resumes_from_its_checkpoint(store, tmp_path) -> None:  # type: ignore[no-untyped-def]
    spec = tiny_spec(0, frames=4000)
    store.submit("s", "spec", [spec])
    options = SchedulerOptions(artifacts=str(tmp_path), lease_seconds=5, flush_seconds=0.05)
    result = Scheduler(store, options, run=die_once_after_checkpoint).run("s")
    assert result.outcomes == {"lost": 1, "done": 1}
    attempts = rows(store, "SELECT number, outcome, resumed_from_frame FROM attempts ORDER BY number")
    assert attempts == [(1, "lost", None), (2, "done", 2000)]
    visible = store.load_episodes("s")
    assert list(visible["episode"]) == [0, 1, 2, 3] and -99.0 not in set(visible["reward"])
    # the dead attempt's resumable file is what attempt 2 started from; once done, it is removed
    assert not os.path.exists(tmp_path / spec.run_id / "attempt-1" / "frame-2000.resume.pt")


@pytest.mark.usefixtures("local_ray")
def test_ctrl_c_returns_runs_in_flight_to_the_queue(store, tmp_path, request) -> None:  # type: ignore[no-untyped-def]
    specs = [tiny_spec(seed) for seed in range(2)]
    store.submit("s", "spec", specs)

    def slow(job: Job, on_record):  # type: ignore[no-untyped-def]
        for _ in range(300):  # silent, deaf to the stop: ended by the worker after the stop grace
            time.sleep(0.1)
        return episodes(job, on_record)

    options = SchedulerOptions(artifacts=str(tmp_path), cpus_per_run=0.5,
                               settings=RunSettings(stop_grace_seconds=1))
    scheduler = Scheduler(store, options, run=slow)
    # a suite started as a background job inherits SIGINT ignored, and interrupt_main then does nothing
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    request.addfinalizer(lambda: signal.signal(signal.SIGINT, previous))
    def interrupt_once_in_flight() -> None:  # not at a fixed time: the start (the stop board) may be slow
        deadline = time.monotonic() + 120
        while not count(store, "attempts", "outcome = 'running'") and time.monotonic() < deadline:
            time.sleep(0.1)
        _interrupt_main()

    threading.Thread(target=interrupt_once_in_flight, daemon=True).start()
    result = scheduler.run("s")
    assert result.interrupted
    assert rows(store, "SELECT DISTINCT status FROM runs") == [("queued",)]
    assert rows(store, "SELECT DISTINCT outcome FROM attempts") == [("stopped",)]
    assert count(store, "runs", "lease_owner IS NOT NULL") == 0


def _interrupt_main() -> None:
    import _thread

    _thread.interrupt_main()


@pytest.mark.usefixtures("local_ray")
def test_an_attempt_whose_run_was_taken_over_is_abandoned(store, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """A scheduler that lost its lease (stalled past it) gets its late batches refused and stops that
    attempt; it does not crash, and the run's new holder finishes it."""
    spec = tiny_spec(0, frames=3000)
    store.submit("s", "spec", [spec])
    taken: list = []

    def take_over() -> None:
        while not count(store, "episodes"):
            time.sleep(0.05)
        rows_before = count(store, "attempts")
        with store.engine.begin() as connection:  # the lease runs out (as if heartbeats stalled)
            from sqlalchemy import text

            connection.execute(text("UPDATE runs SET lease_expires_at = 0"))
        taken.extend(store.claim("another-scheduler", 60))
        assert rows_before == 1 and taken
        time.sleep(1.0)
        store.finish_attempt(taken[0].attempt_id, "done")

    def slow(job: Job, on_record):  # type: ignore[no-untyped-def]
        episodes(job, on_record, n=1)
        time.sleep(1.0)
        return episodes(job, on_record, n=3, start=1)

    thread = threading.Thread(target=take_over)
    thread.start()
    options = SchedulerOptions(
        artifacts=str(tmp_path), lease_seconds=30, flush_seconds=0.05, poll_seconds=0.05
    )
    result = Scheduler(store, options, run=slow).run("s")
    thread.join()
    assert result.outcomes == {"abandoned": 1}
    attempts = rows(store, "SELECT number, owner, outcome FROM attempts ORDER BY number")
    assert [(n, o) for n, _, o in attempts] == [(1, "lost"), (2, "done")]
    assert attempts[0][1] != "another-scheduler" and attempts[1][1] == "another-scheduler"
    # nothing of attempt 1 moved
    assert count(store, "episodes", "attempt_id = :a", a=taken[0].attempt_id) == 0


# --- progress display ---

def test_rich_progress_counts_runs_and_frames_and_uncounts_a_retried_run() -> None:
    import io

    from rich.console import Console

    from varstudy.scheduler.progress import PlannedRun, RichProgress, RunView

    console = Console(file=io.StringIO(), force_terminal=True, width=120)
    progress = RichProgress(console=console)
    progress.begin(
        [
            PlannedRun("r1-a", "baseline", 2000, "queued"),
            PlannedRun("r1-b", "combined", 2000, "done"),
            PlannedRun("r1-c", "combined", 2000, "queued"),
        ]
    )
    bars = {task.description: task for task in progress.bars.tasks}
    assert (bars["study"].completed, bars["frames"].completed, bars["combined"].completed) == (1, 2000, 1)
    progress.started(RunView("r1-a", "baseline", "walker_walk", 0, 2000))
    progress.advanced("r1-a", 1000, 22.5)
    progress.started(RunView("r1-c", "combined", "walker_walk", 1, 2000))
    assert bars["frames"].completed == 3000
    progress.finished("r1-c", "failed", "Traceback ...\nValueError: no task walker_moonwalk")
    assert (bars["study"].completed, bars["frames"].completed) == (2, 5000)
    progress.started(RunView("r1-c", "combined", "walker_walk", 1, 2000, attempt=2))  # retried: not settled
    assert (bars["study"].completed, bars["frames"].completed) == (1, 3000)
    progress.finished("r1-c", "done", None)
    progress.finished("r1-a", "done", None)
    progress.end()
    assert (bars["study"].completed, bars["frames"].completed, bars["baseline"].completed) == (3, 6000, 1)
    assert (bars["combined frames"].completed, bars["combined frames"].total) == (4000, 4000)
    assert "no task walker_moonwalk" in console.file.getvalue() and len(progress.failures) == 1


def test_without_a_terminal_progress_is_plain_periodic_lines() -> None:
    import io

    from rich.console import Console

    from varstudy.scheduler.progress import LineProgress, PlannedRun, RunView, make_progress

    assert isinstance(make_progress("rich", terminal=False), LineProgress)
    assert not isinstance(make_progress("rich", terminal=True), LineProgress)
    console = Console(file=io.StringIO(), width=200)  # a file: no terminal, no live display
    progress = LineProgress(console=console, interval=3600)
    progress.begin(
        [PlannedRun("r1-a", "baseline", 2000, "queued"), PlannedRun("r1-b", "baseline", 2000, "done")]
    )
    progress.started(RunView("r1-a", "baseline", "walker_walk", 0, 2000))
    progress.advanced("r1-a", 500, None)
    progress.tick()  # within the interval: no line
    progress.line()
    progress.finished("r1-a", "failed", "ValueError: boom")
    progress.end()
    lines = console.file.getvalue().splitlines()
    assert re.fullmatch(
        r"\d\d:\d\d:\d\d runs 1/2 done, 0 in flight, frames 2,000/4,000, ETA unknown", lines[0]
    )
    # 500 frames trained since begin (the done run's 2,000 do not count towards the speed), 1,500 left
    assert re.fullmatch(r"\S+ runs 1/2 done, 1 in flight, frames 2,500/4,000, ETA \d+ s", lines[1]), lines[1]
    assert lines[2] == "failed r1-a ValueError: boom"
    assert lines[3].endswith(" runs 2/2 done (1 failed), 0 in flight, frames 4,000/4,000"), lines[3]
    assert len(lines) == 4
    assert "\x1b" not in console.file.getvalue()  # no terminal codes in a log


def test_progress_lines_name_cancelled_runs_and_a_resumed_start_frame_is_no_speed() -> None:
    """A study resumed with one run cancelled and one resumed at frame 20,000 (pixels-cpu as it was
    resumed): the cancelled run is said to be cancelled, and the ETA comes from frames trained
    since, not from the 20,000 the resumed attempt started at (which once gave an ETA of 30 s)."""
    import io

    from rich.console import Console

    from varstudy.scheduler.progress import LineProgress, PlannedRun, RunView

    console = Console(file=io.StringIO(), width=200)
    progress = LineProgress(console=console, interval=3600)
    progress.begin([PlannedRun("r1-a", "baseline", 40_000, "queued"),
                    PlannedRun("r1-b", "baseline", 40_000, "cancelled")])
    progress.started(RunView("r1-a", "baseline", "cartpole_balance_sparse", 0, 40_000, 2, 20_000))
    progress.line()  # nothing trained yet: no speed
    progress._start -= 100.0  # type: ignore[operator]  # 100 s since begin
    progress.advanced("r1-a", 21_000, None)  # 1,000 frames trained in 100 s; 19,000 left
    progress.line()
    progress.finished("r1-a", "lost", "worker died")
    progress.end()
    lines = console.file.getvalue().splitlines()
    assert lines[0].endswith(" runs 1/2 done (1 cancelled), 0 in flight, frames 40,000/80,000, ETA unknown")
    assert lines[1].endswith(" runs 1/2 done (1 cancelled), 1 in flight, frames 60,000/80,000, ETA unknown")
    assert re.fullmatch(r"\S+ runs 1/2 done \(1 cancelled\), 1 in flight, frames 61,000/80,000, "
                        r"ETA 32 min", lines[2]), lines[2]  # 19,000 frames at 10 frames/s: 31.7 min
    assert lines[3] == "lost r1-a worker died"
    # the lost attempt's frames go back: 40,000 left at 10 frames/s
    assert lines[4].endswith(" runs 1/2 done (1 cancelled, 1 attempts lost), 0 in flight, "
                             "frames 40,000/80,000, ETA 67 min"), lines[4]


def test_the_bars_time_left_comes_from_frames_trained_not_from_a_resumed_start_frame() -> None:
    """The terminal bars' ETA, per scope, as the plain lines': a run resumed at frame 20,000 that
    trains 1,000 frames in 100 s has 19,000 left (32 min); rich's own estimate took the 20,000 as
    speed. A method that has trained nothing yet says unknown; a finished scope says nothing."""
    import io

    from rich.console import Console

    from varstudy.scheduler.progress import PlannedRun, RichProgress, RunView

    console = Console(file=io.StringIO(), force_terminal=True, width=160)
    progress = RichProgress(console=console)
    progress.begin([PlannedRun("r1-a", "baseline", 40_000, "queued"),
                    PlannedRun("r1-b", "combined", 40_000, "queued"),
                    PlannedRun("r1-c", "sparse", 40_000, "done")])
    progress.started(RunView("r1-a", "baseline", "cartpole_balance", 0, 40_000, 2, 20_000))
    progress._start -= 100.0  # type: ignore[operator]  # 100 s since begin
    progress.advanced("r1-a", 21_000, None)
    progress.end()
    bar = {task.description: task.id for task in progress.bars.tasks}
    # the study: 59,000 frames left (19,000 + 40,000) at 10 frames/s: 98 min
    assert [progress.eta(bar[name]) for name in ("study", "frames")] == ["1.6 h", "1.6 h"]
    assert [progress.eta(bar[name]) for name in ("baseline", "baseline frames")] == ["32 min", "32 min"]
    assert progress.eta(bar["combined frames"]) == "unknown" and progress.eta(bar["sparse"]) == ""
    shown = Console(file=io.StringIO(), width=160)
    shown.print(progress.bars)
    assert "32 min" in shown.file.getvalue() and "1.6 h" in shown.file.getvalue()  # type: ignore[attr-defined]


def test_rich_progress_says_while_the_database_refuses_and_when_it_answers_again() -> None:
    """The terminal display names a lock and the next try.

    Not only --json does so; tests/test_faults.py reads that one.
    """
    import io

    from rich.console import Console

    from varstudy.scheduler.progress import PlannedRun, RichProgress

    console = Console(file=io.StringIO(), force_terminal=True, width=200)
    progress = RichProgress(console=console)
    progress.begin([PlannedRun("r1-a", "baseline", 2000, "queued")])
    progress.store_unavailable(
        "database v.db is locked by another process (waited for the lock; try again)", 4
    )

    def shown() -> str:
        rendered = Console(file=io.StringIO(), width=200)
        rendered.print(progress._render())
        return rendered.file.getvalue()  # type: ignore[attr-defined]

    # the countdown from 4 s (a starved machine may take a second or more to get here)
    assert re.search(r"database locked, retrying in [0-4]s \(database v.db is locked", shown())
    assert "database locked, retrying in 4s" in console.file.getvalue()  # type: ignore[attr-defined]
    progress.store_available()
    assert "retrying" not in shown() and "database answers again" in console.file.getvalue()  # type: ignore[attr-defined]
    progress.end()


def test_json_progress_writes_one_object_per_event() -> None:
    import io
    import json

    from varstudy.scheduler.progress import JsonProgress, PlannedRun, RunView

    out = io.StringIO()
    progress = JsonProgress(out, interval=60)
    progress.begin([PlannedRun("r1-a", "baseline", 2000, "queued")])
    progress.started(RunView("r1-a", "baseline", "walker_walk", 0, 2000))
    progress.advanced("r1-a", 1000, 1.5)
    progress.advanced("r1-a", 1500, 1.5)  # within the interval: not written
    progress.finished("r1-a", "done", None)
    events = [json.loads(line) for line in out.getvalue().splitlines()]
    assert [e["event"] for e in events] == ["begin", "started", "progress", "finished"]
    assert events[0]["frames"] == 2000 and events[2]["frame"] == 1000 and events[3]["outcome"] == "done"
