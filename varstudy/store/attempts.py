"""What an attempt leaves behind: record batches, checkpoints, and the carry-over of a dead attempt.

A batch is written in one transaction, so it lands whole or not at all. Rows are keyed by attempt
(episodes by episode index, evaluations by frame and episode, traces by update), and a batch that
is sent twice changes nothing (INSERT ... ON CONFLICT DO NOTHING). Only the running attempt of a
run may write; a lost attempt's late batches are refused.
"""

from __future__ import annotations

import functools
import itertools
import sqlite3
from collections.abc import Callable, Sequence
from typing import Any, cast

from sqlalchemy import Table, bindparam, case, func, insert, literal, select, update
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.engine import Dialect
from sqlalchemy.exc import DBAPIError
from sqlalchemy.orm import Session

from agents.records import (
    CheckpointRecord,
    Diverged,
    EpisodeRecord,
    EvalRecord,
    Record,
    RunSummary,
    TraceRecord,
)
from varstudy.store.clock import db_now
from varstudy.store.errors import AttemptEnded, StoreError
from varstudy.store.models import Attempt, Checkpoint, Episode, EvalEpisode, Evaluation, Run, Trace
from varstudy.store.records import ROW_COLUMNS, Row, episode_rows, eval_rows, trace_rows

RECORD_TABLES: tuple[Table, ...] = (Episode.__table__, EvalEpisode.__table__, Evaluation.__table__,  # type: ignore[assignment]
                                    Trace.__table__)


# rows per multi-row INSERT on SQLite (21 columns: well under its 32,766 variables)
SQLITE_ROWS_PER_INSERT = 250


def insert_ignoring_duplicates(session: Session, table: str, rows: Sequence[Row]) -> None:
    """Bulk INSERT of row tuples (ROW_COLUMNS order) that skips rows whose key exists, on either backend.

    A re-sent batch is a no-op. This is the hot path (millions of rows per study), so the driver
    gets plain tuples, never an ORM dict per row. On SQLite the rows go as multi-row INSERTs of
    SQLITE_ROWS_PER_INSERT rows (one statement step per 250 rows instead of one per row: faster than
    executemany, as bench/README.md's store figures show); psycopg's executemany pipelines its
    statements already.
    """
    connection = session.connection()
    dialect = connection.dialect
    if dialect.name != "sqlite":
        connection.exec_driver_sql(_insert_sql(dialect, table, 1), list(rows))
        return
    cursor = connection.connection.driver_connection.cursor()  # type: ignore[union-attr]
    try:
        for start in range(0, len(rows), SQLITE_ROWS_PER_INSERT):
            chunk = rows[start:start + SQLITE_ROWS_PER_INSERT]
            statement = _insert_sql(dialect, table, len(chunk))
            try:
                cursor.execute(statement, list(itertools.chain.from_iterable(chunk)))
            except (sqlite3.Error, OverflowError) as error:  # the raw cursor's: said as SQLAlchemy's are
                raise DBAPIError.instance(statement, None, error, sqlite3.Error) from error
    finally:
        cursor.close()


@functools.cache
def _insert_sql(dialect: Dialect, table: str, count: int) -> str:
    """Only a duplicate key is skipped (not INSERT OR IGNORE, which would also drop NOT NULL violations)."""
    quote = dialect.identifier_preparer.quote
    columns = ", ".join(quote(c) for c in ROW_COLUMNS[table])
    row = "(" + ", ".join(["?" if dialect.name == "sqlite" else "%s"] * len(ROW_COLUMNS[table])) + ")"
    return f"INSERT INTO {table} ({columns}) VALUES {', '.join([row] * count)} ON CONFLICT DO NOTHING"


def _driver_sql(session: Session, statement: str, parameters: tuple[Any, ...]) -> Any:
    """A fixed statement written with `?` marks, run as the driver's SQL (psycopg takes `%s`).

    The per-batch statements of the hot path go this way: SQLAlchemy's Core execution of even a
    cached statement costs more than the driver's work on a small batch.
    """
    connection = session.connection()
    if connection.dialect.name != "sqlite":
        statement = statement.replace("?", "%s")
    return connection.exec_driver_sql(statement, parameters)


def running_attempt(session: Session, attempt_id: int) -> tuple[str, str]:
    """(run_id, owner) of a running attempt; a missing or ended attempt is refused."""
    row = _driver_sql(
        session, "SELECT run_id, outcome, owner FROM attempts WHERE id = ?", (attempt_id,)
    ).first()
    if row is None:
        raise AttemptEnded(f"attempt {attempt_id} does not exist")
    run_id, outcome, owner = row
    if outcome != "running":
        raise AttemptEnded(f"attempt {attempt_id} of run {run_id} ended as {outcome!r}; "
                         "its records are refused (the run was reclaimed or finished)")
    return run_id, owner


_BUILDERS: dict[type, tuple[str, Callable[..., list[Row]]]] = {
    EpisodeRecord: ("episodes", episode_rows), EvalRecord: ("eval_episodes", eval_rows),
    TraceRecord: ("traces", trace_rows),
}


def write_records(session: Session, attempt_id: int, records: Sequence[Record]) -> None:
    """Write one batch of the loop's records for a running attempt (Core statements: this is the hot path)."""
    run_id, _ = running_attempt(session, attempt_id)
    buckets: dict[type, list[Any]] = {kind: [] for kind in _BUILDERS}
    frames = [0]
    for record in records:
        bucket = buckets.get(type(record))
        if bucket is not None:
            bucket.append(record)
        elif isinstance(record, (Diverged, RunSummary)):
            frames.append(record.frame)
        elif isinstance(record, CheckpointRecord):
            raise StoreError("write_records: a CheckpointRecord holds a payload, not a row; "
                             "save it and call add_checkpoint(attempt_id, frame, path, resumable)")
        else:
            raise StoreError(f"write_records: unknown record type {type(record).__name__}")
    for kind, bucket in buckets.items():
        if bucket:
            table, builder = _BUILDERS[kind]
            insert_ignoring_duplicates(session, table, builder(attempt_id, run_id, bucket))
            if kind is EvalRecord:
                summarise_evaluations(session, attempt_id, sorted({r.frame for r in bucket}))
            frames.append(max(bucket[0].frame, bucket[-1].frame))  # records come in frame order
    _driver_sql(session, "UPDATE runs SET frames_done = ? WHERE run_id = ? AND frames_done < ?",
                (max(frames), run_id, max(frames)))
    _driver_sql(session, "UPDATE attempts SET frames_done = ? WHERE id = ? AND coalesce(frames_done, -1) < ?",
                (max(frames), attempt_id, max(frames)))


def summarise_evaluations(session: Session, attempt_id: int, frames: Sequence[int] | None = None) -> None:
    """Insert the `evaluations` rows of an attempt's evaluations at `frames`.

    Each row is the episodes' mean, computed by the database. The mean is non-finite when an
    episode is: NaN if any is NaN or both infinities occur, else that infinity (the encoding of
    records.py). 0003_evaluations computes the same for old rows.
    """
    parameters: dict[str, Any] = {"p_attempt": attempt_id}
    if frames is not None:
        parameters["p_frames"] = list(frames)
    session.connection().execute(
        _summary_insert(session.get_bind().dialect.name, frames is not None), parameters
    )


@functools.cache
def _summary_insert(dialect: str, some_frames: bool) -> Any:
    e = EvalEpisode.__table__.c
    flagged = [func.sum(case((e.nonfinite == code, 1), else_=0)) for code in (1, 2, 3)]
    mask = case((func.count(e.nonfinite) == 0, None),
                ((flagged[0] > 0) | ((flagged[1] > 0) & (flagged[2] > 0)), 1),
                (flagged[1] > 0, 2), else_=3)
    summary = (select(e.attempt_id, func.min(e.run_id), e.frame, func.min(e.step), func.count(),
                      case((func.count(e.nonfinite) == 0, func.avg(e.episode_return)), else_=None),
                      func.min(e.random_action_prob), mask)
               .where(e.attempt_id == bindparam("p_attempt")).group_by(e.attempt_id, e.frame))
    if some_frames:
        summary = summary.where(e.frame.in_(bindparam("p_frames", expanding=True)))
    module = postgresql if dialect == "postgresql" else sqlite
    columns = [
        "attempt_id",
        "run_id",
        "frame",
        "step",
        "episodes",
        "mean_return",
        "random_action_prob",
        "nonfinite",
    ]
    return module.insert(Evaluation.__table__).from_select(columns, summary).on_conflict_do_nothing()


def add_checkpoint(session: Session, attempt_id: int, frame: int, path: str, resumable: bool) -> None:
    run_id, _ = running_attempt(session, attempt_id)
    session.execute(insert(Checkpoint).values(attempt_id=attempt_id, run_id=run_id, frame=frame,
                                              path=path, resumable=resumable, created_at=db_now()))


def latest_resumable_checkpoint(session: Session, run_id: str) -> tuple[int, int, str] | None:
    """(attempt_id, frame, path) of the run's latest resumable checkpoint from any attempt."""
    row = session.execute(
        select(Checkpoint.attempt_id, Checkpoint.frame, Checkpoint.path)
        .where(Checkpoint.run_id == run_id, Checkpoint.resumable.is_(True))
        .order_by(Checkpoint.frame.desc(), Checkpoint.attempt_id.desc()).limit(1)
    ).first()
    return None if row is None else (int(row[0]), int(row[1]), str(row[2]))


def checkpoint_path(session: Session, run_id: str, checkpoint: str) -> str | None:
    """Path of checkpoint "final" (the last non-resumable one) or "frame=N" of the run's completed attempt."""
    query = (select(Checkpoint.path).join(Run, Run.visible_attempt_id == Checkpoint.attempt_id)
             .where(Run.run_id == run_id))
    if checkpoint == "final":
        query = query.where(Checkpoint.resumable.is_(False)).order_by(Checkpoint.frame.desc())
    elif checkpoint.startswith("frame=") and checkpoint[6:].isdigit():
        query = query.where(Checkpoint.frame == int(checkpoint[6:])).order_by(Checkpoint.resumable)
    else:
        raise StoreError(f"checkpoint: expected 'final' or 'frame=N', found {checkpoint!r}")
    return session.scalars(query.limit(1)).first()


def carry_over(session: Session, from_attempt: int, to_attempt: int, up_to_frame: int) -> dict[str, int]:
    """Copy a dead attempt's records and checkpoints with frame <= up_to_frame into a resumed attempt."""
    source, (run_id, _) = session.get(Attempt, from_attempt), running_attempt(session, to_attempt)
    if source is None or source.run_id != run_id:
        raise StoreError(f"carry_over: attempt {from_attempt} is not an attempt of run {run_id}")
    copied = {}
    for table in (*RECORD_TABLES, cast(Table, Checkpoint.__table__)):
        names = [c.name for c in table.columns if c.name not in ("attempt_id", "id")]  # type: ignore[union-attr]
        chosen = select(literal(to_attempt), *[table.c[n] for n in names]).where(  # type: ignore[union-attr]
            table.c.attempt_id == from_attempt, table.c.frame <= up_to_frame)  # type: ignore[union-attr]
        session.execute(insert(table).from_select(["attempt_id", *names], chosen))  # type: ignore[arg-type]
        copied[table.name] = int(session.scalar(  # psycopg reports no rowcount for INSERT ... SELECT
            select(func.count()).select_from(table).where(table.c.attempt_id == to_attempt)) or 0)
    session.execute(update(Attempt).where(Attempt.id == to_attempt).values(resumed_from_frame=up_to_frame))
    return copied
