"""The queue's state in a few rows: counts, leases and attempt spans for `status`, the live view and the
scheduler's progress, and the run list of `varstudy runs`.

Plain frozen rows, not frames: these reads return dozens of rows, and a read command that answers
from them should not pay for importing pandas (loaders.py builds the analysis frames, some from the
same queries).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from sqlalchemy import Select, case, func, select
from sqlalchemy.orm import Session

from varstudy.columns import RUN_COLUMNS
from varstudy.store.clock import db_now
from varstudy.store.models import Attempt, Run, Study, StudyRun


@dataclass(frozen=True, slots=True)
class StatusRow:
    """How many runs of one method, variant and task have one status, and their frames."""

    method: str
    variant: str
    task: str
    status: str
    runs: int
    frames_done: int  # summed over the runs
    budget_frames: int


@dataclass(frozen=True, slots=True)
class LeaseRow:
    """A running run with its lease, and the database's clock when it was read."""

    run_id: str
    method: str
    task: str
    seed: int
    attempts: int  # the number of the running attempt
    lease_owner: str | None
    lease_expires_at: float | None
    now: float


@dataclass(frozen=True, slots=True)
class AttemptSpan:
    """When an attempt of a train run ran (a running one: until now, or its lease's end if earlier), and the
    frames it trained past the checkpoint it resumed from."""

    started_at: float
    end: float
    frames_trained: int


def _in_study(query: Select, column: Any, study: str | None) -> Select:
    return query if study is None else query.where(column.in_(select(StudyRun.run_id)
                                                              .where(StudyRun.study == study)))


def _equal(query: Select, equal: dict[str, str | None]) -> Select:
    for name, value in equal.items():
        if value is not None:
            query = query.where(Run.__table__.c[name] == value)
    return query


def status(session: Session, study: str | None) -> list[StatusRow]:
    """Run counts per method, variant, task and status, sorted by them."""
    query = select(Run.method, Run.variant, Run.task, Run.status, func.count(),
                   func.sum(Run.frames_done), func.sum(Run.budget_frames))
    query = _in_study(query, Run.run_id, study).group_by(Run.method, Run.variant, Run.task, Run.status)
    rows = session.execute(query.order_by(Run.method, Run.variant, Run.task, Run.status))
    return [StatusRow(m, v, t, s, int(n), int(done or 0), int(budget or 0))
            for m, v, t, s, n, done, budget in rows]


def leases(session: Session, study: str | None) -> list[LeaseRow]:
    """The running runs (of the study), one row each, soonest-expiring first."""
    query = select(Run.run_id, Run.method, Run.task, Run.seed, Run.attempts, Run.lease_owner,
                   Run.lease_expires_at, db_now()).where(Run.status == "running")
    rows = session.execute(_in_study(query, Run.run_id, study).order_by(Run.lease_expires_at, Run.run_id))
    return [LeaseRow(r, m, t, int(seed), int(n), owner, None if ends is None else float(ends), float(now))
            for r, m, t, seed, n, owner, ends, now in rows]


def attempt_spans(session: Session, study: str | None) -> list[AttemptSpan]:
    """Every attempt of the study's train runs."""
    end = case((Attempt.outcome != "running", Attempt.ended_at),
               (Run.lease_expires_at < db_now(), Run.lease_expires_at), else_=db_now())
    trained = func.coalesce(Attempt.frames_done, 0) - func.coalesce(Attempt.resumed_from_frame, 0)
    query = (select(Attempt.started_at, end, trained)
             .join(Run, Run.run_id == Attempt.run_id).where(Run.kind == "train"))
    rows = session.execute(_in_study(query, Attempt.run_id, study))
    return [AttemptSpan(float(start), float(stop), int(frames)) for start, stop, frames in rows]


def runs_query(study: str | None, run_ids: Sequence[str] | None = None, **equal: str | None) -> Select:
    """The runs layout (columns.RUN_COLUMNS), one row per run and study it belongs to, sorted by study and
    run_id; `equal`: column=value conditions on the runs table (None: no condition)."""
    columns = [Run.__table__.c[name] if name != "study" else StudyRun.study for name in RUN_COLUMNS]
    query = select(*columns).join(Run, Run.run_id == StudyRun.run_id)
    if study is not None:
        query = query.where(StudyRun.study == study)
    if run_ids is not None:
        query = query.where(Run.run_id.in_(list(run_ids)))
    return _equal(query, equal).order_by(StudyRun.study, Run.run_id)


FAILURE_COLUMNS = ("run_id", "method", "task", "seed", "attempts", "failures", "losses", "error")


def failures(session: Session, study: str | None, **equal: str | None) -> list[tuple]:
    """Failed runs (FAILURE_COLUMNS) with the error of their last failed attempt, a traceback; `equal`:
    column=value filters as in runs_query."""
    query = select(*(Run.__table__.c[name] for name in FAILURE_COLUMNS)).where(Run.status == "failed")
    query = _in_study(_equal(query, equal), Run.run_id, study).order_by(Run.method, Run.task, Run.seed)
    return [tuple(row) for row in session.execute(query)]


def study_names(session: Session) -> list[str]:
    """Every study of the database (submitted or imported), by name."""
    return list(session.scalars(select(Study.name).order_by(Study.name)))
