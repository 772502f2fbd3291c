"""Studies -> content-addressed run specs.

Each run's config is built in layers, later ones winning: the config dataclasses' defaults (the
paper's appendix values), the file's `defaults`, the method's overrides (after `extends`), the
study's (or block's) overrides, the sweep point, then the command line. The resolved config is what
RunSpec hashes, so the same run reached from two studies (the paper's shared baseline runs) has one
id. Dependencies (pretrain's encoder source, the random-action study's evaluated policies) are
resolved to the source runs' ids, and those runs are part of the plan, so a plan is self-contained.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from agents import plugin
from agents.config import AgentValues, Budget, ConfigError, RunConfig, SeedStreams, build
from agents.settings import RunSettings
from varstudy.runspec import Dependency, RunSpec
from varstudy.spec import agent_fields
from varstudy.spec import fields as fieldtypes
from varstudy.spec.choose import RULES, SourceError, SourcePending, candidates_from, choose
from varstudy.spec.errors import Loc, SpecError, closest
from varstudy.spec.limits import DEFAULT_MAX_RUNS
from varstudy.spec.model import Block, Layer, Method, Overlay, Setting, Source, Spec, Study
from varstudy.spec.overrides import Overrides, known_keys, unknown_key

RUN_DEFAULTS: dict[str, Any] = RunSettings().to_dict()  # `run:` keys a file may leave out


@dataclass(frozen=True, slots=True)
class StudyPlan:
    """What `submit` hands the store: the runs of one study and how the worker should run them.

    `settings.checkpoint_frames` are the frames at which every run of the plan saves a
    (non-resumable) checkpoint, including those its dependants need; `spec_text` is the file as
    written and `overrides` the command-line words that changed it.
    """

    study: str
    runs: tuple[RunSpec, ...]
    spec_text: str
    settings: RunSettings  # how the workers record the runs; kept with the study in the store
    overrides: tuple[str, ...] = ()
    deferred: tuple[tuple[str, str, str], ...] = ()  # (method, task, why) of runs not queued yet
    choices: tuple[str, ...] = ()  # how each rule-chosen encoder source was chosen
    # {method: label} of every method the plan queues or defers (its `label:`, else its name); stored
    # with the study, so a report shows the labels it was submitted under
    labels: Mapping[str, str] = dataclasses.field(default_factory=dict)

    @property
    def run_ids(self) -> tuple[str, ...]:
        return tuple(run.run_id for run in self.runs)

    def deferred_lines(self) -> list[str]:
        """One line per reason: how many runs (of which methods) wait, and why."""
        by_reason: dict[str, list[str]] = {}
        for method, _, why in self.deferred:
            by_reason.setdefault(why, []).append(method)
        return [f"{len(methods)} run(s) ({', '.join(dict.fromkeys(methods))}) not queued yet: {why}"
                for why, methods in by_reason.items()]


class SourceResults(Protocol):
    """What a pretrain rule reads from the database (the CLI passes one backed by the store)."""

    def results(self, run_ids: Sequence[str]) -> Mapping[str, tuple[str, float | None]]:
        """{run_id: (status, final return or None)} of the ids the database holds."""
        ...

    def has_checkpoint(self, run_id: str, checkpoint: str) -> bool: ...


@dataclass(frozen=True, slots=True)
class _Point:
    """One sweep point: its settings by section, its variant label and that label's parts.

    A train run's variant names only the swept values that differ from what the run would have
    without the sweep: lr study's lr=1e-4 runs are main's runs (the default lr), and one run has
    one label in the database, so they are labelled like main's (variant "").
    """

    overlay: Overlay
    random_action_prob: Setting | None
    variant: str
    parts: tuple[tuple[str, str], ...] = ()  # (swept path, "label=value")


def expand(spec: Spec, study: str, overrides: Overrides | None = None,
           sources: SourceResults | None = None, *, max_runs: int = DEFAULT_MAX_RUNS) -> StudyPlan:
    """The plan of `study` with `overrides` applied; SpecError names the file position at fault.

    `sources` lets a `pretrained_encoder: {choose: RULE}` choose its source among finished runs
    (varstudy.spec.choose); without it, or before those runs are finished, the pretrain runs are left
    out of the plan and listed in `deferred`. SourceError: the rule cannot choose at all. A study
    that would expand to more than `max_runs` runs is refused before its runs are built.
    """
    return _Expander(spec, overrides or Overrides(), sources=sources, max_runs=max_runs).plan(study)


def validate_all(
    spec: Spec, *, hashed: bool = False, max_runs: int = DEFAULT_MAX_RUNS
) -> dict[str, StudyPlan]:
    """Expand every study without overrides: catches what only shows once values are combined.

    Validation needs every config built but not every content hash (the costly part of a run's
    expansion): unless `hashed`, runs are `_Draft`s, identified by Python's hash of their frozen config.
    """
    expander = _Expander(spec, Overrides(), RunSpec if hashed else _Draft, max_runs=max_runs)
    plans = {name: expander.plan(name) for name in spec.studies}
    check_shared_labels(spec, plans)
    return plans


def check_shared_labels(spec: Spec, plans: Mapping[str, StudyPlan]) -> None:
    """A run reached from two studies must carry one method and variant: the database keeps one per run."""
    first: dict[str, tuple[str, str, str]] = {}
    for name, plan in plans.items():
        for run in plan.runs:
            seen = first.setdefault(run.run_id, (name, run.method, run.variant))
            if seen[1:] != (run.method, run.variant):
                study = spec.studies[name]
                raise SpecError(
                    f"study '{name}' labels a run '{_label(run.method, run.variant)}' that study '{seen[0]}' "
                    f"labels '{_label(*seen[1:])}' (the same config, task and seeds); the database keeps one "
                    "label per run, so use one method name for both",
                    loc=study.loc,
                    key_path=f"studies.{name}",
                    expected=_label(*seen[1:]),
                    found=_label(run.method, run.variant),
                )


def _label(method: str, variant: str) -> str:
    return f"{method} {variant}".strip()


@dataclass(frozen=True, slots=True)
class _Draft:
    """A RunSpec stand-in for validation: the same fields, a cheap id (equal configs, equal ids)."""

    config: RunConfig
    method: str
    variant: str = ""
    depends_on: tuple[Dependency, ...] = ()
    run_id: str = dataclasses.field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "config", dataclasses.replace(self.config, seeds=self.config.seeds.resolved())
        )
        object.__setattr__(self, "run_id", f"draft-{hash((self.config, self.depends_on)):x}")

    @property
    def task(self) -> str:
        return self.config.env.task


class _Expander:
    def __init__(self, spec: Spec, overrides: Overrides, make_run: Any = RunSpec,
                 sources: SourceResults | None = None, *, max_runs: int = DEFAULT_MAX_RUNS) -> None:
        self.spec = spec
        self.sources = sources
        self.deferred: dict[str, list[tuple[str, str, str]]] = {}
        self.choices: dict[tuple[str, str, str], tuple[Dependency, str] | SourcePending] = {}
        self.overrides = overrides
        self.make_run = make_run
        self.max_runs = max_runs
        self.planned = 0  # runs the blocks of the study being planned will build
        self.cli, self.cli_run = overrides.parsed()
        self.done: dict[str, tuple[list[RunSpec], list[RunSpec], set[int]]] = {}
        self.stack: list[str] = []

    def plan(self, name: str) -> StudyPlan:
        study = self.study(name, None)
        self.check_cli_agent(name)
        self.planned = 0
        own, extra, frames = self.runs(name)
        unique: dict[str, RunSpec] = {}
        for run in [*own, *extra]:
            first = unique.setdefault(run.run_id, run)
            if (first.method, first.variant) != (run.method, run.variant):
                raise SpecError(
                    f"study '{name}' reaches one run as '{_label(first.method, first.variant)}' and as "
                    f"'{_label(run.method, run.variant)}' (the same config, task and seeds); the database "
                    "keeps one label per run, so use one method name",
                    loc=study.loc,
                    key_path=f"studies.{name}",
                    expected=_label(first.method, first.variant),
                    found=_label(run.method, run.variant),
                )
        runs = tuple(unique.values())
        deferred = tuple(self.deferred.get(name, ()))
        runs, deferred = self.narrowed(name, runs, deferred)
        if len(runs) > self.max_runs:
            raise SpecError(
                f"study '{name}' expands to {len(runs):,} runs, more than the cap of {self.max_runs:,}; "
                "pass --max-runs N to allow more",
                loc=study.loc,
                key_path=f"studies.{name}",
                expected=f"at most {self.max_runs:,} runs",
                found=f"{len(runs):,}",
            )
        if not runs and not deferred:
            raise SpecError(f"study '{name}' expands to no runs", loc=study.loc, key_path=f"studies.{name}",
                            expected="at least one run", found="none")
        settings = {**RUN_DEFAULTS, **_values(self.spec.run), **_values(study.run), **_values(self.cli_run)}
        longest = max((r.config.budget.frames for r in runs), default=0)
        wanted = set(settings["checkpoint_frames"]) | frames | self.frames_for_dependants(name, own)
        chosen = tuple(c[1] for key, c in self.choices.items() if key[0] == name and isinstance(c, tuple))
        run_settings = RunSettings(settings["trace_every_updates"], tuple(f for f in wanted if f < longest),
                                   settings["resumable_every_frames"], settings["stall_seconds"],
                                   settings["stop_grace_seconds"], settings["kernels"])
        methods = dict.fromkeys([*(r.method for r in runs), *(d[0] for d in deferred)])
        labels = {m: self.spec.methods[m].label if m in self.spec.methods else m for m in methods}
        return StudyPlan(
            name, runs, self.spec.text, run_settings, self.overrides.arguments(), deferred, chosen, labels
        )

    def check_cli_agent(self, name: str) -> None:
        """Each `--set agent.X` must reach one of the study's agents (its own or its sources' studies')."""
        agents = self.study_agents(name, set())
        for field, setting in self.cli.agent.items():
            if not agent_fields.having(field, agents):
                hint = "" if agents == (plugin.BUILTIN,) else (
                    f": none of the agents of study '{name}' has it ({agent_fields.described(agents)})")
                allowed = known_keys(agent_fields.all_fields(agents))
                raise unknown_key(setting.key_path, setting.loc, allowed, hint)

    def study_agents(self, name: str, seen: set[str]) -> tuple[str, ...]:
        """The agents of a study's methods and of the studies it takes runs from, DrQ-v2 first."""
        if name in seen or name not in self.spec.studies:
            return ()
        seen.add(name)
        study = self.spec.studies[name]
        found = [self.spec.methods[m.name].agent_name for block in study.blocks for m in block.methods]
        for source in (study.source, study.pretrained_encoder):
            if source is not None:
                found += self.study_agents(source.study, seen)
        return agent_fields.ordered(found)

    def narrowed(self, name: str, runs: tuple[RunSpec, ...], deferred: tuple[tuple[str, str, str], ...]
                 ) -> tuple[tuple[RunSpec, ...], tuple[tuple[str, str, str], ...]]:
        """The runs of `--task` / `--method` and every run they depend on (a plan stays self-contained);
        SpecError for a name the study does not have."""
        wanted = {"task": self.overrides.tasks, "method": self.overrides.methods}
        if not any(wanted.values()):
            return runs, deferred
        have = {"task": {r.task for r in runs} | {d[1] for d in deferred},
                "method": {r.method for r in runs} | {d[0] for d in deferred}}
        for key, names in wanted.items():
            for word in names:
                if word not in have[key]:
                    raise SpecError(
                        f"study '{name}' has no {key} '{word}' (it has {', '.join(sorted(have[key]))})",
                        loc=Loc(f"--{key} {word}", 0, 0), key_path=f"--{key}",
                        expected=f"one of {', '.join(sorted(have[key]))}", found=word,
                        suggestion=closest(word, have[key]),
                    )

        def selected(method: str, task: str) -> bool:
            return all(not names or value in names
                       for value, names in ((task, wanted["task"]), (method, wanted["method"])))

        by_id = {run.run_id: run for run in runs}
        keep: dict[str, RunSpec] = {}
        stack = [run for run in runs if selected(run.method, run.task)]
        while stack:
            run = stack.pop()
            if run.run_id not in keep:
                keep[run.run_id] = run
                stack += [by_id[d.run_id] for d in run.depends_on if d.run_id in by_id]
        return (tuple(run for run in runs if run.run_id in keep),
                tuple(d for d in deferred if selected(d[0], d[1])))

    def frames_for_dependants(self, name: str, own: Sequence[RunSpec]) -> set[int]:
        """Checkpoint frames that studies taking their pretrained encoder from this one need of its runs
        (so a source study trained first, at any budget, saves them)."""
        frames: set[int] = set()
        for other in self.spec.studies.values():
            source = other.pretrained_encoder
            if source is None or source.study != name:
                continue
            for run in own:
                if run.method == source.method and run.config.kind == "train":
                    try:
                        checkpoint = self.checkpoint(source, run)
                    except SpecError:  # the dependant's own expansion reports it, at its place
                        continue
                    if checkpoint.startswith("frame="):
                        frames.add(int(checkpoint.removeprefix("frame=")))
        return frames

    def study(self, name: str, used_at: Source | None) -> Study:
        if name not in self.spec.studies:
            where = (used_at.study_loc or used_at.loc) if used_at else Loc("--study", 0, 0)
            raise SpecError(f"unknown study '{name}'" + (f" in {used_at.key_path}" if used_at else ""),
                            loc=where, key_path=used_at.key_path if used_at else "--study",
                            expected="a study name", found=name, suggestion=closest(name, self.spec.studies))
        return self.spec.studies[name]

    def runs(self, name: str) -> tuple[list[RunSpec], list[RunSpec], set[int]]:
        """(the study's own runs, the source runs they depend on, checkpoint frames they need)."""
        if name in self.done:
            return self.done[name]
        study = self.spec.studies[name]
        if name in self.stack:
            cycle = " -> ".join([*self.stack[self.stack.index(name):], name])
            raise SpecError(f"studies depend on each other in a cycle: {cycle}", loc=study.loc,
                            key_path=f"studies.{name}", expected="no cycle", found=cycle)
        self.stack.append(name)
        try:
            own: list[RunSpec] = []
            extra: list[RunSpec] = []
            frames: set[int] = set()
            for block in study.blocks:
                if study.kind == "evaluate":
                    self.evaluate_block(study, block, own, extra)
                else:
                    self.train_block(study, block, own, extra, frames)
        finally:
            self.stack.pop()
        self.done[name] = (own, extra, frames)
        return self.done[name]

    # --- train studies -------------------------------------------------------------------------
    def train_block(self, study: Study, block: Block, own: list[RunSpec], extra: list[RunSpec],
                    frames: set[int]) -> None:
        self.reserve(study, block, len(block.methods) * len(block.tasks))
        block.seeds.check_limit(self.overrides.seeds)
        streams = block.seeds.resolve(self.overrides.seeds)
        unswept = _Point(Overlay(), None, "")
        for named, point in itertools.product(block.methods, self.points(block)):
            method = self.spec.methods[named.name]
            agent_layers = self.agent_layers(method, block, point)
            agent = self.agent(method, agent_layers, study, named.loc)
            budget = self.budget(study, block, point, named.loc)
            blame = {**_prefixed("agent", agent_layers), **self.budget_layers(block, point)}
            for task in block.tasks:
                env = self.env(task, block, point, study)
                variant = self.variant(point, {"agent": agent, "env": env, "budget": budget},
                                       functools.partial(self.sections, study, block, method, unswept, task))
                for seeds in streams:
                    config = self.run_config(method.agent_name, agent, env, budget, seeds, study, blame)
                    deps = self.pretrain_dependency(study, named, config, extra, frames)
                    if isinstance(deps, SourcePending):
                        self.deferred.setdefault(study.name, []).append((method.name, task, str(deps)))
                        continue
                    own.append(self.make_run(config, method.name, variant, deps))

    def sections(
        self, study: Study, block: Block, method: Method, point: _Point, task: str
    ) -> dict[str, Any]:
        """The agent, env and budget a method's run of `task` has at sweep point `point`."""
        layers = self.agent_layers(method, block, point)
        return {
            "agent": self.agent(method, layers, study, block.loc),
            "env": self.env(task, block, point, study),
            "budget": self.budget(study, block, point, block.loc),
        }

    def agent_layers(self, method: Method, block: Block, point: _Point) -> list[Layer]:
        """The agent's layers, later ones winning; `defaults.agent` is DrQ-v2's and not another agent's."""
        first = [self.spec.defaults.agent] if method.agent_name == plugin.BUILTIN else []
        return [*first, method.agent, block.overlay.agent, point.overlay.agent, self.cli.agent]

    def agent(self, method: Method, layers: Sequence[Layer], study: Study, at: Loc) -> Any:
        """DrQ-v2's AgentConfig, or another agent's AgentValues built from the schema it declares; a study,
        sweep or --set value reaches the method when its agent's config has the field."""
        merged = self.own_fields(method.agent_name, layers, study)
        if method.agent_name == plugin.BUILTIN:
            return self.section("agent", [merged], study, at)
        try:
            return plugin.resolve(method.agent_name).values({k: s.value for k, s in merged.items()})
        except ConfigError as error:
            raise _attributed(error, {f"agent.{k}": s for k, s in merged.items()}, study, at) from None

    @staticmethod
    def own_fields(agent_name: str, layers: Sequence[Layer], study: Study) -> dict[str, Setting]:
        """The layers' values of the fields the agent's config has (later layers winning), each read with
        that field's type (a --set value comes as written; a file's was checked where it was written)."""
        schema, known = agent_fields.schema(agent_name), set(agent_fields.fields_of(agent_name))
        merged: dict[str, Setting] = {}
        for layer in layers:
            for name, setting in layer.items():
                if name not in known or schema is None:
                    continue
                try:
                    value = fieldtypes.coerce_field(schema, name, setting.value)
                except fieldtypes.FieldProblem as problem:
                    raise SpecError(
                        f"{setting.key_path}: {problem} (in study '{study.name}')",
                        loc=setting.loc,
                        key_path=setting.key_path,
                        expected=problem.expected,
                        found=problem.found,
                        suggestion=problem.suggestion,
                    ) from None
                merged[name] = Setting(value, setting.loc, setting.key_path)
        return merged

    @staticmethod
    def variant(point: _Point, effective: Mapping[str, Any], unswept: Any) -> str:
        if not point.parts:
            return point.variant
        base = unswept()
        differing = []
        for path, text in point.parts:
            section, _, name = path.partition(".")
            if _field(effective[section], name) != _field(base[section], name):
                differing.append(text)
        return ",".join(differing)

    def pretrain_dependency(self, study: Study, named: Any, config: RunConfig, extra: list[RunSpec],
                            frames: set[int]) -> tuple[Dependency, ...] | SourcePending:
        if not config.pretrained_encoder:
            return ()
        source = study.pretrained_encoder
        if source is None:
            raise SpecError(
                f"method '{named.name}' starts from a pretrained encoder, but study '{study.name}' "
                "has no `pretrained_encoder: {study, method, seed, checkpoint}`",
                loc=named.loc,
                key_path=named.key_path,
                expected="pretrained_encoder",
                found="nothing",
            )
        task = config.env.task
        if source.choose is not None:
            return self.chosen_dependency(study, source, task)
        seed = source.seed_for(task)
        if seed is None:
            raise SpecError(
                f"{source.key_path}.seed names no source seed for task '{task}'",
                loc=source.loc,
                key_path=f"{source.key_path}.seed",
                expected=f"a seed for {task}",
                found="nothing",
            )
        run = self.source_run(source, task, seed)
        checkpoint = self.checkpoint(source, run)
        if checkpoint.startswith("frame="):
            frames.add(int(checkpoint.removeprefix("frame=")))
        extra.append(run)
        return (Dependency(run.run_id, checkpoint),)

    def chosen_dependency(
        self, study: Study, source: Source, task: str
    ) -> tuple[Dependency, ...] | SourcePending:
        """The dependency on the run `source.choose` picks among the source study's runs of `task`
        (chosen once per study and task), or SourcePending while it cannot pick yet."""
        key = (study.name, source.method, task)
        if key not in self.choices:
            try:
                self.choices[key] = self.choose(source, task)
            except SourcePending as pending:
                self.choices[key] = pending
        chosen = self.choices[key]
        return chosen if isinstance(chosen, SourcePending) else (chosen[0],)

    def choose(self, source: Source, task: str) -> tuple[Dependency, str]:
        self.study(source.study, source)
        own, _, _ = self.runs(source.study)
        matches = [
            r for r in own if r.method == source.method and r.task == task and r.config.kind == "train"
        ]
        if not matches or len({r.variant for r in matches}) > 1:
            problem = "has no" if not matches else "has several variants of its"
            raise SpecError(
                f"{source.key_path}: study '{source.study}' {problem} '{source.method}' runs of task "
                f"'{task}'",
                loc=source.loc,
                key_path=source.key_path,
                expected="the runs to choose from",
                found=str(len(matches)),
            )
        what = f"study '{source.study}''s {len(matches)} '{source.method}' runs of {task}"
        if self.sources is None:
            raise SourcePending(
                f"{source.key_path} chooses among {what} ({source.choose}): no database to read them from"
            )
        seeds = {r.run_id: r.config.seeds.seed for r in matches}
        try:
            choice = choose(
                str(source.choose), candidates_from(self.sources.results(list(seeds)), seeds), what
            )
        except SourcePending as pending:
            raise SourcePending(
                f"{source.key_path} chooses among {what} once they are done: {pending}; "
                f"submit study '{source.study}' (with the same --set/--seeds/--obs) and submit "
                "this study again after it"
            ) from None
        run = next(r for r in matches if r.run_id == choice.run_id)
        checkpoint = self.checkpoint(source, run)
        if not self.sources.has_checkpoint(run.run_id, checkpoint):
            raise SourceError(
                f"{source.key_path}: the chosen run {run.run_id} ({source.study} {source.method} "
                f"seed {choice.seed}, {task}) has no checkpoint {checkpoint} (it was trained by a "
                "study that did not save it)"
            )
        line = (
            f"{task}: {run.run_id} ({source.study} {source.method} seed {choice.seed}, final return "
            f"{choice.final_return:.1f}, mean {choice.mean:.1f} over the task's done runs; "
            f"{RULES[choice.rule]}), {checkpoint}"
        )
        return Dependency(run.run_id, checkpoint), line

    def source_run(self, source: Source, task: str, seed: int) -> RunSpec:
        self.study(source.study, source)
        own, _, _ = self.runs(source.study)
        matches = [
            r
            for r in own
            if r.method == source.method
            and r.task == task
            and r.config.seeds.seed == seed
            and r.config.kind == "train"
        ]
        if len(matches) != 1:
            problem = "has no" if not matches else f"has {len(matches)} (one per variant): ambiguous"
            raise SpecError(
                f"{source.key_path}: study '{source.study}' {problem} '{source.method}' run of task "
                f"'{task}' with seed {seed}",
                loc=source.loc,
                key_path=source.key_path,
                expected="exactly one source run",
                found=str(len(matches)),
            )
        return matches[0]

    def checkpoint(self, source: Source, run: RunSpec) -> str:
        if source.checkpoint == "final":
            return "final"
        frames, repeat = run.config.budget.frames, run.config.env.action_repeat
        if source.checkpoint.startswith("fraction="):
            frame = int(float(source.checkpoint.removeprefix("fraction=")) * frames) // repeat * repeat
        else:
            frame = int(source.checkpoint.removeprefix("frame="))
        if frame >= frames:
            raise SpecError(
                f"{source.key_path}.checkpoint: frame {frame} is not before the end of the source run "
                f"({frames} frames); use 'final' or a fraction",
                loc=source.loc,
                key_path=f"{source.key_path}.checkpoint",
                expected=f"a frame below {frames}",
                found=str(frame),
            )
        return "final" if frame <= 0 else f"frame={frame}"

    # --- evaluate studies ----------------------------------------------------------------------
    def evaluate_block(self, study: Study, block: Block, own: list[RunSpec], extra: list[RunSpec]) -> None:
        source = study.source
        assert source is not None
        self.reserve(study, block, len(block.tasks))
        block.seeds.check_limit(self.overrides.seeds)
        streams = block.seeds.resolve(self.overrides.seeds)
        for task, seeds in itertools.product(block.tasks, streams):
            run = self.source_run(source, task, seeds.seed)
            extra.append(run)
            dependency = (Dependency(run.run_id, self.checkpoint(source, run)),)
            for point in self.points(block):
                layers = [_as_layer(run.config.budget, source), block.overlay.budget, point.overlay.budget]
                budget = self.section("budget", layers, study, block.loc)
                prob = point.random_action_prob
                config = dataclasses.replace(run.config, kind="evaluate", budget=budget,
                                             random_action_prob=prob.value if prob else 0.0)
                own.append(self.make_run(config, run.method, point.variant, dependency))

    def reserve(self, study: Study, block: Block, combinations: int) -> None:
        """Count a block's runs (combinations x seeds x sweep points) before building any.

        Over the cap, refuse.
        """
        seeds = block.seeds.size(self.overrides.seeds)
        points = math.prod(len(sweep.values) for sweep in block.sweeps)
        size = combinations * seeds * points
        self.planned += size
        if self.planned > self.max_runs:
            raise SpecError(
                f"study '{study.name}' expands to more than {self.max_runs:,} runs (this block: "
                f"{combinations} method/task combinations x {seeds:,} seeds x {points} sweep points = "
                f"{size:,}); pass --max-runs N to allow more",
                loc=block.seeds.loc,
                key_path=block.seeds.key_path,
                expected=f"at most {self.max_runs:,} runs",
                found=f"{self.planned:,}",
            )

    # --- building configs ----------------------------------------------------------------------
    def points(self, block: Block) -> Iterator[_Point]:
        grids = [[(sweep, value) for value in sweep.values] for sweep in block.sweeps]
        for combo in itertools.product(*grids):
            sections: dict[str, dict[str, Setting]] = {"agent": {}, "env": {}, "budget": {}}
            prob = None
            for sweep, value in combo:
                setting = Setting(value, sweep.loc, sweep.key_path)
                if sweep.path == "random_action_prob":
                    prob = setting
                else:
                    section, _, name = sweep.path.partition(".")
                    sections[section][name] = setting
            parts = tuple((sweep.path, f"{sweep.label}={_format(value)}") for sweep, value in combo)
            yield _Point(Overlay(**sections), prob, ",".join(text for _, text in parts), parts)

    def budget_layers(self, block: Block, point: _Point) -> Layer:
        return {
            f"budget.{k}": v
            for layer in (
                self.spec.defaults.budget,
                block.overlay.budget,
                point.overlay.budget,
                self.cli.budget,
            )
            for k, v in layer.items()
        }

    def budget(self, study: Study, block: Block, point: _Point, at: Loc) -> Budget:
        layers = [self.spec.defaults.budget, block.overlay.budget, point.overlay.budget, self.cli.budget]
        return self.section("budget", layers, study, at)

    def env(self, task: str, block: Block, point: _Point, study: Study) -> Any:
        task_layer = {"task": Setting(task, block.loc, "tasks")}
        layers = [self.spec.defaults.env, block.overlay.env, point.overlay.env, self.cli.env, task_layer]
        return self.section("env", layers, study, block.loc)

    def section(self, name: str, layers: Sequence[Layer], study: Study, at: Loc) -> Any:
        merged: dict[str, Setting] = {}
        for layer in layers:
            merged.update(layer)
        try:
            return build(fieldtypes.SECTIONS[name], {k: s.value for k, s in merged.items()}, name)
        except ConfigError as error:
            raise _attributed(error, {f"{name}.{k}": s for k, s in merged.items()}, study, at) from None

    def run_config(self, agent_name: str, agent: Any, env: Any, budget: Budget, seeds: SeedStreams,
                   study: Study, blame: Mapping[str, Setting]) -> RunConfig:
        try:
            return RunConfig(agent_name=agent_name, agent=agent, env=env, budget=budget, seeds=seeds)
        except ConfigError as error:
            raise _attributed(error, blame, study, study.loc) from None


def _attributed(error: ConfigError, settings: Mapping[str, Setting], study: Study, at: Loc) -> SpecError:
    """A ConfigError ("agent.lr: expected ...") located at the setting that gave the field its value."""
    text = str(error)
    match = re.match(r"([a-z_.]+): (.*)", text, re.S)
    field, detail = (match.group(1), match.group(2)) if match else ("", text)
    setting = settings.get(field)
    key_path = setting.key_path if setting else field
    loc = setting.loc if setting else at
    return SpecError(f"{key_path}: {detail} (in study '{study.name}')", loc=loc, key_path=key_path,
                     expected=detail, found=repr(setting.value) if setting else "")


def _field(section: Any, name: str) -> Any:
    """A field's value; None where the run's agent has no such field (a sweep of another agent's)."""
    return section.values().get(name) if isinstance(section, AgentValues) else getattr(section, name, None)


def _prefixed(section: str, layers: Sequence[Layer]) -> dict[str, Setting]:
    merged: dict[str, Setting] = {}
    for layer in layers:
        merged.update({f"{section}.{k}": v for k, v in layer.items()})
    return merged


def _as_layer(budget: Budget, source: Source) -> Layer:
    return {
        f.name: Setting(getattr(budget, f.name), source.loc, source.key_path)
        for f in dataclasses.fields(budget)
    }


def _values(layer: Layer) -> dict[str, Any]:
    return {k: s.value for k, s in layer.items()}


def _format(value: Any) -> str:
    if isinstance(value, float):
        return str(int(value)) if value.is_integer() else repr(value)
    return str(value)


__all__ = ["Method", "StudyPlan", "expand", "validate_all"]
