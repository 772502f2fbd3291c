"""Loaders: tidy pandas frames for the analysis, one row per record, only from completed attempts.

Layouts (columns in this order; README "Querying runs" documents each):

- runs:     run_id, study, method, variant, task, seed, init_seed, data_seed, status, kind,
            random_action_prob, lr, obs, frames_done, config (JSON text)
- evals:    run_id, method, variant, task, seed, init_seed, data_seed, frame, episode (0..n-1 within
            the evaluation), episode_return, random_action_prob
- episodes: run_id, method, variant, task, seed, frame, step, episode, reward, length
- traces:   run_id, method, variant, task, seed, frame, step, update, <every TraceRecord metric>

Record rows are those of each run's visible attempt (runs.visible_attempt_id: the attempt that
completed as done or diverged), so a crashed or retried attempt never shows. Rows are sorted by
run_id then frame (then episode / update). Non-finite values come back as NaN / inf.
"""

from __future__ import annotations

from typing import Any

import pandas as pd
from sqlalchemy import Select, Table, func, select
from sqlalchemy.orm import Session

from varstudy.store.models import TRACE_METRICS, Episode, EvalEpisode, Run, StudyRun, Trace
from varstudy.store.records import FLOAT_COLUMNS, restore_nonfinite

RUN_COLUMNS = ("run_id", "study", "method", "variant", "task", "seed", "init_seed", "data_seed", "status", "kind",
               "random_action_prob", "lr", "obs", "frames_done", "config")
EVAL_COLUMNS = ("run_id", "method", "variant", "task", "seed", "init_seed", "data_seed", "frame", "episode",
                "episode_return", "random_action_prob")
EPISODE_COLUMNS = ("run_id", "method", "variant", "task", "seed", "frame", "step", "episode", "reward", "length")
TRACE_COLUMNS = ("run_id", "method", "variant", "task", "seed", "frame", "step", "update", *TRACE_METRICS)
_META = ("run_id", "method", "variant", "task", "seed", "init_seed", "data_seed")


def _frame(session: Session, query: Select[Any]) -> pd.DataFrame:
    result = session.execute(query)
    return pd.DataFrame(result.fetchall(), columns=list(result.keys()))


def load_runs(session: Session, study: str | None) -> pd.DataFrame:
    columns = [Run.__table__.c[name] if name != "study" else StudyRun.study for name in RUN_COLUMNS]
    query = select(*columns).join(Run, Run.run_id == StudyRun.run_id)
    if study is not None:
        query = query.where(StudyRun.study == study)
    frame = _frame(session, query.order_by(StudyRun.study, Run.run_id))
    return frame.reindex(columns=list(RUN_COLUMNS))


def _visible_meta(session: Session, study: str) -> pd.DataFrame:
    """Run labels keyed by the visible attempt id, for the study's completed runs."""
    query = (select(Run.visible_attempt_id.label("attempt_id"), *[Run.__table__.c[n] for n in _META])
             .join(StudyRun, StudyRun.run_id == Run.run_id)
             .where(StudyRun.study == study, Run.visible_attempt_id.is_not(None)))
    return _frame(session, query)


def _load_records(session: Session, study: str, table: Table, columns: tuple[str, ...],
                  order: tuple[str, ...]) -> pd.DataFrame:
    meta = _visible_meta(session, study)
    own = [c for c in columns if c not in _META]
    query = (select(table.c.attempt_id, *[table.c[c] for c in own], table.c.nonfinite)
             .join(Run, Run.visible_attempt_id == table.c.attempt_id)
             .join(StudyRun, StudyRun.run_id == Run.run_id).where(StudyRun.study == study))
    rows = restore_nonfinite(_frame(session, query), FLOAT_COLUMNS[table.name])
    frame = meta.merge(rows, on="attempt_id", how="inner", sort=False)
    frame = frame.sort_values(["run_id", *order], kind="stable", ignore_index=True)
    return frame.reindex(columns=list(columns))


def load_evals(session: Session, study: str) -> pd.DataFrame:
    return _load_records(session, study, EvalEpisode.__table__, EVAL_COLUMNS, ("frame", "episode"))  # type: ignore[arg-type]


def load_episodes(session: Session, study: str) -> pd.DataFrame:
    return _load_records(session, study, Episode.__table__, EPISODE_COLUMNS, ("episode",))  # type: ignore[arg-type]


def load_traces(session: Session, study: str) -> pd.DataFrame:
    return _load_records(session, study, Trace.__table__, TRACE_COLUMNS, ("update",))  # type: ignore[arg-type]


def status(session: Session, study: str | None) -> pd.DataFrame:
    """Run counts per method, variant, task and status, with frames done out of frames budgeted."""
    query = select(Run.method, Run.variant, Run.task, Run.status, func.count().label("runs"),
                   func.sum(Run.frames_done).label("frames_done"),
                   func.sum(Run.budget_frames).label("budget_frames"))
    if study is not None:
        query = query.where(Run.run_id.in_(select(StudyRun.run_id).where(StudyRun.study == study)))
    query = query.group_by(Run.method, Run.variant, Run.task, Run.status)
    return _frame(session, query.order_by(Run.method, Run.variant, Run.task, Run.status))
