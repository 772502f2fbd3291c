"""Valid task names: the tasks agents/envs.py can build (`agents.envs.TASKS`, the paper's 21).

The 21 names are also kept here, in the order of the paper's appendix table, so that checking a
well-spelt file does not import the environment module (numpy, ctypes and dm-control's imports).
A name not in this list is looked up in agents.envs.TASKS before it is rejected, so a task the
agent side adds is accepted at once; tests/test_spec_studies.py checks the two lists agree.
"""

from __future__ import annotations

import functools

PAPER_TASKS: tuple[str, ...] = (
    "finger_turn_hard", "walker_walk", "hopper_hop", "finger_turn_easy", "acrobot_swingup",
    "reacher_hard", "walker_run", "cup_catch", "finger_spin", "quadruped_run", "quadruped_walk",
    "cartpole_balance_sparse", "reach_duplo", "cartpole_swingup_sparse", "cheetah_run", "reacher_easy",
    "pendulum_swingup", "hopper_stand", "cartpole_swingup", "walker_stand", "cartpole_balance",
)


@functools.cache
def known_tasks() -> tuple[str, ...]:
    """Every task the agent side can build (agents.envs.TASKS), paper tasks first."""
    try:
        from agents.envs import TASKS
    except ImportError:  # the agents package without its environments
        return PAPER_TASKS
    return tuple(dict.fromkeys((*PAPER_TASKS, *TASKS)))


def is_task(name: str) -> bool:
    return name in PAPER_TASKS or name in known_tasks()
