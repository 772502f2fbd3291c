"""Agents: how one is named, declared, checked and run; every agent, DrQ-v2 included, enters here.

An agent is a callable `train(context: AgentContext, emit: Emit) -> RunSummary | None`. A method of
experiments.yaml names it with `agent:` (README "Bring your own agent"):

- a name of the entry point group `varstudy.agents`: `drqv2`, the default (agents/drqv2_agent.py), or
  an installed plugin (e.g. `sb3-sac`);
- `pkg.module:attr`: imported (a module in $VARSTUDY_AGENT_PATH or the working directory is found
  too, so a file beside experiments.yaml needs no packaging).

The agent declares its config schema with `@agent(config=SomeFrozenDataclass)`: a method's fields
are checked against it where they are written (varstudy/spec), exactly as DrQ-v2's fields are, and
the resolved values (defaults filled in) are stored with the run; its content hash takes the agent's
name and those values agents/identity.py says are identity (AgentSpec.hashed_params).

`run` is what the worker calls for every run: it builds the agent's config, hands the agent its seed
streams, budget, env config, the study's RunSettings, its dependencies' checkpoints and an earlier
attempt's resumable checkpoint, and checks every record the agent emits against agents/records.py (a
malformed one fails the attempt, and since an attempt's records are visible only once it is done,
nothing of it is kept). The agent never sees
varstudy: records out, a stop flag back (True from `emit` means stop: the run was cancelled, or the agent
sent `Diverged`). An action with a NaN reaching the project's env (agents/envs.py NonFiniteAction) ends the
run `diverged` as a `Diverged` record does, not `failed`.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import importlib
import importlib.metadata
import os
import sys
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

if TYPE_CHECKING:
    import numpy as np

from agents.config import (
    DRQV2,
    AgentValues,
    ConfigError,
    EnvConfig,
    RunConfig,
    SeedStreams,
    build,
    limit_problem,
)
from agents.identity import identity_names
from agents.records import (
    RECORDS_VERSION,
    CheckpointRecord,
    Diverged,
    Record,
    RecordError,
    RunSummary,
    validate,
)
from agents.settings import RunSettings

BUILTIN = DRQV2  # the agent a method names when it names none (an entry point like any other)
GROUP = "varstudy.agents"
DEFAULTS = RunSettings()  # a context's settings when none are given
PATH_VARIABLE = "VARSTUDY_AGENT_PATH"  # extra folders (os.pathsep) where `module:attr` modules are looked for
Emit = Callable[[Record], "bool | None"]
Stream = Literal["init", "data", "run", "sample"]


class AgentNotFound(ValueError):
    """An agent name that names nothing importable; the message says what was tried."""


@dataclass(frozen=True, slots=True)
class _Declaration:
    """What `@agent` attaches to a train function: only a function carrying one is an agent."""

    config: type | None
    records_version: int


MARK = "__varstudy_agent__"  # the attribute `@agent` sets (a _Declaration; nothing else counts)


def agent(config: type | None = None, *, records_version: int = RECORDS_VERSION) -> Callable[[Any], Any]:
    """Declare a train function's config schema (a frozen dataclass) and the record version it emits.

    A config that is not a frozen dataclass is refused here, at the decorator's line: the agent could
    mutate a plain one, and the values stored with the run would then not be what it trained with."""
    if config is not None and not _frozen_dataclass(config):
        if not isinstance(config, type):
            what = f"a {type(config).__name__}"
        else:
            what = "a dataclass that is not frozen" if dataclasses.is_dataclass(config) else "a plain class"
        name = getattr(config, "__name__", None) or repr(config)[:80]
        raise TypeError(
            f"agent(config={name}): expected a frozen dataclass (@dataclass(frozen=True)), found {what}"
        )

    def mark(train: Any) -> Any:
        setattr(train, MARK, _Declaration(config, records_version))
        return train

    return mark


def _frozen_dataclass(config: Any) -> bool:
    params = getattr(config, "__dataclass_params__", None)
    return isinstance(config, type) and dataclasses.is_dataclass(config) and getattr(params, "frozen", False)


@dataclass(frozen=True, slots=True)
class AgentSpec:
    """A resolved agent: its name as written, its train callable and its declared schema."""

    name: str
    train: Callable[..., Any]
    config: type | None
    records_version: int

    def fields(self) -> list[str]:
        return [f.name for f in dataclasses.fields(self.config)] if self.config else []

    def build(self, values: Mapping[str, Any]) -> Any:
        """The agent's config from plain values; ConfigError ("agent.FIELD: ...") if it refuses them."""
        if self.config is None:
            if values:
                raise ConfigError(f"agent.{next(iter(values))}: agent {self.name} declares no config fields "
                                  "(@agent(config=...))")
            return None
        for name, value in values.items():
            problem = name in self.fields() and limit_problem(self.config, name, value)
            if problem:
                raise ConfigError(f"agent.{name}: expected {problem[0]}, found {problem[1]}")
        try:
            return build(self.config, values, "agent")
        except (TypeError, ValueError) as error:
            if isinstance(error, ConfigError):
                raise
            raise ConfigError(f"agent: {self.config.__name__} refused the values: {error}") from None

    def values(self, values: Mapping[str, Any]) -> AgentValues:
        """What a run of another agent than DrQ-v2 stores: every field's value (defaults filled in)."""
        built = self.build(values)
        params = (
            {}
            if built is None
            else {f.name: _plain(getattr(built, f.name)) for f in dataclasses.fields(built)}
        )
        return AgentValues(tuple(params.items()))

    def config_of(self, run: RunConfig) -> Any:
        """The run's agent config as the agent declared it: the run's own if it is one (DrQ-v2's
        AgentConfig), else built from its stored values."""
        if self.config is not None and isinstance(run.agent, self.config):
            return run.agent
        return self.build(run.agent.values() if isinstance(run.agent, AgentValues) else {})

    def hashed_params(self, values: Mapping[str, Any]) -> dict[str, Any]:
        """What a run hashes of them (agents/identity.py): the fields listed there and every other field
        whose value is not its default, so a field the agent's config gains later changes no id."""
        built = self.build(values)
        if built is None:
            return {}
        return {name: _plain(getattr(built, name)) for name in identity_names(built, _plain)}


@functools.cache
def resolve(name: str) -> AgentSpec:
    """The agent `name` names (AgentNotFound if none): an entry point of GROUP (`drqv2` among them) or
    `module:attr`.

    Only a function marked with `@agent` is an agent (`os:system` is importable and callable, not one);
    a module that fails to import is an AgentNotFound naming its file, line and error, not a traceback."""
    train = _load(name)
    declared = getattr(train, MARK, None) if callable(train) else None
    if not isinstance(declared, _Declaration):
        what = "is not callable" if not callable(train) else "is not marked @agent"
        raise AgentNotFound(f"agent {name} {what}: an agent is a function train(context, emit) declared "
                            "with @agent(config=...) of agents.plugin")
    if declared.records_version != RECORDS_VERSION:
        raise AgentNotFound(f"agent {name}: emits records of version {declared.records_version}; this "
                            f"varstudy reads version {RECORDS_VERSION} (agents/records.py)")
    return AgentSpec(name, train, declared.config, declared.records_version)


def _load(name: str) -> Any:
    if ":" not in name:
        found = [ep for ep in importlib.metadata.entry_points(group=GROUP) if ep.name == name]
        if not found:
            installed = sorted(ep.name for ep in importlib.metadata.entry_points(group=GROUP))
            raise AgentNotFound(
                f"agent {name}: no entry point of that name in group {GROUP} (installed: "
                f"{', '.join(installed)}); a module's agent is written 'module:function'"
            )
        module_name, _, attr = found[0].value.partition(":")
        where = f"entry point {name} of group {GROUP} ({found[0].value})"
    else:
        module_name, _, attr = name.partition(":")
        where = f"agent {name}"
    if not module_name.strip() or not attr.strip():
        raise AgentNotFound(f"{where}: expected 'module:function' with both parts, found {name!r}")
    try:
        module = _import(module_name)
    except ModuleNotFoundError as error:
        if error.name is None or not f"{module_name}.".startswith(f"{error.name}."):  # one it imports
            raise AgentNotFound(f"{where}: importing {module_name} failed{_failure(error)}") from None
        raise AgentNotFound(f"{where}: cannot import {module_name}: {error} (looked in sys.path, "
                            f"${PATH_VARIABLE} and the working directory)") from None
    except (Exception, SystemExit) as error:  # noqa: BLE001 - the agent module's failure: a message
        raise AgentNotFound(f"{where}: importing {module_name} failed{_failure(error)}") from None
    target: Any = module
    for part in attr.split("."):
        if not hasattr(target, part):
            raise AgentNotFound(f"{where}: module {module_name} has no {attr}")
        target = getattr(target, part)
    return target


def _failure(error: BaseException) -> str:
    """Where an import failed (the agent's file and line, not importlib's) and what failed, in one line."""
    at = ""
    if isinstance(error, SyntaxError) and error.filename:
        at, text = f" at {error.filename}:{error.lineno}", str(error.msg)
    else:
        machinery = (__file__, importlib.__file__)
        frames = [f for f in traceback.extract_tb(error.__traceback__)
                  if not f.filename.startswith("<frozen") and f.filename not in machinery]
        at, text = (f" at {frames[0].filename}:{frames[0].lineno}" if frames else ""), str(error)
    text = " ".join(text.split())[:300]
    return f"{at}: {type(error).__name__}" + (f": {text}" if text else "")


def _joined(*folder_lists: str) -> str:
    """os.pathsep-joined folder lists as one, each folder once, in order, empty entries dropped."""
    parts = (p for folders in folder_lists for p in folders.split(os.pathsep) if p)
    return os.pathsep.join(dict.fromkeys(parts))


def agent_folders() -> str:
    """Where `module:function` agents are looked for besides sys.path: $VARSTUDY_AGENT_PATH and the
    working directory, os.pathsep-joined. A scheduler puts its own in each Job, so a worker process (one
    Ray started by someone else, or by another scheduler) looks where the scheduler found the agent."""
    return _joined(os.environ.get(PATH_VARIABLE, ""), os.getcwd())


def add_agent_folders(folders: str) -> None:
    """Append `folders` (os.pathsep-joined) to this process's $VARSTUDY_AGENT_PATH, each once."""
    joined = _joined(os.environ.get(PATH_VARIABLE, ""), folders)
    if joined:
        os.environ[PATH_VARIABLE] = joined


def _import(module_name: str) -> Any:
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as error:
        if error.name != module_name.split(".")[0]:
            raise
    top = module_name.split(".")[0]
    for folder in agent_folders().split(os.pathsep):
        if folder not in sys.path and (
            (Path(folder) / f"{top}.py").exists() or (Path(folder) / top).is_dir()
        ):
            sys.path.append(folder)
    return importlib.import_module(module_name)


# --- what the agent is given ---

@dataclass(frozen=True, slots=True)
class AgentContext:
    """Everything one attempt of an agent's run may use; plain values and small helpers."""

    run_id: str
    config: Any  # the agent's own config: an instance of its declared dataclass (None without one)
    run: RunConfig  # env (task, obs, action repeat), budget (frames, eval_every_frames, eval_episodes), seeds
    settings: RunSettings = RunSettings()  # how the study records its runs (traces, checkpoints, kernels)
    resume: Mapping[str, Any] | None = None  # the payload of its latest resumable CheckpointRecord, if any
    dependencies: tuple[str, ...] = ()  # checkpoint files of the runs it depends on, in order
    torch_threads: int = 1

    @property
    def trace_every_updates(self) -> int:
        return self.settings.trace_every_updates

    @property
    def checkpoint_frames(self) -> tuple[int, ...]:
        """Frames at which to emit a (non-resumable) CheckpointRecord."""
        return self.settings.checkpoint_frames

    @property
    def resumable_every_frames(self) -> int | None:
        """Emit a resumable CheckpointRecord every N frames (None: never)."""
        return self.settings.resumable_every_frames

    def load_dependency(self, index: int = 0) -> dict[str, Any]:
        """The payload of dependency `index`'s checkpoint (a pretrain source's, an evaluated policy's)."""
        from agents import checkpoint

        if not 0 <= index < len(self.dependencies):
            raise ValueError(f"run {self.run_id}: needs the checkpoint of its dependency {index}, and "
                             f"the job lists {len(self.dependencies)} dependency checkpoint(s)")
        return checkpoint.load(self.dependencies[index])

    @property
    def seeds(self) -> SeedStreams:
        """The three streams, derived ones filled in: init_seed (networks), data_seed (the random
        experience before learning), seed (everything else)."""
        return self.run.seeds.resolved()

    @property
    def env_config(self) -> EnvConfig:
        return self.run.env

    def generator(self, stream: Stream) -> np.random.Generator:
        """A NumPy generator for one purpose, derived as agents/seeding.py derives DrQ-v2's."""
        import numpy as np  # here: the CLI and the scheduler import this module without numpy

        from agents.seeding import derive

        s = self.seeds
        value = {"init": s.init_seed, "data": s.data_seed, "run": s.seed, "sample": s.seed}[stream]
        return np.random.Generator(np.random.PCG64(derive(int(value or 0), stream)))

    def seed_of(self, stream: Stream) -> int:
        """A 32-bit integer seed for libraries that take one (torch.manual_seed, SB3's `seed`)."""
        from agents.seeding import derive

        s = self.seeds
        value = {"init": s.init_seed, "data": s.data_seed, "run": s.seed, "sample": s.seed}[stream]
        return derive(int(value or 0), stream) % 2**32

    def make_env(self, which: Literal["train", "eval"]) -> Any:
        """The project's dm-control env (agents/envs.py) seeded as DrQ-v2's train or eval env is."""
        from agents.envs import make_env
        from agents.seeding import env_seeds

        seeds = env_seeds(self.seeds)
        return make_env(self.run.env, seeds.train if which == "train" else seeds.eval)

    def eval_due(self, frame: int, last_eval_frame: int | None) -> bool:
        """DrQ-v2's protocol: an evaluation at frame 0 and every `eval_every_frames` up to the budget."""
        every = self.run.budget.eval_every_frames
        return frame <= self.run.budget.frames and (
            last_eval_frame is None or frame // every > last_eval_frame // every
        )


def run(config: RunConfig, on_record: Emit, *, run_id: str = "", settings: RunSettings = DEFAULTS,
        resume: Mapping[str, Any] | None = None, dependencies: Sequence[str] = (),
        torch_threads: int = 1) -> RunSummary:
    """Run one attempt of the run's agent; every record it emits is checked before it goes on."""
    from agents.envs import NonFiniteAction  # here: resolving or checking an agent needs no environment

    spec = resolve(config.agent_name)
    context = AgentContext(run_id, spec.config_of(config), config, settings, resume, tuple(dependencies),
                           torch_threads)
    checker = _Checker(on_record)
    start = time.perf_counter()
    try:
        returned = spec.train(context, checker.emit)
    except NonFiniteAction as error:  # its action reached the project's env (context.make_env): diverged
        returned = None
        if checker.error is None and not checker.diverged:
            repeat = config.env.action_repeat
            checker.emit(Diverged(checker.frame, checker.frame // repeat, "action", error.value))
    if checker.error is not None:  # raised inside the agent, which may have swallowed it
        raise checker.error
    wall = time.perf_counter() - start
    summary = validate(returned) if returned is not None else checker.summary
    if summary is not None and not isinstance(summary, RunSummary):
        raise RecordError(
            f"agent {spec.name}: train() returned a {type(summary).__name__}; expected a RunSummary or None"
        )
    if summary is not None and checker.diverged and summary.outcome != "diverged":
        summary = dataclasses.replace(summary, outcome="diverged")  # it sent Diverged: that is how it ended
    if summary is None:
        outcome = "diverged" if checker.diverged else "stopped" if checker.stopped else "done"
        first = int(resume["frame"]) if resume and "frame" in resume else 0
        frame = max(checker.frame, first)  # a resumed attempt starts at its checkpoint's frame
        summary = RunSummary(frame, outcome, wall, (frame - first) / max(wall, 1e-9))
    on_record(summary)
    return summary


class _Checker:
    """The agent's `emit`: check, pass on, remember how far it got and whether it must stop."""

    def __init__(self, on_record: Emit) -> None:
        self.on_record = on_record
        self.error: RecordError | None = None
        self.summary: RunSummary | None = None
        self.frame = 0
        self.stopped = self.diverged = False

    def emit(self, record: Any) -> bool:
        if self.error is not None:  # nothing after a refused record goes on (the agent swallowed the error)
            raise self.error
        try:
            checked = validate(record)
        except RecordError as error:
            self.error = self.error or error
            raise
        if isinstance(checked, RunSummary):
            self.summary = checked
            return self.stopped
        if self.diverged:  # the run ended at its Diverged record: what the agent sends after it is dropped
            return True
        if isinstance(checked, Diverged):
            self.diverged = True
        if not isinstance(checked, CheckpointRecord):
            self.frame = max(self.frame, checked.frame)
        self.stopped = self.on_record(checked) is True or self.stopped
        return self.stopped or self.diverged  # a run that diverged stops there


def _plain(value: Any) -> Any:
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value
