"""Which database, and how to connect to it: URL resolution and per-backend connection settings.

`None` means `$VARSTUDY_DB`, else `sqlite:///varstudy.db` in the working directory. SQLite files are
opened with WAL (readers never block the writer), `synchronous=NORMAL`, foreign keys on and a busy
timeout. NORMAL under WAL syncs at checkpoints instead of at every commit (the record batches'
write rate): a crashed process loses no committed batch and the file is never corrupted, but a
power loss or OS crash may roll back the last transactions committed before it. Write
transactions start with BEGIN IMMEDIATE so two writers queue on the lock instead of failing on a
stale snapshot. The WAL is copied back into the file every WAL_CHECKPOINT_PAGES pages (40 MB)
rather than SQLite's 1,000: ten times fewer checkpoint syncs (bench/store.py measures the record
writes). Read-only engines (`varstudy sql`) open the file with mode=ro, also from a
folder they cannot write. PostgreSQL goes through psycopg 3 on the same code path. Every way of
getting the URL wrong is a one-line StoreError.

Only commands that store something create a database: an engine made with `create=False` opens
an SQLite file with `mode=rw` (or `mode=ro` when read-only), so a missing file is an error, never
a new empty file, and it leaves the journal mode as the file has it. A PostgreSQL URL must name its
database: without one libpq would connect to the user's default database and the schema would be
written there.
"""

from __future__ import annotations

import os
import sqlite3
from pathlib import Path
from typing import Any
from urllib.parse import quote

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import URL, make_url
from sqlalchemy.exc import ArgumentError, NoSuchModuleError
from sqlalchemy.pool import StaticPool

from varstudy.store.errors import BadInput, NoDatabase, StoreError

DEFAULT_URL = "sqlite:///varstudy.db"
URL_HELP = "expected sqlite:///PATH, sqlite:// (in memory) or postgresql+psycopg://USER@HOST:PORT/DB"
WRITE = "varstudy_write"  # execution option: this connection's transactions write
WAL_CHECKPOINT_PAGES = 10_000  # 4 KiB pages: the WAL grows to ~40 MB between checkpoints


def resolve_url(url: str | None) -> str:
    """The URL given, else $VARSTUDY_DB, else a SQLite file in the working directory."""
    if url is not None and not url.strip():
        raise BadInput(f"empty database URL: {URL_HELP}")
    return url or os.environ.get("VARSTUDY_DB") or DEFAULT_URL


def parse_url(text: str) -> URL:
    """Parse and check a database URL; `postgresql://` means psycopg 3."""
    if "://" not in text:
        raise BadInput(f"malformed database URL {text!r}: {URL_HELP} (did you mean sqlite:///{text}?)")
    try:
        url = make_url(text)
    except ArgumentError:
        raise BadInput(f"malformed database URL {text!r}: {URL_HELP}") from None
    except ValueError:  # SQLAlchemy's int() of a port that is not a number
        raise BadInput(f"malformed database URL {text!r}: its port is not a number; {URL_HELP}") from None
    if url.port is not None and not 0 < url.port < 65536:
        raise BadInput(f"malformed database URL {text!r}: port {url.port} is not in 1..65535; {URL_HELP}")
    if url.drivername in ("postgresql", "postgres", "postgresql+psycopg"):
        if not url.database:
            raise BadInput(f"database URL {describe(url)} names no database (libpq would use the user's "
                             f"default one); add it: {describe(url.set(database='DB'))}")
        return url.set(drivername="postgresql+psycopg")
    if url.drivername in ("sqlite", "sqlite+pysqlite"):
        return url
    raise BadInput(f"unknown database {url.drivername!r} in URL {text!r}: {URL_HELP}")


def make_engine(text: str, *, busy_timeout_s: float = 30.0, read_only: bool = False,
                create: bool = True) -> Engine:
    """An engine for `text` with this project's connection settings; `create=False` (implied by
    `read_only`): an SQLite file must exist already (NoDatabase otherwise)."""
    url = parse_url(text)
    try:
        if url.get_backend_name() == "sqlite":
            return _sqlite_engine(url, busy_timeout_s, read_only, create and not read_only)
        return _postgres_engine(url, busy_timeout_s, read_only)
    except NoSuchModuleError as error:  # pragma: no cover - psycopg missing from the install
        raise StoreError(f"cannot load the database driver for {text!r}: {error}") from None


def describe(url: URL) -> str:
    """The URL as a person wrote it (password hidden; an SQLite `file:` URI shown as its path)."""
    database = url.database or ""
    if url.get_backend_name() == "sqlite" and database.startswith("file:") and url.query.get("uri"):
        url = url.set(database=database.removeprefix("file:"), query={})
    return url.render_as_string(hide_password=True)


def open_read_only(path: str, busy_timeout_s: float) -> sqlite3.Connection:
    """The SQLite file at `path` opened read-only (mode=ro), whatever characters its name holds.

    A WAL database needs its -shm index, which SQLite cannot create in a folder it may not write:
    when the file has no -wal either, every committed page is in the file itself, and SQLite reads
    it as immutable instead (a -wal without its -shm cannot be read safely: that open fails).
    """
    uri = f"file:{quote(os.path.abspath(path))}?mode=ro"  # '#', '?', '%' and spaces are escaped
    connection = sqlite3.connect(uri, uri=True, timeout=busy_timeout_s)
    try:
        connection.execute("SELECT 1 FROM sqlite_master LIMIT 1")  # SQLite opens the file on first read
        return connection
    except sqlite3.OperationalError as error:
        connection.close()
        # no -shm and no right to make one: "unable to open" (a folder it may not write) or, for a
        # user who may not write the file either, "attempt to write a readonly database"
        refused = any(s in str(error) for s in ("unable to open", "readonly database"))
        if not refused or not os.path.isfile(path):
            raise
        if os.path.exists(f"{path}-wal"):
            raise sqlite3.OperationalError(
                f"cannot read its write-ahead log {path}-wal without the -shm index beside it, "
                "which SQLite may not create in that folder (copy the .db and .db-wal "
                "files to a folder you can write, or let the writer finish)"
            ) from None
    return sqlite3.connect(f"{uri}&immutable=1", uri=True, timeout=busy_timeout_s)


def is_in_memory(url: URL) -> bool:
    """An SQLite URL without a file: its database lives and dies with one process."""
    return url.get_backend_name() == "sqlite" and url.database in (None, "", ":memory:")


def require_file(url: URL) -> None:
    """NoDatabase unless the SQLite URL's file exists and is a file (said with how to create one)."""
    path = Path(url.database or "")
    if path.is_file():
        return
    problem = "is a directory, not a database file" if path.is_dir() else "does not exist"
    raise NoDatabase(f"no database at {path}: the file {problem}; create one with "
                     f"`varstudy db upgrade --db {describe(url)}` (or submit a study to it)")


def _sqlite_engine(url: URL, busy_timeout_s: float, read_only: bool, create: bool) -> Engine:
    in_memory = is_in_memory(url)
    if not create and not in_memory:
        require_file(url)  # a clear message; mode=ro (open_read_only) or mode=rw is the guarantee
        if not read_only:  # an existing file, opened read-write: SQLite creates nothing
            path = quote(os.path.abspath(str(url.database)))  # '#', '?', '%' and spaces escaped
            url = url.set(database=f"file:{path}", query={"mode": "rw", "uri": "true"})
    kwargs: dict[str, Any] = {"connect_args": {"timeout": busy_timeout_s}}
    if in_memory:  # one shared connection, or every session would see its own empty database
        kwargs.update(poolclass=StaticPool, connect_args={"check_same_thread": False})
    elif read_only:  # the engine keeps the user's URL (messages show it); the file opens read-only
        path = str(url.database)
        kwargs["creator"] = lambda: open_read_only(path, busy_timeout_s)
    engine = create_engine(url, **kwargs)

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection: Any, record: Any) -> None:
        dbapi_connection.isolation_level = None  # we issue BEGIN ourselves (see _on_begin)
        cursor = dbapi_connection.cursor()
        if not in_memory and create:  # WAL is a property of the file, set once when it is created
            cursor.execute("PRAGMA journal_mode=WAL")
        if not in_memory and not read_only:
            cursor.execute("PRAGMA synchronous=NORMAL")  # with WAL: a crashed process loses no commit
            cursor.execute(f"PRAGMA wal_autocheckpoint={WAL_CHECKPOINT_PAGES}")
        if read_only:  # besides mode=ro: an in-memory database cannot be written either
            cursor.execute("PRAGMA query_only=ON")
        cursor.execute("PRAGMA foreign_keys=ON")
        cursor.execute(f"PRAGMA busy_timeout={int(busy_timeout_s * 1000)}")
        cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(connection: Any) -> None:
        write = connection.get_execution_options().get(WRITE, False)
        connection.exec_driver_sql("BEGIN IMMEDIATE" if write else "BEGIN")

    return engine


def _postgres_engine(url: URL, busy_timeout_s: float, read_only: bool) -> Engine:
    """psycopg with a connect timeout, and `lock_timeout` as SQLite's busy timeout: a table another
    session locked is waited for that long, then refused (StoreUnavailable), never waited on forever."""
    given = url.query.get("options", "")  # keep options the URL already sets (e.g. a search_path)
    options = [
        given if isinstance(given, str) else " ".join(given),
        f"-c lock_timeout={int(busy_timeout_s * 1000)}",
    ]
    if read_only:
        options.append("-c default_transaction_read_only=on")
    connect_args: dict[str, Any] = {"connect_timeout": 5, "options": " ".join(o for o in options if o)}
    return create_engine(url, connect_args=connect_args, pool_pre_ping=True)
