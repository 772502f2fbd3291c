"""What an attempt leaves behind: record batches, checkpoints, and the carry-over of a dead attempt.

A batch is written in one transaction, so it lands whole or not at all. Rows are keyed by attempt
(episodes by episode index, evaluations by frame and episode, traces by update), and a batch that
is sent twice changes nothing (INSERT ... ON CONFLICT DO NOTHING). Only the running attempt of a
run may write; a lost attempt's late batches are refused.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from sqlalchemy import Table, func, insert, literal, select, update
from sqlalchemy.dialects import postgresql, sqlite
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
from varstudy.store.errors import StoreError
from varstudy.store.models import Attempt, Checkpoint, Episode, EvalEpisode, Run, Trace
from varstudy.store.records import episode_rows, eval_rows, trace_rows

RECORD_TABLES: tuple[Table, ...] = (Episode.__table__, EvalEpisode.__table__, Trace.__table__)  # type: ignore[assignment]


def insert_ignoring_duplicates(session: Session, table: Table) -> Any:
    """INSERT that skips rows whose key exists: a re-sent batch is a no-op, on either backend."""
    dialect = session.get_bind().dialect.name
    module = postgresql if dialect == "postgresql" else sqlite
    return module.insert(table).on_conflict_do_nothing()


def running_attempt(session: Session, attempt_id: int) -> Attempt:
    attempt = session.get(Attempt, attempt_id)
    if attempt is None:
        raise StoreError(f"attempt {attempt_id} does not exist")
    if attempt.outcome != "running":
        raise StoreError(f"attempt {attempt_id} of run {attempt.run_id} ended as {attempt.outcome!r}; "
                         "its records are refused (the run was reclaimed or finished)")
    return attempt


def write_records(session: Session, attempt_id: int, records: Sequence[Record]) -> None:
    """Write one batch of the loop's records for a running attempt."""
    attempt = running_attempt(session, attempt_id)
    by_type: dict[type, list[Any]] = {EpisodeRecord: [], EvalRecord: [], TraceRecord: []}
    last_frame = 0
    for record in records:
        if isinstance(record, CheckpointRecord):
            raise StoreError("write_records: a CheckpointRecord holds a payload, not a row; "
                             "save it and call add_checkpoint(attempt_id, frame, path, resumable)")
        if type(record) in by_type:
            by_type[type(record)].append(record)
        elif not isinstance(record, (Diverged, RunSummary)):
            raise StoreError(f"write_records: unknown record type {type(record).__name__}")
        last_frame = max(last_frame, record.frame)
    run_id = attempt.run_id
    for table, rows in ((Episode.__table__, episode_rows(attempt_id, run_id, by_type[EpisodeRecord])),
                        (EvalEpisode.__table__, eval_rows(attempt_id, run_id, by_type[EvalRecord])),
                        (Trace.__table__, trace_rows(attempt_id, run_id, by_type[TraceRecord]))):
        if rows:
            session.execute(insert_ignoring_duplicates(session, table), rows)  # type: ignore[arg-type]
    if last_frame:
        session.execute(update(Run).where(Run.run_id == run_id, Run.frames_done < last_frame)
                        .values(frames_done=last_frame))


def add_checkpoint(session: Session, attempt_id: int, frame: int, path: str, resumable: bool) -> None:
    attempt = running_attempt(session, attempt_id)
    session.execute(insert(Checkpoint).values(attempt_id=attempt_id, run_id=attempt.run_id, frame=frame,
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
    source, target = session.get(Attempt, from_attempt), running_attempt(session, to_attempt)
    if source is None or source.run_id != target.run_id:
        raise StoreError(f"carry_over: attempt {from_attempt} is not an attempt of run {target.run_id}")
    copied = {}
    for table in (*RECORD_TABLES, Checkpoint.__table__):
        names = [c.name for c in table.columns if c.name not in ("attempt_id", "id")]  # type: ignore[union-attr]
        chosen = select(literal(to_attempt), *[table.c[n] for n in names]).where(  # type: ignore[union-attr]
            table.c.attempt_id == from_attempt, table.c.frame <= up_to_frame)  # type: ignore[union-attr]
        session.execute(insert(table).from_select(["attempt_id", *names], chosen))  # type: ignore[arg-type]
        copied[table.name] = session.scalar(  # psycopg reports no rowcount for INSERT ... SELECT
            select(func.count()).select_from(table).where(table.c.attempt_id == to_attempt))  # type: ignore[union-attr]
    session.execute(update(Attempt).where(Attempt.id == to_attempt).values(resumed_from_frame=up_to_frame))
    return copied
