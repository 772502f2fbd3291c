"""One run's poison stays its own: a study of honest runs beside runs that send what must not be kept,
through the real scheduler, a real local Ray and the real database, on SQLite and PostgreSQL.

- a record no run can have (an episode at frame 2**40: the scheduler once died of PostgreSQL's
  `integer out of range`, losing the runs in flight) is refused in the worker: its attempt fails with
  the record's one-line message, nothing of it or after it is kept or counted;
- records every rule allows but the database refuses (a reward a CHECK constraint or trigger of the
  test forbids; an error text with a NUL byte, which PostgreSQL's text refuses) fail their attempt
  alone, in a batch written while the attempt runs (that path once left the run `running` under the
  live scheduler's own lease, and `resume` waited for ever) and in the batch written with its end;
- the honest runs end done, the scheduler returns, no lease is left, `status` counts no bogus frames.
"""

# ruff: noqa: F811 - fixtures imported from scheduler_support are requested by name
from __future__ import annotations

import json
import threading
from pathlib import Path

import pytest
from sqlalchemy import text
from typer.testing import CliRunner

from agents.config import Budget, EnvConfig, ObsMode, RunConfig, SeedStreams
from agents.plugin import resolve
from agents.records import EpisodeRecord, EvalRecord, RecordError, RunSummary
from tests.poison_agents import CURSED_REWARD
from tests.scheduler_support import backend_url, rows  # noqa: F401 - fixtures
from varstudy.cli import app
from varstudy.runspec import RunSpec
from varstudy.scheduler import Scheduler, SchedulerOptions
from varstudy.scheduler.dispatch import STORE_REFUSED
from varstudy.scheduler.status import study_status
from varstudy.store import Store
from varstudy.worker import Finished, Job, RecordBatch, stream_attempt

BUDGET = Budget(frames=1000, eval_every_frames=1000, eval_episodes=1)
FAR = ("RecordError: EpisodeRecord.frame: expected a value in 0 .. 1,000 (the run's budget.frames), "
       "found 1,099,511,627,776 (")


def run(method: str, agent: str, seed: int = 0, **values: object) -> RunSpec:
    name = f"tests.poison_agents:{agent}"
    config = RunConfig(agent_name=name, agent=resolve(name).values(values), env=EnvConfig(obs=ObsMode.states),
                       budget=BUDGET, seeds=SeedStreams(seed))
    return RunSpec(config, method)


def forbid_cursed_reward(store: Store) -> None:
    """The database itself refuses an episode of reward CURSED_REWARD (a constraint of the test's own)."""
    with store.engine.begin() as connection:
        if store.engine.dialect.name == "postgresql":
            connection.execute(text("ALTER TABLE episodes ADD CONSTRAINT no_cursed_reward "
                                    f"CHECK (reward IS DISTINCT FROM {CURSED_REWARD})"))
        else:
            connection.execute(text(f"CREATE TRIGGER no_cursed_reward BEFORE INSERT ON episodes WHEN "
                                    f"NEW.reward = {CURSED_REWARD} "
                                    "BEGIN SELECT RAISE(ABORT, 'cursed reward'); END"))


def scheduled(store: Store, artifacts: Path) -> dict:
    """The study through a real scheduler, which must return (in a thread: a hang fails, not blocks)."""
    options = SchedulerOptions(artifacts=str(artifacts), lease_seconds=10, cpus_per_run=0.5,
                               flush_seconds=0.05, poll_seconds=0.05, hold_started_seconds=0.0)
    result: dict = {}
    thread = threading.Thread(target=lambda: result.update(done=Scheduler(store, options).run("poison")),
                              daemon=True)
    thread.start()
    thread.join(300)
    assert not thread.is_alive(), "the scheduler did not return (a run left running under its own lease?)"
    return result["done"].outcomes


@pytest.mark.usefixtures("local_ray")  # its Ray workers find tests.poison_agents through the Job
def test_poison_records_fail_their_own_runs_and_the_study_goes_on(backend_url: str, tmp_path: Path) -> None:
    postgres = backend_url.startswith("postgresql")
    store = Store.open(backend_url)
    forbid_cursed_reward(store)
    specs = {
        **{f"honest{seed}": run("honest", "honest", seed) for seed in range(3)},
        "far_frame": run("far_frame", "far_frame"),
        "cursed_at_end": run("cursed_at_end", "cursed"),
        "cursed_midway": run("cursed_midway", "cursed", linger=1.5),
        "nul_error": run("nul_error", "nul_error"),
    }
    store.submit("poison", "spec", list(specs.values()), max_attempts=2)
    outcomes = scheduled(store, tmp_path / "artifacts")
    attempts = rows(store, "SELECT runs.method, attempts.number, attempts.outcome, attempts.error "
                           "FROM attempts JOIN runs USING (run_id) ORDER BY runs.method, attempts.number")
    # nothing abandoned, nothing lost: each failure its own
    assert outcomes == {"done": 3, "failed": 8}, [a for a in attempts if a[2] not in ("done", "failed")]
    status = {name: rows(store, "SELECT status, failures, losses, lease_owner, visible_attempt_id FROM runs "
                                "WHERE run_id = :r", r=spec.run_id)[0] for name, spec in specs.items()}
    assert {name: s for name, s in status.items() if name.startswith("honest")} == {
        f"honest{seed}": ("done", 0, 0, None, status[f"honest{seed}"][4]) for seed in range(3)}
    poisoned = ("far_frame", "cursed_at_end", "cursed_midway", "nul_error")
    assert {name: status[name] for name in poisoned} == dict.fromkeys(poisoned, ("failed", 2, 0, None, None))

    def errors(name: str) -> list[str]:
        return [e for (e,) in rows(store, "SELECT error FROM attempts WHERE run_id = :r ORDER BY number",
                                   r=specs[name].run_id)]

    for error in errors("far_frame"):  # the record's one line; what the agent sent after it was dropped
        assert error.startswith(FAR) and error.endswith(" records sent after it were dropped)"), error
        assert "\n" not in error
    refused_by = "no_cursed_reward" if postgres else "cursed reward"
    for name in ("cursed_at_end", "cursed_midway"):
        for error in errors(name):
            assert error.startswith(STORE_REFUSED) and refused_by in error, (name, error)
    for error in errors("nul_error"):
        if postgres:  # the error text itself was refused: the attempt fails with why, its text made storable
            assert error.startswith(STORE_REFUSED) and "NUL" in error, error
            assert "RuntimeError: the agent broke at byte ? here" in error
        else:
            assert "RuntimeError: the agent broke at byte \x00 here" in error
    # nothing refused was stored, under any attempt; the views hold the honest runs' records alone
    for table in ("episodes", "eval_episodes", "evaluations", "checkpoints"):
        assert rows(store, f"SELECT count(*) FROM {table} WHERE frame > 1000")[0][0] == 0, table
    assert rows(store, "SELECT count(*) FROM episodes WHERE reward = :r", r=CURSED_REWARD)[0][0] == 0
    assert rows(store, "SELECT max(frames_done) FROM runs")[0][0] <= 1000
    assert rows(store, "SELECT max(coalesce(frames_done, 0)) FROM attempts")[0][0] <= 1000
    honest = {specs[f"honest{seed}"].run_id for seed in range(3)}
    episodes = store.load_episodes("poison")
    assert set(episodes["run_id"]) == honest and len(episodes) == 12
    assert set(store.load_evals("poison")["run_id"]) == honest
    # status: frames trained are the frames the attempts reached, nothing of frame 2**40
    state = study_status(store, "poison")
    attempts = rows(store, "SELECT count(*) FROM attempts")[0][0]
    assert state.frames_done <= state.frames_total == 7000 and state.frames_trained <= 1000 * attempts
    shown = CliRunner().invoke(app, ["status", "poison", "--db", backend_url, "--json"])
    assert shown.exit_code == 0, shown.output
    said = json.loads(shown.output)
    assert said["frames_trained"] == state.frames_trained and said["frames_per_second"] < 1e6
    store.close()


def test_the_worker_sends_nothing_from_a_refused_record_on(tmp_path: Path) -> None:
    """What an agent sends after a refused record (swallowing the error) never leaves the worker."""
    def careless(job: Job, on_record):  # type: ignore[no-untyped-def]
        on_record(EvalRecord(0, 0, (1.0,)))
        for frame in (2**40, 250, 500):
            try:
                on_record(EpisodeRecord(frame, frame // 2, frame // 250, 1.0, 250))
            except RecordError:
                pass
        return RunSummary(500, "done", 1.0, 500.0)

    job = Job("r1-x", 1, 1, run("x", "honest").config.to_dict(), str(tmp_path), flush_records=1)
    messages = [message for item in stream_attempt(job, careless) for message in item]
    sent = [record for m in messages if isinstance(m, RecordBatch) for record in m.records]
    assert sent == [EvalRecord(0, 0, (1.0,))]
    finished = messages[-1]
    assert isinstance(finished, Finished) and finished.outcome == "failed"
    assert finished.error == FAR + "3 records sent after it were dropped)"  # two episodes and the summary
