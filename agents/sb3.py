"""Stable-Baselines3's SAC, TD3 and PPO as varstudy agents (the `sb3` extra), on dm-control from states.

`DmControlGym` is a Gymnasium view of the project's own env (agents/envs.py: the same tasks, action
repeat, [-1, 1] actions and truncation as DrQ-v2's runs). The callback `_Recorder` turns SB3's loop
into the record contract (agents/records.py): an EpisodeRecord per training episode, evaluations on
DrQ-v2's protocol (frame 0 and every `eval_every_frames`, `eval_episodes` episodes on the eval env,
the deterministic action, each return recorded), traces every `trace_every_updates` gradient updates
and resumable checkpoints at episode boundaries.

Seed streams, as far as SB3 allows: `init_seed` is SB3's `seed` while the model is built (network
initialisation); `data_seed` seeds the action space whose uniform samples are SB3's `learning_starts`
actions; `seed` then reseeds the global generators SB3 draws everything else from (exploration,
minibatches, TD3's action noise) and, as for DrQ-v2, the train and eval envs. Where SB3 does not:
its randomness is global (Python's, NumPy's and torch's default generators), so two SB3 runs in
one process must not interleave; and the train env's resets during `learning_starts` come from
`seed`, not `data_seed` (DrQ-v2's seed-phase switch has no hook in SB3's loop).

Traces (every K gradient updates; PPO counts an epoch over its rollout as one): mean |a| and the
actor's pre-tanh mean (SAC) on the latest 256 training observations,
mean Q (SAC, TD3), the actor's weight norm, and the actor's and critic's gradient norms of the last
update (SB3 zeroes gradients before each backward pass, so they are there after it); the rest NaN.

Checkpoints hold state dicts only (policy, every optimiser, SAC's entropy coefficient, the replay
buffer's arrays, the generators' states, the counters), loaded with weights_only like DrQ-v2's: a
resumed run continues exactly as an uninterrupted one (tests/test_sb3.py). A resumable checkpoint is
made at the first episode boundary past each `resumable_every_frames`, between SB3's steps
(rollout start: the last transition stored and trained on, the next action not drawn).

This module declares the agents and their configs (what `varstudy validate` and a spec need, without
torch or SB3); agents/sb3_train.py trains them, imported when a run starts.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from agents.plugin import AgentContext, Emit, agent
from agents.records import RunSummary


@dataclass(frozen=True, slots=True)
class SacConfig:
    """SB3's SAC; defaults are SB3's, except a smaller buffer and 1,000 random steps (a CPU study)."""

    learning_rate: float = 3e-4
    buffer_size: int = 1_000_000  # transitions
    learning_starts: int = 1_000  # agent steps of uniform random actions before the first update
    batch_size: int = 256
    tau: float = 0.005
    gamma: float = 0.99
    train_freq: int = 1  # agent steps between updates
    gradient_steps: int = 1
    ent_coef: float | Literal["auto"] = "auto"
    hidden_dim: int = 256  # width of the actor's and critic's MLPs
    layers: int = 2  # hidden layers of each

    varstudy_limits = {"buffer_size": (1, 100_000_000), "batch_size": (1, 2**20), "hidden_dim": (1, 65_536),
                       "layers": (1, 64), "tau": (0, 1), "gamma": (0, 1), "train_freq": (1, 1_000_000),
                       "gradient_steps": (1, 100_000), "learning_starts": (0, 2_000_000_000)}


@dataclass(frozen=True, slots=True)
class Td3Config:
    """SB3's TD3 with Gaussian action noise (std `action_noise` on [-1, 1] actions)."""

    learning_rate: float = 1e-3
    buffer_size: int = 1_000_000
    learning_starts: int = 1_000
    batch_size: int = 256
    tau: float = 0.005
    gamma: float = 0.99
    train_freq: int = 1
    gradient_steps: int = 1
    policy_delay: int = 2
    target_policy_noise: float = 0.2
    target_noise_clip: float = 0.5
    action_noise: float = 0.1
    hidden_dim: int = 256
    layers: int = 2

    varstudy_limits = SacConfig.varstudy_limits


@dataclass(frozen=True, slots=True)
class PpoConfig:
    """SB3's PPO; `n_steps` 500 agent steps is one 1000-frame episode at action repeat 2, so rollouts end
    at episode boundaries, where resumable checkpoints are made."""

    learning_rate: float = 3e-4
    n_steps: int = 500
    batch_size: int = 50
    n_epochs: int = 10
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    hidden_dim: int = 64
    layers: int = 2

    varstudy_limits = {"n_steps": (1, 1_000_000), "batch_size": (1, 2**20), "n_epochs": (1, 10_000),
                       "hidden_dim": (1, 65_536), "layers": (1, 64), "gamma": (0, 1), "gae_lambda": (0, 1)}


@agent(config=SacConfig)
def sac(context: AgentContext, emit: Emit) -> RunSummary | None:
    """Entry point `sb3-sac` (or `agents.sb3:sac`)."""
    from agents import sb3_train

    sb3_train.train(context, emit, sb3_train.build_sac)
    return None


@agent(config=Td3Config)
def td3(context: AgentContext, emit: Emit) -> RunSummary | None:
    """Entry point `sb3-td3` (or `agents.sb3:td3`)."""
    from agents import sb3_train

    sb3_train.train(context, emit, sb3_train.build_td3)
    return None


@agent(config=PpoConfig)
def ppo(context: AgentContext, emit: Emit) -> RunSummary | None:
    """Entry point `sb3-ppo` (or `agents.sb3:ppo`)."""
    from agents import sb3_train

    sb3_train.train(context, emit, sb3_train.build_ppo)
    return None
