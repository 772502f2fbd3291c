"""Loaders: tidy pandas frames for the analysis, one row per record, only from completed attempts.

Layouts (columns in this order; README "Querying runs" documents each):

- runs:     run_id, study, method, variant, task, seed, init_seed, data_seed, status, kind,
            random_action_prob, lr, obs, frames_done, config (JSON text)
- evals:    run_id, method, variant, task, seed, init_seed, data_seed, frame, episode (0..n-1 within
            the evaluation), episode_return, random_action_prob
- eval_means: run_id, method, variant, task, seed, init_seed, data_seed, frame, episodes (how many),
            mean_return (their mean; NaN/inf when an episode is), random_action_prob
- episodes: run_id, method, variant, task, seed, frame, step, episode, reward, length
- traces:   run_id, method, variant, task, seed, frame, step, update, <every TraceRecord metric>

Record rows are those of each run's visible attempt (runs.visible_attempt_id: the attempt that
completed as done or diverged), so a crashed or retried attempt never shows. Rows are sorted by
run_id then frame (then episode / update). Non-finite values come back as NaN / inf.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd
from sqlalchemy import Executable, Table, func, select
from sqlalchemy.orm import Session

from varstudy.store.errors import StoreError
from varstudy.store.models import TRACE_METRICS, Episode, EvalEpisode, Evaluation, Run, StudyRun, Trace
from varstudy.store.records import FLOAT_COLUMNS, restore_nonfinite

RUN_COLUMNS = ("run_id", "study", "method", "variant", "task", "seed", "init_seed", "data_seed", "status", "kind",
               "random_action_prob", "lr", "obs", "frames_done", "config")
EVAL_COLUMNS = ("run_id", "method", "variant", "task", "seed", "init_seed", "data_seed", "frame", "episode",
                "episode_return", "random_action_prob")
EVAL_MEAN_COLUMNS = ("run_id", "method", "variant", "task", "seed", "init_seed", "data_seed", "frame", "episodes",
                     "mean_return", "random_action_prob")
EPISODE_COLUMNS = ("run_id", "method", "variant", "task", "seed", "frame", "step", "episode", "reward", "length")
TRACE_COLUMNS = ("run_id", "method", "variant", "task", "seed", "frame", "step", "update", *TRACE_METRICS)
_META = ("run_id", "method", "variant", "task", "seed", "init_seed", "data_seed")


CHUNK_ROWS = 200_000  # rows turned into arrays at a time: a 10M-row load never holds 10M Python tuples


def _frame(session: Session, query: Executable) -> pd.DataFrame:
    """Rows of `query` as a frame, streamed in chunks (Core rows: the ORM's per-row loading is 5x slower)."""
    result = session.connection().execution_options(stream_results=True, max_row_buffer=CHUNK_ROWS).execute(query)
    columns = list(result.keys())
    chunks = [pd.DataFrame.from_records(rows, columns=columns, coerce_float=False)
              for rows in result.partitions(CHUNK_ROWS)]
    if not chunks:
        return pd.DataFrame(columns=columns)
    return chunks[0] if len(chunks) == 1 else pd.concat(chunks, ignore_index=True)


def load_runs(session: Session, study: str | None) -> pd.DataFrame:
    columns = [Run.__table__.c[name] if name != "study" else StudyRun.study for name in RUN_COLUMNS]
    query = select(*columns).join(Run, Run.run_id == StudyRun.run_id)
    if study is not None:
        query = query.where(StudyRun.study == study)
    frame = _frame(session, query.order_by(StudyRun.study, Run.run_id))
    return frame.reindex(columns=list(RUN_COLUMNS))


def _visible_meta(session: Session, study: str) -> pd.DataFrame:
    """Run labels keyed by the visible attempt id, for the study's completed runs, sorted by run_id."""
    query = (select(Run.visible_attempt_id.label("attempt_id"), *[Run.__table__.c[n] for n in _META])
             .join(StudyRun, StudyRun.run_id == Run.run_id)
             .where(StudyRun.study == study, Run.visible_attempt_id.is_not(None)).order_by(Run.run_id))
    return _frame(session, query)


def _load_records(session: Session, study: str, table: Table, columns: tuple[str, ...],
                  order: tuple[str, ...], last_only: bool = False) -> pd.DataFrame:
    meta = _visible_meta(session, study)
    own = [c for c in columns if c not in _META]
    visible = (select(Run.visible_attempt_id).join(StudyRun, StudyRun.run_id == Run.run_id)
               .where(StudyRun.study == study))
    if last_only:  # each run's last evaluation: one index lookup per run, then its rows by key
        last = select(func.max(table.c.frame)).where(table.c.attempt_id == Run.visible_attempt_id).scalar_subquery()
        lasts = visible.add_columns(last.label("frame")).subquery()
        query = (select(table.c.attempt_id, *[table.c[c] for c in own], table.c.nonfinite)
                 .join(lasts, (lasts.c.visible_attempt_id == table.c.attempt_id) & (lasts.c.frame == table.c.frame)))
    else:
        query = (select(table.c.attempt_id, *[table.c[c] for c in own], table.c.nonfinite)
                 .where(table.c.attempt_id.in_(visible)))
    floats = [c for c in FLOAT_COLUMNS[table.name] if c in own]
    rows = restore_nonfinite(_frame(session, query), floats, FLOAT_COLUMNS[table.name])
    run_of = meta["attempt_id"].to_numpy()
    position = pd.Index(run_of).get_indexer(rows["attempt_id"].to_numpy())  # rank of the run in run_id order
    sort = np.lexsort([rows[c].to_numpy() for c in reversed(order)] + [position])
    frame = {name: meta[name].to_numpy()[position[sort]] for name in _META if name in columns}
    frame.update({name: rows[name].to_numpy()[sort] for name in own})
    return pd.DataFrame(frame, columns=list(columns))


def load_evals(session: Session, study: str, last_only: bool = False) -> pd.DataFrame:
    """Every evaluation episode of the study's completed runs; `last_only`: only each run's last evaluation."""
    return _load_records(session, study, EvalEpisode.__table__, EVAL_COLUMNS, ("frame", "episode"),  # type: ignore[arg-type]
                         last_only)


def load_eval_means(session: Session, study: str, last_only: bool = False) -> pd.DataFrame:
    """One row per evaluation (its episodes' mean): learning curves, or with `last_only` final results."""
    return _load_records(session, study, Evaluation.__table__, EVAL_MEAN_COLUMNS, ("frame",),  # type: ignore[arg-type]
                         last_only)


def load_episodes(session: Session, study: str) -> pd.DataFrame:
    return _load_records(session, study, Episode.__table__, EPISODE_COLUMNS, ("episode",))  # type: ignore[arg-type]


def load_traces(session: Session, study: str, metrics: Sequence[str] | None = None) -> pd.DataFrame:
    """Trace rows; `metrics` picks some TraceRecord metrics (all by default) for a smaller, faster frame."""
    chosen = TRACE_METRICS if metrics is None else tuple(metrics)
    unknown = sorted(set(chosen) - set(TRACE_METRICS))
    if unknown:
        raise StoreError(f"metrics: unknown trace metric {unknown[0]!r}; expected some of {', '.join(TRACE_METRICS)}")
    columns = tuple(c for c in TRACE_COLUMNS if c not in TRACE_METRICS or c in chosen)
    return _load_records(session, study, Trace.__table__, columns, ("update",))  # type: ignore[arg-type]


def status(session: Session, study: str | None) -> pd.DataFrame:
    """Run counts per method, variant, task and status, with frames done out of frames budgeted."""
    query = select(Run.method, Run.variant, Run.task, Run.status, func.count().label("runs"),
                   func.sum(Run.frames_done).label("frames_done"),
                   func.sum(Run.budget_frames).label("budget_frames"))
    if study is not None:
        query = query.where(Run.run_id.in_(select(StudyRun.run_id).where(StudyRun.study == study)))
    query = query.group_by(Run.method, Run.variant, Run.task, Run.status)
    return _frame(session, query.order_by(Run.method, Run.variant, Run.task, Run.status))
