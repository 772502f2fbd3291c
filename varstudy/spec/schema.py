"""The experiments-file format, validated key by key into a `Spec`.

Top level: `version` (1), `defaults` (agent/env/budget overrides of the config dataclasses' defaults,
plus `run`: worker settings that are not part of a run's identity), `methods` (named agent override
sets; `extends` inherits another method's), `tasks` (named task groups), `studies` (methods x tasks x
seeds, with overrides, sweeps, explicit seed streams, dependencies, or several `blocks`). Every
mistake raises a SpecError at the offending key or value. Cross-study checks (dependencies, empty
expansions, values that only fail once combined) happen in expansion.py.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from agents import plugin
from agents.config import renamed_message
from agents.plugin import BUILTIN, AgentNotFound
from varstudy.spec import fields as fieldtypes
from varstudy.spec.errors import closest
from varstudy.spec.model import Method, Setting, Spec
from varstudy.spec.schema_study import StudyParser
from varstudy.spec.tasks import is_task
from varstudy.spec.yaml_loader import Document, dotted

TOP_KEYS = ("version", "defaults", "methods", "tasks", "studies")
DEFAULT_KEYS = ("agent", "env", "budget", "run")
METHOD_KEYS = ("extends", "label", "doc", "agent")


class Parser(StudyParser):
    """The top-level sections: defaults, methods (with extends), task groups; studies via StudyParser."""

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

    def methods(self, raw: Mapping[str, Any]) -> dict[str, Method]:
        bodies = {name: self.mapping(body, ("methods", name)) for name, body in raw.items()}
        resolved: dict[str, Method] = {}
        for name in bodies:
            self.check_name(name, ("methods", name), "method")
            self.method(name, bodies, resolved, ())
        return resolved

    def method(
        self, name: str, bodies: Mapping[str, dict], done: dict[str, Method], chain: tuple[str, ...]
    ) -> Method:
        if name in done:
            return done[name]
        body, path = bodies[name], ("methods", name)
        agent_fields = {k: v for k, v in body.items() if k not in METHOD_KEYS}
        parent = body.get("extends")
        parent_method = self.parent(name, parent, bodies, done, chain) if parent is not None else None
        agent_name = self.agent_name(body, path, parent_method)
        if agent_name != BUILTIN:
            return self.plugin_method(name, body, path, agent_fields, agent_name, parent_method, done)
        known = list(fieldtypes.field_types(fieldtypes.SECTIONS["agent"]))
        for key in agent_fields:
            if key not in known and not renamed_message(key):  # a renamed one is explained by `layer`
                raise self.fail((*path, key), f"unknown agent field '{key}' in method '{name}'",
                                expected="a field of AgentConfig or extends/label/doc", found=key,
                                suggestion=closest(key, [*known, *METHOD_KEYS]))
        inherited: dict[str, Setting] = dict(parent_method.agent) if parent_method else {}
        own = self.layer("agent", agent_fields, path)
        label = self.typed(body.get("label", name), (*path, "label"), str, "a string")
        doc = self.typed(body.get("doc", ""), (*path, "doc"), str, "a string")
        done[name] = Method(name, {**inherited, **own}, self.doc.loc(path), label, doc)
        return done[name]

    def agent_name(self, body: Mapping[str, Any], path: tuple, parent: Method | None) -> str:
        """The method's `agent:` (else its parent's, else drqv2), resolved here so a bad name is an error
        at its place; a method cannot change the agent of the method it extends."""
        inherited = parent.agent_name if parent else BUILTIN
        if "agent" not in body:
            return inherited
        here = (*path, "agent")
        name = self.typed(
            body["agent"], here, str, "an agent name (drqv2, module:function or an installed one)"
        )
        if parent is not None and name != inherited:
            raise self.fail(
                here,
                f"{dotted(here)}: method '{path[-1]}' extends '{parent.name}', an {inherited} "
                f"method, but names agent {name}; a method extends a method of its own agent",
                expected=inherited,
                found=name,
                at_value=True,
            )
        if name != BUILTIN:
            try:
                plugin.resolve(name)
            except AgentNotFound as error:
                raise self.fail(here, f"{dotted(here)}: {error}", expected="an importable agent", found=name,
                                at_value=True) from None
        return name

    def plugin_method(self, name: str, body: Mapping[str, Any], path: tuple, agent_fields: Mapping[str, Any],
                      agent_name: str, parent: Method | None, done: dict[str, Method]) -> Method:
        """A method of another agent: its fields checked against the config that agent declares."""
        schema = plugin.resolve(agent_name).config
        inherited: dict[str, Setting] = dict(parent.agent) if parent else {}
        own: dict[str, Setting] = {}
        for key, value in agent_fields.items():
            here = (*path, key)
            if schema is None:
                raise self.fail(
                    here,
                    f"method '{name}': agent {agent_name} declares no config fields, so it has no '{key}'",
                    expected="extends/label/doc/agent",
                    found=key,
                )
            known = list(fieldtypes.field_types(schema))
            own[key] = self.setting(schema, "agent", key, value, here, known)
        label = self.typed(body.get("label", name), (*path, "label"), str, "a string")
        doc = self.typed(body.get("doc", ""), (*path, "doc"), str, "a string")
        done[name] = Method(name, {**inherited, **own}, self.doc.loc(path), label, doc, agent_name)
        return done[name]

    def parent(self, name: str, parent: Any, bodies: Mapping[str, dict], done: dict[str, Method],
               chain: tuple[str, ...]) -> Method:
        path = ("methods", name, "extends")
        self.typed(parent, path, str, "a method name")
        if parent not in bodies:
            raise self.fail(
                path,
                f"method '{name}' extends unknown method '{parent}'",
                expected="a method name",
                found=parent,
                suggestion=closest(parent, bodies),
                at_value=True,
            )
        if parent in (*chain, name):
            cycle = " -> ".join((*chain, name, parent))
            raise self.fail(path, f"methods extend each other in a cycle: {cycle}", expected="no cycle",
                            found=cycle, at_value=True)
        return self.method(parent, bodies, done, (*chain, name))

    def task_groups(self, raw: Mapping[str, Any]) -> dict[str, tuple[str, ...]]:
        for name in raw:
            if is_task(name):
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

def parse_document(doc: Document) -> Spec:
    return Parser(doc).parse()
