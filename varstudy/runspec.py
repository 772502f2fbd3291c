"""The run spec: the value the spec module produces and the store queues.

A run is content-addressed: its id is a version-tagged hash of the canonical form of what it
trains (resolved config, task, seed streams, budget, kind) plus what it depends on. Submitting the
same run twice, or from two studies, yields the same id, so it is trained once.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from typing import Any

from agents.config import RunConfig, hashed_form
from agents.digest import sha256_hex

HASH_PREFIX = "r1-"  # bump when the canonical form changes, so old ids stay recognisable


@dataclass(frozen=True, slots=True)
class Dependency:
    """This run needs `checkpoint` of run `run_id` (e.g. "frame=500000" for pretrain, "final")."""

    run_id: str
    checkpoint: str


@dataclass(frozen=True, slots=True)
class RunSpec:
    """One queued unit of work. `method` and `variant` are labels for reports, not hashed."""

    config: RunConfig
    method: str
    variant: str = ""  # e.g. "lr=0.001" in a sweep, "p=0.1" in the random-action study
    depends_on: tuple[Dependency, ...] = ()
    run_id: str = field(init=False)

    def __post_init__(self) -> None:
        resolved = dataclasses.replace(self.config, seeds=self.config.seeds.resolved())
        object.__setattr__(self, "config", resolved)
        object.__setattr__(self, "run_id", run_id_of(resolved, self.depends_on))

    @property
    def task(self) -> str:
        return self.config.env.task


def canonical_json(config: RunConfig, depends_on: tuple[Dependency, ...] = ()) -> str:
    """Sorted-key JSON with normalised numbers: stable under key order and formatting."""
    body = {
        "config": _normalise(hashed_form(config)),
        "depends_on": sorted([d.run_id, d.checkpoint] for d in depends_on),
    }
    return json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)


def run_id_of(config: RunConfig, depends_on: tuple[Dependency, ...] = ()) -> str:
    return HASH_PREFIX + sha256_hex(canonical_json(config, depends_on))[:20]


def _normalise(value: Any) -> Any:
    """1e-4, 0.0001 and 1.0e-04 are one number; integral floats become ints (1000000.0 -> 1000000)."""
    if isinstance(value, dict):
        return {k: _normalise(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_normalise(v) for v in value]
    if isinstance(value, float) and math.isfinite(value) and value.is_integer():
        return int(value)
    if isinstance(value, float):
        return float(repr(value))
    return value
