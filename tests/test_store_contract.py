"""The store's contract (varstudy/store/__init__.py docstring), on a SQLite file and on PostgreSQL."""

from __future__ import annotations

import math
import multiprocessing
from typing import Any

import pytest
from sqlalchemy import text

from agents.records import EpisodeRecord, EvalRecord, TraceRecord
from agents.settings import RunSettings
from tests.store_runs import tiny_run
from varstudy.runspec import Dependency
from varstudy.store import Selection, Store, StoreError, SubmitResult
from varstudy.store.models import TRACE_METRICS

pytest_plugins = ("tests.store_support",)  # store_url / store / memory_store fixtures


def sql(store: Store, statement: str, **params: object) -> list[tuple]:
    with store.engine.begin() as connection:
        result = connection.execute(text(statement), params)
        return [tuple(row) for row in result] if result.returns_rows else []


def trace(update: int, frame: int, **values: float) -> TraceRecord:
    metrics = {name: float(update) for name in TRACE_METRICS} | values
    return TraceRecord(frame=frame, step=frame // 2, update=update, **metrics)


def test_a_study_keeps_the_run_settings_of_its_latest_submit(store: Store, tmp_path) -> None:  # type: ignore[no-untyped-def]
    from varstudy.scheduler.execute import legacy_settings_path, study_settings

    first = RunSettings(trace_every_updates=7, checkpoint_frames=(2000, 1000), resumable_every_frames=500)
    store.submit("a", "spec", [tiny_run(0)], settings=first)
    assert store.study_settings("a") == RunSettings(7, (1000, 2000), 500)
    store.submit("a", "spec", [tiny_run(0)])  # a submit that states none keeps what is stored
    assert store.study_settings("a") == first
    store.submit("a", "spec", [tiny_run(0)], settings=RunSettings(trace_every_updates=3))
    assert store.study_settings("a") == RunSettings(trace_every_updates=3)
    # read back from the store, whatever --artifacts the resume is given
    assert study_settings(store, "a", tmp_path / "elsewhere") == (RunSettings(trace_every_updates=3), None)
    # a study stored before migration 0007: the old file under the artifacts root, else the defaults, said
    store.submit("old", "spec", [tiny_run(1)])
    settings, note = study_settings(store, "old", tmp_path)
    assert settings == RunSettings() and note is not None and "defaults" in note
    legacy = legacy_settings_path(tmp_path, "old")
    legacy.parent.mkdir(parents=True)
    legacy.write_text('{"trace_every_updates": 9, "checkpoint_frames": [0], "resumable_every_frames": null, '
                      '"overrides": ["--seeds", "1"]}')
    settings, note = study_settings(store, "old", tmp_path)
    assert settings == RunSettings(9, (0,), None) and note is not None and str(legacy) in note


def test_run_settings_refuse_what_no_worker_could_use() -> None:
    for bad, field_name in [(dict(trace_every_updates=0), "trace_every_updates"),
                            (dict(resumable_every_frames=-5), "resumable_every_frames"),
                            (dict(checkpoint_frames=(-1,)), "checkpoint_frames")]:
        with pytest.raises(ValueError, match=field_name):
            RunSettings(**bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="unknown key"):
        RunSettings.from_dict({"trace_every_update": 5})


def test_submit_is_idempotent_and_joins_existing_runs(store: Store) -> None:
    runs = [tiny_run(seed) for seed in range(3)]
    assert store.submit("a", "spec a", runs) == SubmitResult(new=3, existing=0)
    assert store.submit("a", "spec a", runs) == SubmitResult(new=0, existing=3)
    assert sql(store, "SELECT count(*) FROM runs") == [(3,)]
    [claim] = store.claim("s1", 60)
    store.finish_attempt(claim.attempt_id, "done")
    result = store.submit("b", "spec b", [*runs, tiny_run(7)])
    assert (result.new, result.existing) == (1, 3)
    assert sql(store, "SELECT count(*) FROM runs") == [(4,)]
    assert sql(store, "SELECT study, count(*) FROM study_runs GROUP BY study ORDER BY study") == [
        ("a", 3),
        ("b", 4),
    ]
    assert sql(store, "SELECT status FROM runs WHERE run_id = :r", r=claim.run_id) == [("done",)]
    assert sql(store, "SELECT spec_text FROM studies ORDER BY name") == [("spec a",), ("spec b",)]
    assert store.existing_run_ids([runs[0].run_id, "r1-nope"]) == {runs[0].run_id}


def _claim_all(url: str, owner: str, start: Any, results: Any) -> None:
    store = Store.open(url)
    start.wait(60)  # every process is connected before any claims: they really compete
    won: list[str] = []
    while claims := store.claim(owner, 600, limit=4):
        won.extend(c.run_id for c in claims)
    store.close()
    results.put(won)


def test_concurrent_claims_never_give_a_run_twice(store: Store, store_url: str) -> None:
    runs = [tiny_run(seed) for seed in range(200)]
    store.submit("big", "", runs)
    store.close()
    context = multiprocessing.get_context("fork")
    start, queue = context.Barrier(4), context.Queue()
    processes = [
        context.Process(target=_claim_all, args=(store_url, f"owner{i}", start, queue)) for i in range(4)
    ]
    for process in processes:
        process.start()
    results = [queue.get(timeout=300) for _ in processes]
    for process in processes:
        process.join(60)
    claimed = [run_id for result in results for run_id in result]
    assert len(claimed) == 200 and set(claimed) == {r.run_id for r in runs}
    assert sum(1 for result in results if result) >= 2  # the owners really competed
    reopened = Store.open(store_url)
    assert sql(reopened, "SELECT count(*), count(DISTINCT run_id), max(number) FROM attempts") == [
        (200, 200, 1)
    ]
    assert sql(reopened, "SELECT count(*) FROM runs WHERE status = 'running'") == [(200,)]
    reopened.close()


def test_expired_lease_requeues_and_the_lost_attempt_is_refused(store: Store) -> None:
    store.submit("s", "", [tiny_run(0)])
    [first] = store.claim("a", 60)
    assert store.claim("b", 60) == []  # leased: nobody else gets it
    store.heartbeat("a", 60)
    sql(store, "UPDATE runs SET lease_expires_at = lease_expires_at - 3600")  # a killed, no sleeping
    [second] = store.claim("b", 60)
    assert (second.run_id, second.attempt_number) == (first.run_id, 2)
    assert sql(store, "SELECT number, outcome FROM attempts ORDER BY number") == [(1, "lost"), (2, "running")]
    assert sql(store, "SELECT failures, losses, lease_owner, error FROM runs") == [  # no retry spent
        (0, 0, "b", "lease expired: scheduler a stopped heartbeating")]
    with pytest.raises(StoreError, match="ended as 'lost'"):
        store.write_records(first.attempt_id, [EpisodeRecord(1000, 500, 0, 1.0, 1000)])
    with pytest.raises(StoreError, match="already ended as 'lost'"):
        store.finish_attempt(first.attempt_id, "done")


def test_a_scheduler_killed_again_and_again_never_costs_the_run_a_retry(store: Store) -> None:
    """Five schedulers in a row die holding the run (max_attempts=1): the sixth still gets it, and a
    failure of the run itself then fails it at once."""
    store.submit("s", "", [tiny_run(0)], max_attempts=1, max_losses=1)
    for number in range(1, 6):
        [claim] = store.claim(f"killed{number}", 60)
        assert claim.attempt_number == number
        sql(store, "UPDATE runs SET lease_expires_at = lease_expires_at - 3600")  # killed -9: no heartbeat
    [last] = store.claim("survivor", 60)
    assert sql(store, "SELECT outcome, count(*) FROM attempts GROUP BY outcome ORDER BY outcome") == [
        ("lost", 5), ("running", 1)]
    assert sql(store, "SELECT status, attempts, failures, losses FROM runs") == [("running", 6, 0, 0)]
    store.finish_attempt(last.attempt_id, "failed", error="Traceback: the run's own bug")
    assert sql(store, "SELECT status, failures FROM runs") == [("failed", 1)]


def test_an_owner_never_reaps_its_own_runs(store: Store) -> None:
    """A scheduler whose heartbeats the database refused for a while (locked) keeps its runs."""
    store.submit("s", "", [tiny_run(seed) for seed in range(2)])
    [mine] = store.claim("a", 60)
    sql(store, "UPDATE runs SET lease_expires_at = lease_expires_at - 3600")
    [other] = store.claim("a", 60)  # its own claim does not reap its expired run
    assert other.run_id != mine.run_id
    assert sql(store, "SELECT outcome FROM attempts ORDER BY id") == [("running",), ("running",)]
    store.write_records(mine.attempt_id, [EpisodeRecord(1000, 500, 0, 1.0, 1000)])
    store.finish_attempt(mine.attempt_id, "done")
    assert sql(store, "SELECT status FROM runs WHERE run_id = :r", r=mine.run_id) == [("done",)]


def test_lost_attempts_count_against_their_own_cap(store: Store) -> None:
    """A worker that dies (kill -9 while its scheduler lives) is the machine's fault: `losses`, not
    `failures`; a run that kills its machine every time stops at max_losses."""
    store.submit("s", "", [tiny_run(0)], max_attempts=1, max_losses=2)
    [claim] = store.claim("a", 60)
    store.finish_attempt(claim.attempt_id, "lost", error="WorkerCrashedError: the worker died")
    assert sql(store, "SELECT status, failures, losses FROM runs") == [("queued", 0, 1)]
    [claim] = store.claim("a", 60)
    store.finish_attempt(claim.attempt_id, "lost", error="WorkerCrashedError: again")
    assert sql(store, "SELECT status, failures, losses, error FROM runs") == [
        ("failed", 0, 2, "WorkerCrashedError: again")]
    assert store.retry_failed("s") == 1
    assert sql(store, "SELECT status, failures, losses FROM runs") == [("queued", 0, 0)]


def test_attempts_record_the_frames_they_reached(store: Store) -> None:
    store.submit("s", "", [tiny_run(0)])
    [claim] = store.claim("a", 60)
    store.write_records(claim.attempt_id, [EpisodeRecord(1000, 500, 0, 1.0, 1000)])
    assert sql(store, "SELECT frames_done FROM attempts") == [(1000,)]
    store.finish_attempt(claim.attempt_id, "done", env_info={"frames_done": 2000})
    assert sql(store, "SELECT frames_done FROM attempts") == [(2000,)]


def test_heartbeat_keeps_a_lease_alive(store: Store) -> None:
    store.submit("s", "", [tiny_run(0)])
    store.claim("a", 60)
    sql(store, "UPDATE runs SET lease_expires_at = lease_expires_at - 59.5")  # half a second left
    store.heartbeat("a", 60)
    assert store.claim("b", 60) == []
    [(left,)] = sql(store, "SELECT lease_expires_at - started_at FROM runs")
    assert 59 < left < 70


def test_failures_count_up_to_max_attempts_then_fail_with_the_last_error(store: Store) -> None:
    store.submit("s", "", [tiny_run(0)], max_attempts=2)
    [claim] = store.claim("a", 60)
    store.finish_attempt(claim.attempt_id, "stopped")  # no failure counted
    [claim] = store.claim("a", 60)
    store.finish_attempt(claim.attempt_id, "failed", error="Traceback: first")
    assert sql(store, "SELECT status, failures FROM runs") == [("queued", 1)]
    [claim] = store.claim("a", 60)
    store.finish_attempt(claim.attempt_id, "failed", error="Traceback: second")
    assert sql(store, "SELECT status, failures, attempts, error FROM runs") == [
        ("failed", 2, 3, "Traceback: second")
    ]
    assert store.claim("a", 60) == []
    assert store.retry_failed("s") == 1
    [claim] = store.claim("a", 60)
    assert claim.attempt_number == 4


def test_diverged_is_terminal_and_visible(store: Store) -> None:
    store.submit("s", "", [tiny_run(0)])
    [claim] = store.claim("a", 60)
    store.write_records(claim.attempt_id, [trace(0, 4000, critic_loss=math.inf)])
    store.finish_attempt(claim.attempt_id, "diverged", error="critic_loss = inf at frame 4000")
    assert store.claim("a", 60) == [] and store.retry_failed("s") == 0
    assert sql(store, "SELECT status, error FROM runs") == [("diverged", "critic_loss = inf at frame 4000")]
    assert store.load_traces("s")["critic_loss"].tolist() == [math.inf]


def test_only_the_completed_attempt_is_visible(store: Store) -> None:
    store.submit("s", "", [tiny_run(0)])
    [partial] = store.claim("a", 60)
    store.write_records(
        partial.attempt_id,
        [EvalRecord(0, 0, (1.0, 2.0)), EpisodeRecord(1000, 500, 0, 5.0, 1000), trace(0, 4000)],
    )
    assert store.load_evals("s").empty  # a running attempt is not visible
    store.finish_attempt(partial.attempt_id, "failed", error="boom")
    [complete] = store.claim("a", 60)
    store.write_records(
        complete.attempt_id,
        [
            EvalRecord(0, 0, (3.0, 4.0)),
            EvalRecord(2000, 1000, (5.0, 6.0)),
            EpisodeRecord(1000, 500, 0, 7.0, 1000),
        ],
    )
    store.write_records(complete.attempt_id, [trace(0, 4000), trace(1, 4002)])
    store.finish_attempt(complete.attempt_id, "done", env_info={"host": "h", "frames_per_second": 12.5,
                                                                "library_versions": {"torch": "2.13.0"}})
    evals = store.load_evals("s")
    assert evals[["frame", "episode", "episode_return"]].values.tolist() == [[0, 0, 3.0], [0, 1, 4.0],
                                                                             [2000, 0, 5.0], [2000, 1, 6.0]]
    assert store.load_episodes("s")["reward"].tolist() == [7.0]
    assert store.load_traces("s")["update_index"].tolist() == [0, 1]
    assert sql(store, "SELECT host, frames_per_second, library_versions FROM attempts WHERE id = :i",
               i=complete.attempt_id) == [("h", 12.5, '{"torch": "2.13.0"}')]



def test_in_progress_reads_each_unfinished_run_through_its_latest_attempt(store: Store) -> None:
    """Asked for by name (`in_progress`), an unfinished run shows its latest attempt (the running one,
    or the last one stopped), never an earlier one; a finished run shows its completed attempt; by
    default neither unfinished run shows."""
    store.submit("s", "", [tiny_run(0), tiny_run(1), tiny_run(2)], max_attempts=2)
    claims = {claim.run_id: claim for claim in store.claim("a", 60, limit=3)}
    done, resumed, stopped = (claims[tiny_run(seed).run_id] for seed in (0, 1, 2))
    store.finish_attempt(done.attempt_id, "done", records=[EvalRecord(0, 0, (1.0, 2.0)),
                                                           EvalRecord(2000, 1000, (3.0, 4.0))])
    store.finish_attempt(resumed.attempt_id, "stopped",
                         records=[EvalRecord(0, 0, (10.0,)), EvalRecord(2000, 1000, (20.0,))])
    store.finish_attempt(stopped.attempt_id, "stopped",
                         records=[EvalRecord(0, 0, (100.0,)), EvalRecord(2000, 1000, (200.0,))])
    assert store.cancel("s").queued == 2
    store.retry_failed("s", include_cancelled=True, selection=Selection(run_ids=[resumed.run_id]))
    [again] = store.claim("a", 60, limit=2)  # the cancelled run stays cancelled
    assert again.run_id == resumed.run_id and again.attempt_id > resumed.attempt_id
    store.write_records(again.attempt_id, [EvalRecord(0, 0, (11.0,))])  # running: frame 0 only so far

    def returns(frame) -> list[tuple[int, int, float]]:  # type: ignore[no-untyped-def]
        rows = frame[["seed", "frame", "episode_return"]].values
        return [(int(seed), int(f), float(r)) for seed, f, r in rows]

    assert returns(store.load_evals("s")) == [(0, 0, 1.0), (0, 0, 2.0), (0, 2000, 3.0), (0, 2000, 4.0)]
    shown = store.load_evals("s", in_progress=True)
    assert sorted(returns(shown)) == [(0, 0, 1.0), (0, 0, 2.0), (0, 2000, 3.0), (0, 2000, 4.0), (1, 0, 11.0),
                                      (2, 0, 100.0), (2, 2000, 200.0)]
    last = store.load_evals("s", last_only=True, in_progress=True)
    assert sorted(returns(last)) == [(0, 2000, 3.0), (0, 2000, 4.0), (1, 0, 11.0), (2, 2000, 200.0)]
    means = store.load_eval_means("s", in_progress=True, up_to_frame=0, last_only=True)
    assert sorted(zip(means["seed"], means["mean_return"], strict=True)) == [(0, 1.5), (1, 11.0), (2, 100.0)]
    assert store.load_eval_means("s", in_progress=True, tasks=["hopper_hop"]).empty

def test_a_resent_batch_changes_nothing(store: Store) -> None:
    store.submit("s", "", [tiny_run(0)])
    [claim] = store.claim("a", 60)
    batch = [EvalRecord(0, 0, (1.0, 2.0)), EpisodeRecord(1000, 500, 0, 5.0, 1000), trace(0, 4000)]
    store.write_records(claim.attempt_id, batch)
    store.write_records(claim.attempt_id, batch)
    assert sql(store, "SELECT (SELECT count(*) FROM eval_episodes), (SELECT count(*) FROM episodes), "
                      "(SELECT count(*) FROM traces)") == [(2, 1, 1)]


def test_carry_over_gives_the_resumed_attempt_one_complete_set(store: Store) -> None:
    store.submit("s", "", [tiny_run(0)])
    [dead] = store.claim("a", 60)
    store.write_records(dead.attempt_id, [EvalRecord(f, f // 2, (float(f),)) for f in (0, 2000, 4000, 6000)])
    store.write_records(
        dead.attempt_id, [EpisodeRecord(1000 * (i + 1), 500 * (i + 1), i, 1.0, 1000) for i in range(6)]
    )
    store.add_checkpoint(dead.attempt_id, 4000, "/ckpt/4000.pt", resumable=True)
    store.add_checkpoint(dead.attempt_id, 2000, "/ckpt/2000.pt", resumable=True)
    store.finish_attempt(dead.attempt_id, "lost")
    assert store.latest_resumable_checkpoint(dead.run_id) == (dead.attempt_id, 4000, "/ckpt/4000.pt")
    [resumed] = store.claim("a", 60)
    copied = store.carry_over(dead.attempt_id, resumed.attempt_id, 4000)
    assert copied == {"episodes": 4, "eval_episodes": 3, "evaluations": 3, "traces": 0, "checkpoints": 2}
    store.write_records(
        resumed.attempt_id, [EvalRecord(6000, 3000, (60.0,)), EvalRecord(8000, 4000, (80.0,))]
    )
    store.add_checkpoint(resumed.attempt_id, 8000, "/ckpt/final.pt", resumable=False)
    store.finish_attempt(resumed.attempt_id, "done")
    evals = store.load_evals("s")
    assert evals[["frame", "episode_return"]].values.tolist() == [[0, 0.0], [2000, 2000.0], [4000, 4000.0],
                                                                  [6000, 60.0], [8000, 80.0]]
    assert store.load_eval_means("s")["mean_return"].tolist() == [0.0, 2000.0, 4000.0, 60.0, 80.0]
    assert store.checkpoint_path(dead.run_id, "final") == "/ckpt/final.pt"
    assert store.checkpoint_path(dead.run_id, "frame=2000") == "/ckpt/2000.pt"
    assert sql(store, "SELECT resumed_from_frame FROM attempts WHERE id = :i", i=resumed.attempt_id) == [
        (4000,)
    ]


def test_a_run_waits_for_its_dependencies(store: Store) -> None:
    source = tiny_run(0, method="pretrain_source")
    dependent = tiny_run(0, method="pretrain", depends_on=(Dependency(source.run_id, "frame=4000"),))
    store.submit("s", "", [dependent, source])
    [claim] = store.claim("a", 60, limit=5)
    assert claim.run_id == source.run_id
    assert store.checkpoint_path(source.run_id, "frame=4000") is None
    store.add_checkpoint(claim.attempt_id, 4000, "/ckpt/enc.pt", resumable=False)
    assert store.claim("a", 60) == []  # its dependency is running, not done
    store.finish_attempt(claim.attempt_id, "done")
    [second] = store.claim("a", 60)
    assert second.run_id == dependent.run_id
    assert second.depends_on == (Dependency(source.run_id, "frame=4000"),)
    assert store.checkpoint_path(source.run_id, "frame=4000") == "/ckpt/enc.pt"
    with pytest.raises(StoreError, match="neither in this submission nor in the database"):
        store.submit("t", "", [tiny_run(5, depends_on=(Dependency("r1-missing", "final"),))])


def test_cancel_leaves_done_runs_and_stops_queued_ones(store: Store) -> None:
    """A queued run is cancelled; a running one is cancelled with its lease kept, which asks its
    scheduler to stop it (tests/test_stop.py follows it to the end)."""
    store.submit("s", "", [tiny_run(seed) for seed in range(3)])
    [done] = store.claim("a", 60)
    store.finish_attempt(done.attempt_id, "done")
    [running] = store.claim("a", 60)
    cancelled = store.cancel("s")
    assert (cancelled.running, cancelled.queued) == (1, 1)
    assert store.claim("a", 60) == []
    statuses = dict(sql(store, "SELECT run_id, status FROM runs"))
    assert statuses[done.run_id] == "done" and statuses[running.run_id] == "cancelled"
    assert sorted(statuses.values()) == ["cancelled", "cancelled", "done"]
    assert store.held_cancelled("a") == [running.run_id]
    assert store.retry_failed("s", include_cancelled=True) == 1  # the one still stopping stays cancelled


def test_release_requeues_without_counting_a_failure(store: Store) -> None:
    store.submit("s", "", [tiny_run(seed) for seed in range(2)])
    claims = store.claim("a", 60, limit=2)
    assert store.release("a") == 2
    assert sql(store, "SELECT DISTINCT status, failures, lease_owner FROM runs") == [("queued", 0, None)]
    assert sql(store, "SELECT DISTINCT outcome FROM attempts") == [("stopped",)]
    assert len(store.claim("b", 60, limit=2)) == len(claims)


def test_nan_and_inf_round_trip(store: Store) -> None:
    store.submit("s", "", [tiny_run(0)])
    [claim] = store.claim("a", 60)
    store.write_records(claim.attempt_id, [
        trace(0, 4000, ssl_loss=math.nan, critic_loss=math.inf, mean_q=-math.inf, actor_loss=-0.0),
        EvalRecord(0, 0, (math.nan, -math.inf, 1.5)), EpisodeRecord(1000, 500, 0, math.inf, 1000),
        EvalRecord(2000, 1000, (math.inf, 1.0)), EvalRecord(4000, 2000, (math.inf, -math.inf)),
        EvalRecord(6000, 3000, (2.0, 3.0))])
    store.finish_attempt(claim.attempt_id, "done")
    row = store.load_traces("s").iloc[0]
    assert math.isnan(row["ssl_loss"]) and row["critic_loss"] == math.inf and row["mean_q"] == -math.inf
    assert row["actor_loss"] == 0.0 and row["lr"] == 0.0 and row["actor_grad_norm"] == 0.0
    returns = store.load_evals("s")["episode_return"].tolist()
    assert (
        math.isnan(returns[0])
        and returns[1:3] == [-math.inf, 1.5]
        and returns[3:] == [math.inf, 1.0, math.inf, -math.inf, 2.0, 3.0]
    )
    means = store.load_eval_means("s")  # the mean of an evaluation with a non-finite episode is not finite
    assert means["episodes"].tolist() == [3, 2, 2, 2]
    assert math.isnan(means["mean_return"][0]) and means["mean_return"][1] == math.inf
    assert math.isnan(means["mean_return"][2]) and means["mean_return"][3] == 2.5
    assert sql(store, "SELECT frame, mean_return FROM final_evals") == [(6000, 2.5)]
    assert store.load_episodes("s")["reward"].tolist() == [math.inf]


def test_bad_calls_say_what_was_expected(memory_store: Store) -> None:
    memory_store.submit("s", "", [tiny_run(0)])
    [claim] = memory_store.claim("a", 60)
    with pytest.raises(StoreError, match="outcome: expected one of done, failed"):
        memory_store.finish_attempt(claim.attempt_id, "finished")
    with pytest.raises(StoreError, match="env_info.hostname: unknown key"):
        memory_store.finish_attempt(claim.attempt_id, "done", env_info={"hostname": "x"})
    with pytest.raises(StoreError, match="expected 'final' or 'frame=N'"):
        memory_store.checkpoint_path(claim.run_id, "last")
    with pytest.raises(StoreError, match="attempt 99 does not exist"):
        memory_store.write_records(99, [])


def _die_mid_batch(url: str, attempt_id: int) -> None:
    """Write half a batch inside the store's transaction, then die without committing."""
    import os

    from varstudy.store.attempts import insert_ignoring_duplicates
    from varstudy.store.records import episode_rows
    from varstudy.store.session import session_scope

    store = Store.open(url)
    with session_scope(store.engine, write=True) as session:
        rows = episode_rows(attempt_id, session.execute(text("SELECT run_id FROM attempts")).scalar_one(),
                            [EpisodeRecord(1000, 500, 0, 1.0, 1000)])
        insert_ignoring_duplicates(session, "episodes", rows)
        os._exit(0)


def test_a_batch_lands_whole_or_not_at_all(store: Store, store_url: str) -> None:
    store.submit("s", "", [tiny_run(0)])
    [claim] = store.claim("a", 60)
    bad = TraceRecord(4000, 2000, 0, **{name: 1.0 for name in TRACE_METRICS} | {"mean_q": "not a number"})  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        store.write_records(
            claim.attempt_id, [EpisodeRecord(1000, 500, 0, 1.0, 1000), EvalRecord(0, 0, (1.0,)), bad]
        )
    process = multiprocessing.get_context("fork").Process(
        target=_die_mid_batch, args=(store_url, claim.attempt_id)
    )
    process.start()
    process.join(60)
    assert process.exitcode == 0
    assert sql(store, "SELECT (SELECT count(*) FROM episodes), (SELECT count(*) FROM eval_episodes)") == [
        (0, 0)
    ]
    store.write_records(claim.attempt_id, [EpisodeRecord(1000, 500, 0, 1.0, 1000)])  # the store still works
    assert sql(store, "SELECT count(*) FROM episodes") == [(1,)]


def _selection_study(store: Store) -> list[str]:
    """2 methods x 2 tasks x 2 seeds, every run done with evaluations, episodes and traces; a run of another
    study (done too) and one more run queued (no visible attempt)."""
    runs = [
        tiny_run(seed, method=method, task=task, **({"action_penalty": 1e-6} if method == "penalty" else {}))
        for method in ("baseline", "penalty")
        for task in ("walker_walk", "hopper_hop")
        for seed in range(2)
    ]
    store.submit("s", "", runs)
    store.submit("other", "", [tiny_run(9)])
    for n, claim in enumerate(store.claim("a", 60, limit=len(runs) + 1)):
        records = [
            EvalRecord(f, f // 2, (float(n + f), float(n - f), math.nan if (n, f) == (3, 2000) else 1.0))
            for f in (0, 2000, 4000)
        ]
        records += [EpisodeRecord(1000 * (i + 1), 500 * (i + 1), i, float(n * i), 1000) for i in range(4)]
        records += [trace(u, 4000 + 2000 * u, mean_q=float(n * 10 + u)) for u in range(3)]
        store.write_records(claim.attempt_id, records)
        store.finish_attempt(claim.attempt_id, "done")
    store.submit("s", "", [tiny_run(5)])  # queued: no visible attempt
    return [r.run_id for r in runs]


def _subset(frame: Any, column: str, values: Any) -> Any:
    return frame[frame[column].isin(values)].reset_index(drop=True)


def test_selected_loads_equal_the_subset_of_the_whole_frame(store: Store) -> None:
    from pandas.testing import assert_frame_equal

    ids = _selection_study(store)
    chosen = [ids[0], ids[5], ids[6]]
    whole = {
        "evals": store.load_evals("s"),
        "means": store.load_eval_means("s"),
        "episodes": store.load_episodes("s"),
        "traces": store.load_traces("s", metrics=["mean_q", "actor_grad_norm"]),
        "last": store.load_evals("s", last_only=True, up_to_frame=2000),
    }
    assert whole["evals"]["run_id"].nunique() == 8 and len(whole["evals"]) == 8 * 3 * 3
    loads = {
        "evals": lambda **kw: store.load_evals("s", **kw),
        "means": lambda **kw: store.load_eval_means("s", **kw),
        "episodes": lambda **kw: store.load_episodes("s", **kw),
        "traces": lambda **kw: store.load_traces("s", metrics=["mean_q", "actor_grad_norm"], **kw),
        "last": lambda **kw: store.load_evals("s", last_only=True, up_to_frame=2000, **kw),
    }
    for name, load in loads.items():
        frame = whole[name]
        assert_frame_equal(load(run_ids=chosen), _subset(frame, "run_id", chosen))
        assert_frame_equal(load(tasks=["hopper_hop"]), _subset(frame, "task", ["hopper_hop"]))
        assert_frame_equal(load(methods="penalty"), _subset(frame, "method", ["penalty"]))
        both = frame[(frame["task"] == "walker_walk") & (frame["method"] == "penalty")].reset_index(drop=True)
        assert_frame_equal(load(tasks=["walker_walk"], methods=["penalty"]), both)
        assert len(both) and list(load(run_ids=[]).columns) == list(frame.columns) and load(run_ids=[]).empty
    assert whole["means"]["mean_return"].isna().sum() == 1  # the evaluation that held a NaN episode
    early = store.load_traces("s", metrics=["mean_q"], run_ids=chosen, up_to_frame=6000)
    subset = _subset(whole["traces"], "run_id", chosen)
    assert_frame_equal(
        early, subset[subset["frame"] <= 6000].drop(columns="actor_grad_norm").reset_index(drop=True)
    )
    assert early["frame"].tolist() == [4000, 6000] * 3
    lean = store.load_traces("s", metrics=["mean_q"], run_ids=chosen, up_to_frame=6000, steps=False)
    assert_frame_equal(lean, early.drop(columns=["step", "update_index"]))  # the same rows, no step columns
    assert early["run_id"].tolist() == sorted(chosen * 2) and set(early["mean_q"] % 10) == {0.0, 1.0}
    episodes = store.load_episodes("s", up_to_frame=2000, tasks=["walker_walk"])
    assert episodes["frame"].tolist() == [1000, 2000] * 4
    assert store.load_traces("s", run_ids=[tiny_run(9).run_id]).empty  # another study's run is not selected
    assert store.runs_with_records("s") == sorted(ids) and store.runs_with_records("other", "episodes") == [
        tiny_run(9).run_id
    ]
    with pytest.raises(StoreError, match="not a record table"):
        store.runs_with_records("s", "runs")
