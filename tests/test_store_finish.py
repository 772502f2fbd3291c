"""Finishing attempts in groups, with their last record batch (the scheduler's hot path), on SQLite
and PostgreSQL.
"""

from __future__ import annotations

import json

import pytest
from sqlalchemy import text

from agents.config import RunConfig
from agents.records import EpisodeRecord, EvalRecord
from tests.store_runs import tiny_run
from varstudy.runspec import Dependency
from varstudy.store import Ending, Store, StoreError

pytest_plugins = ("tests.store_support",)  # store_url / store / memory_store fixtures


def sql(store: Store, statement: str, **params: object) -> list[tuple]:
    with store.engine.begin() as connection:
        return [tuple(row) for row in connection.execute(text(statement), params)]


def last_batch(frame: int) -> list:
    return [EpisodeRecord(frame, frame // 2, 0, 1.5, 1000), EvalRecord(frame, frame // 2, (2.0, 4.0))]


def test_a_group_lands_per_ending_and_a_refused_one_writes_nothing(store: Store) -> None:
    store.submit("s", "", [tiny_run(seed) for seed in range(3)])
    first, second, third = store.claim("a", 60, limit=3)
    store.finish_attempt(second.attempt_id, "stopped")  # back to the queue: its later ending is refused
    refusals = store.finish_attempts([
        Ending(first.attempt_id, "done", env_info={"frames_done": 1000}, records=last_batch(1000)),
        Ending(second.attempt_id, "done", records=last_batch(2000)),
        Ending(third.attempt_id, "failed", error="boom", records=last_batch(3000)),
    ])
    assert refusals[0] is None and refusals[2] is None
    assert isinstance(refusals[1], StoreError) and "already ended as 'stopped'" in str(refusals[1])
    assert sql(store, "SELECT run_id, status, frames_done, failures FROM runs ORDER BY run_id") == sorted([
        (first.run_id, "done", 1000, 0), (second.run_id, "queued", 0, 0), (third.run_id, "queued", 3000, 1)])
    assert sql(store, "SELECT attempt_id, frame FROM episodes ORDER BY attempt_id") == [
        (first.attempt_id, 1000), (third.attempt_id, 3000)]  # nothing of the refused ending
    assert sql(store, "SELECT attempt_id, mean_return FROM evaluations ORDER BY attempt_id") == [
        (first.attempt_id, 3.0), (third.attempt_id, 3.0)]
    evals = store.load_evals("s")  # only the completed attempt is visible
    assert set(evals["run_id"]) == {first.run_id} and sorted(evals["episode_return"]) == [2.0, 4.0]


def test_finish_with_records_is_one_transaction(store: Store) -> None:
    store.submit("s", "", [tiny_run(0)])
    [claim] = store.claim("a", 60)
    with pytest.raises(StoreError, match="outcome"):
        store.finish_attempt(claim.attempt_id, "great", records=last_batch(1000))
    # the records did not land without the finish
    assert sql(store, "SELECT count(*) FROM episodes") == [(0,)]
    store.finish_attempt(claim.attempt_id, "done", records=last_batch(1000))
    assert sql(store, "SELECT status, frames_done FROM runs") == [("done", 1000)]
    assert sql(store, "SELECT count(*) FROM eval_episodes WHERE attempt_id = :a", a=claim.attempt_id) == [
        (2,)
    ]


def test_claim_rounds_take_the_oldest_claimable_runs_and_skip_blocked_ones(store: Store) -> None:
    base = [tiny_run(seed) for seed in range(4)]
    store.submit("s", "", base)
    blocked = tiny_run(9, method="evaluate", depends_on=(Dependency(base[0].run_id, "final"),))
    store.submit("s", "", [blocked])
    claims = store.claim("a", 60, limit=10)
    assert sorted(c.run_id for c in claims) == sorted(r.run_id for r in base)  # not the blocked run
    assert store.claim("b", 60, limit=10) == []
    assert all(RunConfig.from_dict(json.loads(c.config_json)) == c.config for c in claims)  # what a Job gets
