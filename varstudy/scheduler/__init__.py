"""Executing a study: the scheduler loop (dispatch), lease heartbeats, Ray setup and progress display.

The scheduler loop's names are imported on first access (PEP 562): the CLI reads the Ray setup's
constants (varstudy.scheduler.ray_setup) without importing the loop, the worker and torch."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from varstudy.scheduler.dispatch import Scheduler, SchedulerOptions, SchedulerResult, new_owner

__all__ = ["Scheduler", "SchedulerOptions", "SchedulerResult", "new_owner"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        return getattr(importlib.import_module("varstudy.scheduler.dispatch"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
