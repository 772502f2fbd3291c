"""The words a run's status and an attempt's outcome are made of, defined once.

The queue is the runs table (design.md): a run is `queued -> running -> done | failed | diverged |
cancelled`; each try of it is an attempt that ends `done`, `failed`, `diverged`, `stopped` (Ctrl-C,
SIGTERM: the run goes back to the queue, nothing counted) or `lost` (its worker, node or artifacts
folder died under it). The store writes these words, the spec's pretrain rules, the scheduler's
status and progress and the report's notes read them: all from here. They are StrEnums, so the
code that passes one names a member (a typo is a type error for mypy, an AttributeError when run), while the
database, JSON and the frames hold the plain words (each member is the str it names).
"""

from __future__ import annotations

import enum


class RunStatus(enum.StrEnum):
    queued = "queued"
    running = "running"
    done = "done"
    failed = "failed"
    diverged = "diverged"
    cancelled = "cancelled"


class Outcome(enum.StrEnum):
    running = "running"  # the attempt has not ended
    done = "done"
    failed = "failed"
    diverged = "diverged"
    stopped = "stopped"
    lost = "lost"


RUN_STATUSES = tuple(RunStatus)
UNFINISHED = (RunStatus.queued, RunStatus.running)  # a scheduler still has to do something about the run
# will not change by itself (only `retry` changes it)
SETTLED = (RunStatus.done, RunStatus.failed, RunStatus.diverged, RunStatus.cancelled)
COMPLETED = (RunStatus.done, RunStatus.diverged)  # its records are visible: an attempt ended with a result
# not finished, nor failed: `report --against --in-progress` reads such a run's latest attempt
IN_PROGRESS = (RunStatus.queued, RunStatus.running, RunStatus.cancelled)

ATTEMPT_OUTCOMES = tuple(Outcome)
FINISH_OUTCOMES = ATTEMPT_OUTCOMES[1:]  # what an attempt may end with
