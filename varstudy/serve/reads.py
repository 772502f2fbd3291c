"""What the web view reads, through one read-only `Store` (the connection `varstudy status` and
`report` use: SQLite opened mode=ro with query_only, PostgreSQL with read-only transactions).

Progress, leases, throughput and ETA come from `scheduler.status` (the numbers `varstudy status`
prints); tables, outliers and curves from `varstudy.report` (the numbers `varstudy report` prints).
What neither reads (a run's attempts, its checkpoints, a study's failed and diverged runs with
their errors, its latest error) is read here with SQLAlchemy Core over the store's models, every
value a bind parameter. Names from a request are looked up among the database's first (`known_*`):
a name that is not there never reaches a query.
"""

from __future__ import annotations

import json
from typing import Any

import pandas as pd
from sqlalchemy import select

from varstudy.scheduler.status import COLUMNS, StudyStatus, format_duration, study_status
from varstudy.store import Store
from varstudy.store.models import Attempt, Checkpoint, Run, StudyRun
from varstudy.store.session import session_scope

TRACE_PANELS = {  # what a run page draws of its traces (the metrics the paper's figures use)
    "mean_abs_action": "mean |a|",
    "pre_tanh_norm": "pre-tanh norm",
    "actor_grad_norm": "actor grad norm",
    "critic_grad_norm": "critic grad norm",
    "mean_q": "mean Q",
    "q_change": "|dQ| across an update",
}
ERROR_CHARS = 4000  # of a traceback shown on a page (the tail: the exception is at the end)


class NotFound(LookupError):
    """A study or run the database does not hold; the message is the page's one line."""


def known_study(store: Store, name: str) -> str:
    if name not in set(store.study_names()):
        raise NotFound(f"no study named {name!r} in {store.url}")
    return name


def known_run(store: Store, study: str, run_id: str) -> pd.Series:
    """The run's row of the study's runs (load_runs layout)."""
    row = store.load_runs(known_study(store, study), run_ids=[run_id])  # one row, not the study's
    if row.empty:
        raise NotFound(f"study {study!r} holds no run {run_id!r}")
    return row.iloc[0]


def fingerprint(store: Store, study: str) -> tuple[Any, ...]:
    """Changes whenever a run of the study changes status or reaches a further frame (what cached
    views are keyed by: a table is rebuilt only when something it reads may have changed)."""
    return tuple((r.method, r.variant, r.task, r.status, r.runs, r.frames_done) for r in store.status(study))


def progress(store: Store, study: str) -> dict[str, Any]:
    """`varstudy status STUDY` as a mapping: counts per status, frames, throughput, ETA, holders."""
    state = study_status(store, study)
    counts = {column: state.total(column) for column in COLUMNS}
    return {
        "study": study,
        "counts": counts,
        "runs": sum(counts.values()),
        "frames_done": state.frames_done,
        "frames_total": state.frames_total,
        "frames_per_second": state.frames_per_second,
        "eta": _eta(state),
        "holders": list(state.holders),
        "held": bool(state.holders),
        "expired_leases": len(state.expired),
        "table": [dict(row) for row in state.table],
        "last_error": last_error(store, study),
    }


def _eta(state: StudyStatus) -> str:
    if not state.frames_left:
        return "finished"
    return format_duration(state.eta_seconds) if state.holders else "none (no scheduler)"


def studies(store: Store) -> list[dict[str, Any]]:
    return [progress(store, name) for name in store.study_names()]


def last_error(store: Store, study: str) -> str | None:
    """The last line of the study's most recent attempt error (None: no attempt failed)."""
    query = (select(Attempt.error).join(StudyRun, StudyRun.run_id == Attempt.run_id)
             .where(StudyRun.study == study, Attempt.error.is_not(None))
             .order_by(Attempt.ended_at.desc(), Attempt.id.desc()).limit(1))
    with session_scope(store.engine) as session:
        error = session.scalars(query).first()
    if not error:
        return None
    lines = [line for line in str(error).strip().splitlines() if line.strip()]
    return lines[-1] if lines else None


def troubled_runs(store: Store, study: str) -> pd.DataFrame:
    """The study's failed and diverged runs with the error each last stopped with."""
    query = (select(Run.run_id, Run.method, Run.task, Run.seed, Run.status, Run.attempts, Run.frames_done,
                    Run.error)
             .join(StudyRun, StudyRun.run_id == Run.run_id)
             .where(StudyRun.study == study, Run.status.in_(("failed", "diverged")))
             .order_by(Run.status, Run.method, Run.task, Run.seed))
    with session_scope(store.engine) as session:
        rows = session.execute(query).all()
    frame = pd.DataFrame(rows, columns=["run_id", "method", "task", "seed", "status", "attempts",
                                        "frames_done", "error"])
    frame["error"] = frame["error"].map(_tail)
    return frame


def attempts(store: Store, run_id: str) -> pd.DataFrame:
    """Every attempt of the run, each column the attempts table has (kernels where migrated)."""
    table = Attempt.__table__
    wanted = ["number", "outcome", "owner", "host", "device", "precision", "kernels", "torch_threads",
              "started_at", "ended_at", "frames_done", "resumed_from_frame", "frames_per_second",
              "wall_seconds", "code_version", "error"]
    columns = [table.c[name] for name in wanted if name in table.c]
    with session_scope(store.engine) as session:
        query = select(*columns).where(table.c.run_id == run_id).order_by(table.c.number)
        rows = session.execute(query).all()
    frame = pd.DataFrame(rows, columns=[c.name for c in columns])
    if "error" in frame.columns:
        frame["error"] = frame["error"].map(_tail)
    return frame


def checkpoints(store: Store, run_id: str) -> pd.DataFrame:
    table = Checkpoint.__table__
    query = (select(table.c.frame, table.c.resumable, table.c.path, Attempt.number.label("attempt"))
             .join(Attempt, Attempt.id == table.c.attempt_id)
             .where(table.c.run_id == run_id).order_by(table.c.frame, table.c.id))
    with session_scope(store.engine) as session:
        rows = session.execute(query).all()
    return pd.DataFrame(rows, columns=["frame", "resumable", "path", "attempt"])


def run_view(store: Store, study: str, run_id: str) -> dict[str, Any]:
    """One run: its row, seeds, config, attempts, evaluation episodes (its latest attempt's while it
    trains), traces (its completed attempt's) and checkpoints."""
    row = known_run(store, study, run_id)
    evals = store.load_evals(study, run_ids=[run_id], in_progress=True)
    traces = store.load_traces(study, list(TRACE_PANELS), run_ids=[run_id], steps=False)
    means = evals.groupby("frame")["episode_return"].mean() if len(evals) else pd.Series(dtype=float)
    return {
        "run": {name: _plain(row[name]) for name in ("run_id", "method", "variant", "task", "seed",
                                                     "init_seed", "data_seed", "status", "kind",
                                                     "frames_done")},
        "config": json.loads(row["config"]) if isinstance(row["config"], str) else None,
        "attempts": attempts(store, run_id),
        "evals": evals[["frame", "episode", "episode_return"]],
        "curve": {"frames": [int(f) for f in means.index], "returns": [_number(v) for v in means]},
        "traces": {name: {"label": label, "frames": [int(f) for f in traces["frame"]],
                          "values": [_number(v) for v in traces[name]]}
                   for name, label in TRACE_PANELS.items() if len(traces)},
        "checkpoints": checkpoints(store, run_id),
    }


def _tail(error: object) -> str | None:
    if error is None or (isinstance(error, float) and pd.isna(error)):
        return None
    text = str(error).strip()
    return text if len(text) <= ERROR_CHARS else "..." + text[-ERROR_CHARS:]


def _plain(value: Any) -> Any:
    if hasattr(value, "item"):  # numpy scalars
        value = value.item()
    if isinstance(value, float):
        return _number(value)
    return value


def _number(value: Any) -> float | None:
    """A float for JSON: None for NaN and inf (a diverged run's values; JSON has no such numbers)."""
    value = float(value)
    return value if pd.notna(value) and abs(value) != float("inf") else None
