"""`varstudy sql` on PostgreSQL: the server is the guarantee, not our reading of the text.

- The statement goes alone through the extended protocol (a prepared statement), and the server
  refuses several commands in one: a `;` hidden in a literal, a comment or `$$` quoting runs nothing.
- It runs inside a READ ONLY transaction that is always rolled back; one statement cannot leave it
  and then write (COMMIT ends it, and nothing follows), and what a SET changes is rolled back too.
- A statement timeout (SET LOCAL) ends it on the server; the client cancels it a little later if
  the server has not, and Ctrl-C cancels it on the server (psycopg sends the cancel request).
- Read-only transactions still let a privileged role act beyond the database (read server files,
  reset statistics, create replication slots, end other sessions), and a session that logged in
  as a superuser can take its rights back inside one statement (set_config('role', ...)), whatever
  role it was switched to. So the statement runs only for a login role that reaches none of these
  rights: not a superuser, no REPLICATION, no predefined role with rights outside the database, no
  catalog table or built-in function that PostgreSQL keeps from PUBLIC (pg_read_all_data reads
  pg_authid, every role's password hash), and no function that writes WAL without bound
  (pg_logical_emit_message, which PUBLIC may run until `varstudy db upgrade` revokes it). The README
  says how to make one.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from typing import Any

import psycopg
from sqlalchemy import Engine, text
from sqlalchemy.exc import DBAPIError, SQLAlchemyError

from varstudy.store.engine import describe
from varstudy.store.errors import StoreError
from varstudy.store.readonly.statement import ONE_STATEMENT, REFUSAL, timed_out
from varstudy.store.session import driver_error

READING_TAGS = {"SELECT", "SHOW", "EXPLAIN"}  # the server's command tag of a statement that only reads
BEYOND_DATABASE = ["pg_read_server_files", "pg_write_server_files", "pg_execute_server_program",
                   "pg_signal_backend", "pg_checkpoint"]  # predefined roles whose rights reach outside
CANCEL_GRACE_S = 5.0  # the client cancels a statement the server's own timeout has not ended by then
READER_HINT = "connect as a read-only role instead (README, Querying runs: CREATE ROLE varstudy_reader ...)"
# PUBLIC may run these, and a READ ONLY transaction does not stop the WAL they write (without bound)
UNBOUNDED_FUNCTIONS = ["pg_logical_emit_message"]
PRIVILEGES = """
WITH reach AS (SELECT oid, rolname, rolsuper, rolreplication FROM pg_roles
               WHERE pg_has_role(%(login)s, oid, 'MEMBER')),
     kept AS (SELECT c.oid FROM pg_class c WHERE c.relnamespace = 'pg_catalog'::regnamespace
              AND c.relkind IN ('r', 'v') AND NOT has_table_privilege('public', c.oid, 'SELECT')),
     unbounded AS (SELECT p.oid FROM pg_proc p WHERE p.pronamespace = 'pg_catalog'::regnamespace
                   AND p.proname = ANY(%(unbounded)s))
SELECT 1, 'is a superuser', %(hint)s FROM reach WHERE rolsuper AND rolname = %(login)s
UNION ALL SELECT 2, 'can become superuser ' || rolname, %(hint)s FROM reach WHERE rolsuper
UNION ALL SELECT 3, 'has the REPLICATION attribute (through ' || rolname || ')', %(hint)s
  FROM reach WHERE rolreplication
UNION ALL SELECT 4, 'is a member of ' || rolname, %(hint)s FROM reach WHERE rolname = ANY(%(beyond)s)
UNION ALL SELECT 5, 'is a member of pg_read_all_data, which reads pg_catalog.pg_authid (every role''s '
  || 'password hash)', 'give it SELECT on the varstudy tables instead: REVOKE pg_read_all_data FROM '
  || quote_ident(%(login)s) || '; GRANT SELECT ON ALL TABLES IN SCHEMA ' || quote_ident(current_schema())
  || ' TO ' || quote_ident(%(login)s) || ' (README, Querying runs)'
  FROM reach WHERE rolname = 'pg_read_all_data'
UNION ALL SELECT 6, 'can read ' || c.oid::regclass::text || ', which PostgreSQL keeps from PUBLIC', %(hint)s
  FROM kept c WHERE has_table_privilege(%(login)s, c.oid, 'SELECT')
UNION ALL SELECT 7, 'may run ' || p.oid::regprocedure::text || ', which PostgreSQL keeps from PUBLIC',
  %(hint)s FROM pg_proc p WHERE p.pronamespace = 'pg_catalog'::regnamespace
  AND NOT has_function_privilege('public', p.oid, 'EXECUTE')
  AND EXISTS (SELECT 1 FROM reach WHERE has_function_privilege(reach.oid, p.oid, 'EXECUTE'))
UNION ALL SELECT 8, 'may run ' || min(p.oid::regprocedure::text) || ', which PUBLIC may run in this '
  || 'database (it writes WAL without bound, read-only transaction or not)',
  'revoke it from PUBLIC once, as the superuser: varstudy db upgrade --db ' || %(superuser_url)s
  || ' (or REVOKE EXECUTE ON FUNCTION ' || string_agg(p.oid::regprocedure::text, ', ') || ' FROM PUBLIC)'
  FROM unbounded u JOIN pg_proc p ON p.oid = u.oid
  WHERE has_function_privilege('public', p.oid, 'EXECUTE') HAVING count(*) > 0
ORDER BY 1, 2 LIMIT 1
"""
PUBLIC_UNBOUNDED = """
SELECT p.oid::regprocedure::text FROM pg_proc p WHERE p.pronamespace = 'pg_catalog'::regnamespace
AND p.proname = ANY(%(unbounded)s) AND has_function_privilege('public', p.oid, 'EXECUTE') ORDER BY 1
"""


def postgres_rows(engine: Engine, statement: str, params: Mapping[str, Any],
                  timeout_s: float) -> tuple[list[str], list[tuple[Any, ...]]]:
    """Columns and rows of one read-only statement, cancelled after `timeout_s`."""
    try:
        compiled = text(statement).compile(dialect=engine.dialect)
        values = compiled.construct_params(dict(params))
        connection = engine.connect()
    except DBAPIError as error:
        raise driver_error(engine, error) from None
    except SQLAlchemyError as error:  # a :name without its -p NAME VALUE
        raise StoreError(f"query: {str(error).splitlines()[0]}") from None
    raw = connection.connection.driver_connection
    assert isinstance(raw, psycopg.Connection)
    cancelled = threading.Event()
    try:
        superuser_url = describe(engine.url.set(username="SUPERUSER", password=None))
        return _run(raw, compiled.string, values, timeout_s, cancelled, superuser_url)
    except psycopg.errors.QueryCanceled as error:
        raise (
            timed_out(timeout_s) if cancelled.is_set() or "timeout" in str(error) else _message(engine, error)
        ) from None
    except psycopg.Error as error:
        raise _message(engine, error) from None
    finally:
        connection.invalidate()  # closed, never back in a pool in whatever state the statement left it
        connection.close()


def _run(raw: psycopg.Connection, sql: str, values: Mapping[str, Any], timeout_s: float,
         cancelled: threading.Event, superuser_url: str) -> tuple[list[str], list[tuple[Any, ...]]]:
    raw.rollback()
    raw.read_only = True  # psycopg opens the transaction with BEGIN READ ONLY
    with raw.cursor() as cursor:
        cursor.execute(
            "SELECT set_config('statement_timeout', %s, true)", [str(max(1, round(timeout_s * 1000)))]
        )
        if raw.info.server_version >= 140000:  # the server ends the query of a client that went away
            cursor.execute("SELECT set_config('client_connection_check_interval', '1000', true)")
        _check_role(cursor, raw.info.user, superuser_url)
        with _cancel_after(raw, timeout_s + CANCEL_GRACE_S, cancelled):
            cursor.execute(sql, values, prepare=True)  # one Parse message: one statement, or none runs
            tag = (cursor.statusmessage or "").split(" ")[0]
            columns = [column.name for column in cursor.description or []]
            rows = [tuple(row) for row in cursor.fetchall()] if cursor.description else []
    raw.rollback()
    # it ran in the read-only transaction, now rolled back: say it is not for here
    if tag not in READING_TAGS:
        raise StoreError(REFUSAL.format(what=tag or "a statement that returns nothing"))
    return columns, rows


def _check_role(cursor: psycopg.Cursor[Any], login: str, superuser_url: str) -> None:
    cursor.execute(PRIVILEGES, {"login": login, "beyond": BEYOND_DATABASE, "unbounded": UNBOUNDED_FUNCTIONS,
                                "hint": READER_HINT, "superuser_url": superuser_url})
    found = cursor.fetchone()
    if found is not None:
        raise StoreError(
            f"varstudy sql does not run as PostgreSQL role {login!r}: it {found[1]}, so a statement "
            f"could act beyond the database; {found[2]}"
        )


def revoke_unbounded_from_public(engine: Engine) -> list[str]:
    """The one-time setup of a database `varstudy sql` reads (run by `varstudy db upgrade`): PUBLIC may
    no longer run UNBOUNDED_FUNCTIONS. Only a superuser (their owner) may revoke them; returns the
    forms PUBLIC may still run (none when it worked), for the caller to say how to finish it."""
    raw_connection = engine.raw_connection()
    try:
        raw = raw_connection.driver_connection
        assert isinstance(raw, psycopg.Connection)
        raw.autocommit = True
        params = {"unbounded": UNBOUNDED_FUNCTIONS}
        forms = [row[0] for row in raw.execute(PUBLIC_UNBOUNDED, params)]
        superuser = raw.execute("SELECT rolsuper FROM pg_roles WHERE rolname = current_user").fetchone()
        if forms and superuser is not None and superuser[0]:
            raw.execute(f"REVOKE EXECUTE ON FUNCTION {', '.join(forms)} FROM PUBLIC")
            forms = [row[0] for row in raw.execute(PUBLIC_UNBOUNDED, params)]
        return forms
    except psycopg.Error as error:
        raise _message(engine, error) from None
    finally:
        raw_connection.close()


@contextmanager
def _cancel_after(raw: psycopg.Connection, seconds: float, cancelled: threading.Event) -> Iterator[None]:
    """Cancel the running statement from the client if the server's timeout did not end it."""
    def cancel() -> None:
        cancelled.set()
        try:
            raw.cancel_safe()
        except psycopg.Error:  # the statement ended meanwhile, or the server is gone: nothing to cancel
            pass

    timer = threading.Timer(seconds, cancel)
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()


def _message(engine: Engine, error: psycopg.Error) -> StoreError:
    first = (str(error).strip().splitlines() or [type(error).__name__])[0]
    if isinstance(error, psycopg.errors.ReadOnlySqlTransaction):
        what = first.removeprefix("cannot execute ").removesuffix(" in a read-only transaction")
        return StoreError(REFUSAL.format(what="a statement that writes" if what in READING_TAGS else what))
    if "multiple commands into a prepared statement" in first:
        return StoreError(ONE_STATEMENT)
    if "COPY cannot be used" in first:  # COPY ... TO STDOUT: psycopg stops it before any row
        return StoreError(REFUSAL.format(what="COPY"))
    if error.sqlstate is None or error.sqlstate.startswith("08"):  # the connection, not the statement
        return StoreError(f"database {describe(engine.url)}: {first}")
    return StoreError(f"query: {first}")
