"""Agents for the plugin tests: each fails in one way an agent of someone else's making can fail.

They are named in test experiments files as `tests.plugin_agents:NAME` (the repository root is on the
workers' PYTHONPATH), and emit one good record first, so a failure is seen after the agent started.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

from agents.plugin import agent
from agents.records import EpisodeRecord, EvalRecord


@dataclass(frozen=True, slots=True)
class Knobs:
    frame: int = 100  # the frame of the one good record


@agent(config=Knobs)
def crash(context, emit):  # type: ignore[no-untyped-def]
    emit(EpisodeRecord(context.config.frame, context.config.frame // 2, 0, 1.0, context.config.frame))
    raise RuntimeError(f"agent exploded after frame {context.config.frame}")


@agent(config=Knobs)
def hang(context, emit):  # type: ignore[no-untyped-def]
    emit(EpisodeRecord(context.config.frame, context.config.frame // 2, 0, 1.0, context.config.frame))
    while True:  # a Python loop: the worker's interrupt stops it
        time.sleep(0.05)


@agent(config=Knobs)
def hang_in_c(context, emit):  # type: ignore[no-untyped-def]
    emit(EpisodeRecord(context.config.frame, context.config.frame // 2, 0, 1.0, context.config.frame))
    threading.Event().wait()  # blocked in C, deaf to the interrupt: only ending the process stops it


@agent(config=Knobs)
def malformed(context, emit):  # type: ignore[no-untyped-def]
    try:
        emit(EvalRecord(0, 0, ()))  # an evaluation without episodes
    except ValueError:
        pass  # swallowed: the attempt must fail all the same
    emit(EpisodeRecord(context.config.frame, context.config.frame // 2, 0, 1.0, context.config.frame))
