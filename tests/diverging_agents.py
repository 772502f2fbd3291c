"""Agents whose training diverges, for tests/test_diverged.py: one says so with a `Diverged` record, one
sends a NaN action into the project's env (agents/envs.py refuses it before the physics).

Each evaluates at frame 0 first, so the run has a score; `sends_diverged` also checks that `emit`
answered True (stop) to its Diverged record, and fails its attempt if not.
"""

from __future__ import annotations

import math

import numpy as np

from agents.plugin import agent
from agents.records import Diverged, EpisodeRecord, EvalRecord


@agent()
def sends_diverged(context, emit):  # type: ignore[no-untyped-def]
    emit(EvalRecord(0, 0, (3.0,)))
    emit(EpisodeRecord(1000, 500, 0, 2.0, 1000))
    if emit(Diverged(1000, 500, "critic_loss", math.inf)) is not True:
        raise RuntimeError("emit did not answer True (stop) to a Diverged record")
    emit(EpisodeRecord(2000, 1000, 1, 2.0, 1000))  # sent all the same: must not make the run done


@agent()
def nan_action(context, emit):  # type: ignore[no-untyped-def]
    emit(EvalRecord(0, 0, (5.0,)))
    env = context.make_env("train")
    env.reset()
    for _ in range(10):
        env.step(np.zeros(env.action_dim))
    env.step(np.full(env.action_dim, np.nan))  # NonFiniteAction: the run ends diverged, not failed
    raise AssertionError("the NaN action reached the physics")
