"""How a scheduler tells its workers to stop an attempt: a small Ray actor it owns, the stop board.

The database is the channel between `varstudy cancel` (any process, any machine) and the scheduler
(varstudy/store/queue.py: a running run cancelled while held); the board is the channel between the
scheduler and its workers, which never touch the database (design.md). Each worker asks the board
once, at the start of its attempt, `wait(attempt_id)`: the call returns when the scheduler says
`stop` (with the reason) or `forget` (the attempt ended; None). One call per attempt, no polling,
and it works wherever the worker runs in the cluster: an actor is reachable from every node.

Ray's own `ray.cancel(generator, force=False)` does not do this job: it raises KeyboardInterrupt in
the worker, but the caller's generator raises TaskCancelledError at once and every item the worker
yields afterwards is discarded, so the attempt's last message (its outcome, the records it dropped)
would never arrive.
"""

from __future__ import annotations

import asyncio
from collections.abc import Iterable
from typing import Any

CANCELLED = "the run was cancelled (varstudy cancel)"
INTERRUPTED = "the scheduler was stopped (Ctrl-C or SIGTERM); the run goes back to the queue"


class StopBoard:
    """Per attempt: an event the worker waits on, and the reason it was set with (None: forgotten)."""

    def __init__(self) -> None:
        self._events: dict[int, asyncio.Event] = {}
        self._reasons: dict[int, str] = {}

    def _event(self, attempt_id: int) -> asyncio.Event:
        return self._events.setdefault(attempt_id, asyncio.Event())

    async def wait(self, attempt_id: int) -> str | None:
        await self._event(attempt_id).wait()
        self._events.pop(attempt_id, None)
        return self._reasons.pop(attempt_id, None)

    async def stop(self, attempt_ids: list[int], reason: str) -> None:
        for attempt_id in attempt_ids:
            self._reasons.setdefault(attempt_id, reason)
            self._event(attempt_id).set()

    async def forget(self, attempt_ids: list[int]) -> None:
        """The attempts ended: their waits return None (a wait that comes later returns at once)."""
        for attempt_id in attempt_ids:
            self._event(attempt_id).set()


def start_board() -> Any:
    """The scheduler's board; created asynchronously (its process starts as a Ray worker's does: up to
    seconds on a loaded machine), so the scheduler waits for it before its first attempt."""
    import ray

    board: Any = ray.remote(StopBoard)
    return board.options(num_cpus=0, max_concurrency=100_000).remote()


def stop(board: Any, attempt_ids: Iterable[int], reason: str) -> None:
    ids = list(attempt_ids)
    if ids:
        board.stop.remote(ids, reason)


def forget(board: Any, attempt_ids: Iterable[int]) -> None:
    ids = list(attempt_ids)
    if ids:
        board.forget.remote(ids)

