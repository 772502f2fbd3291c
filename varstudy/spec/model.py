"""The validated form of an experiments file: frozen values that remember where they were written."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from agents.config import SEED_MAX, SeedStreams
from varstudy.spec.errors import Loc, SpecError


@dataclass(frozen=True, slots=True)
class Setting:
    """One override value and where it came from (a file position or a --set argument)."""

    value: Any
    loc: Loc
    key_path: str


Layer = Mapping[str, Setting]  # field name -> setting


@dataclass(frozen=True, slots=True)
class Overlay:
    """Overrides of the three hashed config sections."""

    agent: Layer = field(default_factory=dict)
    env: Layer = field(default_factory=dict)
    budget: Layer = field(default_factory=dict)

    def section(self, name: str) -> Layer:
        return {"agent": self.agent, "env": self.env, "budget": self.budget}[name]


@dataclass(frozen=True, slots=True)
class Method:
    """A named set of agent overrides, with `extends` already resolved (parents first)."""

    name: str
    agent: Layer
    loc: Loc
    label: str  # the row name in the paper's tables
    doc: str = ""
    agent_name: str = "drqv2"  # `agent:` of the method: drqv2 or another agent (agents/plugin.py)


@dataclass(frozen=True, slots=True)
class Named:
    """A name used in a study (a method), kept with its position for later messages."""

    name: str
    loc: Loc
    key_path: str


@dataclass(frozen=True, slots=True)
class SeedSpec:
    """Seeds of a block: a range (start, count), an explicit list, or explicit init/data streams."""

    kind: Literal["range", "list", "streams"]
    loc: Loc
    key_path: str
    start: int = 0
    count: int = 0
    seeds: tuple[int, ...] = ()
    streams: tuple[tuple[int, int, tuple[int, ...]], ...] = ()  # (init_seed, data_seed, seeds)

    def resolve(self, limit: int | None = None) -> list[SeedStreams]:
        """The seed streams, with --seeds N applied: N seeds of a range, first N of a list or pairs."""
        if self.kind == "range":
            count = self.count if limit is None else limit
            return [SeedStreams(seed=s) for s in range(self.start, self.start + count)]
        if self.kind == "list":
            return [SeedStreams(seed=s) for s in self.seeds[:limit]]
        return [SeedStreams(seed=s, init_seed=init, data_seed=data)
                for init, data, seeds in self.streams[:limit] for s in seeds]

    def size(self, limit: int | None = None) -> int:
        """How many seed streams `resolve(limit)` gives, without building them (a count may be huge)."""
        if self.kind == "range":
            return self.count if limit is None else limit
        if self.kind == "list":
            return len(self.seeds[:limit])
        return sum(len(seeds) for _, _, seeds in self.streams[:limit])

    def check_limit(self, limit: int | None) -> None:
        if self.kind == "range" and self.start + self.size(limit) - 1 > SEED_MAX:
            raise SpecError(
                f"{self.key_path}: seeds {self.start}.. with {self.size(limit):,} seeds pass the largest "
                f"seed, {SEED_MAX:,}",
                loc=self.loc,
                key_path=self.key_path,
                expected=f"seeds in [0, {SEED_MAX:,}]",
                found=f"up to {self.start + self.size(limit) - 1}",
            )
        available = len(self.seeds) if self.kind == "list" else len(self.streams)
        if limit is not None and self.kind != "range" and limit > available:
            what = "seeds" if self.kind == "list" else "init/data pairs"
            raise SpecError(f"--seeds {limit}: this study lists only {available} {what} explicitly",
                            loc=self.loc, key_path=self.key_path, expected=f"at most {available}",
                            found=str(limit))


@dataclass(frozen=True, slots=True)
class Sweep:
    """One swept setting: `agent.lr`, `budget.eval_episodes`, `random_action_prob`, ..."""

    path: str
    values: tuple[Any, ...]
    loc: Loc
    key_path: str

    @property
    def label(self) -> str:
        return "p" if self.path == "random_action_prob" else self.path.rsplit(".", 1)[-1]


@dataclass(frozen=True, slots=True)
class Block:
    """methods x tasks x seeds x sweep points, with study-level overrides."""

    methods: tuple[Named, ...]
    tasks: tuple[str, ...]
    seeds: SeedSpec
    overlay: Overlay
    sweeps: tuple[Sweep, ...]
    loc: Loc


@dataclass(frozen=True, slots=True)
class Source:
    """Runs of another (or this) study that this study's runs depend on.

    For pretrain, `seed` fixes the source run per task (an int, or a mapping task -> seed), or `choose`
    names a rule (varstudy.spec.choose) that picks it among the source study's finished runs; evaluate
    studies take every seed of their own `seeds`.
    """

    study: str
    method: str
    checkpoint: str  # "final", "frame=N" or "fraction=F" (of the source run's budget)
    loc: Loc
    key_path: str
    seed: int | Mapping[str, int] | None = None
    study_loc: Loc | None = None  # where the source study is named
    choose: str | None = None  # a rule of varstudy.spec.choose.RULES (pretrain only)

    def seed_for(self, task: str) -> int | None:
        if isinstance(self.seed, Mapping):
            return self.seed.get(task)
        return self.seed


@dataclass(frozen=True, slots=True)
class Study:
    name: str
    kind: Literal["train", "evaluate"]
    blocks: tuple[Block, ...]
    run: Layer  # worker settings, not hashed: trace_every_updates, checkpoint_frames, resumable_every_frames
    loc: Loc
    doc: str = ""
    pretrained_encoder: Source | None = None
    source: Source | None = None


@dataclass(frozen=True, slots=True)
class Spec:
    """A whole validated experiments file."""

    file: str
    text: str
    defaults: Overlay
    run: Layer
    methods: Mapping[str, Method]
    tasks: Mapping[str, tuple[str, ...]]  # named task groups, resolved to task names
    studies: Mapping[str, Study]
