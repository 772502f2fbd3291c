"""Lease renewal for the runs a scheduler holds: a thread with a stop Event (optuna's `_heartbeat.py`).

A scheduler claims runs under a lease (seconds, on the database's clock); while it lives, this thread
renews every lease it owns each `lease_seconds / 3`, so a run's lease expires only when its scheduler
is gone (killed, machine lost) and another scheduler's claim may take it over.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from varstudy.store.protocol import SchedulerStore


class LeaseHeartbeat:
    """Calls `renew()` every `interval` seconds on a daemon thread until `stop()`.

    A failing renewal (database briefly locked, network blip) is remembered in `last_error` and retried
    at the next beat rather than killing the thread: one missed beat of three per lease is harmless.
    """

    def __init__(self, renew: Callable[[], None], interval: float) -> None:
        if not interval > 0:
            raise ValueError(f"heartbeat interval: expected a positive number of seconds, found {interval!r}")
        self._renew = renew
        self._interval = interval
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.beats = 0
        self.last_error: BaseException | None = None

    def start(self) -> None:
        if self._thread is not None:
            return
        self._thread = threading.Thread(target=self._run, name="varstudy-heartbeat", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=max(5.0, 2 * self._interval))
            self._thread = None

    def _run(self) -> None:
        while not self._stop.wait(self._interval):
            try:
                self._renew()
                self.beats += 1
            except Exception as error:  # noqa: BLE001 - retried at the next beat
                self.last_error = error

    def __enter__(self) -> LeaseHeartbeat:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def lease_heartbeat(store: SchedulerStore, owner: str, lease_seconds: float) -> LeaseHeartbeat:
    """The scheduler's heartbeat: renew `owner`'s leases every third of a lease."""
    return LeaseHeartbeat(lambda: store.heartbeat(owner, lease_seconds), lease_seconds / 3)
