"""How a scheduler tells its workers to stop an attempt: a small Ray actor it owns, the stop board.

The database is the channel between `varstudy cancel` (any process, any machine) and the scheduler
(varstudy/store/queue.py: a running run cancelled while held); the board is the channel between the
scheduler and its workers, which never touch the database (design.md). Each worker asks the board
once, at the start of its attempt, `wait(key)` (worker.stop_key: the scheduler and the attempt): the
call returns when the scheduler says `stop` (with the reason) or `forget` (the attempt ended; None).
One call per attempt, no polling, and it works wherever the worker runs in the cluster: an actor is
reachable from every node. One board serves every scheduler of a cluster (a named actor, kept): its
process starts once, not at each `submit` (a new Ray worker process takes seconds on a busy machine).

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
REFUSED = "the database refused a write of this attempt; it fails"
ABANDONED = "another scheduler holds the run now (this one's lease had run out)"


BOARD_NAME, NAMESPACE = "varstudy-stop-board", "varstudy"


class StopBoard:
    """Per attempt key: an event the worker waits on, and the reason it was set with (None: forgotten)."""

    def __init__(self) -> None:
        self._events: dict[str, asyncio.Event] = {}
        self._reasons: dict[str, str] = {}

    def _event(self, key: str) -> asyncio.Event:
        return self._events.setdefault(key, asyncio.Event())

    async def wait(self, key: str) -> str | None:
        await self._event(key).wait()
        self._events.pop(key, None)
        return self._reasons.pop(key, None)

    async def stop(self, keys: list[str], reason: str) -> None:
        for key in keys:
            self._reasons.setdefault(key, reason)
            self._event(key).set()

    async def forget(self, keys: list[str]) -> None:
        """The attempts ended: their waits return None (a wait that comes later returns at once)."""
        for key in keys:
            self._event(key).set()


def board() -> Any:
    """The cluster's board: started by the first scheduler that asks (asynchronously: its process
    starts as a Ray worker's does, seconds on a loaded machine), found by every later one."""
    import ray

    actor: Any = ray.remote(StopBoard)
    return actor.options(name=BOARD_NAME, namespace=NAMESPACE, lifetime="detached", get_if_exists=True,
                         num_cpus=0, max_concurrency=100_000).remote()


def stop(board: Any, keys: Iterable[str], reason: str) -> None:
    chosen = list(keys)
    if chosen:
        board.stop.remote(chosen, reason)


def forget(board: Any, keys: Iterable[str]) -> None:
    chosen = list(keys)
    if chosen:
        board.forget.remote(chosen)

