"""A study's progress read from the store alone, so `varstudy status` works with or without a scheduler.

Counts come from `store.status` (runs per method, task and status, frames done and budgeted);
throughput is the frames done by the study's runs since its first attempt started, over the time
since then on the database's clock, and the ETA is the frames left at that rate.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import pandas as pd
from sqlalchemy import case, func, select

STATUSES = ("queued", "running", "done", "failed", "diverged", "cancelled")


@dataclass(frozen=True, slots=True)
class StudyStatus:
    table: pd.DataFrame  # method, task, one column per status, frames_done, budget_frames
    frames_done: int
    frames_total: int
    elapsed_seconds: float | None  # since the study's first run started
    running: int

    @property
    def frames_per_second(self) -> float | None:
        if not self.elapsed_seconds or not self.frames_done:
            return None
        return self.frames_done / self.elapsed_seconds

    @property
    def eta_seconds(self) -> float | None:
        rate = self.frames_per_second
        left = self.frames_total - self.frames_done
        if left <= 0:
            return 0.0
        return None if rate is None or not self.running else left / rate


def status_counts(store: Any, study: str | None) -> dict[str, int]:
    """Runs of the study (of every study when None) by status."""
    frame = store.status(study)
    return {str(k): int(v) for k, v in frame.groupby("status")["runs"].sum().items()} if len(frame) else {}


def study_status(store: Any, study: str | None) -> StudyStatus:
    """Counts per method and task, and the study's throughput and ETA."""
    raw = store.status(study)
    if raw.empty:
        return StudyStatus(pd.DataFrame(columns=["method", "task", *STATUSES]), 0, 0, None, 0)
    counts = (raw.groupby(["method", "task", "status"])["runs"].sum().unstack("status", fill_value=0)
              .reindex(columns=list(STATUSES), fill_value=0))  # pivot_table costs 10x more
    frames = raw.groupby(["method", "task"])[["frames_done", "budget_frames"]].sum()
    # finished runs count their whole budget (a diverged or failed run will train no more frames)
    finished = raw[raw["status"].isin(["done", "failed", "diverged", "cancelled"])]
    table = counts.join(frames).reset_index()
    table.columns.name = None
    total = int(raw["budget_frames"].sum())
    done = int(raw["frames_done"].sum() + (finished["budget_frames"] - finished["frames_done"]).sum())
    running = int(raw.loc[raw["status"] == "running", "runs"].sum())
    return StudyStatus(table, min(done, total), total, _elapsed(store, study), running)


def _elapsed(store: Any, study: str | None) -> float | None:
    """Seconds from the study's first attempt start to its last attempt end (or now, while one runs).

    Read from the attempts (small rows, indexed by run), not the runs, whose rows carry each config:
    scanning 10,000 of those cost as much as the status query itself.
    """
    from varstudy.store.clock import db_now
    from varstudy.store.models import Attempt, StudyRun
    from varstudy.store.session import session_scope

    query = select(func.min(Attempt.started_at), func.max(Attempt.ended_at), db_now(),
                   func.sum(case((Attempt.outcome == "running", 1), else_=0)))
    if study is not None:
        query = query.join(StudyRun, StudyRun.run_id == Attempt.run_id).where(StudyRun.study == study)
    with session_scope(store.engine) as session:
        first, last, now, running = session.execute(query).one()
    if first is None:
        return None
    end = now if running or last is None else last
    return max(float(end) - float(first), 1e-9)


def format_duration(seconds: float | None) -> str:
    if seconds is None:
        return "unknown"
    seconds = int(round(seconds))
    hours, rest = divmod(seconds, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{hours}h{minutes:02d}m" if hours else f"{minutes}m{secs:02d}s"
