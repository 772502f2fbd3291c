"""The tests' PostgreSQL: the machine's server (127.0.0.1:5432, trust auth; scripts/test.sh starts
it), and databases of a test's own on it, made and dropped here."""

from __future__ import annotations

import uuid

from sqlalchemy import Engine, create_engine, text
from sqlalchemy.exc import OperationalError

PG_SERVER = "postgresql+psycopg://postgres@127.0.0.1:5432"
UNREACHABLE = "PostgreSQL at 127.0.0.1:5432 is unreachable"


def admin_engine() -> Engine:
    """The server's `test` database, autocommit (CREATE/DROP DATABASE and ROLE run outside transactions)."""
    return create_engine(
        f"{PG_SERVER}/test", isolation_level="AUTOCOMMIT", connect_args={"connect_timeout": 3}
    )


def pg_database() -> tuple[str, Engine] | None:
    """A new, empty database of the caller's own: (URL, admin engine), or None if the server is down."""
    name = f"vs_{uuid.uuid4().hex[:12]}"
    admin = admin_engine()
    try:
        with admin.connect() as connection:
            connection.execute(text(f"CREATE DATABASE {name}"))
    except OperationalError:
        admin.dispose()
        return None
    return f"{PG_SERVER}/{name}", admin


def drop_pg_database(url: str, admin: Engine) -> None:
    """Drop `url`'s database (its connections ended first) and dispose of the admin engine."""
    with admin.connect() as connection:
        connection.execute(text(f"DROP DATABASE IF EXISTS {url.rsplit('/', 1)[1]} WITH (FORCE)"))
    admin.dispose()
