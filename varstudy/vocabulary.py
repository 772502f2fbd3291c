"""The words a run's status and an attempt's outcome are made of, defined once.

The queue is the runs table (design.md): a run is `queued -> running -> done | failed | diverged |
cancelled`; each try of it is an attempt that ends `done`, `failed`, `diverged`, `stopped` (Ctrl-C,
SIGTERM: the run goes back to the queue, nothing counted) or `lost` (its worker, node or artifacts
folder died under it). The store writes these strings, the spec's pretrain rules, the scheduler's
status and progress and the report's notes read them: all from here.
"""

from __future__ import annotations

RUN_STATUSES = ("queued", "running", "done", "failed", "diverged", "cancelled")
UNFINISHED = ("queued", "running")  # a scheduler still has to do something about the run
SETTLED = ("done", "failed", "diverged", "cancelled")  # will not change by itself (only `retry` changes it)
COMPLETED = ("done", "diverged")  # its records are visible: an attempt ended with a result to show
# not finished, nor failed: `report --against --in-progress` reads such a run's latest attempt
IN_PROGRESS = ("queued", "running", "cancelled")

ATTEMPT_OUTCOMES = ("running", "done", "failed", "diverged", "stopped", "lost")
FINISH_OUTCOMES = ATTEMPT_OUTCOMES[1:]  # what an attempt may end with
