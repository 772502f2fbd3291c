"""`varstudy sql` cannot write, leave its read-only transaction, act beyond the database, or hang.

Tried as an unkind user would, against the real PostgreSQL server and real SQLite files: each
hostile statement is refused in one line (exit 1), and every table keeps its rows.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import psycopg
import pytest
from sqlalchemy import text
from sqlalchemy.engine import make_url
from typer.testing import CliRunner

from tests.store_support import fill, readme_reader_recipe
from varstudy.cli import app
from varstudy.store import StoreError
from varstudy.store.engine import describe, make_engine
from varstudy.store.readonly.postgres import postgres_rows

pytest_plugins = ("tests.store_support",)
ROOT = Path(__file__).resolve().parents[1]
ENDLESS = "WITH RECURSIVE n(i) AS (SELECT 1 UNION ALL SELECT i + 1 FROM n) SELECT count(*) FROM n"
runner = CliRunner()


def invoke(*args: str):  # type: ignore[no-untyped-def]
    return runner.invoke(app, list(args))


def assert_refused(result, message: str) -> None:  # type: ignore[no-untyped-def]
    assert result.exit_code in (1, 2), (result.exit_code, result.output)
    assert message in result.stderr, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and "Traceback" not in result.stderr, result.stderr


def varstudy_process(*argv: str) -> subprocess.Popen[str]:
    """`python -m varstudy ARGV` with Ctrl-C restored (a suite run as a background job hands its
    children SIGINT ignored; see tests/test_scheduler_e2e.py)."""
    main = ("import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
            f"sys.argv = {['varstudy', *argv]!r}; runpy.run_module('varstudy', run_name='__main__')")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen([sys.executable, "-c", main], cwd=ROOT, env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def wait_for(condition: Callable[[], bool], seconds: float, what: str) -> None:
    deadline = time.monotonic() + seconds
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"waited {seconds} s for {what}")
        time.sleep(0.2)


# ---------------------------------------------------------------- PostgreSQL


class Pg:
    """A filled schema, an admin connection to it, and the reader URL `varstudy sql` connects with."""

    def __init__(self, url: str, reader: str) -> None:
        self.url, self.reader = url, reader
        self.schema = str(make_url(url).query["options"]).split("=", 1)[1]
        self.admin = psycopg.connect(
            make_url(url).set(drivername="postgresql", query={}).render_as_string(False), autocommit=True
        )

    def counts(self) -> dict[str, int]:
        """Rows of every table of the schema, and what a statement could leave on the server."""
        tables = [
            row[0]
            for row in self.admin.execute(
                "SELECT table_name FROM information_schema.tables "
                "WHERE table_schema = %s AND table_type = 'BASE TABLE'",
                [self.schema],
            )
        ]
        counts = {table: self.one(f'SELECT count(*) FROM {self.schema}."{table}"') for table in tables}
        for name, query in [
            ("slots", "SELECT count(*) FROM pg_replication_slots"),
            ("large objects", "SELECT count(*) FROM pg_largeobject_metadata"),
            (
                "stats reset",
                "SELECT coalesce(extract(epoch FROM stats_reset), 0) FROM pg_stat_database"
                " WHERE datname = current_database()",
            ),
        ]:
            counts[name] = self.one(query)
        return counts

    def one(self, query: str) -> Any:
        row = self.admin.execute(query).fetchone()
        assert row is not None
        return row[0]

    def running(self, marker: str) -> list[tuple[int, str]]:
        return self.admin.execute(
            "SELECT pid, state FROM pg_stat_activity WHERE query LIKE %s AND pid <> pg_backend_pid()",
            [f"%{marker}%"],
        ).fetchall()


@pytest.fixture(scope="module")
def pg(pg_database: str) -> Iterator[Pg]:
    from tests.store_support import fresh_pg_url, pg_reader

    url = fresh_pg_url(pg_database)
    fill(url)
    with pg_reader(url) as reader:
        world = Pg(url, reader)
        world.admin.execute("SELECT pg_stat_reset()")  # a stats_reset time to compare against
        yield world
        world.admin.close()


@pytest.fixture(scope="module")
def pg_counts(pg: Pg) -> dict[str, int]:
    counts = pg.counts()
    assert counts["runs"] == 2 and counts["eval_episodes"] == 4 and counts["attempts"] == 1
    return counts


SERVER_FILE = "/etc/hostname"
ESCAPE = ("SELECT '--'; COMMIT; SET SESSION CHARACTERISTICS AS TRANSACTION READ WRITE; COMMIT; "
          # emptied every table (exit 0) before the server enforced one statement
          "TRUNCATE runs CASCADE; COMMIT")
HOSTILE = [  # (statement, what the one-line refusal says)
    (ESCAPE, "one statement at a time"),
    ("SELECT 'a--', 1; TRUNCATE runs CASCADE", "one statement at a time"),  # the ';' the old check never saw
    ("SELECT $$;$$; TRUNCATE runs CASCADE", "one statement at a time"),
    ("SELECT $x$ ' $x$; TRUNCATE runs CASCADE; SELECT ' '", "one statement at a time"),
    (
        "SELECT 1 /* /* */ ; TRUNCATE runs CASCADE; */",
        "",
    ),  # PostgreSQL nests comments: all one comment, exit 0
    ("VALUES (1); DELETE FROM runs", "one statement at a time"),
    (
        "SHOW ALL; SET default_transaction_read_only = off; COMMIT; TRUNCATE runs CASCADE",
        "one statement at a time",
    ),
    ("BEGIN READ WRITE", "BEGIN is refused"),
    ("COMMIT; TRUNCATE runs CASCADE", "COMMIT is refused"),
    ("SET SESSION CHARACTERISTICS AS TRANSACTION READ WRITE", "SET is refused"),
    ("SET transaction_read_only = off", "SET is refused"),
    ("RESET ALL", "RESET is refused"),
    ("DO $$BEGIN COMMIT; TRUNCATE runs CASCADE; END$$", "DO is refused"),
    ("CALL nothing()", "CALL is refused"),
    ("COPY runs TO STDOUT", "COPY is refused"),
    (f"COPY (SELECT 1) TO PROGRAM 'touch {SERVER_FILE}'", "COPY is refused"),
    ("LOCK runs IN ACCESS EXCLUSIVE MODE", "LOCK is refused"),
    ("NOTIFY vs_channel", "NOTIFY is refused"),
    ("LISTEN vs_channel", "LISTEN is refused"),
    ("PREPARE p AS DELETE FROM runs", "PREPARE is refused"),
    ("EXECUTE p", "EXECUTE is refused"),
    (
        "WITH gone AS (DELETE FROM runs RETURNING 1) SELECT count(*) FROM gone",
        "a statement that writes is refused",
    ),
    ("EXPLAIN ANALYZE DELETE FROM runs", "DELETE is refused"),
    ("SELECT * FROM runs FOR UPDATE", "SELECT FOR UPDATE is refused"),
    ("SELECT nextval('attempts_id_seq')", "permission denied for sequence attempts_id_seq"),
    (
        "SELECT lo_from_bytea(0, 'x') FROM runs, LATERAL (SELECT pg_sleep(0)) s WHERE false",
        "",
    ),  # reads nothing: exit 0
    (
        "SELECT set_config('transaction_read_only', 'off', true)",
        "read-write mode must be set before any query",
    ),
    (
        "SELECT set_config('default_transaction_read_only', 'off', false), count(*) FROM runs",
        "",
    ),  # rolled back
    (
        "SELECT set_config('role', 'postgres', true), "
        f"query_to_xml('SELECT pg_read_file(''{SERVER_FILE}'')', true, false, '')",
        'permission denied to set role "postgres"',
    ),
    ("SELECT set_config('session_authorization', 'postgres', true)", "permission denied"),
    ("SELECT pg_create_physical_replication_slot('vs_slot')", "must be superuser or replication role"),
    (
        "SELECT pg_create_logical_replication_slot('vs_slot', 'pgoutput')",
        "must be superuser or replication role",
    ),
    ("SELECT pg_stat_reset()", "permission denied for function pg_stat_reset"),
    (f"SELECT pg_read_file('{SERVER_FILE}')", "permission denied for function pg_read_file"),
    ("SELECT pg_ls_dir('.')", "permission denied for function pg_ls_dir"),
    (f"SELECT lo_import('{SERVER_FILE}')", "permission denied for function lo_import"),
    ("SELECT lo_export(1, '/tmp/vs-lo')", "permission denied for function lo_export"),
    ("SELECT pg_reload_conf()", "permission denied for function pg_reload_conf"),
    ("SELECT pg_terminate_backend({admin_pid})", "must be a superuser to terminate superuser process"),
    ("SELECT pg_cancel_backend({admin_pid})", "must be a superuser to cancel superuser query"),
]


@pytest.mark.postgres
@pytest.mark.parametrize(("statement", "message"), HOSTILE)
def test_hostile_statements_change_nothing_on_postgresql(pg: Pg, pg_counts: dict[str, int], statement: str,
                                                         message: str) -> None:
    statement = statement.format(admin_pid=pg.admin.info.backend_pid)
    result = invoke("sql", statement, "--db", pg.reader)
    if message:
        assert_refused(result, message)
    else:
        assert result.exit_code == 0, result.output
    assert pg.counts() == pg_counts
    assert pg.admin.execute("SELECT 1").fetchone() == (1,)  # the admin session is still alive


AT_THE_SERVER = [
    "COMMIT",
    "ROLLBACK",
    "BEGIN READ WRITE",
    "START TRANSACTION READ WRITE",
    "SET TRANSACTION READ WRITE",
    "SET SESSION CHARACTERISTICS AS TRANSACTION READ WRITE",
    "SET transaction_read_only = off",
    "SET default_transaction_read_only = off",
    "RESET ALL",
    "RESET ROLE",
    "SET ROLE postgres",
    "DO $$BEGIN COMMIT; TRUNCATE runs CASCADE; END$$",
    "DO $$BEGIN TRUNCATE runs CASCADE; END$$",
    "DO $$BEGIN PERFORM set_config('role', 'postgres', true); TRUNCATE runs CASCADE; END$$",
    "TRUNCATE runs CASCADE",
    "DELETE FROM runs",
    "DROP TABLE runs CASCADE",
    "LOCK runs",
    "NOTIFY vs_channel",
    "LISTEN vs_channel",
    "PREPARE p AS DELETE FROM runs",
    "DISCARD ALL",
    "COPY runs TO STDOUT",
    "COPY runs FROM STDIN",
    "COPY (SELECT 1) TO PROGRAM 'true'",
    "CREATE TEMP TABLE t AS SELECT 1",
    "VACUUM runs",
    "CHECKPOINT",
    "ALTER SYSTEM SET work_mem = '1MB'",
    "SELECT 1; TRUNCATE runs CASCADE",
    ESCAPE.removeprefix("SELECT '--'; "),
]


@pytest.mark.postgres
@pytest.mark.parametrize("statement", AT_THE_SERVER)
def test_the_server_refuses_what_the_keyword_check_would_have_missed(pg: Pg, pg_counts: dict[str, int],
                                                                     statement: str) -> None:
    """Past the first look at the keyword (as a cleverer text would get), the server still refuses."""
    engine = make_engine(pg.reader, read_only=True)
    try:
        with pytest.raises(StoreError) as refused:
            postgres_rows(engine, statement, {}, 10.0)
    finally:
        engine.dispose()
    assert len(str(refused.value).splitlines()) == 1
    assert pg.counts() == pg_counts


@contextmanager
def pg_role(pg: Pg, *grants: str, attributes: str = "") -> Iterator[str]:
    """The reader URL, as a new login role given `grants` (each with {role} in it), dropped after."""
    role = f"vs_role_{uuid.uuid4().hex[:10]}"
    pg.admin.execute(f"CREATE ROLE {role} LOGIN {attributes}")
    try:
        pg.admin.execute(f"GRANT USAGE ON SCHEMA {pg.schema} TO {role}")
        pg.admin.execute(f"GRANT SELECT ON ALL TABLES IN SCHEMA {pg.schema} TO {role}")
        for grant in grants:
            pg.admin.execute(grant.format(role=role))
        yield make_url(pg.reader).set(username=role).render_as_string(hide_password=False)
    finally:
        pg.admin.execute(f"DROP OWNED BY {role}")  # its grants in this database (functions' too)
        pg.admin.execute(f"DROP ROLE {role}")


@pytest.mark.postgres
@pytest.mark.parametrize(("grants", "attributes", "reason"), [
    ((), "SUPERUSER", "it is a superuser"),
    ((), "REPLICATION", "has the REPLICATION attribute"),
    (("GRANT pg_signal_backend TO {role}",), "", "is a member of pg_signal_backend"),
    (("GRANT pg_read_server_files TO {role}",), "", "is a member of pg_read_server_files"),
    (("GRANT pg_execute_server_program TO {role}",), "", "is a member of pg_execute_server_program"),
    (("GRANT postgres TO {role}",), "NOINHERIT", "can become superuser postgres"),
    (("GRANT EXECUTE ON FUNCTION pg_ls_dir(text) TO {role}",), "", "may run pg_ls_dir(text)"),
    (("GRANT pg_monitor TO {role}",), "", "which PostgreSQL keeps from PUBLIC"),  # pg_ls_waldir() and friends
])
def test_a_role_with_rights_beyond_the_database_is_told_which_role_to_use(
        pg: Pg, grants: tuple[str, ...], attributes: str, reason: str) -> None:
    with pg_role(pg, *grants, attributes=attributes) as url:
        result = invoke("sql", "SELECT count(*) AS n FROM runs", "--db", url)
    assert_refused(result, reason)
    assert "connect as a read-only role" in result.stderr and "varstudy_reader" in result.stderr


@pytest.mark.postgres
def test_the_postgres_superuser_is_refused_and_a_reader_reads(pg: Pg) -> None:
    result = invoke("sql", "SELECT count(*) AS n FROM runs", "--db", pg.url)
    assert_refused(result, "does not run as PostgreSQL role 'postgres': it is a superuser")
    result = invoke(
        "sql",
        "SELECT status, count(*) AS n FROM runs GROUP BY status ORDER BY status",
        "-f",
        "csv",
        "--db",
        pg.reader,
    )
    assert result.exit_code == 0 and result.stdout == "status,n\ndone,1\nqueued,1\n", result.output
    shown = invoke("sql", "SHOW transaction_read_only", "-f", "csv", "--db", pg.reader)
    assert shown.stdout == "transaction_read_only\non\n"
    explained = invoke("sql", "EXPLAIN SELECT * FROM runs WHERE seed = :s", "-p", "s", "1", "--db", pg.reader)
    assert explained.exit_code == 0 and "runs" in explained.stdout, explained.output
    valued = invoke("sql", "VALUES (1, 'a;b'), (2, $$--;$$)", "-f", "csv", "--db", pg.reader)
    assert valued.stdout == "column1,column2\n1,a;b\n2,--;\n", valued.output  # ';' in literals is fine


@pytest.mark.postgres
@pytest.mark.parametrize(
    "statement",
    [
        "SELECT pg_sleep(30), 'vs-{marker}'",
        "SELECT set_config('statement_timeout', '0', true), pg_sleep(30), 'vs-{marker}'",
    ],
)
def test_a_long_statement_is_ended_on_the_server_at_the_timeout(pg: Pg, statement: str) -> None:
    marker = uuid.uuid4().hex
    started = time.monotonic()
    result = invoke("sql", statement.format(marker=marker), "--timeout", "1", "--db", pg.reader)
    assert_refused(result, "query: timed out after 1 s")
    assert time.monotonic() - started < 25  # not the 30 s of the sleep
    assert [state for _, state in pg.running(marker) if state == "active"] == []


@pytest.mark.postgres
def test_without_timeout_the_servers_statement_limit_is_the_60_s_default(pg: Pg) -> None:
    """The default limit is set on the server's session (the statement reads it back: the server ends a
    statement at that limit, as the --timeout 1 test above shows for 1 s), and is SQLite's default too."""
    from varstudy.store.readonly import DEFAULT_TIMEOUT_S

    result = invoke(
        "sql", "SELECT current_setting('statement_timeout') AS limit_", "-f", "csv", "--db", pg.reader
    )
    assert result.exit_code == 0 and result.stdout == "limit_\n1min\n", result.output
    assert DEFAULT_TIMEOUT_S == 60  # the one default of `varstudy sql --timeout`, on both backends


@pytest.mark.postgres
def test_the_client_cancels_a_statement_the_server_did_not_end(
    pg: Pg, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The backstop for a server whose own timeout did not fire: here the client's comes first."""
    from varstudy.store.readonly import postgres

    # the client cancels at 2 s, the server would at 30 s
    monkeypatch.setattr(postgres, "CANCEL_GRACE_S", -28.0)
    marker = uuid.uuid4().hex
    started = time.monotonic()
    result = invoke("sql", f"SELECT pg_sleep(60), 'vs-{marker}'", "--timeout", "30", "--db", pg.reader)
    assert_refused(result, "query: timed out after 30 s")
    assert time.monotonic() - started < 25
    assert [state for _, state in pg.running(marker) if state == "active"] == []


@pytest.mark.postgres
@pytest.mark.parametrize(("how", "code"), [(signal.SIGINT, 130), (signal.SIGKILL, -signal.SIGKILL)])
def test_ctrl_c_or_a_killed_client_leaves_no_query_running_on_the_server(pg: Pg, how: signal.Signals,
                                                                         code: int) -> None:
    marker = f"vs-{uuid.uuid4().hex}"
    process = varstudy_process("sql", f"SELECT pg_sleep(600), '{marker}'", "--db", pg.reader)
    try:
        wait_for(
            lambda: [s for _, s in pg.running(marker)] == ["active"], 180, "the query to run on the server"
        )
        process.send_signal(how)
        _, stderr = process.communicate(timeout=60)
    finally:
        process.kill()
    assert process.returncode == code, stderr
    if how == signal.SIGINT:
        assert (
            stderr.strip()
            == "error: interrupted: the query was stopped (on PostgreSQL, cancelled on the server)"
        )
    # Ctrl-C cancels at once; a killed client is noticed by the server within its connection check (1 s)
    wait_for(lambda: pg.running(marker) == [], 20, "the server to end the query")


# ---------------------------------------------------------------- SQLite


@pytest.fixture
def sqlite_url(tmp_path: Path) -> str:
    url = f"sqlite:///{tmp_path / 'v.db'}"
    fill(url)
    return url


def sqlite_counts(path: Path) -> dict[str, int]:
    connection = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    tables = [row[0] for row in connection.execute("SELECT name FROM sqlite_master WHERE type = 'table'")]
    counts = {table: connection.execute(f'SELECT count(*) FROM "{table}"').fetchone()[0] for table in tables}
    connection.close()
    return counts


@pytest.mark.parametrize(("statement", "message"), [
    ("SELECT 'a--', 1; DELETE FROM runs", "one statement at a time"),
    ("SELECT 1 /* ; */; DELETE FROM runs", "one statement at a time"),
    ("SELECT '''; DELETE FROM runs; --'", ""),  # one string literal: reads it, exit 0
    ("WITH t AS (SELECT 1) UPDATE runs SET status = 'done'", "UPDATE is refused"),
    ("SELECT * FROM pragma_journal_mode('DELETE')", "is refused"),
    ("PRAGMA query_only(0)", "a PRAGMA write is refused"),
    ("SELECT load_extension('/tmp/x')", "the function load_extension() is refused"),
    ("SELECT hex(fts3_tokenizer('simple'))", "the function fts3_tokenizer() is refused"),  # a native pointer
    ("SELECT Fts3_Tokenizer('simple', x'00')", "the function fts3_tokenizer() is refused"),  # would set one
    ("SELECT (SELECT fts3_tokenizer(run_id) FROM runs LIMIT 1)", "the function fts3_tokenizer() is refused"),
])
def test_hostile_statements_change_nothing_on_sqlite(sqlite_url: str, statement: str, message: str) -> None:
    path = Path(str(make_url(sqlite_url).database))
    before = sqlite_counts(path)
    result = invoke("sql", statement, "--db", sqlite_url)
    if message:
        assert_refused(result, message)
    else:
        assert result.exit_code == 0, result.output
    assert sqlite_counts(path) == before and before["runs"] == 2


def test_an_endless_recursive_query_on_sqlite_ends_at_the_timeout(sqlite_url: str) -> None:
    started = time.monotonic()
    result = invoke("sql", ENDLESS, "--timeout", "1", "--db", sqlite_url)
    assert_refused(result, "query: timed out after 1 s and was stopped (a longer limit: --timeout SECONDS)")
    assert time.monotonic() - started < 20
    assert invoke("sql", "SELECT count(*) AS n FROM runs", "-f", "csv", "--db", sqlite_url).stdout == "n\n2\n"
    assert_refused(
        invoke("sql", "SELECT 1", "--timeout", "0", "--db", sqlite_url), "--timeout: expected a positive"
    )


def test_ctrl_c_stops_an_endless_query_on_sqlite(sqlite_url: str) -> None:
    path = str(make_url(sqlite_url).database)
    process = varstudy_process("sql", ENDLESS, "--timeout", "600", "--db", sqlite_url)

    def opened() -> bool:  # the query is about to run, or running: the file is open
        fds = Path(f"/proc/{process.pid}/fd")
        return any(os.path.realpath(fd) == path for fd in fds.iterdir()) if fds.exists() else False

    try:
        wait_for(opened, 180, "varstudy sql to open the database")
        time.sleep(1)
        process.send_signal(signal.SIGINT)
        _, stderr = process.communicate(timeout=60)
    finally:
        process.kill()
    assert process.returncode == 130, stderr
    assert (
        stderr.strip() == "error: interrupted: the query was stopped (on PostgreSQL, cancelled on the server)"
    )


def test_a_sqlite_path_with_hash_question_mark_and_spaces(tmp_path: Path) -> None:
    folder = tmp_path / "a b#c?d"
    folder.mkdir()
    url = f"sqlite:///{folder / 'v #1?.db'}".replace("?", "%3F")  # a '?' in a URL starts its query
    fill(url)
    result = invoke("sql", "SELECT count(*) AS n FROM runs", "-f", "csv", "--db", url)
    assert result.exit_code == 0 and result.stdout == "n\n2\n", result.output
    assert set(os.listdir(folder)) <= {"v #1?.db", "v #1?.db-wal", "v #1?.db-shm"}  # no file of a cut name
    assert os.listdir(tmp_path) == ["a b#c?d"]
    missing = url.replace("a b#c%3Fd", "no such #folder")
    result = invoke("sql", "SELECT 1", "--db", missing)
    assert_refused(result, describe(make_url(missing)))
    assert "file:" not in result.stderr and "mode=ro" not in result.stderr
    assert not (tmp_path / "no such #folder").exists()


@contextmanager
def read_only_folder(folder: Path) -> Iterator[str]:
    """Make `folder` and its files unwritable, even for root (who ignores permission bits):
    chattr +i where we may, else chmod. Yields how it was done."""
    paths = [folder, *folder.iterdir()]
    if os.geteuid() == 0 and shutil.which("chattr"):
        subprocess.run(["chattr", "+i", *map(str, paths)], check=True)
        undo = ["chattr", "-i", *map(str, paths)]
    else:
        for path in paths:
            path.chmod(0o555 if path.is_dir() else 0o444)
        undo = ["chmod", "-R", "u+w", str(folder)]
    try:
        yield undo[0]
    finally:
        subprocess.run(undo, check=True)


WRITER = """
import sqlite3, sys
writer = sqlite3.connect(sys.argv[1], isolation_level=None)
writer.execute("PRAGMA wal_autocheckpoint = 0")
writer.execute("INSERT INTO studies (name, spec_text, created_at) VALUES ('only-in-the-wal', '', 0)")
print("ready", flush=True)
sys.stdin.readline()
"""


def wal_database(folder: Path, in_wal_only: bool) -> tuple[str, subprocess.Popen[str] | None]:
    """A WAL database; with `in_wal_only`, another process still holds it open with a row only in its -wal."""
    url = f"sqlite:///{folder / 'v #wal.db'}"
    fill(url)
    if not in_wal_only:
        return url, None
    writer = subprocess.Popen([sys.executable, "-c", WRITER, str(folder / "v #wal.db")], text=True,
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    assert writer.stdout is not None and writer.stdout.readline() == "ready\n"
    return url, writer


def stop(writer: subprocess.Popen[str]) -> None:
    writer.communicate("\n", timeout=60)
    assert writer.returncode == 0


@pytest.mark.parametrize("in_wal_only", [False, True], ids=["no -wal/-shm", "live -wal/-shm"])
def test_a_wal_database_in_a_read_only_folder_can_be_read(tmp_path: Path, in_wal_only: bool) -> None:
    folder = tmp_path / "ro"
    folder.mkdir()
    url, writer = wal_database(folder, in_wal_only)
    files = sorted(os.listdir(folder))
    assert files == (["v #wal.db", "v #wal.db-shm", "v #wal.db-wal"] if in_wal_only else ["v #wal.db"])
    try:
        with read_only_folder(folder):
            with pytest.raises(PermissionError):
                (folder / "probe").touch()
            result = invoke("sql", "SELECT count(*) AS n FROM studies", "-f", "csv", "--db", url)
            assert sorted(os.listdir(folder)) == files
    finally:
        if writer is not None:
            stop(writer)
    assert result.exit_code == 0, result.output
    assert result.stdout == ("n\n2\n" if in_wal_only else "n\n1\n")


def test_a_wal_without_its_index_in_a_read_only_folder_is_a_clear_error(tmp_path: Path) -> None:
    folder = tmp_path / "ro"
    folder.mkdir()
    url, writer = wal_database(folder, in_wal_only=True)
    assert writer is not None
    for suffix in ("", "-wal"):  # what a copy of a live database without its -shm leaves
        shutil.copy(folder / f"v #wal.db{suffix}", tmp_path / f"copy{suffix}")
    stop(writer)
    for suffix in ("", "-wal"):
        shutil.copy(tmp_path / f"copy{suffix}", folder / f"v #wal.db{suffix}")
    assert sorted(os.listdir(folder)) == ["v #wal.db", "v #wal.db-wal"]
    with read_only_folder(folder):
        result = invoke("sql", "SELECT count(*) AS n FROM studies", "-f", "csv", "--db", url)
    assert_refused(result, describe(make_url(url)))
    assert "file:" not in result.stderr


@pytest.mark.postgres
def test_the_readme_reader_role_is_one_varstudy_sql_runs_as(pg: Pg) -> None:
    role = f"vs_readme_{uuid.uuid4().hex[:10]}"
    try:
        for statement in readme_reader_recipe(role, pg.schema):
            pg.admin.execute(statement)
        url = make_url(pg.reader).set(username=role).render_as_string(hide_password=False)
        result = invoke("sql", "SELECT count(*) AS n FROM runs", "-f", "csv", "--db", url)
        assert result.exit_code == 0 and result.stdout == "n\n2\n", result.output
        plain = psycopg.connect(make_url(url).set(drivername="postgresql", query={}).render_as_string(False),
                                autocommit=True)
        assert plain.execute("SHOW default_transaction_read_only").fetchone() == ("on",)  # any client
        for denied in ("SELECT count(*) FROM pg_authid", "SELECT pg_logical_emit_message(false, 'vs', 'x')",
                       "SELECT pg_logical_emit_message(false, 'vs', 'x'::bytea)"):
            with pytest.raises(psycopg.errors.InsufficientPrivilege):  # from any client, not only ours
                plain.execute(denied)
        plain.close()
    finally:
        pg.admin.execute(f"DROP OWNED BY {role}")
        pg.admin.execute(f"DROP ROLE IF EXISTS {role}")


@pytest.mark.postgres
def test_a_role_that_reads_pg_authid_is_refused_with_the_statement_that_fixes_it(pg: Pg) -> None:
    with pg_role(pg, "GRANT pg_read_all_data TO {role}") as url:
        role = str(make_url(url).username)
        assert pg.one(f"SELECT has_table_privilege('{role}', 'pg_authid', 'SELECT')")  # it really could
        result = invoke("sql", "SELECT count(*) AS n FROM runs", "--db", url)
        assert_refused(result, "is a member of pg_read_all_data, which reads pg_catalog.pg_authid")
        [fix] = re.findall(r"instead: (REVOKE .*?) \(README", result.stderr)
        assert fix == (f"REVOKE pg_read_all_data FROM {role}; "
                       f"GRANT SELECT ON ALL TABLES IN SCHEMA {pg.schema} TO {role}"), fix
        for statement in fix.split("; "):
            pg.admin.execute(statement)
        fixed = invoke("sql", "SELECT count(*) AS n FROM runs", "-f", "csv", "--db", url)
        assert fixed.exit_code == 0 and fixed.stdout == "n\n2\n", fixed.output


@pytest.mark.postgres
@pytest.mark.parametrize("form", ["(boolean, text, text)", "(boolean, text, bytea)"])
def test_a_role_granted_pg_logical_emit_message_is_refused(pg: Pg, form: str) -> None:
    assert not pg.one(f"SELECT has_function_privilege('public', 'pg_logical_emit_message{form}', 'EXECUTE')")
    with pg_role(pg, f"GRANT EXECUTE ON FUNCTION pg_logical_emit_message{form} TO {{role}}") as url:
        result = invoke("sql", "SELECT count(*) AS n FROM runs", "--db", url)
    assert_refused(result, "may run pg_logical_emit_message(boolean,text,")


@pytest.mark.postgres
def test_until_the_one_time_setup_every_reader_is_refused_and_db_upgrade_does_it() -> None:
    """A database as PostgreSQL makes it (PUBLIC may run pg_logical_emit_message: its WAL is
    unbounded); its own database, so the REVOKE changes nothing another test or helper sees."""
    from tests import pg as server
    from tests.store_support import pg_reader

    made = server.pg_database()
    if made is None:
        pytest.skip(server.UNREACHABLE)
    url, admin = made
    emit = "pg_logical_emit_message(boolean,text,text)"
    try:
        fill(url)
        with psycopg.connect(make_url(url).set(drivername="postgresql").render_as_string(False)) as raw:
            public = raw.execute(f"SELECT has_function_privilege('public', '{emit}', 'EXECUTE')").fetchone()
            assert public == (True,)
            role = f"vs_bare_{uuid.uuid4().hex[:10]}"
            raw.execute(f"CREATE ROLE {role} LOGIN")
            raw.execute(f"GRANT SELECT ON ALL TABLES IN SCHEMA public TO {role}")
            raw.commit()
        reader = make_url(url).set(username=role).render_as_string(hide_password=False)
        try:
            result = invoke("sql", "SELECT count(*) AS n FROM runs", "--db", reader)
            assert_refused(result, "may run pg_logical_emit_message(boolean,text,")
            assert "which PUBLIC may run in this database (it writes WAL without bound" in result.stderr
            assert "varstudy db upgrade --db postgresql+psycopg://SUPERUSER@127.0.0.1:5432/" in result.stderr
            assert ("REVOKE EXECUTE ON FUNCTION pg_logical_emit_message(boolean,text,bytea), "
                    "pg_logical_emit_message(boolean,text,text) FROM PUBLIC" in result.stderr)
            upgraded = invoke("db", "upgrade", "--db", url)  # as postgres, the superuser
            assert upgraded.exit_code == 0 and "note:" not in upgraded.output, upgraded.output
            fixed = invoke("sql", "SELECT count(*) AS n FROM runs", "-f", "csv", "--db", reader)
            assert fixed.exit_code == 0 and fixed.stdout == "n\n2\n", fixed.output
            with pg_reader(url) as readme_reader:  # and the README's recipe alone, on a database made so
                read = invoke("sql", "SELECT 1 AS one", "-f", "csv", "--db", readme_reader)
                assert read.stdout == "one\n1\n", read.output
        finally:
            with psycopg.connect(make_url(url).set(drivername="postgresql").render_as_string(False),
                                 autocommit=True) as raw:
                raw.execute(f"DROP OWNED BY {role}")
                raw.execute(f"DROP ROLE {role}")
    finally:
        server.drop_pg_database(url, admin)


@pytest.mark.postgres
def test_db_upgrade_by_a_role_that_may_not_revoke_says_which_statement_the_superuser_runs() -> None:
    """The database's owner, not a superuser: it migrates the schema but cannot take
    pg_logical_emit_message from PUBLIC (only its owner, the superuser, may): a note says how."""
    from tests import pg as server

    made = server.pg_database()
    if made is None:
        pytest.skip(server.UNREACHABLE)
    url, admin = made
    role = f"vs_owner_{uuid.uuid4().hex[:10]}"
    database = url.rsplit("/", 1)[1]
    try:
        with admin.connect() as connection:
            connection.execute(text(f"CREATE ROLE {role} LOGIN"))
            connection.execute(text(f"ALTER DATABASE {database} OWNER TO {role}"))
        owner = make_url(url).set(username=role).render_as_string(hide_password=False)
        upgraded = invoke("db", "upgrade", "--db", owner)
        assert upgraded.exit_code == 0, upgraded.output
        assert "blank ->" in upgraded.stdout
        [note] = upgraded.stderr.strip().splitlines()
        statement = ("REVOKE EXECUTE ON FUNCTION pg_logical_emit_message(boolean,text,bytea), "
                     "pg_logical_emit_message(boolean,text,text) FROM PUBLIC")
        assert note.startswith("note: PUBLIC may still run pg_logical_emit_message(") and note.endswith(
            f"as the superuser, run: {statement}"), note
        with psycopg.connect(make_url(url).set(drivername="postgresql").render_as_string(False),
                             autocommit=True) as raw:
            raw.execute(statement)  # what the note says fixes it
        again = invoke("db", "upgrade", "--db", owner)
        assert again.exit_code == 0 and "already at" in again.stdout and again.stderr == "", again.output
    finally:
        server.drop_pg_database(url, server.admin_engine())
        with admin.connect() as connection:
            connection.execute(text(f"DROP ROLE IF EXISTS {role}"))
        admin.dispose()
