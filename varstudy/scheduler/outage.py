"""When the database refuses for a while (locked by another process, unreachable): wait with backoff.

The scheduler keeps its runs through an outage: workers keep training, their record batches wait
in memory (in order, per attempt), and every store call is tried again after a delay that doubles
from `first_seconds` up to `cap_seconds`. The first success ends the outage. `describe` is what the
progress display and the log lines say ("database locked, retrying in 4s").
"""

from __future__ import annotations

import time
from dataclasses import dataclass


@dataclass(slots=True)
class Backoff:
    """Delays after consecutive refusals: first, 2 x first, 4 x first, ... up to cap."""

    first_seconds: float = 1.0
    cap_seconds: float = 15.0
    delay: float = 0.0  # the last delay chosen; 0 while the database answers
    retry_at: float = 0.0  # monotonic seconds: no store call before this
    error: str | None = None  # why the last call was refused
    refusals: int = 0  # in this outage

    @property
    def waiting(self) -> bool:
        return self.error is not None

    def ready(self, now: float | None = None) -> bool:
        return (time.monotonic() if now is None else now) >= self.retry_at

    def refused(self, error: BaseException, now: float | None = None) -> float:
        """Note a refusal; returns the seconds until the next try."""
        self.delay = min(self.cap_seconds, self.delay * 2 if self.delay else self.first_seconds)
        self.retry_at = (time.monotonic() if now is None else now) + self.delay
        self.error = str(error)
        self.refusals += 1
        return self.delay

    def answered(self) -> bool:
        """Note a success; True if it ended an outage."""
        ended = self.waiting
        self.delay, self.retry_at, self.error, self.refusals = 0.0, 0.0, None, 0
        return ended


def describe(error: str, retry_in: float) -> str:
    """One line for the display and the log: what refused, and when the next try is."""
    what = "database locked" if "locked" in error else "database unavailable"
    return f"{what}, retrying in {max(0, round(retry_in))}s ({error})"
