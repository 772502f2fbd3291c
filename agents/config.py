"""The agent's and the run's configuration: frozen dataclasses, one field per switch.

Defaults are DrQ-v2's medium benchmark (the paper's appendix table). Every modification that
"Is High Variance Unavoidable in RL?" studies is one field here, with the baseline's value as its
default, and is read in exactly one function of `agents/` (grep the field name to find its whole
effect). A method of the paper is nothing but a set of field overrides (see experiments.yaml).

Steps: every count named `*_steps` (and the stddev schedule) is in agent steps, drqv2's `global_step`
(one action, i.e. `action_repeat` frames; an update every `update_every_steps` of them). The paper's
"the first 10,000 steps" of self-supervised learning and of lr warmup are both 10,000 agent steps:
drqv2 passes `step` to every update and derives its schedules from it, and the paper's code builds on
drqv2. (`lr_warmup_steps` was `lr_warmup_updates`, counted in updates, until 2026-12; the old name is
refused with a message, see RENAMED.)

These objects are the contract between the spec (which builds them), the store (which keeps their
`to_dict()` form in the runs row) and the worker (which rebuilds them with `from_dict`).
"""

from __future__ import annotations

import dataclasses
import enum
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any, Literal

from agents.identity import identity_names


class ConfigError(ValueError):
    """A configuration value is not allowed; the message names the field, the value and what is allowed."""


class Normalization(enum.StrEnum):
    """Where the networks normalise; the options exclude one another (paper section "Improving stability")."""

    none = "none"
    actor_pnorm = "actor_pnorm"  # penultimate features of the actor divided by their L2 norm
    critic_pnorm = "critic_pnorm"  # the same in each Q head (and so in the target critic)
    both_pnorm = "both_pnorm"  # actor and critic
    layer_norm = "layer_norm"  # LayerNorm at the penultimate place in actor and critic
    spectral = "spectral"  # spectral normalisation of the penultimate layer
    output_norm = "output_norm"  # Wang et al. 2020: pre-tanh mean / G when G = mean|mu|/beta >= 1


class QReduce(enum.StrEnum):
    """How the two Q heads are combined (clipped double Q = min; the paper's 'avg' alternative)."""

    min = "min"
    avg = "avg"


class ObsMode(enum.StrEnum):
    pixels = "pixels"  # 84x84 RGB, frame stack 3 (the paper)
    states = "states"  # proprioceptive vectors and an MLP encoder (fast CPU studies)


@dataclass(frozen=True, slots=True)
class LinearSchedule:
    """drqv2's `linear(init,final,duration)`: parsed once at the spec boundary, evaluated per step."""

    init: float
    final: float
    duration: int

    def __call__(self, step: int) -> float:
        mix = min(max(step / self.duration, 0.0), 1.0)
        return (1.0 - mix) * self.init + mix * self.final

    @classmethod
    def parse(cls, text: str) -> LinearSchedule:
        match = re.fullmatch(r"\s*linear\(\s*([^,]+),\s*([^,]+),\s*([^)]+)\)\s*", text)
        if match is None:
            try:
                value = float(text)
            except ValueError:
                raise ConfigError(
                    f"stddev_schedule: expected 'linear(init,final,steps)' or a number, found {text!r}"
                ) from None
            if not math.isfinite(value):
                raise ConfigError(f"stddev_schedule: expected a finite number, found {text!r}")
            return cls(value, value, 1)
        try:
            init, final, duration = (float(part) for part in match.groups())
        except ValueError:
            raise ConfigError(
                f"stddev_schedule: expected numbers in 'linear(init,final,steps)', found {text!r}"
            ) from None
        if not all(math.isfinite(v) for v in (init, final, duration)):
            raise ConfigError(f"stddev_schedule: expected finite numbers, found {text!r}")
        problem = limit_problem(cls, "duration", duration)
        if problem:
            raise ConfigError(f"stddev_schedule: steps: expected {problem[0]}, found {problem[1]}")
        return cls(init, final, int(duration))

    def __str__(self) -> str:
        return f"linear({self.init:g},{self.final:g},{self.duration})"


@dataclass(frozen=True, slots=True)
class AgentConfig:
    """DrQ-v2 and every modification of the paper, as switches on one implementation."""

    # --- DrQ-v2 medium benchmark (paper appendix table) ---
    lr: float = 1e-4  # learning rate of the three Adam optimisers (encoder, actor, critic)
    critic_target_tau: float = 0.01  # soft update of the target critic (critic only)
    update_every_steps: int = 2  # an update every N agent steps
    stddev_schedule: LinearSchedule = LinearSchedule(1.0, 0.1, 500_000)  # exploration std, agent steps
    stddev_clip: float = 0.3  # clip of the noise in target and actor-loss samples
    num_expl_steps: int = 2000  # uniform random actions for the first N agent steps
    num_seed_frames: int = 4000  # frames of random experience before the first update
    batch_size: int = 256  # minibatch of every update
    nstep: int = 3  # n-step returns
    discount: float = 0.99  # gamma
    feature_dim: int = 50  # trunk output (after Linear -> LayerNorm -> Tanh)
    hidden_dim: int = 1024  # actor and critic MLP width
    replay_capacity: int = 1_000_000  # transitions
    encoder_channels: int = 32  # 3x3 conv channels (pixels); hidden width of the MLP encoder (states)

    # --- the paper's modifications (baseline values as defaults) ---
    # actor/critic/both pnorm, layer norm, spectral, output norm
    normalization: Normalization = Normalization.none
    output_norm_beta: float = 1.0  # beta of output norm (Wang et al. 2020)
    action_penalty: float = 0.0  # penalty: lambda * mean over batch and actions of a_pre^2 (paper: 1e-6)
    lr_warmup_steps: int = 0  # lr warmup: linear from 0 over the first N agent steps (paper: 10,000)
    # scale down: final-layer weights of actor and critic times this (paper: 0.01)
    final_layer_scale: float = 1.0
    grad_clip_norm: float | None = None  # grad clip 1 / 10: max norm, separately for actor, critic, encoder
    # self-supervised (BYOL) loss for the first N agent steps; "all" = whole run
    ssl_steps: int | Literal["all"] = 0
    ssl_head_dim: int = 512  # hidden width of the SSL online head
    # SSL target: nstep = the n-step next obs (the authors' code); adjacent = the next step's (paper's text)
    ssl_pair: Literal["nstep", "adjacent"] = "nstep"
    # SSL loss: cosine = -cos (the authors' code); square = BYOL's 2 - 2 cos (the paper's text)
    ssl_objective: Literal["cosine", "square"] = "cosine"
    # pretrain: encoder from another run's checkpoint
    encoder_init: Literal["random", "pretrained"] = "random"
    pretrained_encoder_lr_scale: float = 1.0  # pretrain + small lr: 0.1
    critic_target_q: QReduce = QReduce.min  # Q reduction in the critic target ("avg critic")
    actor_q: QReduce = QReduce.min  # Q reduction in the actor loss ("avg actor")
    wait_for_nonzero_reward: bool = False  # nz: no gradient updates until the first non-zero reward

    # --- plumbing (not part of the paper's methods) ---
    device: Literal["auto", "cpu", "cuda"] = "auto"  # auto = CUDA when present
    # bf16 autocast is opt-in; auto = bf16 where native (agents/precision.py)
    precision: Literal["fp32", "bf16", "auto"] = "fp32"

    def __post_init__(self) -> None:
        _coerce_enums(self)
        _check_positive(self, "lr", "batch_size", "nstep", "feature_dim", "hidden_dim", "replay_capacity",
                        "update_every_steps", "encoder_channels", "ssl_head_dim", "output_norm_beta")
        _check_range(self, "critic_target_tau", 0.0, 1.0)
        _check_range(self, "discount", 0.0, 1.0)
        _check_nonnegative(self, "action_penalty", "lr_warmup_steps", "num_expl_steps", "num_seed_frames",
                           "stddev_clip")
        _check_positive(self, "final_layer_scale", "pretrained_encoder_lr_scale")
        if self.grad_clip_norm is not None and not self.grad_clip_norm > 0:
            raise ConfigError(
                f"grad_clip_norm: expected a positive number or null, found {self.grad_clip_norm!r}"
            )
        if self.ssl_steps != "all" and (not isinstance(self.ssl_steps, int) or self.ssl_steps < 0):
            raise ConfigError(
                f"ssl_steps: expected a non-negative integer or 'all', found {self.ssl_steps!r}"
            )
        if self.pretrained_encoder_lr_scale != 1.0 and not self.pretrained_encoder:
            raise ConfigError("pretrained_encoder_lr_scale: only meaningful with encoder_init: pretrained")
        _check_choice(self, "encoder_init", ("random", "pretrained"))
        _check_choice(self, "ssl_pair", ("nstep", "adjacent"))
        _check_choice(self, "ssl_objective", ("cosine", "square"))
        for name, default in (("ssl_pair", "nstep"), ("ssl_objective", "cosine")):
            if getattr(self, name) != default and self.ssl_steps == 0:
                raise ConfigError(f"{name}: only meaningful with the self-supervised loss on (ssl_steps > 0)")
        _check_choice(self, "device", ("auto", "cpu", "cuda"))
        _check_choice(self, "precision", ("fp32", "bf16", "auto"))
        check_limits(self)

    @property
    def pretrained_encoder(self) -> bool:
        """The one reader of `encoder_init`: the run starts from another run's encoder (the spec makes
        that run a dependency, the worker loads its checkpoint, the agent copies the weights)."""
        return self.encoder_init == "pretrained"

    @property
    def ssl_adjacent(self) -> bool:
        """The one reader of `ssl_pair`: the SSL target is the next step's observation (the replay
        samples it beside obs and the n-step next obs), not the n-step next one."""
        return self.ssl_pair == "adjacent"


# Sane ranges [low, high] of the numeric fields, checked by each __post_init__ (check_limits) and by the
# spec at the value's file position (varstudy/spec/fields.py). Wide around the paper's values (which
# they name), narrow enough that a typo (a hidden_dim of 1e10, frames of 1e100) is an error before it
# is queued rather than an allocation failure hours later; frames and seeds fit the database's 32-bit
# integer columns (PostgreSQL INTEGER). lr has no cap: a huge one is how a divergence is provoked on purpose.
FRAMES_MAX = 2_000_000_000  # 2,000x the paper's 1M frames
SEED_MAX = 2**31 - 1
STEPS_MAX = FRAMES_MAX  # agent steps and updates: at most one per frame
LIMITS: dict[str, dict[str, tuple[float, float]]] = {
    "AgentConfig": {
        "critic_target_tau": (0, 1),
        "update_every_steps": (1, 1_000_000),  # paper: 2
        "stddev_clip": (0, 100),  # paper: 0.3
        "num_expl_steps": (0, STEPS_MAX),
        "num_seed_frames": (0, FRAMES_MAX),
        "batch_size": (1, 2**20),  # paper: 256
        "nstep": (1, 10_000),  # paper: 3
        "discount": (0, 1),
        "feature_dim": (1, 65_536),  # paper: 50
        "hidden_dim": (1, 65_536),  # paper: 1024
        "replay_capacity": (1, 100_000_000),  # paper: 1M transitions
        "encoder_channels": (1, 4096),  # paper: 32
        "output_norm_beta": (0, 1e6),
        "action_penalty": (0, 1e6),  # paper: 1e-6
        "lr_warmup_steps": (0, STEPS_MAX),  # paper: 10,000
        "final_layer_scale": (0, 1e3),  # paper: 0.01
        "grad_clip_norm": (0, 1e9),  # paper: 1 and 10
        "ssl_steps": (0, STEPS_MAX),
        "ssl_head_dim": (1, 65_536),  # paper: 512
        "pretrained_encoder_lr_scale": (0, 1e3),  # paper: 0.1
    },
    "EnvConfig": {
        "image_size": (1, 1024),  # paper: 84
        "frame_stack": (1, 64),  # paper: 3
        "action_repeat": (1, 1000),  # paper: 2
        "episode_frames": (1, 100_000_000),  # the tasks' own: 1000
    },
    "Budget": {
        "frames": (1, FRAMES_MAX),  # paper: 1M (3M for the hard tasks)
        "eval_every_frames": (1, FRAMES_MAX),  # paper: 10,000
        "eval_episodes": (1, 100_000),  # paper: 10
    },
    "SeedStreams": {"seed": (0, SEED_MAX), "init_seed": (0, SEED_MAX), "data_seed": (0, SEED_MAX)},
    "LinearSchedule": {"duration": (1, STEPS_MAX)},
}


def limit_problem(cls: type, name: str, value: Any, *, above_only: bool = False) -> tuple[str, str] | None:
    """(expected, found) if `value` is outside field `name`'s range in LIMITS (None: in range, or not a
    number); `above_only`: only a value over the top (or not finite) counts. Another agent's config
    class may carry its own table as a class attribute `varstudy_limits` (agents/plugin.py)."""
    table = getattr(cls, "varstudy_limits", None) or LIMITS.get(cls.__name__, {})
    low, high = table.get(name, (-math.inf, math.inf))
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    if not math.isfinite(value) or value > high or (value < low and not above_only):
        return f"a value in [{_bound(low)}, {_bound(high)}]", _bound(value)
    return None


def check_limits(obj: Any) -> None:
    for f in fields(obj):
        problem = limit_problem(type(obj), f.name, getattr(obj, f.name))
        if problem:
            raise ConfigError(f"{f.name}: expected {problem[0]}, found {problem[1]}")


def _bound(value: float) -> str:
    if not math.isfinite(value) or isinstance(value, float) and not value.is_integer() or abs(value) > 1e15:
        return f"{value:g}"
    return f"{int(value):,}"


@dataclass(frozen=True, slots=True)
class EnvConfig:
    """The environment of a run: a dm-control task and how the agent sees it."""

    task: str = "walker_walk"  # dm-control `domain_task`, or reach_duplo (dm_control.manipulation)
    obs: ObsMode = ObsMode.pixels  # pixels (the paper) or states (proprioceptive, fast on a CPU)
    image_size: int = 84  # pixels: square RGB frames
    frame_stack: int = 3  # pixels: frames stacked into one observation
    action_repeat: int = 2  # each action is applied for N frames, rewards summed
    fast_render: bool = False  # opt-in: no multisampling, a small shadow map, coarser meshes (bench/agent.py)
    # None = the task's own episodes (1000 frames); smaller truncates (tests)
    episode_frames: int | None = None

    def __post_init__(self) -> None:
        _coerce_enums(self)
        _check_positive(self, "image_size", "frame_stack", "action_repeat")
        if self.episode_frames is not None:
            _check_positive(self, "episode_frames")
        check_limits(self)


@dataclass(frozen=True, slots=True)
class Budget:
    """How long a run trains and how it is evaluated."""

    frames: int = 1_000_000  # environment frames (action repeat included)
    eval_every_frames: int = 10_000  # evaluations at frame 0, every N frames, and the last frame if it is one
    eval_episodes: int = 10  # episodes per evaluation, acting with the mean action

    def __post_init__(self) -> None:
        _check_positive(self, "frames", "eval_every_frames", "eval_episodes")
        check_limits(self)


@dataclass(frozen=True, slots=True)
class SeedStreams:
    """Three independent streams: networks, seed-frame experience, everything else."""

    seed: int
    init_seed: int | None = None  # network initialisation; derived from `seed` when None
    data_seed: int | None = None  # the random seed-frame experience; derived from `seed` when None

    def __post_init__(self) -> None:
        for name in ("seed", "init_seed", "data_seed"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, int) or isinstance(value, bool) or value < 0):
                raise ConfigError(f"{name}: expected a non-negative integer, found {value!r}")
        check_limits(self)

    def resolved(self) -> SeedStreams:
        """Fill derived streams so that the stored form says exactly what was used."""
        return SeedStreams(
            seed=self.seed,
            init_seed=self.seed if self.init_seed is None else self.init_seed,
            data_seed=self.seed if self.data_seed is None else self.data_seed,
        )


DRQV2 = "drqv2"  # the agent a run trains when it names none: that entry point (agents/drqv2_agent.py)


@dataclass(frozen=True, slots=True)
class AgentValues:
    """The config of an agent other than DrQ-v2, as plain values: what its runs row stores.

    `params` are sorted (field, plain value) pairs of the agent's declared dataclass, defaults filled in
    (agents.plugin.AgentSpec.values); the worker builds that dataclass from them for the agent's
    context, and the hash takes those of them agents/identity.py says are identity. Plain values, not
    the dataclass: reading a stored run (a scheduler claiming it) needs no import of its agent."""

    params: tuple[tuple[str, Any], ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "params", tuple(sorted((str(k), _frozen(v)) for k, v in self.params)))

    @classmethod
    def of(cls, config: Any) -> AgentValues:
        """The values of a config dataclass instance, a mapping of plain values, or None (no config)."""
        if isinstance(config, AgentValues):
            return config
        if config is None:
            return cls()
        if dataclasses.is_dataclass(config) and not isinstance(config, type):
            return cls(tuple((f.name, _to_plain(getattr(config, f.name))) for f in fields(config)))
        if isinstance(config, Mapping):
            return cls(tuple(config.items()))
        raise ConfigError(f"agent: expected the agent's config (a dataclass instance or its values), found "
                          f"a {type(config).__name__}")

    def values(self) -> dict[str, Any]:
        return dict(self.params)


def _frozen(value: Any) -> Any:
    """Lists (JSON's arrays) as tuples, so a config stays hashable and equal across a round trip."""
    if isinstance(value, (list, tuple)):
        return tuple(_frozen(v) for v in value)
    if isinstance(value, Mapping):
        return tuple(sorted((str(k), _frozen(v)) for k, v in value.items()))
    return value


@dataclass(frozen=True, slots=True)
class RunConfig:
    """Everything that determines what one run computes; its canonical dict is what run ids hash.

    `agent_name` names the agent (agents/plugin.py: an entry point of the group varstudy.agents, or
    `module:function`) and `agent` is that agent's config: an AgentConfig for DrQ-v2, another agent's
    values (AgentValues; its config dataclass instance or a mapping is taken as its values).

    `kind` is "train" (the usual run) or "evaluate" (evaluate a dependency's saved policy with each
    action replaced by a uniform random one with probability `random_action_prob`; the paper's
    sensitivity figure).
    """

    agent: Any = field(default_factory=AgentConfig)  # AgentConfig (drqv2) or AgentValues (any other agent)
    env: EnvConfig = field(default_factory=EnvConfig)
    budget: Budget = field(default_factory=Budget)
    seeds: SeedStreams = field(default_factory=lambda: SeedStreams(seed=0))
    kind: Literal["train", "evaluate"] = "train"
    random_action_prob: float = 0.0  # evaluate runs only
    agent_name: str = DRQV2  # the agent that trains (agents/plugin.py resolve)

    def __post_init__(self) -> None:
        _check_range(self, "random_action_prob", 0.0, 1.0)
        _check_choice(self, "kind", ("train", "evaluate"))
        if not isinstance(self.agent_name, str) or not self.agent_name:
            raise ConfigError(f"agent_name: expected an agent's name, found {self.agent_name!r}")
        if self.agent_name == DRQV2:
            if isinstance(self.agent, Mapping):  # plain values, as another agent's may be given
                object.__setattr__(self, "agent", build(AgentConfig, self.agent, "agent"))
            if not isinstance(self.agent, AgentConfig):
                raise ConfigError(
                    f"agent: drqv2's config is an AgentConfig, found a {type(self.agent).__name__}"
                )
        elif isinstance(self.agent, AgentConfig):
            raise ConfigError(f"agent: an AgentConfig is drqv2's config; agent {self.agent_name} takes "
                              "its own (its config dataclass or its values)")
        else:
            object.__setattr__(self, "agent", AgentValues.of(self.agent))
        if self.agent_name != DRQV2 and self.kind != "train":
            raise ConfigError(f"kind: an agent other than drqv2 ({self.agent_name}) only trains; evaluate "
                              "studies evaluate DrQ-v2 policies")
        if isinstance(self.agent, AgentConfig) and self.kind == "train" and (
                self.budget.frames < self.agent.num_seed_frames):
            raise ConfigError(
                f"budget.frames: {self.budget.frames} is below agent.num_seed_frames "
                f"({self.agent.num_seed_frames}); the run would never update"
            )

    @property
    def pretrained_encoder(self) -> bool:
        """The run starts from another run's encoder (DrQ-v2's `encoder_init: pretrained`)."""
        return isinstance(self.agent, AgentConfig) and self.agent.pretrained_encoder

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able form (enums as strings, the schedule as drqv2's text). A DrQ-v2 run's form is
        what it always was (its id unchanged: no `agent_name`); another agent's has `agent_name` and its
        own values as `agent`."""
        plain = _to_plain(self)
        if self.agent_name == DRQV2:
            del plain["agent_name"]
        return plain

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RunConfig:
        name = str(data.get("agent_name", DRQV2))
        values = data.get("agent", {})
        return cls(
            agent_name=name,
            agent=build(AgentConfig, _stored_agent(values), "agent")
            if name == DRQV2
            else AgentValues.of(values),
            env=build(EnvConfig, data.get("env", {}), "env"),
            budget=build(Budget, data.get("budget", {}), "budget"),
            seeds=build(SeedStreams, data.get("seeds", {"seed": 0}), "seeds"),
            kind=data.get("kind", "train"),
            random_action_prob=float(data.get("random_action_prob", 0.0)),
        )


# old field name -> (new name, why the value does not carry over)
RENAMED = {"lr_warmup_updates": ("lr_warmup_steps", "now counted in agent steps like ssl_steps, not in "
                                 "updates (10,000 steps = 5,000 updates at update_every_steps 2)")}


def renamed_message(name: str, where: str = "") -> str | None:
    """The message for a field that was renamed (None for any other name)."""
    if name not in RENAMED:
        return None
    new, why = RENAMED[name]
    prefix = f"{where}." if where else ""
    return f"{prefix}{name}: renamed to {prefix}{new}, {why}"


def build(cls: type, values: Mapping[str, Any], where: str = "") -> Any:
    """Build a config dataclass from plain values, naming the key on any error."""
    known = {f.name: f for f in fields(cls)}
    for name in values:
        message = renamed_message(name, where) if cls is AgentConfig else None
        if message:
            raise ConfigError(message)
    unknown = sorted(set(values) - set(known))
    if unknown:
        prefix = f"{where}." if where else ""
        raise ConfigError(f"{prefix}{unknown[0]}: unknown field; expected one of {', '.join(known)}")
    kwargs = {}
    for name, value in values.items():
        if name == "stddev_schedule" and isinstance(value, (str, int, float)):
            value = LinearSchedule.parse(str(value))
        kwargs[name] = value
    try:
        return cls(**kwargs)
    except ConfigError as error:
        raise ConfigError(f"{where}.{error}" if where else str(error)) from None


def _stored_agent(values: Mapping[str, Any]) -> Mapping[str, Any]:
    """A stored agent config written before the rename: `lr_warmup_updates: 0` (no warmup, every run
    without the lr warmup method) means what `lr_warmup_steps: 0` means; another value is refused
    by `build`, since its updates are not steps."""
    if values.get("lr_warmup_updates", None) == 0 and "lr_warmup_steps" not in values:
        values = {k: v for k, v in values.items() if k != "lr_warmup_updates"}
    return values


def hashed_form(config: RunConfig) -> dict[str, Any]:
    """The config as every content hash sees it (run ids, and a checkpoint's config hash): the fields
    agents/identity.py says enter it (a field added after r1 only when it is not at its default).

    `agent.lr_warmup_steps` is hashed under its old name `lr_warmup_updates` while it is 0 (no
    warmup means the same in either unit), so every run without lr warmup keeps its id and its
    resumable checkpoints; a run with warmup hashes the new name, a new id, as its lrs changed."""
    plain = config.to_dict()
    sections: dict[str, Any] = {"env": config.env, "budget": config.budget, "seeds": config.seeds}
    if isinstance(config.agent, AgentConfig):
        sections["agent"] = config.agent
    else:  # the agent's declared config says which of its values are identity (imported: it ran or will)
        from agents.plugin import resolve

        plain["agent"] = resolve(config.agent_name).hashed_params(config.agent.values())
    for key, value in sections.items():
        kept = identity_names(value, _to_plain)
        plain[key] = {k: v for k, v in plain[key].items() if k in kept}
    kept_top = identity_names(config, _to_plain)
    plain = {k: v for k, v in plain.items() if k in kept_top}
    agent = plain.get("agent", {})
    if isinstance(config.agent, AgentConfig) and agent.get("lr_warmup_steps") == 0:
        plain["agent"] = {("lr_warmup_updates" if k == "lr_warmup_steps" else k): v for k, v in agent.items()}
    return plain


def _to_plain(value: Any) -> Any:
    if isinstance(value, AgentValues):
        return value.values()
    if isinstance(value, LinearSchedule):
        return str(value)
    if dataclasses.is_dataclass(value):
        return {f.name: _to_plain(getattr(value, f.name)) for f in fields(value)}
    if isinstance(value, enum.Enum):
        return value.value
    return value


def _coerce_enums(obj: Any) -> None:
    """Accept the string form of enum fields (YAML gives strings) and reject unknown values."""
    for f in fields(obj):
        current = getattr(obj, f.name)
        enum_type = next((t for t in (Normalization, QReduce, ObsMode) if t.__name__ in str(f.type)), None)
        if enum_type is None or isinstance(current, enum_type):
            continue
        try:
            object.__setattr__(obj, f.name, enum_type(current))
        except ValueError:
            allowed = ", ".join(member.value for member in enum_type)
            raise ConfigError(f"{f.name}: expected one of {allowed}, found {current!r}") from None


def _number(obj: Any, name: str) -> float:
    value = getattr(obj, name)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{name}: expected a number, found {value!r}")
    return value


def _check_positive(obj: Any, *names: str) -> None:
    for name in names:
        if not _number(obj, name) > 0:
            raise ConfigError(f"{name}: expected a positive number, found {getattr(obj, name)!r}")


def _check_nonnegative(obj: Any, *names: str) -> None:
    for name in names:
        if _number(obj, name) < 0:
            raise ConfigError(f"{name}: expected a non-negative number, found {getattr(obj, name)!r}")


def _check_range(obj: Any, name: str, low: float, high: float) -> None:
    value = _number(obj, name)
    if not low <= value <= high:
        raise ConfigError(f"{name}: expected a number in [{low:g}, {high:g}], found {value!r}")


def _check_choice(obj: Any, name: str, allowed: tuple[str, ...]) -> None:
    if getattr(obj, name) not in allowed:
        raise ConfigError(f"{name}: expected one of {', '.join(allowed)}, found {getattr(obj, name)!r}")
