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
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from varstudy.store.engine import make_engine, resolve_url
from varstudy.store.readonly.statement import DEFAULT_TIMEOUT_S, REFUSAL, check_statement

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["DEFAULT_TIMEOUT_S", "REFUSAL", "QueryRows", "check_statement", "run_query"]


@dataclass(frozen=True, slots=True)
class QueryRows:
    """A statement's column names and rows, as the driver returns them (NULL is None)."""

    columns: tuple[str, ...]
    rows: tuple[tuple[Any, ...], ...]

    def frame(self) -> pd.DataFrame:
        """The rows as a frame of dtype object (the values unchanged)."""
        import pandas as pd

        return pd.DataFrame(list(self.rows), columns=list(self.columns), dtype=object)


def run_query(url: str | None, sql: str, params: Mapping[str, Any] | None = None, *,
              timeout_s: float = DEFAULT_TIMEOUT_S) -> QueryRows:
    """Run one read-only statement, stopped after `timeout_s`, and return its rows (NULL stays None).

    Each backend's module (and driver) is imported only when a statement goes to that backend."""
    statement = check_statement(sql)
    engine = make_engine(resolve_url(url), read_only=True, busy_timeout_s=min(5.0, timeout_s))
    if engine.dialect.name == "sqlite":
        from varstudy.store.readonly.sqlite import sqlite_rows as rows_of
    else:
        from varstudy.store.readonly.postgres import postgres_rows as rows_of
    try:
        columns, rows = rows_of(engine, statement, dict(params or {}), timeout_s)
    finally:
        engine.dispose()
    return QueryRows(tuple(columns), tuple(tuple(row) for row in rows))

