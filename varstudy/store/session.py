"""The one way the store talks to the database: a session scope that commits, rolls back and says
what went wrong in one line (optuna's `_create_scoped_session`).

A write scope starts its transaction with the write lock taken (SQLite BEGIN IMMEDIATE), so the
transaction either lands whole or not at all, and two writers wait for each other instead of
failing on a stale snapshot.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING

from sqlalchemy import Engine
from sqlalchemy.engine import make_url
from sqlalchemy.exc import DBAPIError, IntegrityError, OperationalError, SQLAlchemyError

from varstudy.store.engine import WRITE, describe
from varstudy.store.errors import NoDatabase, StoreError, StoreUnavailable

if TYPE_CHECKING:
    from sqlalchemy.orm import Session


@contextmanager
def session_scope(engine: Engine, *, write: bool = False) -> Iterator[Session]:
    """A session whose transaction commits on exit and rolls back on any error."""
    from sqlalchemy.orm import Session  # here: `varstudy sql` maps driver errors and needs no ORM

    bind = engine.execution_options(**{WRITE: True}) if write else engine
    session = Session(bind=bind, expire_on_commit=False, autoflush=False)
    try:
        yield session
        session.commit()
    except SQLAlchemyError as error:
        session.rollback()
        raise driver_error(engine, error) from error
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()


def driver_error(engine: Engine, error: SQLAlchemyError) -> StoreError:
    """Map a driver error to a one-line StoreError naming the database; StoreUnavailable where waiting
    may help (a lock, a connection refused or dropped)."""
    where = describe(make_url(engine.url))
    original = getattr(error, "orig", None)
    text = str(original if original is not None else error).strip().splitlines()[0]
    if isinstance(error, OperationalError) and ("locked" in text or "lock timeout" in text):
        return StoreUnavailable(
            f"database {where} is locked by another process (waited for the lock; try again)"
        )
    if isinstance(error, OperationalError) and engine.dialect.name == "postgresql" and 'role "' in text \
            and "does not exist" in text:  # a user name the server does not know: not a missing database
        return NoDatabase(f"cannot connect to PostgreSQL at {where}: {text.split('FATAL:')[-1].strip()}; "
                          "connect as a role that exists, or create it as the superuser (CREATE ROLE "
                          f"{make_url(engine.url).username} LOGIN; for `varstudy sql`, the reader role of "
                          "README, Querying runs)")
    if (
        isinstance(error, OperationalError)
        and engine.dialect.name == "postgresql"
        and "does not exist" in text
    ):
        return NoDatabase(f"no database at {where}: {text.split('FATAL:')[-1].strip()}; create it with "
                          f"`createdb`, then `varstudy db upgrade --db {where}`")
    if isinstance(error, OperationalError) and engine.dialect.name == "postgresql" and _is_connect(text):
        return StoreUnavailable(f"cannot connect to PostgreSQL at {where}: {text}")
    if engine.dialect.name == "postgresql" and (isinstance(error, OperationalError)
                                                 or getattr(error, "connection_invalidated", False)):
        return StoreUnavailable(f"database {where} is unavailable: {text}")  # server shut a connection, ...
    if isinstance(error, OperationalError) and "unable to open" in text:
        return StoreError(f"cannot open SQLite database {where}: {text} (does the folder exist?)")
    if isinstance(error, IntegrityError):
        return StoreError(f"database {where} refused the write: {text}")
    if isinstance(error, DBAPIError):
        return StoreError(f"database {where}: {text}")
    return StoreError(f"database {where}: {type(error).__name__}: {text}")


def _is_connect(text: str) -> bool:
    return any(s in text for s in ("connection", "connect", "could not translate host", "timeout"))
