"""Read-only SQL for people (`varstudy sql`): one statement, on a connection that cannot write.

Three layers, so a clear message comes first and the database itself is the guarantee:
1. the statement must start with a reading keyword and be a single statement (a clear refusal);
2. SQLite: the file is opened read-only (mode=ro) and an authorizer refuses writes, ATTACH,
   DETACH and PRAGMA assignments; PostgreSQL: the session's transactions are READ ONLY;
3. every transaction is rolled back.
"""

from __future__ import annotations

import re
import sqlite3
from collections.abc import Mapping
from typing import Any

import pandas as pd
from sqlalchemy import Connection, text
from sqlalchemy.exc import DBAPIError, SQLAlchemyError

from varstudy.store.engine import make_engine, resolve_url
from varstudy.store.errors import StoreError
from varstudy.store.session import driver_error

READING = ("SELECT", "WITH", "VALUES", "EXPLAIN", "PRAGMA", "SHOW", "TABLE")
REFUSAL = "varstudy sql is read-only: {what} is refused (change the database with varstudy commands: submit, cancel, retry)"
SETTING_PRAGMAS = {"journal_mode", "user_version", "schema_version", "page_size", "busy_timeout", "foreign_keys",
                   "encoding", "application_id", "synchronous", "cache_size"}  # read without an argument only
LOOKUP_PRAGMAS = {"table_info", "table_xinfo", "table_list", "index_list", "index_info", "index_xinfo",
                  "foreign_key_list", "foreign_key_check", "database_list", "compile_options", "page_count",
                  "freelist_count", "integrity_check", "quick_check", "function_list", "pragma_list",
                  "collation_list"}  # their argument names a table or index, not a new value
_ACTION_NAMES = ("CREATE_INDEX", "CREATE_TABLE", "CREATE_TEMP_INDEX", "CREATE_TEMP_TABLE", "CREATE_TEMP_TRIGGER",
                 "CREATE_TEMP_VIEW", "CREATE_TRIGGER", "CREATE_VIEW", "DELETE", "DROP_INDEX", "DROP_TABLE",
                 "DROP_TEMP_INDEX", "DROP_TEMP_TABLE", "DROP_TEMP_TRIGGER", "DROP_TEMP_VIEW", "DROP_TRIGGER",
                 "DROP_VIEW", "INSERT", "PRAGMA", "READ", "SELECT", "TRANSACTION", "UPDATE", "ATTACH", "DETACH",
                 "ALTER_TABLE", "REINDEX", "ANALYZE", "CREATE_VTABLE", "DROP_VTABLE", "FUNCTION", "SAVEPOINT",
                 "RECURSIVE")
_ACTIONS = {getattr(sqlite3, f"SQLITE_{name}"): name.replace("_", " ") for name in _ACTION_NAMES
            if hasattr(sqlite3, f"SQLITE_{name}")}
_ALLOWED = {sqlite3.SQLITE_SELECT, sqlite3.SQLITE_READ, sqlite3.SQLITE_FUNCTION, sqlite3.SQLITE_RECURSIVE,
            sqlite3.SQLITE_TRANSACTION}


def run_query(url: str | None, sql: str, params: Mapping[str, Any] | None = None) -> pd.DataFrame:
    """Run one read-only statement and return its rows (NULL stays None)."""
    statement = check_statement(sql)
    engine = make_engine(resolve_url(url), read_only=True, busy_timeout_s=5.0)
    denied: list[str] = []
    try:
        with engine.connect() as connection:
            if engine.dialect.name == "sqlite":
                _install_authorizer(connection, denied)
            try:
                result = connection.execute(text(statement), dict(params or {}))
                columns = list(result.keys()) if result.returns_rows else []
                rows = result.fetchall() if result.returns_rows else []
            finally:
                connection.rollback()
    except DBAPIError as error:
        raise _refusal(error, denied) or driver_error(engine, error) from None
    except SQLAlchemyError as error:
        raise StoreError(f"query: {str(error).splitlines()[0]}") from None
    finally:
        engine.dispose()
    return pd.DataFrame([tuple(row) for row in rows], columns=columns, dtype=object)


def check_statement(sql: str) -> str:
    """One statement that starts with a reading keyword, without its trailing semicolon."""
    statement = sql.strip().rstrip(";").strip()
    code = _strip_literals(statement)
    if not code:
        raise StoreError("query: empty; expected a SELECT statement (or - to read it from stdin)")
    if ";" in code:
        raise StoreError("query: one statement at a time (found a ';' inside the query)")
    keyword = code.split(None, 1)[0].upper()
    if keyword not in READING:
        raise StoreError(REFUSAL.format(what=keyword))
    if keyword == "PRAGMA" and "=" in code:
        raise StoreError(REFUSAL.format(what="a PRAGMA write"))
    return statement


def _strip_literals(sql: str) -> str:
    """The query without comments and string literals, for looking at its keywords."""
    sql = re.sub(r"--[^\n]*|/\*.*?\*/", " ", sql, flags=re.S)
    return re.sub(r"'(?:[^']|'')*'|\"(?:[^\"]|\"\")*\"", "''", sql).strip()


def _install_authorizer(connection: Connection, denied: list[str]) -> None:
    def authorize(action: int, arg1: str | None, arg2: str | None, *_: object) -> int:
        if action in _ALLOWED:
            return sqlite3.SQLITE_OK
        pragma = (arg1 or "").lower()
        if action == sqlite3.SQLITE_PRAGMA and (pragma in LOOKUP_PRAGMAS or (pragma in SETTING_PRAGMAS and arg2 is None)):
            return sqlite3.SQLITE_OK
        denied.append("a PRAGMA write" if action == sqlite3.SQLITE_PRAGMA else _ACTIONS.get(action, str(action)))
        return sqlite3.SQLITE_DENY

    raw = connection.connection.driver_connection
    assert isinstance(raw, sqlite3.Connection)
    raw.set_authorizer(authorize)


def _refusal(error: DBAPIError, denied: list[str]) -> StoreError | None:
    text_ = str(error.orig)
    if denied:
        return StoreError(REFUSAL.format(what=denied[0]))
    if "readonly" in text_ or "read-only" in text_ or "read only" in text_:
        return StoreError(REFUSAL.format(what="a statement that writes"))
    if "syntax" in text_.lower() or "no such" in text_ or "does not exist" in text_:
        return StoreError(f"query: {text_.splitlines()[0]}")
    return None
