"""Shared store fixtures: one contract suite, every backend (optuna's StorageSupplier).

`store_url` yields a fresh SQLite file in tmp_path and a fresh PostgreSQL schema inside a database
this test session creates (`vs_<random>`, dropped at the end), so parallel runs never collide.
"""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from contextlib import contextmanager

import pytest
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url

from agents.records import EvalRecord
from tests import pg
from tests.store_runs import tiny_run
from varstudy.store import Store


@pytest.fixture(scope="session")
def pg_database() -> Iterator[str]:
    """One PostgreSQL database for the session's store tests (each takes a schema of it: fresh_pg_url)."""
    made = pg.pg_database()
    if made is None:
        pytest.skip(pg.UNREACHABLE)
    yield made[0]
    pg.drop_pg_database(*made)


def fresh_pg_url(database_url: str) -> str:
    """A URL whose connections live in a new, empty schema of the session's database."""
    schema = f"s_{uuid.uuid4().hex[:10]}"
    engine = create_engine(database_url, isolation_level="AUTOCOMMIT")
    with engine.connect() as connection:
        connection.execute(text(f"CREATE SCHEMA {schema}"))
    engine.dispose()
    return f"{database_url}?options=-csearch_path%3D{schema}"


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)])
def store_url(request: pytest.FixtureRequest, tmp_path) -> str:  # type: ignore[no-untyped-def]
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'varstudy.db'}"
    return fresh_pg_url(request.getfixturevalue("pg_database"))


@pytest.fixture
def store(store_url: str) -> Iterator[Store]:
    opened = Store.open(store_url)
    yield opened
    opened.close()


@pytest.fixture
def memory_store() -> Iterator[Store]:
    opened = Store.open("sqlite://")
    yield opened
    opened.close()


@contextmanager
def pg_reader(url: str) -> Iterator[str]:
    """`url` as a new login role that only reads (pg_read_all_data), the role `varstudy sql` runs as.

    Roles are shared by the whole server, so the name is unique and the role is dropped after.
    """
    role = f"vs_reader_{uuid.uuid4().hex[:10]}"
    admin = pg.admin_engine()
    with admin.connect() as connection:
        connection.execute(text(f"CREATE ROLE {role} LOGIN"))
        connection.execute(text(f"GRANT pg_read_all_data TO {role}"))
    try:
        yield make_url(url).set(username=role).render_as_string(hide_password=False)
    finally:
        with admin.connect() as connection:
            connection.execute(text(f"DROP ROLE {role}"))
        admin.dispose()


def fill(url: str) -> None:
    """One done run with two evaluations (two episodes each) and one queued run: rows in runs,
    attempts, evaluations... (what the CLI's reading tests read)."""
    store = Store.open(url)
    store.submit("s", "spec", [tiny_run(0)])
    [claim] = store.claim("a", 60)
    store.submit("s", "spec", [tiny_run(0), tiny_run(1)])
    store.write_records(claim.attempt_id, [EvalRecord(0, 0, (1.0, 3.0)), EvalRecord(2000, 1000, (5.0, 9.0))])
    store.finish_attempt(claim.attempt_id, "done")
    store.close()
