"""Typed records the train loop reports through its callback (never prints, never writes files).

The worker turns these into batches for the store; the store has one table per record type and one
column per field (names documented in the README's "Querying runs"). A callback returns True to
stop the run (cancellation); a non-finite loss ends the run with a `Diverged` record.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True, slots=True)
class EpisodeRecord:
    """One finished training episode."""

    frame: int  # environment frames at the end of the episode
    step: int  # agent steps at the end of the episode
    episode: int  # 0-based index of the training episode
    reward: float  # undiscounted return
    length: int  # environment frames in the episode


@dataclass(frozen=True, slots=True)
class EvalRecord:
    """One evaluation: each episode's return separately (the eval-variance decomposition needs them)."""

    frame: int
    step: int
    episode_returns: tuple[float, ...]
    random_action_prob: float = 0.0


@dataclass(frozen=True, slots=True)
class TraceRecord:
    """Diagnostics of one update, every K updates (K is the worker's choice)."""

    frame: int
    step: int
    update: int  # 0-based index of the gradient update
    actor_grad_norm: float  # before clipping
    actor_grad_norm_clipped: float  # after clipping (equal to the above without grad clip)
    critic_grad_norm: float
    encoder_grad_norm: float
    mean_abs_action: float  # mean |tanh(a_pre)| of the actor's mean action on the batch
    pre_tanh_norm: float  # mean |a_pre|
    actor_weight_norm: float  # L2 norm of all actor parameters
    mean_q: float  # mean Q of the actor's actions on the batch
    q_change: float  # mean |Q_after - Q_before| on the batch across the critic step
    nonzero_q_target_frac: float  # fraction of non-zero Q targets in the batch
    nonzero_reward_frac: float  # fraction of non-zero rewards in the batch
    critic_loss: float
    actor_loss: float
    ssl_loss: float  # NaN when the self-supervised loss is off
    lr: float  # the current learning rate (lr warmup)


@dataclass(frozen=True, slots=True)
class CheckpointRecord:
    """A checkpoint the loop made at a requested frame; the worker decides where it is written.

    `payload` holds state dicts, optimiser states, the frame and the config hash; a resumable one
    also holds the replay contents and every generator state. Save it with `agents.checkpoint.save`.
    """

    frame: int
    resumable: bool
    payload: Mapping[str, Any]


@dataclass(frozen=True, slots=True)
class Diverged:
    """A non-finite loss or Q-value: the run stops here and is not retried."""

    frame: int
    step: int
    metric: str
    value: float


@dataclass(frozen=True, slots=True)
class RunSummary:
    """The last record of a run that ended (done, stopped or diverged)."""

    frame: int
    outcome: str  # "done" | "stopped" | "diverged"
    wall_seconds: float
    frames_per_second: float
    precision: str = "fp32"  # what trained (agents.precision): config `auto` resolved on this machine


Record = EpisodeRecord | EvalRecord | TraceRecord | CheckpointRecord | Diverged | RunSummary
RecordCallback = Callable[[Record], "bool | None"]  # return True to stop the run
