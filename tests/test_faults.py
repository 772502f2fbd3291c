"""The README's fault matrix, tried as an unkind operator would: real processes, real databases, real disks.

Each fault is judged by what the database holds afterwards (every run done once, records complete,
no retry spent on the scheduler's faults) and by what the scheduler said while it happened. A
scheduler is `varstudy submit` in a process of its own; the test ends every process it starts by
its pid. Locks are held by the test process itself (another process, as far as the scheduler can tell).
"""

# ruff: noqa: F811 - fixtures imported from scheduler_support are requested by name
from __future__ import annotations

import errno
import json
import os
import re
import shutil
import socket
import sqlite3
import subprocess
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from sqlalchemy import create_engine, inspect, text
from typer.testing import CliRunner

from tests.scheduler_support import (  # noqa: F401 - fixtures
    SPEC,
    backend_url,
    count,
    expected_counts,
    free_port,
    rows,
    submit_process,
    wait_for,
)
from varstudy.cli import app
from varstudy.spec import Overrides, expand, load_spec
from varstudy.store import Store

RECORD_TABLES = ("episodes", "eval_episodes", "traces")
WAITING = re.compile(r"^database locked, retrying in \d+s")


def smoke_plan(frames: int | None = None):  # type: ignore[no-untyped-def]
    sets = (f"budget.frames={frames}",) if frames else ()
    return expand(load_spec(SPEC), "smoke", Overrides(sets=sets, seeds=1))


def events(log: Path) -> list[dict]:
    return [json.loads(line) for line in log.read_text().splitlines() if line.startswith("{")]


def answered_during(said: list[dict], start: float, end: float) -> list[dict]:
    """The scheduler's "database available" events from `start` to before `end`."""
    return [e for e in said if e["event"] == "store_available" and start <= e["time"] < end]


def assert_complete(store: Store, plan) -> None:  # type: ignore[no-untyped-def]
    """Every run done by exactly its first attempt, with every record its budget makes."""
    assert rows(store, "SELECT DISTINCT status, attempts, failures, losses FROM runs") == [("done", 1, 0, 0)]
    assert rows(store, "SELECT DISTINCT outcome FROM attempts") == [("done",)]
    for run in plan.runs:
        for table, n in expected_counts(run, plan.settings.trace_every_updates).items():
            assert count(store, table, "attempt_id = (SELECT visible_attempt_id FROM runs WHERE run_id = :r)",
                         r=run.run_id) == n, (run.method, table)


@contextmanager
def scheduler(url: str, artifacts: Path, address: str, log: Path, *extra: str) -> Iterator[subprocess.Popen]:
    """`varstudy submit` (smoke, one seed, JSON lines into `log`), killed by its pid if the test fails."""
    with open(log, "wb") as out:
        process = submit_process(
            url, artifacts, address, "--seeds", "1", "--json", *extra, output=out, quiet=False
        )
    try:
        yield process
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(timeout=30)


def hold_lock(url: str, seconds: float, locked: threading.Event) -> None:
    """Hold the write lock as another process would: SQLite BEGIN EXCLUSIVE, PostgreSQL LOCK TABLE runs."""
    if url.startswith("sqlite"):
        lite = sqlite3.connect(url.removeprefix("sqlite:///"), timeout=60, isolation_level=None)
        lite.execute("BEGIN EXCLUSIVE")
        locked.set()
        time.sleep(seconds)
        lite.execute("COMMIT")
        lite.close()
        return
    engine = create_engine(url)
    with engine.connect() as connection:
        connection.execute(text("LOCK TABLE runs IN ACCESS EXCLUSIVE MODE"))
        locked.set()
        time.sleep(seconds)
        connection.commit()
    engine.dispose()


def _locked_while_training(url: str, address: str, tmp_path: Path, seconds: float) -> None:
    store, log = Store.open(url), tmp_path / "scheduler.log"
    lease = 2  # shorter than the lock: the leases run out while the scheduler cannot renew them
    with scheduler(
        url, tmp_path / "artifacts", address, log, "--lease", str(lease), "--busy-timeout", "0.5"
    ) as process:
        wait_for(lambda: count(store, "episodes") >= 1, 300, "the first episode")
        locked = threading.Event()
        holder = threading.Thread(target=hold_lock, args=(url, seconds, locked))
        holder.start()
        assert locked.wait(60), "the lock was never taken"
        taken = time.time()
        holder.join()
        released = time.time()
        assert process.poll() is None, log.read_text()  # it waited: no exit, no traceback
        assert process.wait(timeout=300) == 0, log.read_text()
    said = events(log)
    waits = [e for e in said if e["event"] == "store_unavailable"]
    assert waits and all(WAITING.match(e["message"]) for e in waits), said
    assert all(taken - 1 <= e["time"] <= released + 1 for e in waits)
    assert len(waits) < seconds  # with backoff, not once per poll
    assert any(e["event"] == "store_available" and e["time"] >= released - 1 for e in said)
    assert "Traceback" not in log.read_text()
    assert_complete(store, smoke_plan())
    store.close()


def test_a_database_locked_for_seconds_while_training(local_ray, backend_url, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """The lock outlasts the busy timeout 14 times and the lease 3.5 times: the scheduler waits, says so,
    keeps its runs and their records, and finishes every run when the lock goes. 7 s, not 15: the
    backoff's tries come ~0, 1, 3, 7, 15, 30 s into the lock, so a 15 s lock was waited on to ~30 s."""
    _locked_while_training(backend_url, local_ray, tmp_path, 7)


@pytest.mark.slow
def test_a_database_locked_for_minutes_while_training(local_ray, backend_url, tmp_path) -> None:  # type: ignore[no-untyped-def]
    _locked_while_training(backend_url, local_ray, tmp_path, 130)


# --- PostgreSQL unreachable ---

@pytest.mark.parametrize(
    "command",
    [["submit", str(SPEC), "--study", "smoke"], ["resume", "smoke"], ["status"]],
    ids=["submit", "resume", "status"],
)
def test_postgresql_unreachable_at_start_is_one_line_and_exit_1(tmp_path, command: list[str]) -> None:  # type: ignore[no-untyped-def]
    url = "postgresql+psycopg://postgres@127.0.0.1:1/test"  # nothing listens on port 1
    result = CliRunner().invoke(app, [*command, "--db", url], env={"COLUMNS": "200"})
    assert result.exit_code == 1, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: cannot connect to PostgreSQL at postgresql+psycopg://")
    assert "Traceback" not in result.output and not (tmp_path / "artifacts").exists()


@pytest.mark.postgres
def test_postgresql_connections_killed_again_and_again_mid_study(local_ray, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """pg_terminate_backend of every connection of the study's database, every second for 12 s, while
    it trains: the scheduler reconnects and carries on; no run lost, every record there."""
    from tests.pg import UNREACHABLE, drop_pg_database, pg_database

    made = pg_database()
    if made is None:
        pytest.skip(UNREACHABLE)
    url, admin = made
    store, log, name = Store.open(url), tmp_path / "scheduler.log", url.rsplit("/", 1)[1]
    try:
        with scheduler(url, tmp_path / "artifacts", local_ray, log, "--lease", "5") as process:
            wait_for(lambda: count(store, "episodes") >= 1, 300, "the first episode")
            rounds_that_killed = 0
            for _ in range(12):
                with admin.connect() as connection:  # type: ignore[attr-defined]
                    ended = connection.execute(text(
                        "SELECT pg_terminate_backend(pid) FROM pg_stat_activity WHERE datname = :d "
                        "AND pid <> pg_backend_pid()"), {"d": name}).all()
                rounds_that_killed += bool(ended)
                time.sleep(1)
            assert process.wait(timeout=300) == 0, log.read_text()
        # the scheduler's connections really went, again and again (a round finds none while it backs
        # off before reconnecting, more of them on a loaded machine)
        assert rounds_that_killed >= 4, rounds_that_killed
        assert "Traceback" not in log.read_text()
        assert_complete(store, smoke_plan())
    finally:
        store.close()
        drop_pg_database(url, admin)


class Relay:
    """A TCP relay to PostgreSQL that the test takes down: while down nothing listens on its port (a
    connect is refused) and every relayed connection is cut, as when the server's host drops off the
    network; the server itself, which others share, is left alone."""

    def __init__(self, target: tuple[str, int] = ("127.0.0.1", 5432)) -> None:
        self.port, self.target = free_port(), target
        self._sockets: list[socket.socket] = []
        self._lock = threading.Lock()

    def up(self) -> None:
        listener = socket.socket()
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind(("127.0.0.1", self.port))
        listener.listen(64)
        self._keep(listener)
        threading.Thread(target=self._accept, args=(listener,), daemon=True).start()

    def down(self) -> None:
        with self._lock:
            gone, self._sockets = self._sockets, []
        for sock in gone:
            _close(sock)

    def _keep(self, *sockets: socket.socket) -> None:
        with self._lock:
            self._sockets.extend(sockets)

    def _accept(self, listener: socket.socket) -> None:
        while True:
            try:
                client, _ = listener.accept()
                server = socket.create_connection(self.target)
            except OSError:
                return
            self._keep(client, server)
            for source, sink in ((client, server), (server, client)):
                threading.Thread(target=_pump, args=(source, sink), daemon=True).start()


def _pump(source: socket.socket, sink: socket.socket) -> None:
    try:
        while data := source.recv(65536):
            sink.sendall(data)
    except OSError:
        pass
    _close(source)
    _close(sink)


def _close(sock: socket.socket) -> None:
    try:
        sock.shutdown(socket.SHUT_RDWR)  # wakes a thread blocked in accept() or recv() on it
    except OSError:
        pass
    sock.close()


@pytest.mark.postgres
def test_postgresql_unreachable_mid_study(local_ray, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """The scheduler reaches PostgreSQL through a relay that goes down for 12 s (over twice the lease)
    while it trains: every call is refused, connections and reconnects alike; the scheduler waits with
    backoff, says so, keeps its runs, and finishes each by its first attempt once the server is back."""
    from tests.pg import UNREACHABLE, drop_pg_database, pg_database

    made = pg_database()
    if made is None:
        pytest.skip(UNREACHABLE)
    url, admin = made
    relay = Relay()
    relay.up()
    store, log = Store.open(url), tmp_path / "scheduler.log"
    try:
        with scheduler(url.replace(":5432/", f":{relay.port}/"), tmp_path / "artifacts", local_ray, log,
                       "--lease", "5") as process:
            wait_for(lambda: count(store, "episodes") >= 1, 300, "the first episode")
            relay.down()
            time.sleep(12)
            assert process.poll() is None, log.read_text()  # it waited: no exit, no traceback
            relay.up()
            back = time.time()
            assert process.wait(timeout=300) == 0, log.read_text()
        said = events(log)
        waits = [e for e in said if e["event"] == "store_unavailable"]
        assert waits and all(e["message"].startswith("database unavailable, retrying in ") for e in waits), (
            said
        )
        assert any("Connection refused" in e["error"] for e in waits), said  # unreachable, not only dropped
        # nothing answered while the relay was down: a loop round that wrote nothing once counted as an
        # answer, ended the wait and restarted the backoff at 1 s, again and again (7 waits, 2026-12-22)
        assert not answered_during(said, waits[0]["time"], back - 1), said
        assert len(waits) <= 6  # backoff 1, 2, 4, 8 s ... over 12 s, not once per poll
        assert any(e["event"] == "store_available" and e["time"] >= back - 1 for e in said)
        assert "Traceback" not in log.read_text()
        assert_complete(store, smoke_plan())
    finally:
        relay.down()
        store.close()
        drop_pg_database(url, admin)


# --- the artifacts folder ---

def _fill(folder: Path) -> None:
    """Write zeros until the file system says ENOSPC. Unbuffered: a buffered file keeps the tail of the
    last, partial write and raises ENOSPC again when it is closed (what made this test fail before)."""
    block, fd = b"\0" * 65536, os.open(folder / "filler", os.O_WRONLY | os.O_CREAT, 0o600)
    try:
        while True:
            os.write(fd, block)
    except OSError as error:
        if error.errno != errno.ENOSPC:
            raise
    finally:
        os.close(fd)
    assert shutil.disk_usage(folder).free < len(block), "the folder was not filled"


@pytest.mark.parametrize("fault", ["full", "read-only"])
def test_an_artifacts_folder_full_or_read_only_mid_study(
    local_ray, backend_url, tmp_path, fault: str
) -> None:  # type: ignore[no-untyped-def]
    """A small tmpfs fills up (or is remounted read-only) after the first checkpoints: each attempt in flight
    ends `lost` with a one-line cause, the scheduler claims no more and exits 1; once space is freed
    `resume` finishes every run from its checkpoint, no retry of the run's own spent."""
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    artifacts = tmp_path / "artifacts"
    artifacts.mkdir()
    # room for every checkpoint of the study (two smoke runs hold under 1 MB at any time: a resumable
    # checkpoint with its 2,000-transition replay buffer is ~0.4 MB): the folder fills when the test
    # fills it, not by itself at a moment a loaded machine decides
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64m", "tmpfs", str(artifacts)], check=True)
    try:
        store, log = Store.open(backend_url), tmp_path / "scheduler.log"
        with scheduler(
            backend_url, artifacts, local_ray, log, "--lease", "5", "--set", "budget.frames=4000"
        ) as process:
            wait_for(lambda: count(store, "(SELECT DISTINCT attempt_id FROM checkpoints) AS c") >= 2, 300,
                     "both runs' first checkpoints")
            if fault == "full":
                _fill(artifacts)
            else:
                subprocess.run(["mount", "-o", "remount,ro", str(artifacts)], check=True)
            assert process.wait(timeout=300) == 1, log.read_text()
        # what resume must start from: each run's last resumable checkpoint stored before the fault
        # (frame 1000 on a quiet machine; later ones when the first checkpoints were seen late)
        latest = dict(
            rows(store, "SELECT run_id, MAX(frame) FROM checkpoints WHERE resumable GROUP BY run_id")
        )
        output = log.read_text()
        assert "stopped claiming: artifacts folder refused a write" in output and "Traceback" not in output
        reason = "No space left on device" if fault == "full" else "Read-only file system"
        for outcome, error in rows(store, "SELECT outcome, error FROM attempts"):
            first = error.splitlines()[0]
            assert outcome == "lost" and first.startswith(
                "artifacts folder refused a write: cannot write "
            ), error
            assert reason in first and str(artifacts) in first
        assert rows(store, "SELECT DISTINCT status, failures, losses FROM runs") == [("queued", 0, 1)]
        if fault == "full":
            (artifacts / "filler").unlink()
        else:
            subprocess.run(["mount", "-o", "remount,rw", str(artifacts)], check=True)
        result = CliRunner().invoke(
            app,
            [
                "resume",
                "smoke",
                "--db",
                backend_url,
                "--artifacts",
                str(artifacts),
                "--cpus-per-run",
                "1",
                "--quiet",
                "--lease",
                "10",
            ],
        )
        assert result.exit_code == 0, result.output
        plan = smoke_plan(frames=4000)
        assert rows(store, "SELECT DISTINCT status, attempts FROM runs") == [("done", 2)]
        assert rows(
            store, "SELECT run_id, number, outcome, resumed_from_frame FROM attempts ORDER BY run_id, number"
        ) == [
            row
            for run_id in sorted(latest)
            for row in ((run_id, 1, "lost", None), (run_id, 2, "done", latest[run_id]))
        ]
        assert len(latest) == 2 and all(frame >= 1000 for frame in latest.values()), latest
        for run in plan.runs:
            for table, n in expected_counts(run, plan.settings.trace_every_updates).items():
                assert (
                    count(
                        store,
                        table,
                        "attempt_id = (SELECT visible_attempt_id FROM runs WHERE run_id = :r)",
                        r=run.run_id,
                    )
                    == n
                ), (run.method, table)
        store.close()
    finally:
        subprocess.run(["umount", "-l", str(artifacts)], check=False)


def test_an_artifacts_folder_not_writable_at_start_is_one_line_and_exit_1(backend_url, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """`chattr +i` (refused even to root): one line, exit 1, nothing in the folder and nothing queued."""
    if os.geteuid() != 0:
        pytest.skip("chattr needs root")
    artifacts = tmp_path / "artifacts"
    artifacts.mkdir()
    subprocess.run(["chattr", "+i", str(artifacts)], check=True)
    try:
        result = CliRunner().invoke(
            app,
            ["submit", str(SPEC), "--study", "smoke", "--db", backend_url, "--artifacts", str(artifacts)],
            env={"COLUMNS": "300"},
        )
    finally:
        subprocess.run(["chattr", "-i", str(artifacts)], check=True)
    assert result.exit_code == 1, result.output
    assert result.output.startswith(
        f"error: artifacts folder {artifacts} refused a write: Operation not permitted"
    )
    assert len(result.output.strip().splitlines()) == 1
    assert "Traceback" not in result.output and not list(artifacts.iterdir())
    if backend_url.startswith("sqlite") and not (tmp_path / "v.db").exists():
        return  # refused before the database was opened
    engine = create_engine(backend_url)
    with engine.connect() as connection:
        tables = inspect(connection).get_table_names()
        assert "runs" not in tables or connection.execute(text("SELECT count(*) FROM runs")).scalar() == 0
    engine.dispose()


# --- status after a crash ---

def test_status_after_a_crash_says_no_scheduler_holds_the_study(backend_url) -> None:  # type: ignore[no-untyped-def]
    """Two runs left running by a killed scheduler: status names no holder and the expired leases, gives
    no ETA, and counts frames trained once (a resumed attempt's carried-over frames are not trained)."""
    from agents.records import EpisodeRecord

    store, plan = Store.open(backend_url), smoke_plan()
    store.submit("smoke", plan.spec_text, plan.runs)
    first, other = store.claim("killed", 60, limit=2)
    store.write_records(first.attempt_id, [EpisodeRecord(1000, 500, 0, 1.0, 1000)])
    store.add_checkpoint(first.attempt_id, 1000, "/ckpt/1000.pt", resumable=True)
    store.finish_attempt(first.attempt_id, "lost", error="WorkerCrashedError")
    [resumed] = store.claim("killed", 60)
    store.carry_over(first.attempt_id, resumed.attempt_id, 1000)
    store.write_records(resumed.attempt_id, [EpisodeRecord(2000, 1000, 1, 1.0, 1000)])
    store.write_records(other.attempt_id, [EpisodeRecord(1000, 500, 0, 1.0, 1000)])
    # the scheduler died 30 s ago; attempts ran [-100, -90], [-90, -30]
    with store.engine.begin() as connection:
        now = connection.execute(text("SELECT max(started_at) FROM attempts")).scalar_one()
        connection.execute(text("UPDATE runs SET lease_expires_at = :t"), {"t": now - 30})
        connection.execute(text("UPDATE attempts SET started_at = :s, ended_at = :e WHERE id = :i"),
                           {"s": now - 100, "e": now - 90, "i": first.attempt_id})
        connection.execute(
            text("UPDATE attempts SET started_at = :s WHERE id = :i"),
            {"s": now - 90, "i": resumed.attempt_id},
        )
        connection.execute(
            text("UPDATE attempts SET started_at = :s WHERE id = :i"), {"s": now - 100, "i": other.attempt_id}
        )
    result = CliRunner().invoke(app, ["status", "smoke", "--db", backend_url, "--json"])
    state = json.loads(result.output)
    assert state["schedulers"] == [] and state["eta_seconds"] is None
    assert sorted((e["run_id"], e["attempt"]) for e in state["expired_leases"]) == sorted(
        [(first.run_id, 2), (other.run_id, 1)])
    assert (state["frames_done"], state["frames_left"], state["frames_trained"]) == (3000, 1000, 3000)
    assert state["frames_per_second"] == pytest.approx(3000 / 70, rel=1e-3)  # 3,000 frames in [-100, -30]
    assert (
        sum(r["running"] for r in state["rows"]) == 0 and sum(r["lease expired"] for r in state["rows"]) == 2
    )
    text_output = (
        CliRunner().invoke(app, ["status", "smoke", "--db", backend_url], env={"COLUMNS": "200"}).output
    )
    assert (
        "no scheduler holds this study (2 runs unfinished); finish it with: varstudy resume smoke"
        in text_output
    )
    expired = re.search(rf"lease expired (\d+)m(\d\d)s ago: {other.run_id} \(combined, walker_walk, seed 0, "
                        r"attempt 1, scheduler killed\)", text_output)
    assert expired and "ETA none" in text_output, text_output
    # 30 s before the first status call, plus however long a loaded machine took to reach this one
    assert 30 <= 60 * int(expired[1]) + int(expired[2]) < 300, expired[0]
    store.heartbeat("killed", 60)  # it was alive after all: it holds the study again, and an ETA comes back
    state = json.loads(CliRunner().invoke(app, ["status", "smoke", "--db", backend_url, "--json"]).output)
    assert state["schedulers"] == ["killed"] and state["expired_leases"] == []
    assert state["eta_seconds"] == pytest.approx(1000 / (3000 / 100), rel=0.1)
    store.close()
