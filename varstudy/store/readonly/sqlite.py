"""`varstudy sql` on SQLite: the file is opened read-only (mode=ro, query_only, see engine.py), an
authorizer refuses writes, ATTACH, DETACH, PRAGMA writes and the functions that reach past the data
(fts3_tokenizer, load_extension), the driver runs one statement only,
and a progress handler stops the statement at the time limit; Ctrl-C interrupts it.
"""

from __future__ import annotations

import signal
import sqlite3
import threading
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from typing import Any

from sqlalchemy import Connection, Engine, text
from sqlalchemy.exc import DBAPIError, SQLAlchemyError

from varstudy.store.errors import StoreError
from varstudy.store.readonly.statement import ONE_STATEMENT, REFUSAL, timed_out
from varstudy.store.session import driver_error

PROGRESS_STEPS = 10_000  # SQLite virtual-machine steps between looks at the clock (well under 1 ms)
SETTING_PRAGMAS = {
    "journal_mode",
    "user_version",
    "schema_version",
    "page_size",
    "busy_timeout",
    "foreign_keys",
    "encoding",
    "application_id",
    "synchronous",
    "cache_size",
}  # read without an argument only
LOOKUP_PRAGMAS = {"table_info", "table_xinfo", "table_list", "index_list", "index_info", "index_xinfo",
                  "foreign_key_list", "foreign_key_check", "database_list", "compile_options", "page_count",
                  "freelist_count", "integrity_check", "quick_check", "function_list", "pragma_list",
                  "collation_list"}  # their argument names a table or index, not a new value
_ACTION_NAMES = (
    "CREATE_INDEX",
    "CREATE_TABLE",
    "CREATE_TEMP_INDEX",
    "CREATE_TEMP_TABLE",
    "CREATE_TEMP_TRIGGER",
    "CREATE_TEMP_VIEW",
    "CREATE_TRIGGER",
    "CREATE_VIEW",
    "DELETE",
    "DROP_INDEX",
    "DROP_TABLE",
    "DROP_TEMP_INDEX",
    "DROP_TEMP_TABLE",
    "DROP_TEMP_TRIGGER",
    "DROP_TEMP_VIEW",
    "DROP_TRIGGER",
    "DROP_VIEW",
    "INSERT",
    "PRAGMA",
    "READ",
    "SELECT",
    "TRANSACTION",
    "UPDATE",
    "ATTACH",
    "DETACH",
    "ALTER_TABLE",
    "REINDEX",
    "ANALYZE",
    "CREATE_VTABLE",
    "DROP_VTABLE",
    "FUNCTION",
    "SAVEPOINT",
    "RECURSIVE",
)
_ACTIONS = {getattr(sqlite3, f"SQLITE_{name}"): name.replace("_", " ") for name in _ACTION_NAMES
            if hasattr(sqlite3, f"SQLITE_{name}")}
_ALLOWED = {sqlite3.SQLITE_SELECT, sqlite3.SQLITE_READ, sqlite3.SQLITE_FUNCTION, sqlite3.SQLITE_RECURSIVE,
            sqlite3.SQLITE_TRANSACTION}
# functions that reach past the data: fts3_tokenizer returns (and with two arguments sets) a native
# pointer, load_extension loads a shared library
REFUSED_FUNCTIONS = {"fts3_tokenizer", "load_extension"}


class _Watch:
    """The progress handler: ends the statement past its deadline. It is also where Python code runs
    while SQLite computes, so where a Ctrl-C is seen (see _ctrl_c_interrupts)."""

    def __init__(self, timeout_s: float) -> None:
        self.deadline = time.monotonic() + timeout_s
        self.timed_out = False
        self.interrupted = False

    def __call__(self) -> int:
        self.timed_out = time.monotonic() > self.deadline
        return int(self.timed_out)


@contextmanager
def _ctrl_c_interrupts(raw: sqlite3.Connection, watch: _Watch) -> Iterator[None]:
    """Ctrl-C interrupts the statement; run_query's caller then gets the KeyboardInterrupt (raised
    inside the progress handler instead, the driver would swallow it and say only "interrupted")."""
    if (
        threading.current_thread() is not threading.main_thread()
        or signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    ):
        yield
        return

    def interrupt(signum: int, frame: object) -> None:
        watch.interrupted = True
        raw.interrupt()

    previous = signal.signal(signal.SIGINT, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def sqlite_rows(engine: Engine, statement: str, params: Mapping[str, Any],
                timeout_s: float) -> tuple[list[str], list[tuple[Any, ...]]]:
    """Columns and rows of one read-only statement, stopped after `timeout_s`."""
    denied: list[str] = []
    watch = _Watch(timeout_s)
    try:
        with engine.connect() as connection:
            raw = _driver_connection(connection)
            raw.set_authorizer(lambda action, arg1, arg2, *_: _authorize(denied, action, arg1, arg2))
            raw.set_progress_handler(watch, PROGRESS_STEPS)
            try:
                with _ctrl_c_interrupts(raw, watch):
                    result = connection.execute(text(statement), dict(params))
                    columns = list(result.keys()) if result.returns_rows else []
                    rows = [tuple(row) for row in result.fetchall()] if result.returns_rows else []
            finally:
                raw.set_progress_handler(None, 0)
                connection.rollback()
    except DBAPIError as error:
        if watch.interrupted:
            raise KeyboardInterrupt from None
        raise timed_out(timeout_s) if watch.timed_out else _refusal(engine, error, denied) from None
    except SQLAlchemyError as error:
        raise StoreError(f"query: {str(error).splitlines()[0]}") from None
    if watch.interrupted:  # Ctrl-C as the statement finished
        raise KeyboardInterrupt
    return columns, rows


def _driver_connection(connection: Connection) -> sqlite3.Connection:
    raw = connection.connection.driver_connection
    assert isinstance(raw, sqlite3.Connection)
    return raw


def _authorize(denied: list[str], action: int, arg1: str | None, arg2: str | None) -> int:
    if action == sqlite3.SQLITE_FUNCTION and (arg2 or "").lower() in REFUSED_FUNCTIONS:
        denied.append(f"the function {(arg2 or '').lower()}()")
        return sqlite3.SQLITE_DENY
    if action in _ALLOWED:
        return sqlite3.SQLITE_OK
    pragma = (arg1 or "").lower()
    if action == sqlite3.SQLITE_PRAGMA and (
        pragma in LOOKUP_PRAGMAS or (pragma in SETTING_PRAGMAS and arg2 is None)
    ):
        return sqlite3.SQLITE_OK
    denied.append("a PRAGMA write" if action == sqlite3.SQLITE_PRAGMA else _ACTIONS.get(action, str(action)))
    return sqlite3.SQLITE_DENY


def _refusal(engine: Engine, error: DBAPIError, denied: list[str]) -> StoreError:
    message = (
        str(error.orig).strip().splitlines()[0] if str(error.orig).strip() else type(error.orig).__name__
    )
    if denied:
        return StoreError(REFUSAL.format(what=denied[0]))
    if "readonly" in message or "read-only" in message or "read only" in message:
        return StoreError(REFUSAL.format(what="a statement that writes"))
    if "one statement at a time" in message:
        return StoreError(ONE_STATEMENT)
    if "syntax" in message.lower() or "no such" in message or "does not exist" in message:
        return StoreError(f"query: {message}")
    return driver_error(engine, error)
