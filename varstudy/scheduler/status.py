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

from collections import Counter
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from varstudy.vocabulary import RUN_STATUSES, SETTLED, UNFINISHED

if TYPE_CHECKING:
    from varstudy.store.protocol import SchedulerStore
    from varstudy.store.summary import AttemptSpan, LeaseRow

COLUMNS = (*UNFINISHED, "lease expired", *SETTLED)  # status's table: a running run whose lease expired apart
# the keys of a row of StudyStatus.table
TABLE_COLUMNS = ("method", "task", *map(str, COLUMNS), "frames_done", "budget_frames")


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
    table: tuple[dict[str, Any], ...]  # one row per method and task, keyed by TABLE_COLUMNS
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

    def total(self, column: str) -> int:
        """A column of the table summed over its rows (runs of one status, frames)."""
        return sum(int(row[column]) for row in self.table)


def status_counts(store: SchedulerStore, study: str | None) -> dict[str, int]:
    """Runs of the study (of every study when None) by status."""
    counts: Counter[str] = Counter()
    for row in store.status(study):
        counts[str(row.status)] += row.runs
    return dict(counts)


def study_status(store: SchedulerStore, study: str | None) -> StudyStatus:
    """Counts per method and task, who holds the study, its throughput and ETA."""
    raw = store.status(study)
    if not raw:
        return StudyStatus((), 0, 0, 0, 0, None)
    leases = _leases(store.leases(study))
    expired = Counter((lease.method, lease.task) for lease in leases if lease.seconds_left <= 0)
    groups: dict[tuple[str, str], dict[str, Any]] = {}
    for row in raw:
        group = groups.setdefault((row.method, row.task),
                                  {**dict.fromkeys(TABLE_COLUMNS, 0), "method": row.method, "task": row.task})
        if row.status in RUN_STATUSES:
            group[row.status] += row.runs
        group["frames_done"] += row.frames_done
        group["budget_frames"] += row.budget_frames
    table = []
    for key in sorted(groups):
        group = groups[key]
        group["lease expired"] = expired[key]
        group["running"] -= expired[key]  # running: held by a live scheduler
        table.append(group)
    left = sum(max(row.budget_frames - row.frames_done, 0) for row in raw if row.status in UNFINISHED)
    trained, busy = _trained(store.attempt_spans(study))
    total = sum(row.budget_frames for row in raw)
    done = min(sum(row.frames_done for row in raw), total)
    return StudyStatus(tuple(table), done, total, left, trained, busy, leases)


def _leases(rows: list[LeaseRow]) -> tuple[Lease, ...]:
    return tuple(Lease(row.run_id, row.method, row.task, row.seed, row.attempts, str(row.lease_owner),
                       row.lease_expires_at - row.now)
                 for row in rows if row.lease_expires_at is not None)


def _trained(spans: list[AttemptSpan]) -> tuple[int, float | None]:
    """(frames trained by every attempt, seconds during which at least one ran: the union of their spans)."""
    if not spans:
        return 0, None
    trained = sum(max(span.frames_trained, 0) for span in spans)
    busy, reach = 0.0, None
    for start, end in sorted((span.started_at, span.end) for span in spans):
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
    unfinished = sum(state.total(column) for column in ("queued", "running", "lease expired"))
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
