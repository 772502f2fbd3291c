"""`varstudy submit` end to end: real Ray, real dm-control, the real agent, real databases.

The `smoke` study (2 methods x 2 seeds, 2,000 states-mode frames each) runs once per module, with
one worker process killed (SIGKILL) mid-run after its resumable checkpoint; the other tests reuse
its rows as the uninterrupted reference. Faults are judged by what the database holds.
"""

# ruff: noqa: F811 - `backend_url` is a fixture imported from scheduler_support, requested by name
from __future__ import annotations

import dataclasses
import json
import os
import re
import signal
import threading
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from agents.settings import RunSettings
from tests.pg import UNREACHABLE, drop_pg_database, pg_database
from tests.scheduler_support import (  # noqa: F401 - fixtures
    SPEC,
    backend_url,
    count,
    expected_counts,
    rows,
    submit_process,
    table_ready,
    tiny_spec,
    varstudy_process,
    wait_for,
)
from varstudy.cli import app
from varstudy.scheduler import Scheduler, SchedulerOptions
from varstudy.spec import Overrides, expand, load_spec
from varstudy.store import Store

RECORD_TABLES = ("episodes", "eval_episodes", "traces")


def visible_records(store: Store, run_id: str) -> dict[str, list[tuple]]:
    """Every stored value of a run's visible records (these tables hold no timings)."""
    out = {}
    for table in RECORD_TABLES:
        columns = ", ".join(f'x."{c}"' for c in _columns(store, table) if c != "attempt_id")
        out[table] = sorted(
            rows(
                store,
                f"SELECT {columns} FROM {table} x JOIN runs r "
                "ON r.visible_attempt_id = x.attempt_id WHERE r.run_id = :r",
                r=run_id,
            )
        )
    return out


def _columns(store: Store, table: str) -> list[str]:
    with store.engine.connect() as connection:
        from sqlalchemy import inspect

        return [c["name"] for c in inspect(connection).get_columns(table)]


def smoke_plan(seeds: int | None = None):  # type: ignore[no-untyped-def]
    return expand(load_spec(SPEC), "smoke", Overrides(seeds=seeds))


@pytest.fixture(scope="module")
def smoke(local_ray, tmp_path_factory):  # type: ignore[no-untyped-def]
    """The smoke study through `varstudy submit`, one worker killed -9 after its first checkpoint."""
    workdir = tmp_path_factory.mktemp("smoke")
    url, artifacts = f"sqlite:///{workdir / 'varstudy.db'}", workdir / "artifacts"
    victim = smoke_plan().runs[0].run_id
    store = Store.open(url)
    killed: list[int] = []
    threading.Thread(
        target=_kill_after_checkpoint, args=(store, artifacts, victim, killed), daemon=True
    ).start()
    result = CliRunner().invoke(app, ["submit", str(SPEC), "--study", "smoke", "--db", url, "--artifacts",
                                      str(artifacts), "--cpus-per-run", "1", "--quiet", "--lease", "10"])
    yield store, result, victim, killed, artifacts
    store.close()


def _kill_after_checkpoint(store: Store, artifacts: Path, run_id: str, killed: list[int]) -> None:
    worker_file = artifacts / run_id / "attempt-1" / "worker.json"
    wait_for(lambda: store.latest_resumable_checkpoint(run_id) is not None, 600, "a resumable checkpoint")
    pid = json.loads(worker_file.read_text())["pid"]
    os.kill(pid, signal.SIGKILL)
    killed.append(pid)


@pytest.mark.xdist_group("smoke-study")  # the smoke fixture, computed by one worker
def test_smoke_study_end_to_end_with_a_killed_worker(smoke) -> None:  # type: ignore[no-untyped-def]
    store, result, victim, killed, _ = smoke
    assert result.exit_code == 0, result.output
    plan = smoke_plan()
    assert rows(store, "SELECT DISTINCT status FROM runs") == [("done",)] and count(store, "runs") == 4
    for run in plan.runs:
        expected = expected_counts(run, plan.settings.trace_every_updates)
        for table, n in expected.items():
            got = count(store, table, "attempt_id = (SELECT visible_attempt_id FROM runs WHERE run_id = :r)",
                        r=run.run_id)
            assert got == n, (run.method, table)
        # resumable checkpoint every 1,000 frames and the final one
        assert {
            (f, bool(r))
            for f, r in rows(
                store,
                "SELECT frame, resumable FROM checkpoints c JOIN runs r "
                "ON r.visible_attempt_id = c.attempt_id WHERE r.run_id = :r",
                r=run.run_id,
            )
        } >= {(1000, True), (2000, False)}
    assert len(store.load_evals("smoke")) == sum(expected_counts(r, 100)["eval_episodes"] for r in plan.runs)
    # the killed worker: attempt 1 lost, attempt 2 resumed from frame 1,000 and completed
    assert killed, "the worker was never killed"
    assert rows(
        store,
        "SELECT number, outcome, resumed_from_frame FROM attempts WHERE run_id = :r ORDER BY number",
        r=victim,
    ) == [(1, "lost", None), (2, "done", 1000)]
    assert count(store, "attempts", "run_id != :r", r=victim) == 3  # the others ran once
    for host, device, versions, code, fps, wall in rows(
            store, "SELECT host, device, library_versions, code_version, frames_per_second, wall_seconds "
                   "FROM attempts WHERE outcome = 'done'"):
        assert host.endswith("@127.0.0.2") and device == "cpu" and code
        assert json.loads(versions)["torch"].startswith("2.13.0") and fps > 0 and wall > 0


def test_diverging_and_raising_runs(local_ray, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """lr=1e30 ends `diverged` (once, not retried); a task that does not exist fails with its traceback."""
    store = Store.open(f"sqlite:///{tmp_path / 'v.db'}")
    diverging, raising = tiny_spec(0, method="diverge", lr=1e30), tiny_spec(0, task="walker_moonwalk")
    store.submit("faults", "", [diverging, raising], max_attempts=2)
    options = SchedulerOptions(artifacts=str(tmp_path), lease_seconds=10, flush_seconds=0.2)
    result = Scheduler(store, options).run("faults")
    assert result.outcomes == {"diverged": 1, "failed": 2}
    status = dict(rows(store, "SELECT run_id, status FROM runs"))
    assert status == {diverging.run_id: "diverged", raising.run_id: "failed"}
    assert count(store, "attempts", "run_id = :r", r=diverging.run_id) == 1
    error = rows(store, "SELECT error FROM runs WHERE run_id = :r", r=raising.run_id)[0][0]
    assert "Traceback" in error and "walker_moonwalk" in error
    assert rows(store, "SELECT error FROM attempts WHERE run_id = :r", r=raising.run_id)[0][0] == error
    store.close()


def test_dependent_runs_read_their_dependency_checkpoints(local_ray, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """pretrain takes the source's encoder at frame 1,000; an evaluate run plays its final policy."""
    from agents.config import RunConfig
    from varstudy.runspec import Dependency, RunSpec

    source = tiny_spec(3)
    pretrain = RunSpec(tiny_spec(3, encoder_init="pretrained").config, "pretrain",
                       depends_on=(Dependency(source.run_id, "frame=1000"),))
    base = source.config
    evaluate = RunSpec(RunConfig(base.agent, base.env, base.budget, base.seeds, kind="evaluate",
                                 random_action_prob=0.5), "random_action", "p=0.5",
                       depends_on=(Dependency(source.run_id, "final"),))
    store = Store.open(f"sqlite:///{tmp_path / 'v.db'}")
    store.submit("deps", "", [source, pretrain, evaluate])
    options = SchedulerOptions(
        artifacts=str(tmp_path), lease_seconds=10, settings=RunSettings(checkpoint_frames=(1000,))
    )
    assert Scheduler(store, options).run("deps").outcomes == {"done": 3}
    order = [r for (r,) in rows(store, "SELECT run_id FROM attempts ORDER BY started_at, id")]
    assert order[0] == source.run_id  # the dependants waited for it
    evals = store.load_evals("deps")
    played = evals[evals["run_id"] == evaluate.run_id]
    assert list(played["random_action_prob"]) == [0.5] and list(played["frame"]) == [2000]
    assert count(store, "episodes", "run_id = :r", r=pretrain.run_id) == 2
    store.close()


def test_ctrl_c_puts_runs_in_flight_back_in_the_queue(local_ray, backend_url, tmp_path) -> None:  # type: ignore[no-untyped-def]
    url = backend_url
    process = submit_process(url, tmp_path / "artifacts", local_ray)
    store = Store.open(url)
    try:
        wait_for(lambda: table_ready(store) and count(store, "attempts") >= 2, 120, "two runs in flight")
        process.send_signal(signal.SIGINT)
        output = process.communicate(timeout=60)[0].decode()
    finally:
        process.kill()
    assert process.returncode == 130, output
    assert rows(store, "SELECT DISTINCT status FROM runs") == [("queued",)]
    assert count(store, "runs", "lease_owner IS NOT NULL") == 0
    assert rows(store, "SELECT DISTINCT outcome FROM attempts") == [("stopped",)]
    assert store.load_episodes("smoke").empty  # no attempt completed, so no records are visible
    store.close()


@pytest.mark.parametrize("moment", ["schema written", "first claim", "runs in flight"])
def test_ctrl_c_at_any_moment_exits_130_without_a_traceback(local_ray, tmp_path, moment) -> None:  # type: ignore[no-untyped-def]
    """The signal lands wherever the scheduler is: before its first claim, between a claim and the Ray
    task submission (where a CI run once saw KeyboardInterrupt turn into a TypeError inside a lazy
    import of Ray's), or while runs train. Every time: exit 130, no traceback, every run queued again."""
    url = f"sqlite:///{tmp_path / 'v.db'}"
    process = submit_process(url, tmp_path / "artifacts", local_ray)
    store = Store.open(url)
    ready = {"schema written": lambda: table_ready(store),
             "first claim": lambda: table_ready(store) and count(store, "attempts") >= 1,
             "runs in flight": lambda: table_ready(store) and count(store, "traces") >= 1}[moment]
    try:
        wait_for(ready, 120, moment)
        process.send_signal(signal.SIGINT)
        output = process.communicate(timeout=60)[0].decode()
    finally:
        process.kill()
    assert process.returncode == 130, output
    assert "Traceback" not in output, output
    # the runs in flight went back to the queue (a run that finished before the signal stays done:
    # a quiet machine trains a smoke run in seconds)
    statuses = dict(rows(store, "SELECT status, count(*) FROM runs GROUP BY status"))
    assert set(statuses) <= {"queued", "done"} and statuses.get("queued", 0) >= 1, statuses
    assert count(store, "runs", "lease_owner IS NOT NULL") == 0
    unfinished = rows(store, "SELECT DISTINCT outcome FROM attempts WHERE outcome <> 'done'")
    assert unfinished in ([], [("stopped",)]), unfinished
    store.close()


def test_resume_records_as_the_submit_asked_whatever_artifacts_it_is_given(local_ray, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """The study's run settings live in the database: a resume from another artifacts root (another
    machine's disk) traces every 7 updates as `--set run.trace_every_updates=7` asked, not every 100."""
    url = f"sqlite:///{tmp_path / 'v.db'}"
    process = submit_process(url, tmp_path / "first", local_ray, "--set", "run.trace_every_updates=7")
    store = Store.open(url)
    try:
        wait_for(lambda: table_ready(store), 120, "the runs queued")
        process.send_signal(signal.SIGINT)
        process.communicate(timeout=60)
    finally:
        process.kill()
    assert store.study_settings("smoke") == dataclasses.replace(smoke_plan().settings, trace_every_updates=7)
    # in this process (its Ray's workers are warm): what is checked is the study's stored settings
    second = str(tmp_path / "second")
    resumed = CliRunner().invoke(app, ["resume", "smoke", "--db", url, "--artifacts", second,
                                       "--address", local_ray, "--cpus-per-run", "1"])
    output = resumed.output
    assert resumed.exit_code == 0, output
    assert "defaults" not in output
    # its output is a pipe, not a terminal: plain progress lines, the last one with every run done
    assert re.search(
        r"^\d\d:\d\d:\d\d runs 0/4 done, 0 in flight, frames 0/8,000, ETA unknown$", output, re.M
    ), output
    assert re.search(r"^\d\d:\d\d:\d\d runs 4/4 done, 0 in flight, frames 8,000/8,000$", output, re.M), output
    for run in smoke_plan().runs:
        traces = count(
            store,
            "traces",
            "attempt_id = (SELECT visible_attempt_id FROM runs WHERE run_id = :r)",
            r=run.run_id,
        )
        assert traces == expected_counts(run, 7)["traces"] != expected_counts(run, 100)["traces"], run.method
    store.close()


def test_detach_leaves_a_scheduler_that_sigterm_stops_cleanly(local_ray, tmp_path) -> None:  # type: ignore[no-untyped-def]
    url, artifacts = f"sqlite:///{tmp_path / 'v.db'}", tmp_path / "artifacts"
    result = CliRunner().invoke(
        app,
        [
            "submit",
            str(SPEC),
            "--study",
            "smoke",
            "--db",
            url,
            "--artifacts",
            str(artifacts),
            "--address",
            local_ray,
            "--cpus-per-run",
            "1",
            "--detach",
        ],
    )
    assert result.exit_code == 0, result.output
    pid = int(result.output.split("(pid ")[1].split(",")[0])
    store = Store.open(url)
    try:
        wait_for(lambda: count(store, "attempts") >= 1, 120, "the detached scheduler's first claim")
        status = CliRunner().invoke(app, ["status", "smoke", "--db", url, "--json"])
        assert sum(r["running"] for r in json.loads(status.output)["rows"]) >= 1
    finally:
        os.kill(pid, signal.SIGTERM)
    _, code = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(code) == 130
    assert rows(store, "SELECT DISTINCT status FROM runs") == [("queued",)]
    assert rows(store, "SELECT DISTINCT outcome FROM attempts") == [("stopped",)]
    # Ray's own log lies beside it (STUDY-ray-*.log)
    (log,) = [path for path in (artifacts / "logs").iterdir() if "-ray-" not in path.name]
    events = [json.loads(line) for line in log.read_text().splitlines() if line.startswith("{")]
    assert events[0]["event"] == "begin" and events[0]["runs"] == 4
    store.close()


@pytest.mark.xdist_group("smoke-study")  # the smoke fixture, computed by one worker
def test_scheduler_killed_then_resumed(local_ray, smoke, backend_url, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """kill -9 of `varstudy submit` mid-study; `status` then says no scheduler holds the study and names
    the expired leases; `varstudy resume` finishes every run once, each run from the latest resumable
    checkpoint it had, with records equal to the uninterrupted smoke study's."""
    reference = smoke[0]
    artifacts = tmp_path / "artifacts"
    process = submit_process(backend_url, artifacts, local_ray, "--seeds", "1", "--lease", "2")
    store = Store.open(backend_url)
    try:
        wait_for(lambda: table_ready(store) and count(store, "episodes") >= 1, 300, "the first episode rows")
        process.kill()  # SIGKILL: no cleanup, leases left to expire
        process.wait(timeout=30)
    finally:
        process.kill()
    left = {r for (r,) in rows(store, "SELECT run_id FROM runs WHERE status = 'running'")}
    assert left
    latest = dict(
        rows(
            store,
            "SELECT a.run_id, MAX(c.frame) FROM checkpoints c JOIN attempts a ON a.id = c.attempt_id "
            "WHERE c.resumable GROUP BY a.run_id",
        )
    )

    def crash_seen() -> dict | None:
        state = json.loads(CliRunner().invoke(app, ["status", "smoke", "--db", backend_url, "--json"]).output)
        return state if len(state["expired_leases"]) == len(left) else None

    wait_for(crash_seen, 30, "the killed scheduler's leases to expire")
    state = crash_seen()
    assert state is not None and state["schedulers"] == [] and state["eta_seconds"] is None
    assert {e["run_id"] for e in state["expired_leases"]} == left
    assert sum(r["running"] for r in state["rows"]) == 0
    result = CliRunner().invoke(app, ["resume", "smoke", "--db", backend_url, "--artifacts", str(artifacts),
                                      "--cpus-per-run", "1", "--quiet", "--lease", "10"])
    assert result.exit_code == 0, result.output
    assert rows(store, "SELECT DISTINCT status, failures, losses FROM runs") == [("done", 0, 0)]
    for (run_id,) in rows(store, "SELECT run_id FROM runs"):
        attempts = rows(
            store,
            "SELECT outcome, resumed_from_frame FROM attempts WHERE run_id = :r ORDER BY number",
            r=run_id,
        )
        outcomes = [o for o, _ in attempts]
        assert outcomes.count("done") == 1 and outcomes[-1] == "done"  # never trained again once done
        if run_id in left:  # taken over from where the killed scheduler's worker last saved it
            assert attempts[-1] == ("done", latest.get(run_id)), (attempts, latest)
        assert visible_records(store, run_id) == visible_records(reference, run_id)
    store.close()


@pytest.mark.xdist_group("smoke-study")  # the smoke fixture, computed by one worker
@pytest.mark.postgres
def test_a_worker_killed_on_postgresql_is_retried_from_its_checkpoint(local_ray, smoke, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """The smoke study's worker kill -9 (its SQLite twin is the module's smoke study) on PostgreSQL:
    attempt 1 lost, attempt 2 resumed from frame 1,000, the others ran once, records equal SQLite's."""
    made = pg_database()
    if made is None:
        pytest.skip(UNREACHABLE)
    url, artifacts, victim = made[0], tmp_path / "artifacts", smoke_plan(seeds=1).runs[0].run_id
    store, killed = Store.open(url), list[int]()
    try:
        threading.Thread(
            target=_kill_after_checkpoint, args=(store, artifacts, victim, killed), daemon=True
        ).start()
        process = submit_process(url, artifacts, local_ray, "--seeds", "1", "--lease", "10")
        try:
            output = process.communicate(timeout=600)[0].decode()
        finally:
            process.kill()
        assert process.returncode == 0 and killed, output
        assert rows(store, "SELECT DISTINCT status FROM runs") == [("done",)]
        assert rows(store, "SELECT number, outcome, resumed_from_frame FROM attempts WHERE run_id = :r "
                           "ORDER BY number", r=victim) == [(1, "lost", None), (2, "done", 1000)]
        assert rows(store, "SELECT outcome FROM attempts WHERE run_id != :r", r=victim) == [("done",)]
        assert rows(store, "SELECT failures, losses FROM runs WHERE run_id = :r", r=victim) == [(0, 1)]
        for (run_id,) in rows(store, "SELECT run_id FROM runs"):
            assert visible_records(store, run_id) == visible_records(smoke[0], run_id)
    finally:
        store.close()
        drop_pg_database(*made)


@pytest.mark.xdist_group("smoke-study")  # the smoke fixture, computed by one worker
@pytest.mark.parametrize("kills", [3, 5])
def test_scheduler_killed_again_and_again_then_resumed(local_ray, smoke, backend_url, tmp_path,  # type: ignore[no-untyped-def]
                                                       kills: int) -> None:
    """kill -9 of the scheduler `kills` times in a row (more than max_attempts = 3), each as soon as it
    has claimed runs (some after a second more), then `resume`: every run done once, 0 lost, 0 duplicated,
    no retry spent, records equal to the uninterrupted smoke study's."""
    reference, artifacts = smoke[0], tmp_path / "artifacts"
    store = Store.open(backend_url)  # the schema, before any scheduler opens the database
    resume = ["resume", "smoke", "--db", backend_url, "--artifacts", str(artifacts), "--address", local_ray,
              "--cpus-per-run", "1", "--quiet"]
    last_attempt = 0
    for kill in range(kills):
        process = (
            submit_process(backend_url, artifacts, local_ray, "--seeds", "1", "--lease", "2")
            if kill == 0
            else varstudy_process(*resume, "--lease", "2")
        )
        try:
            def claimed(after: int = last_attempt) -> bool:
                return count(store, "attempts", "id > :a AND outcome = 'running'", a=after) >= 1

            wait_for(claimed, 120, f"scheduler {kill + 1}'s claims")
            time.sleep(kill % 2)  # every other one a second later, mid-training
            assert process.poll() is None, process.communicate()[0].decode()  # a live scheduler is killed
        finally:
            process.kill()  # SIGKILL: no cleanup, leases left to expire
            process.wait(timeout=30)
        last_attempt = rows(store, "SELECT max(id) FROM attempts")[0][0]
    result = CliRunner().invoke(app, [*resume, "--lease", "10"])
    assert result.exit_code == 0, result.output
    assert rows(store, "SELECT DISTINCT status, failures, losses FROM runs") == [("done", 0, 0)]
    assert count(store, "attempts", "outcome = 'lost'") >= kills  # every kill lost an attempt in flight
    for (run_id,) in rows(store, "SELECT run_id FROM runs"):
        outcomes = [
            o
            for (o,) in rows(
                store, "SELECT outcome FROM attempts WHERE run_id = :r ORDER BY number", r=run_id
            )
        ]
        assert outcomes.count("done") == 1 and outcomes[-1] == "done"  # never trained again once done
        assert set(outcomes[:-1]) <= {"lost"}
        assert visible_records(store, run_id) == visible_records(reference, run_id)
    store.close()
