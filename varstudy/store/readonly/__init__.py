"""Read-only SQL for people (`varstudy sql`): one statement that cannot write, cannot leave its
read-only transaction, cannot act beyond the database, and cannot run for ever.

The database enforces it (a first look at the keyword only gives common refusals a clear message):
PostgreSQL in `postgres.py` (extended protocol, READ ONLY transaction rolled back, a role without
rights outside the database, statement timeout), SQLite in `sqlite.py` (read-only file, authorizer,
one statement per call, progress-handler timeout). Ctrl-C stops the statement (on PostgreSQL, on
the server) and reaches the caller as KeyboardInterrupt.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import pandas as pd

from varstudy.store.engine import make_engine, resolve_url
from varstudy.store.readonly.postgres import postgres_rows
from varstudy.store.readonly.sqlite import sqlite_rows
from varstudy.store.readonly.statement import DEFAULT_TIMEOUT_S, REFUSAL, check_statement

__all__ = ["DEFAULT_TIMEOUT_S", "REFUSAL", "check_statement", "run_query"]


def run_query(url: str | None, sql: str, params: Mapping[str, Any] | None = None, *,
              timeout_s: float = DEFAULT_TIMEOUT_S) -> pd.DataFrame:
    """Run one read-only statement, stopped after `timeout_s`, and return its rows (NULL stays None)."""
    statement = check_statement(sql)
    engine = make_engine(resolve_url(url), read_only=True, busy_timeout_s=min(5.0, timeout_s))
    rows_of = sqlite_rows if engine.dialect.name == "sqlite" else postgres_rows
    try:
        columns, rows = rows_of(engine, statement, dict(params or {}), timeout_s)
    finally:
        engine.dispose()
    return pd.DataFrame(rows, columns=columns, dtype=object)
