"""A study's progress read from the store alone, so `varstudy status` works with or without a scheduler.

Counts come from `store.status` (runs per method, task and status, frames done and budgeted). Who
holds the study comes from the running runs' leases on the database's clock: a lease that has not
run out is held by a live scheduler (it renews every third of a lease); a running run whose lease
ran out was left by a scheduler that died, and waits for `varstudy resume` to take it over.
Throughput counts frames trained: each attempt's frames past the checkpoint it resumed from, over the
time attempts were running (gaps while no scheduler ran do not count). The ETA is the frames the
unfinished runs have left at that rate, and is given only while a scheduler holds the study.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import pandas as pd

from varstudy.vocabulary import RUN_STATUSES, SETTLED, UNFINISHED

if TYPE_CHECKING:
    from varstudy.store.protocol import SchedulerStore

COLUMNS = (*UNFINISHED, "lease expired", *SETTLED)  # status's table: a running run whose lease expired apart


@dataclass(frozen=True, slots=True)
class Lease:
    """A running run's lease as the database holds it."""

    run_id: str
    method: str
    task: str
    seed: int
    attempt: int
    owner: str
    seconds_left: float  # negative: expired that long ago


@dataclass(frozen=True, slots=True)
class StudyStatus:
    table: pd.DataFrame  # method, task, one column per status and "lease expired", frames_done, budget_frames
    frames_done: int  # frames the runs reached (each frame of a run once, however many attempts)
    frames_total: int
    frames_left: int  # of the queued and running runs
    frames_trained: int  # by every attempt, past the checkpoint each resumed from
    busy_seconds: float | None  # time during which at least one attempt ran
    leases: tuple[Lease, ...] = ()

    @property
    def holders(self) -> tuple[str, ...]:
        """Schedulers whose leases on this study have not run out."""
        return tuple(sorted({lease.owner for lease in self.leases if lease.seconds_left > 0}))

    @property
    def expired(self) -> tuple[Lease, ...]:
        """Running runs whose scheduler stopped renewing their lease (killed, machine lost)."""
        return tuple(lease for lease in self.leases if lease.seconds_left <= 0)

    @property
    def running(self) -> int:
        """Runs a live scheduler holds."""
        return sum(lease.seconds_left > 0 for lease in self.leases)

    @property
    def frames_per_second(self) -> float | None:
        if not self.busy_seconds or not self.frames_trained:
            return None
        return self.frames_trained / self.busy_seconds

    @property
    def eta_seconds(self) -> float | None:
        if self.frames_left <= 0:
            return 0.0
        rate = self.frames_per_second
        return None if rate is None or not self.holders else self.frames_left / rate


def status_counts(store: SchedulerStore, study: str | None) -> dict[str, int]:
    """Runs of the study (of every study when None) by status."""
    frame = store.status(study)
    return {str(k): int(v) for k, v in frame.groupby("status")["runs"].sum().items()} if len(frame) else {}


def study_status(store: SchedulerStore, study: str | None) -> StudyStatus:
    """Counts per method and task, who holds the study, its throughput and ETA."""
    raw = store.status(study)
    if raw.empty:
        return StudyStatus(pd.DataFrame(columns=["method", "task", *COLUMNS]), 0, 0, 0, 0, None)
    counts = (raw.groupby(["method", "task", "status"])["runs"].sum().unstack("status", fill_value=0)
              .reindex(columns=list(RUN_STATUSES), fill_value=0))  # the same as pivot_table, cheaper
    frames = raw.groupby(["method", "task"])[["frames_done", "budget_frames"]].sum()
    leases = _leases(store.leases(study))
    table = counts.join(frames).reset_index()
    table.columns.name = None
    expired = pd.Series(
        [(lease.method, lease.task) for lease in leases if lease.seconds_left <= 0], dtype=object
    )
    per_group = expired.value_counts() if len(expired) else pd.Series(dtype=int)
    table.insert(table.columns.get_loc("running") + 1, "lease expired",
                 [int(per_group.get((m, t), 0)) for m, t in zip(table["method"], table["task"], strict=True)])
    table["running"] -= table["lease expired"]  # running: held by a live scheduler
    unfinished = raw[raw["status"].isin(UNFINISHED)]
    left = int((unfinished["budget_frames"] - unfinished["frames_done"]).clip(lower=0).sum())
    trained, busy = _trained(store.attempt_spans(study))
    total = int(raw["budget_frames"].sum())
    return StudyStatus(table, min(int(raw["frames_done"].sum()), total), total, left, trained, busy, leases)


def _leases(frame: pd.DataFrame) -> tuple[Lease, ...]:
    return tuple(
        Lease(
            row.run_id,
            row.method,
            row.task,
            int(row.seed),
            int(row.attempts),
            str(row.lease_owner),
            float(row.lease_expires_at) - float(row.now),
        )
        for row in frame.itertuples(index=False)
        if row.lease_expires_at is not None
    )


def _trained(spans: pd.DataFrame) -> tuple[int, float | None]:
    """(frames trained by every attempt, seconds during which at least one ran: the union of their spans)."""
    if spans.empty:
        return 0, None
    trained = int(pd.to_numeric(spans["frames_trained"]).clip(lower=0).sum())
    busy, reach = 0.0, None
    for start, end in sorted(zip(spans["started_at"].astype(float), spans["end"].astype(float), strict=True)):
        if reach is None or start > reach:
            busy, reach = busy + max(end - start, 0.0), end
        elif end > reach:
            busy, reach = busy + end - reach, end
    return trained, max(busy, 1e-9)


def format_duration(seconds: float | None) -> str:
    if seconds is None:
        return "unknown"
    seconds = int(round(seconds))
    hours, rest = divmod(seconds, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{hours}h{minutes:02d}m" if hours else f"{minutes}m{secs:02d}s"


def holder_lines(state: StudyStatus, study: str | None) -> list[str]:
    """What `varstudy status` says about who holds the study (empty when nothing is left to run)."""
    unfinished = (
        int(state.table[["queued", "running", "lease expired"]].to_numpy().sum()) if len(state.table) else 0
    )
    lines = []
    if state.holders:
        lines.append(f"held by {', '.join(state.holders)} ({state.running} runs in flight)")
    elif unfinished:
        lines.append(f"no scheduler holds this study ({unfinished} runs unfinished); finish it with: "
                     f"varstudy resume {study or 'STUDY'}")
    for lease in state.expired:
        lines.append(
            f"lease expired {format_duration(-lease.seconds_left)} ago: {lease.run_id} ({lease.method}, "
            f"{lease.task}, seed {lease.seed}, attempt {lease.attempt}, scheduler {lease.owner})"
        )
    return lines
