"""Agents that send what a study must not keep, for tests/test_poison_records.py: a record no run can
have (frame 2**40), records the database refuses though every rule passes (a reward a test-made
constraint forbids, an error text PostgreSQL will not store), and an honest one to train beside them.

None needs an environment: each emits its records at once (with short sleeps, so that several runs are
in flight together). Named in tests as `tests.poison_agents:NAME` (the repository root is on the
workers' PYTHONPATH).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from agents.plugin import agent
from agents.records import EpisodeRecord, EvalRecord, RecordError

CURSED_REWARD = 666.0  # the reward tests forbid with a database constraint
EPISODE = 250  # frames per episode


@dataclass(frozen=True, slots=True)
class Pace:
    sleep: float = 0.2  # seconds between episodes
    linger: float = 0.0  # cursed: seconds after the cursed episode before the attempt goes on


def _evaluation(context, frame: int) -> EvalRecord:  # type: ignore[no-untyped-def]
    return EvalRecord(frame, frame // 2, (1.0,) * context.run.budget.eval_episodes)


def _episode(frame: int, reward: float = 1.0) -> EpisodeRecord:
    return EpisodeRecord(frame, frame // 2, frame // EPISODE - 1, reward, EPISODE)


@agent(config=Pace)
def honest(context, emit):  # type: ignore[no-untyped-def]
    """Every record right: an evaluation at 0 and at the budget, an episode every EPISODE frames."""
    emit(_evaluation(context, 0))
    for frame in range(EPISODE, context.run.budget.frames + 1, EPISODE):
        time.sleep(context.config.sleep)
        emit(_episode(frame))
    emit(_evaluation(context, context.run.budget.frames))


@agent(config=Pace)
def far_frame(context, emit):  # type: ignore[no-untyped-def]
    """An episode at frame 2**40 (PostgreSQL's INTEGER ends at 2**31 - 1); the agent swallows the refusal
    and goes on, as a careless one would: what it sends after must count for nothing."""
    emit(_evaluation(context, 0))
    emit(_episode(EPISODE))
    time.sleep(context.config.sleep)
    try:
        emit(EpisodeRecord(2**40, 2**39, 1, 1.0, EPISODE))
    except RecordError:
        pass
    for frame in range(2 * EPISODE, context.run.budget.frames + 1, EPISODE):
        try:
            emit(_episode(frame))
        except RecordError:
            pass
    emit(_evaluation(context, context.run.budget.frames))


@agent(config=Pace)
def cursed(context, emit):  # type: ignore[no-untyped-def]
    """A reward every rule allows and the test's database constraint refuses, in the second episode; with
    `linger` its batch is written while the attempt still runs, without it at the attempt's end."""
    emit(_evaluation(context, 0))
    emit(_episode(EPISODE))
    time.sleep(context.config.sleep)
    emit(_episode(2 * EPISODE, CURSED_REWARD))
    if context.config.linger:
        time.sleep(context.config.linger)
        emit(_episode(3 * EPISODE))


@agent(config=Pace)
def nul_error(context, emit):  # type: ignore[no-untyped-def]
    """Raises with a NUL byte in its message: SQLite stores it, PostgreSQL's text refuses it."""
    emit(_evaluation(context, 0))
    time.sleep(context.config.sleep)
    raise RuntimeError("the agent broke at byte \x00 here")
