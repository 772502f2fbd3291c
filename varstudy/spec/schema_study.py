"""The `studies` part of the format: blocks of methods x tasks x seeds, sweeps, seed streams, sources.

A study is one block written at its top level, or several under `blocks:` (each block inherits the
study-level keys it does not set). Kind "evaluate" studies have no methods: they evaluate the
runs of a `source` study (random-action); train studies may name a `pretrained_encoder` source for
methods with `encoder_init: pretrained` (pretrain).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Any

from agents.config import renamed_message
from agents.plugin import BUILTIN
from varstudy.spec import agent_fields
from varstudy.spec import fields as fieldtypes
from varstudy.spec.choose import RULES
from varstudy.spec.errors import closest, describe_value
from varstudy.spec.model import Block, Layer, Method, Named, Overlay, SeedSpec, Setting, Source, Study, Sweep
from varstudy.spec.schema_base import BaseParser
from varstudy.spec.yaml_loader import Path, dotted

BLOCK_KEYS = ("methods", "tasks", "seeds", "seed_streams", "agent", "env", "budget", "sweep")
STUDY_KEYS = ("doc", "kind", "run", "pretrained_encoder", "source", "blocks", *BLOCK_KEYS)
SOURCE_KEYS = ("study", "method", "seed", "choose", "checkpoint")
STREAM_KEYS = ("init_seed", "data_seed", "seeds")
RANGE_KEYS = ("start", "count")
CHECKPOINT = re.compile(r"final|frame=[1-9][0-9]*|fraction=(0?\.[0-9]*[1-9][0-9]*|1(\.0*)?)")
Entries = dict[str, tuple[Any, Path]]  # block key -> (value, where it was written)


class StudyParser(BaseParser):
    """The study-level parts of the format."""

    def study(self, name: str, body: Any, methods: Mapping[str, Method],
              groups: Mapping[str, tuple[str, ...]]) -> Study:
        path = ("studies", name)
        body = self.mapping(body, path, STUDY_KEYS)
        kind = body.get("kind", "train")
        if kind not in ("train", "evaluate"):
            raise self.fail((*path, "kind"), f"{dotted((*path, 'kind'))}: expected train or evaluate, "
                            f"found {describe_value(kind)}", expected="train or evaluate",
                            found=describe_value(kind), suggestion=closest(str(kind), ["train", "evaluate"]),
                            at_value=True)
        source = self.study_source(body, path, kind, methods)
        pretrained = None
        if "pretrained_encoder" in body:
            pretrained = self.source(body["pretrained_encoder"], (*path, "pretrained_encoder"), methods, True)
        shared: Entries = {k: (body[k], (*path, k)) for k in BLOCK_KEYS if k in body}
        if "blocks" in body:
            raw = self.typed(body["blocks"], (*path, "blocks"), list, "a list of blocks")
            if not raw:
                raise self.fail((*path, "blocks"), "blocks: expected at least one block", expected="a block",
                                found="an empty list", at_value=True)
            blocks = tuple(self.block({**shared, **self.block_entries(b, (*path, "blocks", i))},
                                      (*path, "blocks", i), name, kind, methods, groups)
                           for i, b in enumerate(raw))
        else:
            blocks = (self.block(shared, path, name, kind, methods, groups),)
        run = self.run_settings(body.get("run"), (*path, "run"))
        doc = self.typed(body.get("doc", ""), (*path, "doc"), str, "a string")
        return Study(name, kind, blocks, run, self.doc.loc(path), doc, pretrained, source)

    def study_source(self, body: Mapping[str, Any], path: Path, kind: str,
                     methods: Mapping[str, Method]) -> Source | None:
        if kind == "evaluate" and "source" not in body:
            raise self.fail(path, f"study '{path[-1]}' has kind evaluate but no `source` (the runs whose "
                            "policies it evaluates)", expected="source: {study, method, checkpoint}",
                            found="no source")
        if kind == "train" and "source" in body:
            raise self.fail((*path, "source"), "`source` is for kind: evaluate studies; a train study takes "
                            "a pretrained encoder from `pretrained_encoder`", expected="kind: evaluate",
                            found="kind: train")
        return self.source(body["source"], (*path, "source"), methods, False) if "source" in body else None

    def block_entries(self, body: Any, path: Path) -> Entries:
        body = self.mapping(body, path, BLOCK_KEYS)
        return {k: (v, (*path, k)) for k, v in body.items()}

    def block(self, entries: Entries, path: Path, study: str, kind: str, methods: Mapping[str, Method],
              groups: Mapping[str, tuple[str, ...]]) -> Block:
        if kind == "evaluate":
            for key in ("methods", "seed_streams", "agent", "env"):
                if key in entries:
                    raise self.fail(
                        entries[key][1],
                        f"'{key}' is not used by an evaluate study: its runs take "
                        "the source runs' method, agent, env and seed streams",
                        expected="tasks, seeds, budget, sweep",
                        found=key,
                    )
        elif "methods" not in entries:
            raise self.fail(
                path, f"study '{study}' lists no methods", expected="methods: [...]", found="nothing"
            )
        if "tasks" not in entries:
            raise self.fail(path, f"study '{study}' lists no tasks", expected="tasks: [...]", found="nothing")
        names = self.study_methods(entries, study, methods) if kind == "train" else ()
        tasks = self.resolve_tasks(*entries["tasks"], groups)
        self.no_repeats(entries["tasks"], "task", study)
        agents = agent_fields.ordered(methods[named.name].agent_name for named in names)
        overlay = Overlay(
            agent=self.agent_layer(*entries["agent"], agents) if "agent" in entries else {},
            **{s: self.layer(s, *entries[s]) if s in entries else {} for s in ("env", "budget")},
        )
        if "task" in overlay.env:
            raise self.fail(entries["env"][1] + ("task",), "env.task: tasks are chosen by `tasks`",
                            expected="tasks: [...]", found="env.task")
        sweeps = self.sweeps(*entries["sweep"], kind, agents) if "sweep" in entries else ()
        return Block(names, tasks, self.seeds(entries, path, study), overlay, sweeps, self.doc.loc(path))

    def agent_layer(self, body: Any, path: Path, agents: tuple[str, ...]) -> Layer:
        """A study's (or block's) agent values: each reaches the block's methods whose agent has the field."""
        values = self.mapping(body, path)
        return {name: self.agent_setting(name, value, (*path, name), agents)
                for name, value in values.items()}

    def agent_setting(self, name: str, value: Any, path: Path, agents: tuple[str, ...]) -> Setting:
        """One study-level agent value, checked (at its position) against every agent of the block whose
        config has the field; kept as the first of them reads it (DrQ-v2 first). None has it: an error
        with a "did you mean" among the fields of the block's agents."""
        having = agent_fields.having(name, agents)
        if not having and (agents in ((), (BUILTIN,)) or (BUILTIN in agents and renamed_message(name))):
            having = (BUILTIN,)  # DrQ-v2's own message: an unknown field or a renamed one
        if not having:
            raise self.fail(
                path,
                f"unknown agent field '{name}' in '{dotted(path[:-1])}': none of the agents of its methods "
                f"has it ({agent_fields.described(agents)})",
                expected=f"a field of {agent_fields.described(agents)}",
                found=name,
                suggestion=closest(name, agent_fields.all_fields(agents)),
            )
        settings = []
        for agent in having:
            schema = agent_fields.schema(agent)
            assert schema is not None  # it has the field
            known = list(agent_fields.fields_of(agent))
            settings.append(self.setting(schema, "agent", name, value, path, known))
        return settings[0]

    def study_methods(self, entries: Entries, study: str, methods: Mapping[str, Method]) -> tuple[Named, ...]:
        value, path = entries["methods"]
        self.no_repeats(entries["methods"], "method", study)
        named = []
        for name, here in self.name_list(value, path, "method"):
            if name not in methods:
                raise self.fail(here, f"unknown method '{name}' in study '{study}'", expected="a method name",
                                found=name, suggestion=closest(name, methods), at_value=True)
            named.append(Named(name, self.doc.value_loc(here), dotted(here)))
        return tuple(named)

    def no_repeats(self, entry: tuple[Any, Path], what: str, study: str) -> None:
        value, path = entry
        if not isinstance(value, list):
            return
        seen: set[Any] = set()
        for i, item in enumerate(value):
            if item in seen:
                raise self.fail((*path, i), f"{what} '{item}' is listed twice in study '{study}'",
                                expected=f"distinct {what}s", found=f"'{item}' twice", at_value=True)
            seen.add(item)

    def seeds(self, entries: Entries, path: Path, study: str) -> SeedSpec:
        if ("seeds" in entries) == ("seed_streams" in entries):
            found = "both" if "seeds" in entries else "neither"
            raise self.fail(path, f"study '{study}': give exactly one of `seeds` and `seed_streams`",
                            expected="seeds or seed_streams", found=found)
        if "seed_streams" in entries:
            return self.streams(*entries["seed_streams"])
        value, here = entries["seeds"]
        loc, key = self.doc.loc(here), dotted(here)
        if isinstance(value, int) and not isinstance(value, bool):
            return SeedSpec("range", loc, key, start=0, count=self.count(value, here))
        if isinstance(value, dict):
            body = self.mapping(value, here, RANGE_KEYS)
            start = self.seed_int(body.get("start", 0), (*here, "start"))
            if "count" not in body:
                raise self.fail(here, f"{key}: a seed range needs `count`", expected="{start, count}",
                                found=", ".join(body) or "nothing")
            return SeedSpec("range", loc, key, start=start, count=self.count(body["count"], (*here, "count")))
        if isinstance(value, list) and value:
            seeds = tuple(self.seed_int(s, (*here, i)) for i, s in enumerate(value))
            self.no_repeats((value, here), "seed", study)
            return SeedSpec("list", loc, key, seeds=seeds)
        raise self.fail(
            here,
            f"{key}: expected a number of seeds, {{start, count}} or a list of seeds, found "
            f"{describe_value(value)}",
            expected="an integer, {start, count} or a list",
            found=describe_value(value),
            at_value=True,
        )

    def count(self, value: Any, path: Path) -> int:
        self.typed(value, path, int, "a positive number of seeds")
        if value <= 0:
            raise self.fail(path, f"{dotted(path)}: expected a positive number of seeds, found {value}",
                            expected="a positive integer", found=str(value), at_value=True)
        return value

    def streams(self, value: Any, path: Path) -> SeedSpec:
        items = self.typed(value, path, list, "a list of {init_seed, data_seed, seeds}")
        pairs, seen = [], set()
        for i, item in enumerate(items):
            here = (*path, i)
            body = self.mapping(item, here, STREAM_KEYS)
            missing = [k for k in STREAM_KEYS if k not in body]
            if missing:
                raise self.fail(here, f"{dotted(here)}: missing {', '.join(missing)}",
                                expected=", ".join(STREAM_KEYS), found=", ".join(body) or "nothing")
            init = self.seed_int(body["init_seed"], (*here, "init_seed"))
            data = self.seed_int(body["data_seed"], (*here, "data_seed"))
            seeds = self.typed(body["seeds"], (*here, "seeds"), list, "a list of seeds")
            for j, seed in enumerate(seeds):
                self.seed_int(seed, (*here, "seeds", j))
                if (init, data, seed) in seen:
                    raise self.fail(
                        (*here, "seeds", j),
                        f"seed streams ({init}, {data}, {seed}) appear twice",
                        expected="distinct runs",
                        found="a repeat",
                        at_value=True,
                    )
                seen.add((init, data, seed))
            pairs.append((init, data, tuple(seeds)))
        if not pairs:
            raise self.fail(path, f"{dotted(path)}: expected at least one pair", expected="a pair",
                            found="an empty list", at_value=True)
        return SeedSpec("streams", self.doc.loc(path), dotted(path), streams=tuple(pairs))

    def sweeps(self, value: Any, path: Path, kind: str, agents: tuple[str, ...]) -> tuple[Sweep, ...]:
        body = self.mapping(value, path)
        return tuple(self.sweep(key, items, (*path, key), kind, agents) for key, items in body.items())

    def sweep(self, key: str, items: Any, path: Path, kind: str, agents: tuple[str, ...]) -> Sweep:
        values = self.typed(items, path, list, "a non-empty list of values")
        if not values:
            raise self.fail(path, f"{dotted(path)}: expected at least one value", expected="values",
                            found="an empty list", at_value=True)
        converted = [self.sweep_value(key, v, (*path, i), kind, agents) for i, v in enumerate(values)]
        for i, v in enumerate(converted):
            if v in converted[:i]:
                raise self.fail((*path, i), f"{dotted(path)}: value {v!r} is listed twice",
                                expected="distinct values", found=repr(v), at_value=True)
        return Sweep(key, tuple(converted), self.doc.loc(path), dotted(path))

    def sweep_value(self, key: str, value: Any, path: Path, kind: str, agents: tuple[str, ...]) -> Any:
        if key == "random_action_prob":
            if kind != "evaluate":
                raise self.fail(path[:-1], "random_action_prob is swept in evaluate studies only",
                                expected="kind: evaluate", found=f"kind: {kind}")
            return self.typed(value, path, (int, float), "a probability in [0, 1]")
        section, _, name = key.partition(".")
        if kind == "evaluate" and section in ("agent", "env"):
            raise self.fail(path[:-1], f"sweep key '{key}': an evaluate study evaluates its source runs as "
                            "trained; only budget.* and random_action_prob can vary", expected="budget.X or "
                            "random_action_prob", found=key)
        reached = agents if agents not in ((), (BUILTIN,)) else (BUILTIN,)  # DrQ-v2's keys as before
        allowed = [f"agent.{f}" for f in agent_fields.all_fields(reached)]
        allowed += [f"{s}.{f}" for s in ("env", "budget")
                    for f in fieldtypes.field_types(fieldtypes.SECTIONS[s])]
        if section not in fieldtypes.SECTIONS or f"{section}.{name}" not in allowed or key == "env.task":
            raise self.fail(
                path[:-1],
                f"unknown sweep key '{key}'",
                expected="agent.X, env.X, budget.X or random_action_prob",
                found=key,
                suggestion=closest(key, [*allowed, "random_action_prob"]),
            )
        if section == "agent":
            return self.agent_setting(name, value, path, reached).value
        cls = fieldtypes.SECTIONS[section]
        return self.setting(cls, section, name, value, path, list(fieldtypes.field_types(cls))).value

    def source(self, value: Any, path: Path, methods: Mapping[str, Method], pretrain: bool) -> Source:
        body = self.mapping(value, path, SOURCE_KEYS)
        for key in ("study", "method"):
            if key not in body:
                raise self.fail(path, f"{dotted(path)}: missing `{key}`", expected=key, found="nothing")
        study = self.typed(body["study"], (*path, "study"), str, "a study name")
        method = self.typed(body["method"], (*path, "method"), str, "a method name")
        if method not in methods:
            raise self.fail((*path, "method"), f"unknown method '{method}' in {dotted(path)}",
                            expected="a method name", found=method, suggestion=closest(method, methods),
                            at_value=True)
        checkpoint = body.get("checkpoint", "frame=500000" if pretrain else "final")
        if not isinstance(checkpoint, str) or not CHECKPOINT.fullmatch(checkpoint):
            raise self.fail(
                (*path, "checkpoint"),
                f"{dotted((*path, 'checkpoint'))}: expected final, frame=N or "
                f"fraction=F, found {describe_value(checkpoint)}",
                expected="final, frame=N, fraction=F",
                found=describe_value(checkpoint),
                at_value=True,
            )
        choose = self.source_rule(body, path, pretrain)
        seed = None if choose else self.source_seed(body, path, pretrain)
        return Source(study, method, checkpoint, self.doc.loc(path), dotted(path), seed,
                      self.doc.value_loc((*path, "study")), choose)

    def source_rule(self, body: Mapping[str, Any], path: Path, pretrain: bool) -> str | None:
        if "choose" not in body:
            return None
        here = (*path, "choose")
        if not pretrain:
            raise self.fail(here, "an evaluate study's source runs are chosen by its `seeds`",
                            expected="seeds: at the study", found="source.choose")
        if "seed" in body:
            raise self.fail(
                path,
                f"{dotted(path)}: give `seed` (a fixed source run) or `choose` (a rule), not both",
                expected="seed or choose",
                found="both",
            )
        value = body["choose"]
        if value not in RULES:
            raise self.fail(
                here,
                f"{dotted(here)}: expected one of {', '.join(RULES)}, found {describe_value(value)}",
                expected=", ".join(RULES),
                found=describe_value(value),
                suggestion=closest(str(value), RULES),
                at_value=True,
            )
        return str(value)

    def source_seed(self, body: Mapping[str, Any], path: Path, pretrain: bool) -> int | dict[str, int] | None:
        if not pretrain:
            if "seed" in body:
                raise self.fail((*path, "seed"), "an evaluate study's source runs are chosen by its `seeds`",
                                expected="seeds: at the study", found="source.seed")
            return None
        if "seed" not in body:
            raise self.fail(
                path,
                f"{dotted(path)}: missing `seed` or `choose` (which source run gives its encoder)",
                expected="seed: N, {task: N} or choose: RULE",
                found="nothing",
            )
        value, here = body["seed"], (*path, "seed")
        if isinstance(value, dict):
            return {
                self.task(task, (*here, task), {}): self.seed_int(s, (*here, task))
                for task, s in value.items()
            }
        return self.seed_int(value, here)
