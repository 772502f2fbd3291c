"""Stopping one attempt inside its worker: the flag `emit` answers from, and the processes the agent started.

Why a stop comes (a cancel, the scheduler's Ctrl-C or SIGTERM, a stall) is the worker's business
(varstudy/worker.py); this module keeps what every stop shares. From the moment a stop is asked for,
the agent's `emit` returns True; the record that first got True was made before the agent knew and
is kept, every record after it is dropped and counted (an agent that ignores True keeps sending).
Processes the agent started (direct children of the worker process and theirs) end with the attempt:
terminated, then killed if they outlive `CHILD_GRACE_SECONDS`.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

import psutil

from agents.records import Record, RunSummary

CHILD_GRACE_SECONDS = 3.0  # a terminated child process gets this long before it is killed


class StopFlag:
    """Set once, by whichever stop comes first (its reason is kept); read by the agent's thread."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.reason: str | None = None
        self.asked_at: float | None = None  # time.monotonic() of the request
        self.told = False  # emit has returned True at least once
        self.dropped = 0  # records sent after emit returned True

    def request(self, reason: str) -> bool:
        """Ask the attempt to stop; False if it was asked already (the first reason stands)."""
        with self._lock:
            if self.reason is not None:
                return False
            self.reason, self.asked_at = reason, time.monotonic()
            return True

    @property
    def requested(self) -> bool:
        return self.reason is not None

    def refuses(self, record: Record) -> bool:
        """True for a record sent after emit returned True: dropped (and counted), not passed on."""
        if not self.told or isinstance(record, RunSummary):
            return False
        with self._lock:
            self.dropped += 1
        return True

    def answer(self) -> bool:
        """What emit returns for a record it kept: True once a stop was asked for."""
        if self.reason is None:
            return False
        self.told = True
        return True

    def deadline(self, grace_seconds: float) -> float:
        """When the grace of a stop asked for runs out (time.monotonic()); infinity before one is."""
        return math.inf if self.asked_at is None else self.asked_at + grace_seconds + 0.01

    def past(self, grace_seconds: float) -> bool:
        """The stop was asked for more than `grace_seconds` ago (an agent that ignores it is stopped)."""
        return self.asked_at is not None and time.monotonic() - self.asked_at > grace_seconds


def watch(wait: Callable[[], str | None], flag: StopFlag, wake: Callable[[], None]) -> threading.Thread:
    """A daemon thread that blocks in `wait()` (the scheduler's answer: a reason to stop, or None when
    the attempt ended without one), sets the flag when a reason comes and calls `wake()`."""

    def run() -> None:
        try:
            reason = wait()
        except Exception:  # noqa: BLE001 - the channel is gone (its scheduler ended): nothing to stop for
            return
        if reason and flag.request(reason):
            wake()

    thread = threading.Thread(target=run, name="varstudy-stop-watch", daemon=True)
    thread.start()
    return thread


class ChildProcesses:
    """The processes started below this one after it was made: those are the attempt's to end."""

    def __init__(self) -> None:
        self._me = psutil.Process()
        self._before = {process.pid for process in self._descendants()}

    def _descendants(self) -> list[psutil.Process]:
        try:
            return self._me.children(recursive=True)
        except psutil.Error:
            return []

    def end(self, grace_seconds: float = CHILD_GRACE_SECONDS) -> int:
        """Terminate the attempt's processes, kill those still alive after `grace_seconds`; how many."""
        started = [process for process in self._descendants() if process.pid not in self._before]
        for process in started:
            try:
                process.terminate()
            except psutil.Error:
                pass
        _, alive = psutil.wait_procs(started, timeout=grace_seconds)
        for process in alive:
            try:
                process.kill()
            except psutil.Error:
                pass
        psutil.wait_procs(alive, timeout=grace_seconds)
        return len(started)
