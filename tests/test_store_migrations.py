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
import setuptools
import sqlalchemy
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


ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("pyproject.toml", "README.md", "agents", "varstudy", "migrations")  # what a build reads


def _source_copy(tmp_path: Path) -> Path:
    """The sources a build reads, copied: setuptools writes build/ and *.egg-info beside them."""
    source = tmp_path / "src"
    source.mkdir()
    for name in SOURCES:
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, source / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy(ROOT / name, source / name)
    return source


def _fresh_venv(tmp_path: Path) -> Path:
    """A new virtualenv that sees this one's dependencies (torch, SQLAlchemy...) but not its varstudy:
    they come last on its path, through a .pth read after the install's own (`zz-`)."""
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    (site,) = venv.glob("lib/python*/site-packages")
    (site / "zz-dependencies.pth").write_text(str(Path(sqlalchemy.__file__).parents[1]) + "\n")
    return venv


def _pip(venv: Path, *args: str) -> None:
    """This pip, installing into `venv`, from local files only (no index)."""
    env = {**os.environ, "PYTHONPATH": str(Path(setuptools.__file__).parents[1])}  # the build backend
    done = subprocess.run([sys.executable, "-m", "pip", "--python", str(venv / "bin" / "python"), "install",
                           "-q", "--no-deps", "--no-index", "--no-build-isolation", *args],
                          capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr


def _migrate_from(venv: Path, tmp_path: Path) -> tuple[str, str]:
    """In `venv`, outside any checkout: where the alembic scripts are, and a new SQLite database migrated."""
    database = tmp_path / "fresh.db"
    code = ("import varstudy.migrations as m; from varstudy.store.migrate import MIGRATIONS; "
            "from varstudy.store import Store; "
            f"print(MIGRATIONS); print(m.__file__); Store.open('sqlite:///{database}').close()")
    env = {key: value for key, value in os.environ.items() if key != "PYTHONPATH"}
    opened = subprocess.run([str(venv / "bin" / "python"), "-c", code], cwd=tmp_path, capture_output=True,
                            text=True, env=env)
    assert opened.returncode == 0, opened.stderr
    revision = sqlite3.connect(database).execute("SELECT version_num FROM alembic_version").fetchone()
    assert revision == (head_revision(),)
    folder, init = opened.stdout.split()
    return folder, init


def test_a_wheel_carries_the_migrations_and_migrates_a_new_database(tmp_path: Path) -> None:
    """A non-editable install (a wheel, as `pip install git+...` makes) must find the alembic scripts,
    which live in the top-level migrations/ and install as varstudy/migrations/."""
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                            "--no-index", "-q", "-w", str(tmp_path / "dist"), str(_source_copy(tmp_path))],
                           capture_output=True, text=True)
    assert build.returncode == 0, build.stderr
    (wheel,) = (tmp_path / "dist").glob("varstudy-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    modules = {str(path.relative_to(ROOT)) for folder in ("agents", "varstudy", "migrations")
               for path in (ROOT / folder).rglob("*.py") if "__pycache__" not in path.parts}
    expected = {f"varstudy/{name}" if name.startswith("migrations/") else name for name in modules}
    expected |= {"varstudy/migrations/script.py.mako"}
    assert "varstudy/migrations/versions/0001_initial.py" in expected
    assert expected - names == set(), "pyproject.toml's packages miss these"
    venv = _fresh_venv(tmp_path)
    _pip(venv, str(wheel))
    folder, init = _migrate_from(venv, tmp_path)
    (site,) = venv.glob("lib/python*/site-packages")
    installed = site / "varstudy" / "migrations"
    assert folder == str(installed) and init == str(installed / "__init__.py")


def test_an_editable_install_maps_varstudy_migrations_onto_the_top_level_folder(tmp_path: Path) -> None:
    """`pip install -e .` (scripts/setup.sh, the images): `import varstudy.migrations` is migrations/."""
    source = _source_copy(tmp_path)
    venv = _fresh_venv(tmp_path)
    _pip(venv, "-e", str(source))
    folder, init = _migrate_from(venv, tmp_path)
    assert folder == str(source / "migrations") and init == str(source / "migrations" / "__init__.py")
