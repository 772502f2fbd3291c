"""The database's clock, as float seconds since the Unix epoch (UTC), on every backend.

Leases are compared on the database's clock on both sides (the writer and the reaper), never on
the clock of the machine that runs a scheduler. SQLite has no timestamp type, so every time column
holds epoch seconds as a REAL computed by the database itself; PostgreSQL stores the same number
in a double precision column, so queries and comparisons read the same on both.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import Float
from sqlalchemy.ext.compiler import compiles
from sqlalchemy.sql.functions import FunctionElement


class db_now(FunctionElement[float]):  # noqa: N801  (reads like func.now())
    """Now on the database's clock, in epoch seconds (sub-second resolution)."""

    type = Float()
    inherit_cache = True
    name = "db_now"


@compiles(db_now, "sqlite")
def _sqlite_now(element: Any, compiler: Any, **kw: Any) -> str:
    return "((julianday('now') - 2440587.5) * 86400.0)"


@compiles(db_now, "postgresql")
def _postgres_now(element: Any, compiler: Any, **kw: Any) -> str:
    return "extract(epoch from clock_timestamp())::double precision"


@compiles(db_now)
def _default_now(element: Any, compiler: Any, **kw: Any) -> str:
    return "extract(epoch from current_timestamp)"
