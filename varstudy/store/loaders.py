"""Loaders: tidy pandas frames for the analysis, one row per record, only from completed attempts.

Layouts (columns in this order; README "Querying runs" documents each):

- runs:     run_id, study, method, variant, task, seed, init_seed, data_seed, status, kind,
            random_action_prob, lr, obs, frames_done, config (JSON text)
- evals:    run_id, method, variant, task, seed, init_seed, data_seed, frame, episode (0..n-1 within
            the evaluation), episode_return, random_action_prob
- eval_means: run_id, method, variant, task, seed, init_seed, data_seed, frame, episodes (how many),
            mean_return (their mean; NaN/inf when an episode is), random_action_prob
- episodes: run_id, method, variant, task, seed, frame, step, episode, reward, length
- traces:   run_id, method, variant, task, seed, frame, step, update_index (TraceRecord.update),
            <every TraceRecord metric>

Record rows are those of each run's visible attempt (runs.visible_attempt_id: the attempt that
completed as done or diverged), so a crashed or retried attempt never shows. The one exception is
asked for by name: `in_progress` reads each unfinished run's latest attempt instead (the one running
now, or the last one stopped, with the records carried into it from earlier ones), for watching a
long study before it completes; a finished run is read as always. Rows are sorted by
run_id then frame (then episode / update_index). Non-finite values come back as NaN / inf.

Selections: every record loader takes `run_ids`, `tasks` and `methods` (None: all; several given:
rows matching all of them), applied in SQL to the runs whose visible attempts are read, so rows of
other runs are never fetched. A selected frame is exactly the matching rows of the unselected one.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from sqlalchemy import Executable, Select, Subquery, Table, func, select
from sqlalchemy.orm import Session

from varstudy.columns import (  # noqa: F401 - the layouts the loaders return, re-exported for the store's callers
    EPISODE_COLUMNS,
    EVAL_COLUMNS,
    EVAL_MEAN_COLUMNS,
    RUN_COLUMNS,
    STEP_COLUMNS,
    TRACE_COLUMNS,
    TRACE_METRICS,
)
from varstudy.columns import META_COLUMNS as _META
from varstudy.store.errors import StoreError
from varstudy.store.models import (
    Attempt,
    Episode,
    EvalEpisode,
    Evaluation,
    Run,
    Study,
    StudyRun,
    Trace,
)
from varstudy.store.records import FLOAT_COLUMNS, decode_nonfinite
from varstudy.store.summary import runs_query

CHUNK_ROWS = 200_000  # rows turned into arrays at a time: a 10M-row load never holds 10M Python tuples


def _frame(session: Session, query: Executable) -> pd.DataFrame:
    """Rows of `query` as a frame, streamed in chunks (Core rows: the ORM loads each row as an object)."""
    result = session.connection().execute(query, execution_options={"stream_results": True,
                                                                    "max_row_buffer": CHUNK_ROWS})
    columns = list(result.keys())
    chunks = [pd.DataFrame.from_records(rows, columns=columns, coerce_float=False)
              for rows in result.partitions(CHUNK_ROWS)]
    if not chunks:
        return pd.DataFrame(columns=columns)
    return chunks[0] if len(chunks) == 1 else pd.concat(chunks, ignore_index=True)


def _arrays(session: Session, query: Executable, floats: Sequence[str]) -> dict[str, np.ndarray]:
    """The columns of `query` as numpy arrays, read off the driver's cursor (the record tables' hot path).

    SQLAlchemy's per-row Row objects and `DataFrame.from_records` cost as much again as the driver's
    own fetch, so chunks of plain tuples are transposed (`zip`) straight into one array per column.
    `floats` are read as float64 (a NULL, i.e. a non-finite value or a missing mask, becomes NaN);
    the other columns are ints (or whatever numpy makes of them).
    """
    parts: list[list[np.ndarray]] = []
    names: list[str] = []
    for rows in _chunks(session, query, names):
        parts = parts or [[] for _ in names]
        for part, name, values in zip(parts, names, zip(*rows, strict=True), strict=True):
            part.append(np.array(values, dtype=float if name in floats else None))
    parts = parts or [[] for _ in names]
    return {name: (np.concatenate(part) if part else np.empty(0, dtype=float if name in floats else np.int64))
            for name, part in zip(names, parts, strict=True)}


def _chunks(session: Session, query: Executable, names: list[str]) -> Iterator[Sequence[Sequence[Any]]]:
    """Chunks of `query`'s rows as plain tuples; fills `names` with its column names.

    SQLite's cursor steps through the result lazily, so its tuples are read off the driver's cursor
    directly. PostgreSQL streams through a server-side cursor (stream_results), whose prefetched rows
    SQLAlchemy holds, so they come through its (slower, bounded-memory) partitions.
    """
    connection = session.connection()
    if connection.dialect.name == "sqlite":
        result = connection.execute(query)
        names.extend(result.keys())
        try:
            while rows := result.cursor.fetchmany(CHUNK_ROWS):
                yield rows
        finally:
            result.close()
    else:
        result = connection.execute(
            query, execution_options={"stream_results": True, "max_row_buffer": CHUNK_ROWS}
        )
        names.extend(result.keys())
        yield from result.partitions(CHUNK_ROWS)


def load_runs(session: Session, study: str | None, run_ids: Sequence[str] | None = None) -> pd.DataFrame:
    return _frame(session, runs_query(study, run_ids)).reindex(columns=list(RUN_COLUMNS))


@dataclass(frozen=True)
class Selection:
    """Which of a study's runs a record loader reads (None: no condition on that label)."""

    run_ids: Sequence[str] | None = None
    tasks: Sequence[str] | None = None
    methods: Sequence[str] | None = None
    in_progress: bool = False  # unfinished runs too, through their latest attempt

    def attempt(self) -> Any:
        """The attempt whose rows a run shows (a column expression over `runs`, correlated)."""
        if not self.in_progress:
            return Run.visible_attempt_id
        latest = select(func.max(Attempt.id)).where(Attempt.run_id == Run.run_id).correlate(Run)
        return func.coalesce(Run.visible_attempt_id, latest.scalar_subquery())

    def where(self, query: Select[Any]) -> Select[Any]:
        """`query` (over `runs`) limited to the selected runs."""
        for column, values in (
            (Run.run_id, self.run_ids),
            (Run.task, self.tasks),
            (Run.method, self.methods),
        ):
            if values is not None:
                query = query.where(column.in_(_values(values)))
        return query


ALL = Selection()


def _values(values: Sequence[str]) -> list[str]:
    if isinstance(values, str):  # a lone name, not its letters
        return [values]
    return sorted(set(values))


def _visible_meta(session: Session, study: str, selection: Selection = ALL) -> pd.DataFrame:
    """Run labels keyed by the visible attempt id, for the study's selected completed runs.

    Sorted by run_id.
    """
    attempt = selection.attempt()
    query = (select(attempt.label("attempt_id"), *[Run.__table__.c[n] for n in _META])
             .join(StudyRun, StudyRun.run_id == Run.run_id)
             .where(StudyRun.study == study, attempt.is_not(None)))
    return _frame(session, selection.where(query).order_by(Run.run_id))


def _load_records(session: Session, study: str, table: Table, columns: tuple[str, ...],
                  order: tuple[str, ...], last_only: bool = False, up_to_frame: int | None = None,
                  selection: Selection = ALL, frames_up_to: int | None = None) -> pd.DataFrame:
    meta = _visible_meta(session, study, selection)
    own = [c for c in columns if c not in _META]
    attempt = selection.attempt()
    visible = selection.where(select(attempt.label("visible_attempt_id"))
                              .join(StudyRun, StudyRun.run_id == Run.run_id).where(StudyRun.study == study))
    if last_only:  # each run's last evaluation (at or before up_to_frame): one index lookup per run
        lasts = _last_evaluations(visible, attempt, up_to_frame)
        query = select(table.c.attempt_id, *[table.c[c] for c in own], table.c.nonfinite).join(
            lasts, (lasts.c.visible_attempt_id == table.c.attempt_id) & (lasts.c.frame == table.c.frame)
        )
    elif frames_up_to is not None:  # early rows only: read each attempt's up to its first later one
        bounds = _first_after(visible, attempt, table, frames_up_to)
        key = table.c[ORDINAL[table.name]]
        query = (select(table.c.attempt_id, *[table.c[c] for c in own], table.c.nonfinite)
                 .join(bounds, (bounds.c.visible_attempt_id == table.c.attempt_id) & (key < bounds.c.bound))
                 .where(table.c.frame <= frames_up_to))
    else:
        query = (select(table.c.attempt_id, *[table.c[c] for c in own], table.c.nonfinite)
                 .where(table.c.attempt_id.in_(visible)))
    floats = [c for c in FLOAT_COLUMNS[table.name] if c in own]
    rows = decode_nonfinite(_arrays(session, query, (*_FLOAT_KEYS, *floats, "nonfinite")), floats,
                            FLOAT_COLUMNS[table.name])
    run_of = meta["attempt_id"].to_numpy()
    position = pd.Index(run_of).get_indexer(rows["attempt_id"])  # rank of the run in run_id order
    sort = np.lexsort([rows[c] for c in reversed(order)] + [position])
    frame = {name: meta[name].to_numpy()[position[sort]] for name in _META if name in columns}
    frame.update({name: rows[name][sort] for name in own})
    return pd.DataFrame(frame, columns=list(columns))


_FLOAT_KEYS = ("random_action_prob",)  # float columns that are not metrics (NULL = not recorded)


ORDINAL = {"traces": "update_index", "episodes": "episode"}  # per attempt, increasing with frame
_NO_BOUND = 2**62


def _first_after(visible: Select[Any], attempt: Any, table: Table, frame: int) -> Subquery:
    """(visible_attempt_id, bound): the ordinal (update_index, episode) of each attempt's first row
    after `frame`. Rows are keyed by (attempt_id, ordinal) and frames grow with the ordinal, so the
    probe stops at that row and the read below is a key range: without it, `frame <= F` alone
    visits every row of every run (the outliers' early traces keep a small share of them)."""
    after = table.alias("after")
    ordinal = after.c[ORDINAL[table.name]]
    first = (select(ordinal).where(after.c.attempt_id == attempt, after.c.frame > frame)
             .order_by(ordinal).limit(1).scalar_subquery())
    return visible.add_columns(func.coalesce(first, _NO_BOUND).label("bound")).subquery()


def _last_evaluations(visible: Select[Any], attempt: Any, up_to_frame: int | None) -> Subquery:
    """(visible_attempt_id, frame) of each visible attempt's last evaluation at or before `up_to_frame`.

    Read off the `evaluations` summary (one row per evaluation, keyed by attempt and frame), so it
    is one index probe per run whichever eval table the caller reads.
    """
    e = Evaluation.__table__.c
    last = select(func.max(e.frame)).where(e.attempt_id == attempt)
    if up_to_frame is not None:
        last = last.where(e.frame <= up_to_frame)
    return visible.add_columns(last.scalar_subquery().label("frame")).subquery()


def study_spec_text(session: Session, study: str) -> str | None:
    return session.scalars(select(Study.spec_text).where(Study.name == study)).first()


def final_results(session: Session, run_ids: Sequence[str]) -> pd.DataFrame:
    """run_id, status, frame, mean_return of each listed run (any study): its completed attempt's last
    evaluation (frame and mean_return NaN without one, mean_return NaN when not finite). What a
    pretrain rule chooses its source from."""
    e, inner = Evaluation.__table__.c, Evaluation.__table__.alias("later").c
    last = (select(func.max(inner.frame)).where(inner.attempt_id == Run.visible_attempt_id)
            .correlate(Run).scalar_subquery())
    query = (select(Run.run_id, Run.status, e.frame, e.mean_return)
             .outerjoin(Evaluation.__table__, (e.attempt_id == Run.visible_attempt_id) & (e.frame == last))
             .where(Run.run_id.in_(_values(run_ids))).order_by(Run.run_id))
    frame = _frame(session, query)
    return frame.astype({"frame": float, "mean_return": float}).reindex(columns=["run_id", "status", "frame",
                                                                                  "mean_return"])


def load_evals(session: Session, study: str, last_only: bool = False, up_to_frame: int | None = None, *,
               run_ids: Sequence[str] | None = None, tasks: Sequence[str] | None = None,
               methods: Sequence[str] | None = None, in_progress: bool = False) -> pd.DataFrame:
    """Every evaluation episode of the study's (selected) completed runs (`in_progress`: unfinished
    ones too); `last_only`: only the episodes of each run's last evaluation at or before `up_to_frame`
    (None: its last one), the final-return rows."""
    return _load_records(session, study, EvalEpisode.__table__, EVAL_COLUMNS, ("frame", "episode"),  # type: ignore[arg-type]
                         last_only, up_to_frame, Selection(run_ids, tasks, methods, in_progress))


def load_eval_means(session: Session, study: str, last_only: bool = False, up_to_frame: int | None = None, *,
                    run_ids: Sequence[str] | None = None, tasks: Sequence[str] | None = None,
                    methods: Sequence[str] | None = None, in_progress: bool = False) -> pd.DataFrame:
    """One row per evaluation (its episodes' mean): learning curves, or with `last_only` final results."""
    return _load_records(session, study, Evaluation.__table__, EVAL_MEAN_COLUMNS, ("frame",),  # type: ignore[arg-type]
                         last_only, up_to_frame, Selection(run_ids, tasks, methods, in_progress))


def load_episodes(session: Session, study: str, *, run_ids: Sequence[str] | None = None,
                  tasks: Sequence[str] | None = None, methods: Sequence[str] | None = None,
                  up_to_frame: int | None = None) -> pd.DataFrame:
    """Training episodes of the (selected) runs; `up_to_frame`: only those at or before that frame."""
    return _load_records(session, study, Episode.__table__, EPISODE_COLUMNS, ("episode",),  # type: ignore[arg-type]
                         selection=Selection(run_ids, tasks, methods), frames_up_to=up_to_frame)


def load_traces(session: Session, study: str, metrics: Sequence[str] | None = None, *,
                run_ids: Sequence[str] | None = None, tasks: Sequence[str] | None = None,
                methods: Sequence[str] | None = None, up_to_frame: int | None = None,
                steps: bool = True) -> pd.DataFrame:
    """Trace rows of the (selected) runs; `metrics` picks some TraceRecord metrics (all by default) for a
    smaller, faster frame; `up_to_frame`: only the rows at or before that frame (early training);
    `steps=False` leaves out `step` and `update_index` (what is drawn against frames needs neither:
    a quarter fewer values to read)."""
    chosen = TRACE_METRICS if metrics is None else tuple(metrics)
    unknown = sorted(set(chosen) - set(TRACE_METRICS))
    if unknown:
        raise StoreError(
            f"metrics: unknown trace metric {unknown[0]!r}; expected some of {', '.join(TRACE_METRICS)}"
        )
    columns = tuple(c for c in TRACE_COLUMNS if (c not in TRACE_METRICS or c in chosen)
                    and (steps or c not in STEP_COLUMNS))
    return _load_records(session, study, Trace.__table__, columns, ("update_index",) if steps else ("frame",),  # type: ignore[arg-type]
                         selection=Selection(run_ids, tasks, methods), frames_up_to=up_to_frame)


RECORD_TABLES = {"episodes": Episode.__table__, "eval_episodes": EvalEpisode.__table__,
                 "evaluations": Evaluation.__table__, "traces": Trace.__table__}


def runs_with_records(session: Session, study: str, table: str) -> list[str]:
    """Ids (sorted) of the study's completed runs whose visible attempt has rows in `table`: one index
    probe per run (every record table's key starts with attempt_id), no record is read."""
    if table not in RECORD_TABLES:
        raise StoreError(
            f"table: {table!r} is not a record table; expected one of {', '.join(RECORD_TABLES)}"
        )
    records = RECORD_TABLES[table]
    held = select(records.c.attempt_id).where(records.c.attempt_id == Run.visible_attempt_id).exists()
    query = (select(Run.run_id).join(StudyRun, StudyRun.run_id == Run.run_id)
             .where(StudyRun.study == study, Run.visible_attempt_id.is_not(None), held).order_by(Run.run_id))
    return [row[0] for row in session.connection().execute(query)]
