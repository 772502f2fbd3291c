"""Agents of the start-up tests (tests/test_ray_startup.py): they train nothing, so a test's time is
Ray's start and the scheduler's, not training."""

from __future__ import annotations

import os
import signal
from dataclasses import dataclass
from pathlib import Path

from agents.plugin import agent
from agents.records import EpisodeRecord, EvalRecord


@dataclass(frozen=True, slots=True)
class Once:
    marker: str = ""  # dies_once: a file that says the first attempt has died already


def _finish(context, emit) -> None:  # type: ignore[no-untyped-def]
    """The run's whole budget as one episode between two evaluations."""
    frames = context.run.budget.frames
    episodes = context.run.budget.eval_episodes
    emit(EvalRecord(0, 0, (0.0,) * episodes))
    emit(EpisodeRecord(frames, frames // 2, 0, 1.0, frames))
    emit(EvalRecord(frames, frames // 2, (1.0,) * episodes))


@agent(config=Once)
def quick(context, emit):  # type: ignore[no-untyped-def]
    _finish(context, emit)


@agent(config=Once)
def dies_once(context, emit):  # type: ignore[no-untyped-def]
    """Its first attempt's worker dies (SIGKILL), as one the OOM killer or varstudy ends: Ray then
    publishes "A worker died or was killed ..." to the driver; the retry finishes."""
    marker = Path(context.config.marker)
    if not marker.exists():
        marker.write_text("died")
        os.kill(os.getpid(), signal.SIGKILL)
    _finish(context, emit)
