"""Agents for the stop tests: one that stops when `emit` returns True, one that does not, one that starts a
child process. Named in test experiments files as `tests.stop_agents:NAME`.

Each sends an episode record of 10 frames every `pace` seconds until its budget, so it runs as long
as the test needs; `pid_dir` (when given) receives `<run_id>.pid` with the pid of the `sleep 600`
that `spawner` starts, for the test to look for after the attempt.
"""

from __future__ import annotations

import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agents.plugin import agent
from agents.records import EpisodeRecord


@dataclass(frozen=True, slots=True)
class Pace:
    pace: float = 0.1  # seconds between two records
    pid_dir: str = ""  # where spawner writes its child's pid


def episodes(context: Any, emit: Any, heed: bool = True) -> int:
    """Episode records until the budget, or until emit returns True when `heed`; how many True answers."""
    import time

    frame, episode, stops = 0, 0, 0
    while frame + 10 <= context.run.budget.frames:
        frame += 10
        stops += emit(EpisodeRecord(frame, frame // 2, episode, 1.0, 10)) is True
        episode += 1
        if stops and heed:
            break
        time.sleep(context.config.pace)
    return stops


@agent(config=Pace)
def steady(context, emit):  # type: ignore[no-untyped-def]
    episodes(context, emit)


@agent(config=Pace)
def heedless(context, emit):  # type: ignore[no-untyped-def]
    episodes(context, emit, heed=False)  # reads True and goes on: the worker ends it after the grace


@agent(config=Pace)
def spawner(context, emit):  # type: ignore[no-untyped-def]
    child = subprocess.Popen(["sleep", "600"])
    if context.config.pid_dir:
        (Path(context.config.pid_dir) / f"{context.run_id}.pid").write_text(str(child.pid))
    episodes(context, emit)  # stops at True, and leaves its child behind: the worker ends it
