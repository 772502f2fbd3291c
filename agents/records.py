"""Typed records the train loop reports through its callback (never prints, never writes files).

The worker turns these into batches for the store; the store has one table per record type and one
column per field (names documented in the README's "Querying runs"). A callback returns True to
stop the run (cancellation); a non-finite loss ends the run with a `Diverged` record.

These types are the contract with every agent, DrQ-v2's loop and any other (agents/plugin.py), at
version RECORDS_VERSION. An agent of another's making has each record checked by `validate` as it
arrives: a malformed one fails the attempt with a message naming the record and field, and is never
stored. Version 1: EpisodeRecord, EvalRecord, TraceRecord (every field a number; NaN where the agent
has no such diagnostic), CheckpointRecord, Diverged, RunSummary, as below. A change that removes or
retypes a field is version 2, and an agent declaring version 1 is then refused at the spec.
"""

from __future__ import annotations

import numbers
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from typing import Any

RECORDS_VERSION = 1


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


# the metrics of a trace (its fields after the frame, step and update that place it), defined here once:
# every agent, the store's trace columns and the report read this tuple
TRACE_METRICS: tuple[str, ...] = tuple(
    f.name for f in fields(TraceRecord) if f.name not in ("frame", "step", "update"))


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
    kernels: str = "plain"  # the update's kernels (agents.kernels): run setting `auto` resolved


Record = EpisodeRecord | EvalRecord | TraceRecord | CheckpointRecord | Diverged | RunSummary
RecordCallback = Callable[[Record], "bool | None"]  # return True to stop the run


class RecordError(ValueError):
    """A record an agent sent does not fit the contract; the message names the record and the field."""


OUTCOMES = ("done", "stopped", "diverged")
_INTS = {"frame", "step", "episode", "length", "update"}


def validate(record: Any) -> Any:
    """The record checked against the contract, numpy scalars made Python's (RecordError if it breaks it).

    Counts are non-negative integers (not bools), every other scalar a real number (NaN and inf allowed:
    the store keeps them, README "Querying runs"), an evaluation has at least one episode."""
    kind = type(record)
    if kind not in RECORD_TYPES:
        raise RecordError(
            f"record {record!r:.200}: expected one of {', '.join(t.__name__ for t in RECORD_TYPES)} "
            f"(agents.records, version {RECORDS_VERSION}), found a {kind.__name__}"
        )
    values = {
        f.name: _checked(f"{kind.__name__}.{f.name}", f.name, getattr(record, f.name)) for f in fields(record)
    }
    if kind is EvalRecord and not 0.0 <= values["random_action_prob"] <= 1.0:
        raise RecordError(
            f"EvalRecord.random_action_prob: expected a number in [0, 1], found {record.random_action_prob!r}"
        )
    return kind(**values)


def _checked(where: str, name: str, value: Any) -> Any:
    if name in _INTS:
        if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 0:
            raise RecordError(f"{where}: expected a non-negative integer, found {value!r:.100}")
        return int(value)
    if name == "episode_returns":
        if not isinstance(value, (tuple, list)) or not value or not all(_real(v) for v in value):
            raise RecordError(f"{where}: expected a non-empty tuple of numbers, found {value!r:.100}")
        return tuple(float(v) for v in value)
    if name == "payload":
        if not isinstance(value, Mapping):
            raise RecordError(
                f"{where}: expected a mapping (state dicts, tensors, numbers), found {type(value).__name__}"
            )
        return value
    if name in ("outcome", "metric", "precision", "kernels"):
        allowed = OUTCOMES if name == "outcome" else None
        if not isinstance(value, str) or (allowed and value not in allowed):
            raise RecordError(
                f"{where}: expected {'one of ' + ', '.join(allowed) if allowed else 'a string'}, "
                f"found {value!r:.100}"
            )
        return value
    if name == "resumable":
        if not isinstance(value, bool):
            raise RecordError(f"{where}: expected true or false, found {value!r:.100}")
        return value
    if not _real(value):
        raise RecordError(f"{where}: expected a number, found {value!r:.100}")
    return float(value)


def _real(value: Any) -> bool:
    """A real number (numpy's scalars too), not a bool, a string or an array."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


RECORD_TYPES = (EpisodeRecord, EvalRecord, TraceRecord, CheckpointRecord, Diverged, RunSummary)
