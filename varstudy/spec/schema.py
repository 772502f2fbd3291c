"""The experiments-file format, validated key by key into a `Spec`.

Top level: `version` (1), `defaults` (agent/env/budget overrides of the config dataclasses' defaults,
plus `run`: worker settings that are not part of a run's identity), `methods` (named agent override
sets; `extends` inherits another method's), `tasks` (named task groups), `studies` (methods x tasks x
seeds, with overrides, sweeps, explicit seed streams, dependencies, or several `blocks`). Every
mistake raises a SpecError at the offending key or value. Cross-study checks (dependencies, empty
expansions, values that only fail once combined) happen in expand.py.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from typing import Any

from varstudy.spec import fields as fieldtypes
from varstudy.spec.errors import SpecError, closest, describe_value
from varstudy.spec.model import Layer, Method, Overlay, Setting, Spec
from varstudy.spec.schema_study import StudyParser
from varstudy.spec.tasks import known_tasks
from varstudy.spec.yaml_loader import Document, Path, dotted

TOP_KEYS = ("version", "defaults", "methods", "tasks", "studies")
DEFAULT_KEYS = ("agent", "env", "budget", "run")
RUN_KEYS = ("trace_every_updates", "checkpoint_frames", "resumable_every_frames")
METHOD_KEYS = ("extends", "label", "doc")
NAME = re.compile(r"[A-Za-z][A-Za-z0-9_+\-]*")


class Parser(StudyParser):
    """Walks a Document; each method validates one part of the format."""

    def __init__(self, doc: Document) -> None:
        self.doc = doc
        self.tasks_known = known_tasks()

    # --- helpers -----------------------------------------------------------------------------
    def fail(self, path: Path, message: str, *, expected: str = "", found: str = "",
             suggestion: str | None = None, at_value: bool = False) -> SpecError:
        loc = self.doc.value_loc(path) if at_value else self.doc.loc(path)
        return SpecError(message, loc=loc, key_path=dotted(path), expected=expected, found=found,
                         suggestion=suggestion)

    def mapping(self, value: Any, path: Path, allowed: Sequence[str] | None = None) -> dict[str, Any]:
        if value is None:
            return {}
        if not isinstance(value, dict):
            raise self.fail(path, f"{dotted(path) or 'the file'}: expected a mapping, found "
                            f"{describe_value(value)}", expected="a mapping", found=describe_value(value),
                            at_value=True)
        for key in value if allowed is not None else ():
            if key not in allowed:
                where = f"in '{dotted(path)}'" if path else "at the top level"
                raise self.fail((*path, key), f"unknown key '{key}' {where}; expected one of "
                                f"{', '.join(allowed)}", expected=", ".join(allowed), found=key,
                                suggestion=closest(key, allowed))
        return value

    def typed(self, value: Any, path: Path, kind: type | tuple[type, ...], expected: str) -> Any:
        if isinstance(value, bool) or not isinstance(value, kind):
            raise self.fail(path, f"{dotted(path)}: expected {expected}, found {describe_value(value)}",
                            expected=expected, found=describe_value(value), at_value=True)
        return value

    def seed_int(self, value: Any, path: Path) -> int:
        self.typed(value, path, int, "a non-negative integer")
        if value < 0:
            raise self.fail(path, f"{dotted(path)}: seeds must be non-negative, found {value}",
                            expected="a non-negative integer", found=str(value), at_value=True)
        return value

    def name_list(self, value: Any, path: Path, what: str) -> list[tuple[str, Path]]:
        items = [value] if isinstance(value, str) else value
        if items == []:
            raise self.fail(path, f"{dotted(path)}: the list of {what}s is empty, so it would expand to no runs",
                            expected=f"at least one {what}", found="an empty list", at_value=True)
        if not isinstance(items, list):
            raise self.fail(path, f"{dotted(path)}: expected a {what} name or a non-empty list of them, "
                            f"found {describe_value(value)}", expected=f"{what} names",
                            found=describe_value(value), at_value=True)
        path_of = (lambda i: path) if isinstance(value, str) else (lambda i: (*path, i))
        return [(self.typed(item, path_of(i), str, f"a {what} name"), path_of(i))
                for i, item in enumerate(items)]

    # --- sections ----------------------------------------------------------------------------
    def parse(self) -> Spec:
        top = self.mapping(self.doc.data, (), TOP_KEYS)
        version = top.get("version", 1)
        if version != 1:
            raise self.fail(("version",), f"version: this varstudy reads version 1, found {version!r}",
                            expected="1", found=repr(version), at_value=True)
        for required in ("methods", "studies"):
            if required not in top:
                raise self.fail((), f"missing top-level key '{required}'", expected=required, found="nothing")
        defaults = self.mapping(top.get("defaults"), ("defaults",), DEFAULT_KEYS)
        overlay = self.overlay(defaults, ("defaults",))
        run = self.run_settings(defaults.get("run"), ("defaults", "run"))
        methods = self.methods(self.mapping(top["methods"], ("methods",)))
        groups = self.task_groups(self.mapping(top.get("tasks"), ("tasks",)))
        studies_raw = self.mapping(top["studies"], ("studies",))
        studies = {name: self.study(name, body, methods, groups) for name, body in studies_raw.items()}
        for name in studies:
            self.check_name(name, ("studies", name), "study")
        return Spec(self.doc.file, self.doc.text, overlay, run, methods, groups, studies)

    def check_name(self, name: str, path: Path, what: str) -> None:
        if not NAME.fullmatch(name):
            raise self.fail(path, f"{what} name '{name}': use letters, digits, '_', '-' or '+', starting "
                            "with a letter", expected="a simple name", found=repr(name))

    def overlay(self, body: Mapping[str, Any], path: Path) -> Overlay:
        sections = {name: self.layer(name, body.get(name), (*path, name)) for name in ("agent", "env", "budget")}
        if "task" in sections["env"]:
            raise self.fail((*path, "env", "task"), "env.task: tasks are chosen by a study's `tasks`, "
                            "not in env overrides", expected="a study's tasks", found="env.task")
        return Overlay(**sections)

    def layer(self, section: str, body: Any, path: Path) -> Layer:
        cls = fieldtypes.SECTIONS[section]
        known = list(fieldtypes.field_types(cls))
        values = self.mapping(body, path)
        return {name: self.setting(cls, section, name, value, (*path, name), known)
                for name, value in values.items()}

    def setting(self, cls: type, section: str, name: str, value: Any, path: Path,
                known: list[str]) -> Setting:
        if name not in known:
            raise self.fail(path, f"unknown {section} field '{name}' in '{dotted(path[:-1])}'",
                            expected=f"a field of {cls.__name__}", found=name, suggestion=closest(name, known))
        try:
            converted = fieldtypes.coerce_field(cls, name, value)
        except fieldtypes.FieldProblem as problem:
            raise self.fail(path, f"{dotted(path)}: {problem}", expected=problem.expected,
                            found=problem.found, suggestion=problem.suggestion, at_value=True) from None
        return Setting(converted, self.doc.loc(path), dotted(path))

    def run_settings(self, body: Any, path: Path) -> Layer:
        values = self.mapping(body, path, RUN_KEYS)
        layer: dict[str, Setting] = {}
        for name, value in values.items():
            here = (*path, name)
            if name == "checkpoint_frames":
                items = self.typed(value, here, list, "a list of frame numbers")
                value = tuple(self.positive(v, (*here, i)) for i, v in enumerate(items))
            elif not (name == "resumable_every_frames" and value is None):
                value = self.positive(value, here)
            layer[name] = Setting(value, self.doc.loc(here), dotted(here))
        return layer

    def positive(self, value: Any, path: Path) -> int:
        self.typed(value, path, int, "a positive integer")
        if value <= 0:
            raise self.fail(path, f"{dotted(path)}: expected a positive integer, found {value}",
                            expected="a positive integer", found=str(value), at_value=True)
        return value

    def methods(self, raw: Mapping[str, Any]) -> dict[str, Method]:
        bodies = {name: self.mapping(body, ("methods", name)) for name, body in raw.items()}
        resolved: dict[str, Method] = {}
        for name in bodies:
            self.check_name(name, ("methods", name), "method")
            self.method(name, bodies, resolved, ())
        return resolved

    def method(self, name: str, bodies: Mapping[str, dict], done: dict[str, Method], chain: tuple[str, ...]) -> Method:
        if name in done:
            return done[name]
        body, path = bodies[name], ("methods", name)
        agent_fields = {k: v for k, v in body.items() if k not in METHOD_KEYS}
        known = list(fieldtypes.field_types(fieldtypes.SECTIONS["agent"]))
        for key in agent_fields:
            if key not in known:
                raise self.fail((*path, key), f"unknown agent field '{key}' in method '{name}'",
                                expected="a field of AgentConfig or extends/label/doc", found=key,
                                suggestion=closest(key, [*known, *METHOD_KEYS]))
        inherited: dict[str, Setting] = {}
        parent = body.get("extends")
        if parent is not None:
            inherited = dict(self.parent(name, parent, bodies, done, chain).agent)
        own = self.layer("agent", agent_fields, path)
        label = self.typed(body.get("label", name), (*path, "label"), str, "a string")
        doc = self.typed(body.get("doc", ""), (*path, "doc"), str, "a string")
        done[name] = Method(name, {**inherited, **own}, self.doc.loc(path), label, doc)
        return done[name]

    def parent(self, name: str, parent: Any, bodies: Mapping[str, dict], done: dict[str, Method],
               chain: tuple[str, ...]) -> Method:
        path = ("methods", name, "extends")
        self.typed(parent, path, str, "a method name")
        if parent not in bodies:
            raise self.fail(path, f"method '{name}' extends unknown method '{parent}'", expected="a method name",
                            found=parent, suggestion=closest(parent, bodies), at_value=True)
        if parent in (*chain, name):
            cycle = " -> ".join((*chain, name, parent))
            raise self.fail(path, f"methods extend each other in a cycle: {cycle}", expected="no cycle",
                            found=cycle, at_value=True)
        return self.method(parent, bodies, done, (*chain, name))

    def task_groups(self, raw: Mapping[str, Any]) -> dict[str, tuple[str, ...]]:
        for name in raw:
            if name in self.tasks_known:
                raise self.fail(("tasks", name), f"task group '{name}' has the name of a task",
                                expected="a group name that is not a task", found=name)
            self.check_name(name, ("tasks", name), "task group")
        groups: dict[str, tuple[str, ...]] = {}
        for name in raw:
            groups[name] = self.group(name, raw, groups, ())
        return groups

    def group(self, name: str, raw: Mapping[str, Any], done: dict, chain: tuple[str, ...]) -> tuple[str, ...]:
        if name in done:
            return done[name]
        if name in chain:
            raise self.fail(("tasks", name), f"task groups include each other in a cycle: "
                            f"{' -> '.join((*chain, name))}", expected="no cycle", found=name)
        result: list[str] = []
        for member, path in self.name_list(raw[name], ("tasks", name), "task"):
            if member in raw:
                result += self.group(member, raw, done, (*chain, name))
            else:
                result.append(self.task(member, path, raw))
        return tuple(dict.fromkeys(result))

    def task(self, name: str, path: Path, groups: Mapping[str, Any]) -> str:
        if name not in self.tasks_known:
            raise self.fail(path, f"unknown task '{name}'", expected="a task or task group name", found=name,
                            suggestion=closest(name, [*self.tasks_known, *groups]), at_value=True)
        return name

    def resolve_tasks(self, value: Any, path: Path, groups: Mapping[str, tuple[str, ...]]) -> tuple[str, ...]:
        result: list[str] = []
        for name, here in self.name_list(value, path, "task"):
            result += groups[name] if name in groups else [self.task(name, here, groups)]
        return tuple(dict.fromkeys(result))



def parse_document(doc: Document) -> Spec:
    return Parser(doc).parse()
