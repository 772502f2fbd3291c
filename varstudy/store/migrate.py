"""Schema versions: alembic run from code, so it works from any directory and without an alembic.ini.

Opening a store compares the database's revision with the head of `migrations/versions` (optuna's
`_VersionManager`): a blank database is migrated to head (when the command may create one; else it
is NoDatabase, and nothing is written into it); one behind head raises a StoreError that says the
exact command to run; one from a newer varstudy (an unknown revision) is refused.

Alembic is imported only to migrate, or to explain a mismatch: a store opened at head (every read
command) compares the `alembic_version` row with the head read from the scripts' `revision =` and
`down_revision =` lines, which costs no alembic import (tests/test_store_migrations.py checks that
it finds alembic's head).
"""

from __future__ import annotations

import functools
import importlib.util
import re
from pathlib import Path
from typing import TYPE_CHECKING

from sqlalchemy import Connection, Engine, inspect, text

from varstudy.store.engine import WRITE, describe
from varstudy.store.errors import NoDatabase, StoreError

if TYPE_CHECKING:
    from alembic.config import Config


def _migrations_folder() -> Path:
    """The alembic scripts: `migrations/` beside the package in a source checkout (the one on the path
    wins over another checkout's editable install), else the installed package `varstudy.migrations`
    (a wheel's varstudy/migrations/, or the folder that pyproject.toml maps it onto)."""
    checkout = Path(__file__).resolve().parents[2]
    if (checkout / "migrations" / "env.py").is_file() and (checkout / "pyproject.toml").is_file():
        return checkout / "migrations"
    spec = importlib.util.find_spec("varstudy.migrations")
    assert spec is not None and spec.origin is not None, "varstudy is installed without its migrations"
    return Path(spec.origin).parent


MIGRATIONS = _migrations_folder()


def alembic_config(connection: Connection | None = None) -> Config:
    from alembic.config import Config

    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS))
    config.attributes["connection"] = connection
    return config


def head_revision() -> str:
    from alembic.script import ScriptDirectory

    head = ScriptDirectory.from_config(alembic_config()).get_current_head()
    assert head is not None, f"no migrations under {MIGRATIONS}"
    return head


_ASSIGNED = re.compile(r"^(revision|down_revision)\s*=\s*(?:['\"]([^'\"]+)['\"]|None)\s*$", re.MULTILINE)


@functools.cache
def scripted_head() -> str | None:
    """The head as the scripts' `revision` / `down_revision` lines give it, without alembic; None when
    they do not name one head plainly (a merge, a tuple, a branch): then ask alembic (head_revision)."""
    revisions: set[str] = set()
    downs: set[str] = set()
    for script in (MIGRATIONS / "versions").glob("*.py"):
        text = script.read_text(encoding="utf-8")
        found: dict[str, str | None] = {match[1]: match[2] for match in _ASSIGNED.finditer(text)}
        revision, down = found.get("revision"), found.get("down_revision", "")
        if revision is None or down == "":  # not both lines, plainly
            return None
        revisions.add(revision)
        if down is not None:
            downs.add(down)
    heads = revisions - downs
    return heads.pop() if len(heads) == 1 else None


def current_revision(engine: Engine) -> str | None:
    """The `alembic_version` row (None: a blank database), read as alembic reads it, with plain SQL."""
    with engine.connect() as connection:
        if not inspect(connection).has_table("alembic_version"):
            return None
        versions = connection.execute(text("SELECT version_num FROM alembic_version")).scalars().all()
    if len(versions) > 1:
        raise StoreError(f"{describe(engine.url)} has {len(versions)} alembic_version rows "
                         f"({', '.join(versions)}); varstudy's schema has one head")
    return versions[0] if versions else None


def upgrade(engine: Engine, revision: str = "head") -> None:
    """Migrate to `revision` in one transaction (PostgreSQL; SQLite batch steps commit as they go)."""
    with engine.execution_options(**{WRITE: True}).begin() as connection:
        if connection.dialect.name == "postgresql":  # two processes opening a blank database: one migrates
            connection.execute(text("SELECT pg_advisory_xact_lock(7327301)"))
        from alembic import command

        command.upgrade(alembic_config(connection), revision)


def check_revision(engine: Engine, *, migrate_blank: bool = True) -> None:
    """Migrate a blank database; refuse one behind head or ahead of it with the command to run."""
    current = current_revision(engine)
    if current is not None and current == scripted_head():
        return  # the common case, without importing alembic
    head = head_revision()
    if current == head:
        return
    where = describe(engine.url)
    if current is None:
        tables = set(inspect(engine).get_table_names())
        if tables:
            raise StoreError(
                f"{where} is not a varstudy database (it has tables {', '.join(sorted(tables)[:3])}, "
                "and no alembic_version); point --db at another database"
            )
        if not migrate_blank:
            raise NoDatabase(f"{where} holds no varstudy database (it is blank); create one with "
                             f"`varstudy db upgrade --db {where}` (or submit a study to it)")
        upgrade(engine)
        return
    from alembic.script import ScriptDirectory

    known = {script.revision for script in ScriptDirectory.from_config(alembic_config()).walk_revisions()}
    if current not in known:
        raise StoreError(f"{where} is at schema revision {current}, newer than this varstudy knows "
                         f"(head {head}); upgrade varstudy to open it")
    raise StoreError(f"{where} is at schema revision {current}, behind this varstudy's {head}; "
                     f"run: varstudy db upgrade --db {where}")


def upgrade_database(url: str | None) -> tuple[str, str | None, str]:
    """`varstudy db upgrade`: migrate the database at `url` (a blank one is created); returns (the URL
    as shown, the revision before, the revision after). A connection failure is one StoreError."""
    from sqlalchemy.exc import SQLAlchemyError

    from varstudy.store.engine import make_engine, resolve_url
    from varstudy.store.session import driver_error, session_scope

    engine = make_engine(resolve_url(url))
    try:
        with session_scope(engine):  # maps a connection failure to a one-line error
            pass
        try:
            before = current_revision(engine)
            upgrade(engine)
            return describe(engine.url), before, current_revision(engine) or head_revision()
        except SQLAlchemyError as error:
            raise driver_error(engine, error) from None
    finally:
        engine.dispose()


def database_revision(url: str | None) -> tuple[str, str | None]:
    """`varstudy db current`: (the URL as shown, its revision; None when blank), read only (a missing
    SQLite file is NoDatabase, and nothing is created)."""
    from sqlalchemy.exc import SQLAlchemyError

    from varstudy.store.engine import make_engine, resolve_url
    from varstudy.store.session import driver_error, session_scope

    engine = make_engine(resolve_url(url), read_only=True)
    try:
        with session_scope(engine):
            pass
        try:
            return describe(engine.url), current_revision(engine)
        except SQLAlchemyError as error:
            raise driver_error(engine, error) from None
    finally:
        engine.dispose()
