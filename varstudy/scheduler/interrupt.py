"""Ctrl-C and `kill PID` stop a scheduler at a safe point, never in the middle of a call.

A KeyboardInterrupt raised wherever the signal lands can break code that is not ours: a CI run
caught one inside Ray's first task submission, while it lazily imported pydantic, and the import
turned it into a TypeError with a traceback. So the first SIGINT or SIGTERM only sets a flag; the
scheduler loop looks at it between rounds (each round waits at most `poll_seconds`) and releases its
runs back to the queue. A second Ctrl-C, for someone who cannot wait, interrupts at once.

Ray's start-up (ray.init, which can take half a minute on a loaded machine) is not ours to finish
and holds no runs: inside `at_once()` the first signal interrupts where it lands.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any


class StopRequest:
    """Set by the first SIGINT/SIGTERM; `check()` raises KeyboardInterrupt once it is set."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self._at_once = False

    def request(self) -> None:
        self._event.set()

    @property
    def requested(self) -> bool:
        return self._event.is_set()

    def check(self) -> None:
        if self._event.is_set():
            raise KeyboardInterrupt

    def handle(self, signum: int, frame: Any) -> None:
        if signum == signal.SIGINT and self.requested:
            raise KeyboardInterrupt  # the second Ctrl-C: now
        self.request()
        if self._at_once:
            raise KeyboardInterrupt

    @contextmanager
    def at_once(self) -> Iterator[None]:
        """Inside the block a signal raises KeyboardInterrupt where it lands (and one already
        received, at its start)."""
        self.check()
        self._at_once = True
        try:
            yield
        finally:
            self._at_once = False

    def install(self) -> dict[int, Any]:
        """Take SIGINT and SIGTERM (again: `ray.init` installs a SIGTERM handler of its own); returns
        the handlers it replaced."""
        return {signum: signal.signal(signum, self.handle) for signum in (signal.SIGINT, signal.SIGTERM)}


@contextmanager
def stop_at_safe_points() -> Iterator[StopRequest]:
    """Route SIGINT and SIGTERM into a StopRequest for the block (main thread only; elsewhere the
    signals keep their handlers and the request is never set)."""
    stop = StopRequest()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    previous = stop.install()
    try:
        yield stop
    finally:
        for signum, old in previous.items():
            signal.signal(signum, old)
