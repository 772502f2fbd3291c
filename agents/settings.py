"""How a worker records a run, as opposed to what the run is (agents.config.RunConfig).

A run's id hashes its RunConfig only: tracing more often or checkpointing at other frames does not
make another run. These settings are the study's: `run:` in experiments.yaml (file, study, then
`--set run.KEY=VALUE`) makes one RunSettings per plan, the store keeps it with the study
(`studies.settings`), and `varstudy resume` reads it back from there, so a resume, from any
machine and with any `--artifacts`, records the runs as their submit asked. The spec, the job, the
scheduler and the store all carry this one type.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any

KERNELS = ("auto", "plain", "cpu")  # the `kernels` setting's values (agents/kernels.py)


@dataclass(frozen=True, slots=True)
class RunSettings:
    """The worker's recording settings of every run of a study."""

    trace_every_updates: int = 100  # one trace row (gradient norms, |a|, Q) every N updates
    # frames with a (non-resumable) checkpoint, incl. dependants' needs
    checkpoint_frames: tuple[int, ...] = ()
    resumable_every_frames: int | None = None  # a resumable checkpoint (replay, generators) every N frames
    # an agent that sends no record this long fails its attempt (None: never)
    stall_seconds: float | None = 1800.0
    # an agent asked to stop (emit returned True) that is still running this long after is stopped
    stop_grace_seconds: float = 30.0
    # how the DrQ-v2 update runs (agents/kernels.py): auto (cpu on a CPU where it applies), plain or cpu
    kernels: str = "auto"

    def __post_init__(self) -> None:
        if not isinstance(self.trace_every_updates, int) or self.trace_every_updates < 1:
            raise ValueError(
                f"trace_every_updates: expected a positive integer, found {self.trace_every_updates!r}"
            )
        if self.resumable_every_frames is not None and (
                not isinstance(self.resumable_every_frames, int) or self.resumable_every_frames < 1):
            raise ValueError("resumable_every_frames: expected a positive integer or None, found "
                             f"{self.resumable_every_frames!r}")
        if self.stall_seconds is not None and not (
            isinstance(self.stall_seconds, int | float) and self.stall_seconds > 0
        ):
            raise ValueError(
                f"stall_seconds: expected a positive number of seconds or None, found {self.stall_seconds!r}"
            )
        if not (isinstance(self.stop_grace_seconds, int | float) and self.stop_grace_seconds > 0):
            raise ValueError(
                "stop_grace_seconds: expected a positive number of seconds, "
                f"found {self.stop_grace_seconds!r}"
            )
        if self.kernels not in KERNELS:
            raise ValueError(f"kernels: expected one of {', '.join(KERNELS)}, found {self.kernels!r}")
        frames = tuple(self.checkpoint_frames)
        if any(not isinstance(f, int) or f < 0 for f in frames):
            raise ValueError(f"checkpoint_frames: expected frames >= 0, found {list(frames)!r}")
        object.__setattr__(self, "checkpoint_frames", tuple(sorted(set(frames))))

    def to_dict(self) -> dict[str, Any]:
        values = asdict(self)
        values["checkpoint_frames"] = list(self.checkpoint_frames)
        return values

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> RunSettings:
        """The settings a dict names.

        Unknown keys are refused: a newer varstudy's settings are not guessed at.
        """
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"run settings: unknown key(s) {unknown}; expected some of {sorted(known)}")
        given = dict(values)
        if "checkpoint_frames" in given:
            given["checkpoint_frames"] = tuple(given["checkpoint_frames"])
        return cls(**given)

    @classmethod
    def from_json(cls, text: str) -> RunSettings:
        return cls.from_dict(json.loads(text))
