"""Schema and opening: migrations equal the models, and every way of opening wrongly says one clear line."""

from __future__ import annotations

import os
import shutil
import sqlite3
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import text

from varstudy.store import Store, StoreError
from varstudy.store.engine import WAL_CHECKPOINT_PAGES
from varstudy.store.migrate import head_revision
from varstudy.store.models import Base

pytest_plugins = ("tests.store_support",)


def test_migrating_a_blank_database_gives_exactly_the_models(store: Store) -> None:
    with store.engine.connect() as connection:
        context = MigrationContext.configure(connection, opts={"compare_type": True})
        assert compare_metadata(context, Base.metadata) == []
        assert context.get_current_revision() == head_revision()


def test_sqlite_files_use_wal_foreign_keys_and_a_busy_timeout(tmp_path) -> None:  # type: ignore[no-untyped-def]
    store = Store.open(f"sqlite:///{tmp_path / 'v.db'}", busy_timeout_s=2.5)
    with store.engine.connect() as connection:
        assert connection.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert connection.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
        assert connection.exec_driver_sql("PRAGMA busy_timeout").scalar() == 2500
        assert connection.exec_driver_sql("PRAGMA wal_autocheckpoint").scalar() == WAL_CHECKPOINT_PAGES
    store.close()
    assert (tmp_path / "v.db-wal").exists() or sqlite3.connect(tmp_path / "v.db").execute(
        "PRAGMA journal_mode").fetchone() == ("wal",)


def test_the_default_url_is_varstudy_db_in_the_working_directory(tmp_path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("VARSTUDY_DB", raising=False)
    Store.open().close()
    assert (tmp_path / "varstudy.db").exists()
    monkeypatch.setenv("VARSTUDY_DB", f"sqlite:///{tmp_path / 'env.db'}")
    Store.open().close()
    assert (tmp_path / "env.db").exists()


@pytest.mark.parametrize(("url", "message"), [
    ("varstudy.db", r"malformed database URL 'varstudy.db': expected sqlite:///PATH.*did you mean sqlite:///varstudy.db"),
    ("sqlite:/x.db", "malformed database URL"),
    ("mysql://u@h/db", "unknown database 'mysql' in URL"),
    ("postgresql+psycopg://postgres@127.0.0.1:1/test", "cannot connect to PostgreSQL at postgresql"),
    ("sqlite:////nonexistent-dir/x/v.db", "cannot open SQLite database"),
])
def test_bad_urls_give_one_line_errors(url: str, message: str) -> None:
    with pytest.raises(StoreError, match=message) as caught:
        Store.open(url)
    assert "\n" not in str(caught.value)


def test_a_newer_schema_is_refused(tmp_path) -> None:  # type: ignore[no-untyped-def]
    url = f"sqlite:///{tmp_path / 'v.db'}"
    Store.open(url).close()
    with sqlite3.connect(tmp_path / "v.db") as connection:
        connection.execute("UPDATE alembic_version SET version_num = '0099_future'")
    with pytest.raises(StoreError, match="revision 0099_future, newer than this varstudy knows"):
        Store.open(url)


def test_a_foreign_database_is_refused(tmp_path) -> None:  # type: ignore[no-untyped-def]
    with sqlite3.connect(tmp_path / "other.db") as connection:
        connection.execute("CREATE TABLE people (name TEXT)")
    with pytest.raises(StoreError, match="is not a varstudy database"):
        Store.open(f"sqlite:///{tmp_path / 'other.db'}")


def test_a_locked_file_says_so(tmp_path) -> None:  # type: ignore[no-untyped-def]
    url = f"sqlite:///{tmp_path / 'v.db'}"
    store = Store.open(url, busy_timeout_s=0.1)
    holder = sqlite3.connect(tmp_path / "v.db", isolation_level=None)
    holder.execute("BEGIN EXCLUSIVE")
    try:
        with pytest.raises(StoreError, match="is locked by another process"):
            store.cancel("s")
        with store.engine.connect() as connection:  # nothing was written
            assert connection.execute(text("SELECT count(*) FROM studies")).scalar() == 0
    finally:
        holder.execute("ROLLBACK")
        holder.close()
        store.close()


def test_a_wheel_carries_the_migrations_and_migrates_a_new_database(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """A non-editable install (a wheel, as `pip install git+...` makes) must find the alembic scripts."""
    root = Path(__file__).resolve().parents[1]
    source = tmp_path / "src"  # a copy: setuptools writes build/ beside the sources
    source.mkdir()
    for name in ("pyproject.toml", "README.md", "agents", "varstudy"):
        copy = shutil.copytree if (root / name).is_dir() else shutil.copy
        copy(root / name, source / name, **({"ignore": shutil.ignore_patterns("__pycache__")}
                                             if (root / name).is_dir() else {}))
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                            "-w", str(tmp_path / "dist"), str(source)], capture_output=True, text=True)
    assert build.returncode == 0, build.stderr
    (wheel,) = (tmp_path / "dist").glob("varstudy-*.whl")
    with zipfile.ZipFile(wheel) as archive:
        names = set(archive.namelist())
        assert {"varstudy/migrations/env.py", "varstudy/migrations/script.py.mako",
                "varstudy/migrations/versions/0001_initial.py"} <= names
        archive.extractall(tmp_path / "site")
    database = tmp_path / "fresh.db"
    code = ("from varstudy.store.migrate import MIGRATIONS; from varstudy.store import Store; "
            f"print(MIGRATIONS); Store.open('sqlite:///{database}').close()")
    opened = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True,
                            env={**os.environ, "PYTHONPATH": str(tmp_path / "site")})
    assert opened.returncode == 0, opened.stderr
    assert opened.stdout.strip() == str(tmp_path / "site" / "varstudy" / "migrations")
    assert sqlite3.connect(database).execute("SELECT version_num FROM alembic_version").fetchone() == (head_revision(),)
