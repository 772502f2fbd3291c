"""Valid task names: the 21 dm-control tasks of the paper's appendix table (in its order).

agents/envs.py (owner agent-loop) is expected to publish the tasks it can build as `TASKS`; when it
exists on main that list is used, so that the spec never accepts a task the worker cannot make.
"""

from __future__ import annotations

PAPER_TASKS: tuple[str, ...] = (
    "finger_turn_hard", "walker_walk", "hopper_hop", "finger_turn_easy", "acrobot_swingup",
    "reacher_hard", "walker_run", "cup_catch", "finger_spin", "quadruped_run", "quadruped_walk",
    "cartpole_balance_sparse", "reach_duplo", "cartpole_swingup_sparse", "cheetah_run", "reacher_easy",
    "pendulum_swingup", "hopper_stand", "cartpole_swingup", "walker_stand", "cartpole_balance",
)


def known_tasks() -> tuple[str, ...]:
    """Tasks the agent side can build (agents.envs.TASKS once it lands), else the paper's 21."""
    try:
        from agents.envs import TASKS  # type: ignore[attr-defined]
    except ImportError:
        return PAPER_TASKS
    return tuple(TASKS)
