"""What `varstudy sql` says about a statement before and after the database judged it.

The keyword check here is for a clear message only: what keeps a statement from writing is the
database (see the backends beside this module), which text tricks cannot fool.
"""

from __future__ import annotations

import re

from varstudy.store.errors import StoreError

DEFAULT_TIMEOUT_S = 60.0
READING = ("SELECT", "WITH", "VALUES", "EXPLAIN", "PRAGMA", "SHOW", "TABLE")
REFUSAL = (
    "varstudy sql is read-only: {what} is refused "
    "(change the database with varstudy commands: submit, cancel, retry)"
)
ONE_STATEMENT = "query: one statement at a time (the database found several)"


def check_statement(sql: str) -> str:
    """The statement without its trailing semicolon, if it starts with a reading keyword."""
    statement = sql.strip().rstrip(";").strip()
    code = _strip_literals(statement)
    if not code:
        raise StoreError("query: empty; expected a SELECT statement (or - to read it from stdin)")
    keyword = re.findall(r"\w+|\S", code)[0].upper()  # "COMMIT;" is COMMIT
    if keyword not in READING:
        raise StoreError(REFUSAL.format(what=keyword))
    if keyword == "PRAGMA" and "=" in code:
        raise StoreError(REFUSAL.format(what="a PRAGMA write"))
    return statement


def timed_out(timeout_s: float) -> StoreError:
    return StoreError(
        f"query: timed out after {timeout_s:g} s and was stopped (a longer limit: --timeout SECONDS)"
    )


def _strip_literals(sql: str) -> str:
    """The query without comments and string literals, for looking at its first keyword."""
    sql = re.sub(r"--[^\n]*|/\*.*?\*/", " ", sql, flags=re.S)
    return re.sub(r"'(?:[^']|'')*'|\"(?:[^\"]|\"\")*\"", "''", sql).strip()
