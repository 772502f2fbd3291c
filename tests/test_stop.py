"""Stop means stop: `emit` returns True when the run must stop, and the attempt ends.

A run stops when `varstudy cancel` cancels it (from another process than its scheduler), when its
scheduler gets Ctrl-C or SIGTERM, or when it stalls. Checked at each level, with real parts: the
worker's stream in this process (a stop asked for through `stop_wait`), DrQ-v2's loop and an SB3
agent called with an emit that answers True, the store's queue on SQLite and PostgreSQL, a Scheduler
on the module's local Ray, and `varstudy cancel` typed while a real `varstudy submit` trains.
"""

# ruff: noqa: F811 - fixtures imported from store_support are requested by name
from __future__ import annotations

import re
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import psutil
import pytest
import ray.cloudpickle

from agents.config import Budget, EnvConfig, ObsMode, RunConfig, SeedStreams
from agents.records import EpisodeRecord, RunSummary
from agents.settings import RunSettings
from tests.scheduler_support import count, rows, tiny_spec, wait_for
from tests.store_runs import tiny_run
from tests.store_support import pg_database, store, store_url  # noqa: F401 - fixtures
from varstudy.store import Selection, Store
from varstudy.worker import Finished, Job, RecordBatch, stream_attempt

ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # Ray workers do not import tests/


def record(i: int) -> EpisodeRecord:
    return EpisodeRecord(frame=(i + 1) * 10, step=(i + 1) * 5, episode=i, reward=1.0, length=10)


def summary(frame: int) -> RunSummary:
    return RunSummary(frame=frame, outcome="done", wall_seconds=0.1, frames_per_second=1.0)


class Emitter:
    """A run function: a record every `pace` seconds; asks for a stop after `stop_after` records (through
    the worker's stop channel, as the scheduler would); stops at True unless `heedless`."""

    def __init__(self, stop_after: int = 3, heedless: bool = False, pace: float = 0.02,
                 spawn: bool = False, records: int = 10_000) -> None:
        self.stop_after, self.heedless, self.pace, self.spawn = stop_after, heedless, pace, spawn
        self.records = records
        self.asked = threading.Event()
        self.sent: list[bool | None] = []  # what emit answered to each record
        self.child: subprocess.Popen | None = None
        self.ended = threading.Event()

    def wait(self) -> str:
        self.asked.wait()
        return "the test asked"

    def __call__(self, job: Job, on_record: Any) -> RunSummary:
        try:
            if self.spawn:
                self.child = subprocess.Popen(["sleep", "600"])
            for i in range(self.records):
                if i == self.stop_after:
                    self.asked.set()
                    time.sleep(0.2)  # the stop reaches the worker before the next record
                self.sent.append(on_record(record(i)))
                if self.sent[-1] is True and not self.heedless:
                    return RunSummary((i + 1) * 10, "stopped", 0.1, 1.0)
                time.sleep(self.pace)
            return summary(self.records * 10)
        finally:
            self.ended.set()


def attempt(run: Emitter, tmp_path: Path, **settings: Any) -> tuple[Finished, list[Any]]:
    job = Job("r1-stop", 1, 1, {}, str(tmp_path), settings=RunSettings(**settings), flush_seconds=0.05)
    messages = [m for item in stream_attempt(job, run, stop_wait=run.wait) for m in item]
    records = [r for m in messages if isinstance(m, RecordBatch) for r in m.records]
    assert isinstance(messages[-1], Finished)
    return messages[-1], records


# --- the worker, in this process ---

def test_an_agent_that_stops_at_true_ends_its_attempt_stopped_with_nothing_dropped(tmp_path) -> None:  # type: ignore[no-untyped-def]
    run = Emitter(stop_after=3)
    finished, records = attempt(run, tmp_path)
    assert run.sent == [False, False, False, True]  # True at the first record after the stop was asked
    assert finished.outcome == "stopped"
    assert finished.error == "stopped: the test asked; the agent stopped when emit returned True"
    assert [r.episode for r in records] == [0, 1, 2, 3]  # the record that got True was made before: kept


def test_an_agent_that_ignores_true_is_stopped_after_the_grace_and_its_records_are_dropped(tmp_path) -> None:  # type: ignore[no-untyped-def]
    run = Emitter(stop_after=2, heedless=True)
    started = time.monotonic()
    finished, records = attempt(run, tmp_path, stop_grace_seconds=1)
    took = time.monotonic() - started
    assert run.ended.wait(5), "the heedless agent's thread still runs"  # interrupted, not left running
    answers = run.sent
    assert answers[:2] == [False, False] and set(answers[2:]) == {True} and len(answers) > 10
    dropped = len(answers) - 3  # after the first True
    assert finished.outcome == "stopped"
    assert finished.error == (
        "stopped: the test asked; the agent went on after emit returned True and was stopped after the 1 s "
        f"grace (run.stop_grace_seconds); {dropped} records sent after emit returned True were dropped"
    )
    assert [r.episode for r in records] == [0, 1, 2]  # nothing after the first True reached the batches
    assert 1.0 < took < 8.0, took  # the grace, and not the 10,000 records the agent would send


def test_an_agent_that_goes_silent_after_a_stop_is_stopped_after_the_grace(tmp_path) -> None:  # type: ignore[no-untyped-def]
    asked = threading.Event()

    def silent(job: Job, on_record):  # type: ignore[no-untyped-def]
        on_record(record(0))
        asked.set()
        for _ in range(100):  # never sends another record, never sees True
            time.sleep(0.1)
        return summary(10)

    job = Job("r1-silent", 1, 1, {}, str(tmp_path), settings=RunSettings(stop_grace_seconds=1),
              flush_seconds=0.05)
    started = time.monotonic()
    finished = [m for item in stream_attempt(job, silent, stop_wait=lambda: asked.wait() and "asked")
                for m in item][-1]
    assert finished.outcome == "stopped" and time.monotonic() - started < 6
    assert finished.error == ("stopped: asked; the agent sent no record in the 1 s grace "
                              "(run.stop_grace_seconds) and was stopped")


def test_processes_an_agent_starts_end_with_its_attempt(tmp_path) -> None:  # type: ignore[no-untyped-def]
    for run in (Emitter(stop_after=30, spawn=True, records=20),  # runs to its end: done
                Emitter(stop_after=1, spawn=True),  # stopped at True
                Emitter(stop_after=1, spawn=True, heedless=True)):  # stopped after the grace
        finished, _ = attempt(run, tmp_path, stop_grace_seconds=1)
        assert run.child is not None
        assert finished.outcome == ("done" if run.stop_after == 30 else "stopped")
        assert not psutil.pid_exists(run.child.pid), f"the agent's child ({finished.outcome}) still runs"


def test_a_stall_sets_the_stop_before_it_fails_the_attempt(tmp_path) -> None:  # type: ignore[no-untyped-def]
    answers: list[Any] = []
    back = threading.Event()

    def stalls(job: Job, on_record):  # type: ignore[no-untyped-def]
        on_record(record(0))
        try:
            time.sleep(3)  # hung past stall_seconds; the worker's interrupt lands when the sleep returns
        except BaseException:  # noqa: BLE001 - this agent swallows even the interrupt, and emits again
            pass
        answers.append(on_record(record(1)))
        back.set()
        return summary(20)

    job = Job("r1-stall", 1, 1, {}, str(tmp_path), settings=RunSettings(stall_seconds=1), flush_seconds=0.05)
    finished = [m for item in stream_attempt(job, stalls) for m in item][-1]
    assert finished.outcome == "failed" and finished.error.startswith("the agent sent no record for 1 s")
    assert back.wait(10) and answers == [True]


# --- the agents: DrQ-v2's loop and an SB3 guest, with an emit that answers True ---

def test_drqv2_stops_at_the_first_true() -> None:
    from agents import loop

    seen: list[Any] = []

    def on_record(item: Any) -> bool:
        seen.append(item)
        return len(seen) >= 3

    config = tiny_spec(0, frames=20_000).config
    ran = loop.train(config, on_record, trace_every_updates=1)
    assert ran.outcome == "stopped"
    assert len(seen) == 4 and isinstance(seen[-1], RunSummary)  # nothing after the True but its summary
    assert ran.frame < 20_000


def test_an_sb3_agent_stops_at_the_first_true() -> None:
    pytest.importorskip("stable_baselines3")
    from agents import plugin

    agent = plugin.resolve("agents.sb3:sac").values(
        {"learning_starts": 100, "batch_size": 32, "hidden_dim": 32, "buffer_size": 2000}
    )
    config = RunConfig(agent_name="agents.sb3:sac", agent=agent,
                       env=EnvConfig(obs=ObsMode.states, episode_frames=200),
                       budget=Budget(frames=4000, eval_every_frames=2000, eval_episodes=1),
                       seeds=SeedStreams(1))
    seen: list[Any] = []

    def on_record(item: Any) -> bool:
        seen.append(item)
        # True at the episode that ends where an evaluation is due: SB3's step would evaluate next
        return any(isinstance(r, EpisodeRecord) and r.frame == 2000 for r in seen)

    ran = plugin.run(config, on_record, settings=RunSettings(trace_every_updates=5))
    assert ran.outcome == "stopped"
    first_true = next(i for i, r in enumerate(seen) if isinstance(r, EpisodeRecord) and r.frame == 2000)
    assert [type(r).__name__ for r in seen[first_true + 1:]] == ["RunSummary"]  # nothing sent after True
    assert ran.frame == 2000


# --- the queue: cancel of a running run is a request its scheduler reads ---

def statuses(store: Store) -> dict[str, tuple]:
    return {run_id: tuple(rest) for run_id, *rest in rows(
        store, "SELECT run_id, status, lease_owner IS NOT NULL, ended_at IS NOT NULL FROM runs")}


def test_cancel_asks_the_running_runs_to_stop_and_cancels_the_queued(store) -> None:  # type: ignore[no-untyped-def]
    runs = [tiny_run(seed) for seed in range(5)]
    store.submit("s", "", runs)
    done, *running = store.claim("a", 60, limit=3)
    store.finish_attempt(done.attempt_id, "done")
    assert store.held_cancelled("a") == []
    cancelled = store.cancel("s")
    assert (cancelled.running, cancelled.queued) == (2, 2)
    assert sorted(store.held_cancelled("a")) == sorted(c.run_id for c in running)
    assert store.held_cancelled("b") == []
    state = statuses(store)
    assert state[done.run_id] == ("done", 0, 1)
    for claim in running:  # cancelled, still held (stopping): the lease stays until the attempt ends
        assert state[claim.run_id] == ("cancelled", 1, 0)
    assert sorted(s for s in state.values() if s[0] == "cancelled" and not s[1]) == [("cancelled", 0, 1)] * 2
    assert store.claim("b", 60, limit=5) == []  # nothing claimable, and the held runs are not reaped
    # while it stops, its lease is renewed and `retry --cancelled` leaves it alone (it would run twice)
    store.heartbeat("a", 60)
    assert store.retry_failed("s", include_cancelled=True) == 2  # the two that were queued
    first, second = running
    store.finish_attempt(first.attempt_id, "stopped", error="stopped: the run was cancelled")
    store.finish_attempt(second.attempt_id, "failed", error="it raised while stopping")
    state = statuses(store)
    assert state[first.run_id] == state[second.run_id] == ("cancelled", 0, 1)  # settled: no lease, ended
    assert store.held_cancelled("a") == []
    outcomes = dict(rows(store, "SELECT run_id, outcome FROM attempts"))
    assert outcomes[first.run_id] == "stopped" and outcomes[second.run_id] == "failed"
    assert store.retry_failed("s", include_cancelled=True, selection=Selection(run_ids=first.run_id)) == 1


def test_a_cancelled_run_whose_attempt_completes_first_is_done(store) -> None:  # type: ignore[no-untyped-def]
    store.submit("s", "", [tiny_run(0)])
    [claim] = store.claim("a", 60)
    assert store.cancel("s").running == 1
    store.finish_attempt(claim.attempt_id, "done", records=[EpisodeRecord(1000, 500, 0, 1.0, 1000)])
    assert statuses(store)[claim.run_id] == ("done", 0, 1)
    assert len(store.load_episodes("s")) == 1


def test_a_stopping_run_is_settled_by_release_and_by_the_reaper(store) -> None:  # type: ignore[no-untyped-def]
    runs = [tiny_run(seed) for seed in range(3)]
    store.submit("s", "", runs)
    claims = store.claim("a", 60, limit=3)
    store.cancel("s", Selection(run_ids=claims[0].run_id))
    assert store.release("a") == 2  # Ctrl-C: the two others go back to the queue; the cancelled one stays
    state = statuses(store)
    assert state[claims[0].run_id] == ("cancelled", 0, 1)
    assert sorted(state.values()) == [("cancelled", 0, 1), ("queued", 0, 0), ("queued", 0, 0)]
    assert rows(store, "SELECT DISTINCT outcome FROM attempts") == [("stopped",)]
    # a scheduler killed while its cancelled run was stopping: the next claim's reaper settles it
    [again, other] = store.claim("b", 60, limit=2)
    store.cancel("s", Selection(run_ids=again.run_id))
    with store.engine.begin() as connection:
        from sqlalchemy import text

        connection.execute(text("UPDATE runs SET lease_expires_at = 0 WHERE run_id = :r"),
                           {"r": again.run_id})
    assert store.claim("c", 60) == []  # nothing queued: the reaper settled the stopping run, took nothing
    state = statuses(store)
    assert state[again.run_id] == ("cancelled", 0, 1) and state[other.run_id] == ("running", 1, 0)
    lost = rows(store, "SELECT outcome, error FROM attempts WHERE id = :a", a=again.attempt_id)
    assert lost == [("lost", "lease expired")]


def test_cancel_of_a_run_whose_scheduler_died_cancels_it_at_once(store) -> None:  # type: ignore[no-untyped-def]
    store.submit("s", "", [tiny_run(0)])
    [claim] = store.claim("a", 60)
    with store.engine.begin() as connection:
        from sqlalchemy import text

        connection.execute(text("UPDATE runs SET lease_expires_at = 0"))
    cancelled = store.cancel("s")
    assert (cancelled.running, cancelled.queued) == (0, 1)  # nobody is left to ask: cancelled as queued
    assert statuses(store)[claim.run_id] == ("cancelled", 0, 1)


def test_cancel_with_a_filter_hits_only_those_runs(store) -> None:  # type: ignore[no-untyped-def]
    walker, walker2 = tiny_run(0), tiny_run(1)
    cartpole, other = tiny_run(2, task="cartpole_balance"), tiny_run(3, method="other")
    store.submit("s", "", [walker, walker2, cartpole, other])
    assert len(store.claim("a", 60, limit=4)) == 4  # every one running
    queued = [tiny_run(4), tiny_run(5, task="cartpole_balance"), tiny_run(6, method="other")]
    store.submit("s", "", queued)

    def cancel(**chosen: str) -> tuple[int, int]:
        done = store.cancel("s", Selection(**chosen))  # type: ignore[arg-type]
        return done.running, done.queued

    assert cancel(tasks="cartpole_balance") == (1, 1)
    assert store.held_cancelled("a") == [cartpole.run_id]
    assert cancel(methods="other") == (1, 1)
    assert cancel(run_ids=walker.run_id) == (1, 0)
    assert sorted(store.held_cancelled("a")) == sorted([cartpole.run_id, other.run_id, walker.run_id])
    state = statuses(store)
    assert state[walker2.run_id] == ("running", 1, 0) and state[queued[0].run_id] == ("queued", 0, 0)


# --- a Scheduler on the module's local Ray: cancel from another thread (another writer), Ctrl-C ---

def stop_test_run(job: Job, on_record: Any) -> RunSummary:
    """Seed 0 starts a `sleep 600` (its pid in the attempt's folder) and stops at True; seed 1 ignores it."""
    seed = RunConfig.from_dict(job.config).seeds.seed
    if seed == 0:
        job.attempt_dir.mkdir(parents=True, exist_ok=True)
        (job.attempt_dir / "child.pid").write_text(str(subprocess.Popen(["sleep", "600"]).pid))
    for i in range(100_000):
        if on_record(record(i)) is True and seed != 1:
            return RunSummary((i + 1) * 10, "stopped", 0.1, 1.0)
        time.sleep(0.05)
    return summary(1_000_000)


def child_pids(root: Path) -> list[int]:
    return [int(path.read_text()) for path in root.glob("*/attempt-*/child.pid")]


def scheduler_of(store: Store, tmp_path: Path) -> Any:
    from varstudy.scheduler import Scheduler, SchedulerOptions

    options = SchedulerOptions(artifacts=str(tmp_path), lease_seconds=30, max_parallel=2, flush_seconds=0.05,
                               settings=RunSettings(stop_grace_seconds=2))
    return Scheduler(store, options, run=stop_test_run)


def both_reporting(store: Store) -> bool:
    return len(rows(store, "SELECT DISTINCT attempt_id FROM episodes")) == 2


@pytest.mark.usefixtures("local_ray")
def test_cancel_stops_the_running_runs_of_a_scheduler_on_ray(store, tmp_path) -> None:  # type: ignore[no-untyped-def]
    heeds, ignores = tiny_spec(0, frames=1_000_000), tiny_spec(1, frames=1_000_000)
    later = tiny_spec(2, frames=1_000_000)
    store.submit("s", "", [heeds, ignores])
    cancelled: list[Any] = []

    def cancel_when_both_report() -> None:
        wait_for(lambda: both_reporting(store), 120, "both runs sending records")
        store.submit("s", "", [later])  # queued: the scheduler runs two at a time
        at = time.time()
        cancelled.append((at, Store.open(store.url).cancel("s")))  # a connection of its own

    thread = threading.Thread(target=cancel_when_both_report)
    thread.start()
    result = scheduler_of(store, tmp_path).run("s")
    thread.join()
    [(at, done)] = cancelled
    assert (done.running, done.queued) == (2, 1)
    assert result.outcomes == {"stopped": 2}
    # stopped within one record (0.05 s) and the scheduler's check (1 s), the heedless one after its
    # grace (2 s), with room for a busy machine
    took = {run_id: ended - at for run_id, ended in rows(store, "SELECT run_id, ended_at FROM attempts")}
    assert took[heeds.run_id] < 1 + 0.05 + 10 and 2 < took[ignores.run_id] < 1 + 2 + 10, took
    assert statuses(store) == {run.run_id: ("cancelled", 0, 1) for run in (heeds, ignores, later)}
    errors = dict(rows(store, "SELECT run_id, error FROM attempts WHERE outcome = 'stopped'"))
    assert errors[heeds.run_id] == ("stopped: the run was cancelled (varstudy cancel); "
                                    "the agent stopped when emit returned True")
    assert re.fullmatch(
        r"stopped: the run was cancelled \(varstudy cancel\); the agent went on after emit returned True and "
        r"was stopped after the 2 s grace \(run.stop_grace_seconds\); \d+ records sent after emit returned "
        r"True were dropped", errors[ignores.run_id]), errors[ignores.run_id]
    assert count(store, "attempts", "run_id = :r", r=later.run_id) == 0
    [pid] = child_pids(tmp_path)
    assert not psutil.pid_exists(pid), "the agent's `sleep 600` outlived its attempt"


def _interrupt_main() -> None:
    import _thread

    _thread.interrupt_main()


@pytest.mark.usefixtures("local_ray")
def test_ctrl_c_tells_the_agents_to_stop_and_their_processes_end(store, tmp_path, request) -> None:  # type: ignore[no-untyped-def]
    import signal

    runs = [tiny_spec(0, frames=1_000_000), tiny_spec(3, frames=1_000_000)]
    store.submit("s", "", runs)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    request.addfinalizer(lambda: signal.signal(signal.SIGINT, previous))

    def interrupt_when_both_report() -> None:
        wait_for(lambda: both_reporting(store), 120, "both runs sending records")
        _interrupt_main()

    thread = threading.Thread(target=interrupt_when_both_report)
    thread.start()
    started = time.monotonic()
    result = scheduler_of(store, tmp_path).run("s")
    thread.join()
    assert result.interrupted
    assert statuses(store) == {run.run_id: ("queued", 0, 0) for run in runs}
    assert rows(store, "SELECT DISTINCT outcome FROM attempts") == [("stopped",)]
    [pid] = child_pids(tmp_path)
    assert not psutil.pid_exists(pid), "the agent's `sleep 600` outlived the Ctrl-C"
    assert time.monotonic() - started < 120


# --- `varstudy cancel` typed while a real `varstudy submit` trains a study ---

STOP_SPEC = """
methods:
  heedless: {{agent: "tests.stop_agents:heedless"}}
  spawner: {{agent: "tests.stop_agents:spawner", pid_dir: "{pid_dir}"}}
  steady: {{agent: "tests.stop_agents:steady"}}
studies:
  stopping:
    methods: [heedless, spawner, steady]
    tasks: [walker_walk]
    seeds: [{seed}]
    env: {{obs: states}}
    budget: {{frames: 1000000, eval_every_frames: 1000000, eval_episodes: 1}}
    run: {{stop_grace_seconds: 2}}
"""


def stop_study(tmp_path: Path) -> tuple[Path, dict[str, str]]:
    """The study file, with a seed at which `steady` is claimed last (its run id sorts last): it stays
    queued behind the two others (two at a time), which run until they are stopped."""
    from varstudy.spec import Overrides, expand, load_spec

    (tmp_path / "pids").mkdir()
    path = tmp_path / "experiments.yaml"
    for seed in range(50):
        path.write_text(STOP_SPEC.format(pid_dir=tmp_path / "pids", seed=seed))
        ids = {run.method: run.run_id for run in expand(load_spec(path), "stopping", Overrides()).runs}
        if ids["steady"] == max(ids.values()):
            return path, ids
    raise AssertionError("no seed puts steady last")


def test_varstudy_cancel_stops_a_running_study_within_a_record_and_the_grace(local_ray, tmp_path) -> None:  # type: ignore[no-untyped-def]
    from tests.scheduler_support import table_ready, varstudy_process

    spec, ids = stop_study(tmp_path)
    url = f"sqlite:///{tmp_path / 'v.db'}"
    submit = varstudy_process("submit", str(spec), "--study", "stopping", "--db", url, "--artifacts",
                              str(tmp_path / "art"), "--address", local_ray, "--cpus-per-run", "1",
                              "--max-parallel", "2", "--quiet")
    store = Store.open(url)
    try:
        wait_for(lambda: table_ready(store) and both_reporting(store), 240, "two runs sending records")
        at = time.time()
        cancel = varstudy_process("cancel", "stopping", "--db", url)
        said = cancel.communicate(timeout=120)[0].decode()
        output = submit.communicate(timeout=120)[0].decode()
    finally:
        submit.kill()
    assert cancel.returncode == 0, said
    assert said.strip() == "study stopping: 2 running runs asked to stop, 1 queued run cancelled"
    assert submit.returncode == 0, output  # the scheduler exits: nothing is left to run
    assert "Traceback" not in output, output
    assert statuses(store) == {run_id: ("cancelled", 0, 1) for run_id in ids.values()}
    attempts = {run_id: (outcome, error, ended - at) for run_id, outcome, error, ended in rows(
        store, "SELECT run_id, outcome, error, ended_at FROM attempts")}
    assert set(attempts) == {ids["heedless"], ids["spawner"]}  # steady never started
    outcome, error, took = attempts[ids["spawner"]]
    assert (outcome, error) == ("stopped", "stopped: the run was cancelled (varstudy cancel); the agent "
                                           "stopped when emit returned True")
    assert took < 1 + 0.1 + 10, took  # the scheduler's check, one record (0.1 s), room for a busy machine
    outcome, error, took = attempts[ids["heedless"]]
    assert outcome == "stopped" and re.search(r"after the 2 s grace \(run.stop_grace_seconds\); \d+ records "
                                              r"sent after emit returned True were dropped$", error), error
    assert 2 < took < 1 + 2 + 10, took
    [pid_file] = (tmp_path / "pids").iterdir()
    assert not psutil.pid_exists(int(pid_file.read_text())), "the spawner's `sleep 600` outlived its attempt"
