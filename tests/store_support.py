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


def readme_reader_recipe(role: str, schema: str) -> list[str]:
    """The statements of the README's reader-role recipe (Querying runs), for `role` and `schema`."""
    import re
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    [recipe] = re.findall(r"```plpgsql\n(.*?)```", readme, flags=re.S)
    recipe = recipe.replace("varstudy_reader", role).replace("SCHEMA public", f"SCHEMA {schema}")
    return [statement.strip() for statement in recipe.split(";")[:-1]]


def url_schema(url: str) -> str:
    """The schema a fresh_pg_url URL's search_path names (`public` for a plain URL)."""
    options = str(make_url(url).query.get("options", ""))
    return options.split("search_path=", 1)[1] if "search_path=" in options else "public"


@contextmanager
def pg_reader(url: str) -> Iterator[str]:
    """`url` as a new login role made by the README's recipe, the role `varstudy sql` runs as.

    Roles are shared by the whole server, so the name is unique and the role is dropped after (its
    grants first: DROP OWNED in the database the recipe ran in). The recipe's REVOKE from PUBLIC
    changes only `url`'s database (function privileges are per database).
    """
    role = f"vs_reader_{uuid.uuid4().hex[:10]}"
    admin = create_engine(make_url(url).set(query={}), isolation_level="AUTOCOMMIT")
    with admin.connect() as connection:
        for statement in readme_reader_recipe(role, url_schema(url)):
            connection.execute(text(statement))
    try:
        yield make_url(url).set(username=role).render_as_string(hide_password=False)
    finally:
        with admin.connect() as connection:
            connection.execute(text(f"DROP OWNED BY {role}"))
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
