"""Executing a study: the scheduler loop (dispatch), lease heartbeats, Ray setup and progress display."""

from varstudy.scheduler.dispatch import Scheduler, SchedulerOptions, SchedulerResult, new_owner

__all__ = ["Scheduler", "SchedulerOptions", "SchedulerResult", "new_owner"]
