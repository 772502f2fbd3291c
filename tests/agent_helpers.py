"""Tiny agents and batches shared by the agent tests (small images, narrow networks, CPU)."""

from __future__ import annotations

import dataclasses

import torch

from agents.config import AgentConfig
from agents.drqv2 import BatchLike, DrQV2Agent
from tests.tiny import UNIT

PIXEL_SHAPE = (9, 20, 20)
STATE_SHAPE = (5,)
ACTION_DIM = 2
TINY = UNIT


def tiny_config(**overrides: object) -> AgentConfig:
    return dataclasses.replace(UNIT, **overrides)  # type: ignore[arg-type]


def make_agent(
    mode: str = "states", init_seed: int = 0, kernels: str = "auto", **overrides: object
) -> DrQV2Agent:
    """A tiny CPU agent on `kernels` (agents/kernels.py; auto, as the loop runs by default)."""
    shape = PIXEL_SHAPE if mode == "pixels" else STATE_SHAPE
    return DrQV2Agent(
        tiny_config(**overrides),
        shape,
        ACTION_DIM,
        obs_mode=mode,
        init_generator=torch.Generator().manual_seed(init_seed),
        device=torch.device("cpu"),
        kernels=kernels,
    )


def make_batch(
    mode: str = "states", n: int = 16, seed: int = 0, reward: torch.Tensor | None = None,
    adjacent: bool = False,
) -> BatchLike:
    """`adjacent`: with the next step's obs (`adjacent_obs`, for ssl_pair: adjacent), drawn last, so
    every other tensor is the same with or without it."""
    g = torch.Generator().manual_seed(seed)
    if mode == "pixels":
        obs, next_obs = (
            torch.randint(0, 256, (n, *PIXEL_SHAPE), generator=g, dtype=torch.uint8) for _ in range(2)
        )
    else:
        obs, next_obs = (torch.randn(n, *STATE_SHAPE, generator=g) for _ in range(2))
    action = torch.rand(n, ACTION_DIM, generator=g) * 2 - 1
    if reward is None:
        reward = torch.rand(n, 1, generator=g)
    adjacent_obs = None if not adjacent else (
        torch.randint(0, 256, (n, *PIXEL_SHAPE), generator=g, dtype=torch.uint8) if mode == "pixels"
        else torch.randn(n, *STATE_SHAPE, generator=g))
    return BatchLike(obs, action, reward, torch.full((n, 1), 0.99**3), next_obs, adjacent_obs)


def gen(seed: int = 1) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def clone_gen(g: torch.Generator) -> torch.Generator:
    copy = torch.Generator()
    copy.set_state(g.get_state())
    return copy
