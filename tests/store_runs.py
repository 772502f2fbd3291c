"""Small run specs for store tests (states mode, a few thousand frames)."""

from __future__ import annotations

import dataclasses

from agents.config import Budget, EnvConfig, ObsMode, RunConfig, SeedStreams
from tests.tiny import SMOKE
from varstudy.runspec import Dependency, RunSpec


def tiny_run(seed: int, method: str = "baseline", task: str = "walker_walk", frames: int = 8000,
             depends_on: tuple[Dependency, ...] = (), **agent: object) -> RunSpec:
    config = RunConfig(agent=dataclasses.replace(SMOKE, **agent),  # type: ignore[arg-type]
                       env=EnvConfig(task=task, obs=ObsMode.states),
                       budget=Budget(frames=frames, eval_every_frames=2000, eval_episodes=2),
                       seeds=SeedStreams(seed))
    return RunSpec(config, method, depends_on=depends_on)
