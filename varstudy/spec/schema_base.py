"""Helpers shared by the schema parsers: typed access to the document, positions, config fields."""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping, Sequence
from typing import Any

from agents.config import RENAMED, SEED_MAX, renamed_message
from agents.settings import KERNELS, RunSettings
from varstudy.spec import fields as fieldtypes
from varstudy.spec.errors import SpecError, closest, describe_value
from varstudy.spec.model import Layer, Overlay, Setting
from varstudy.spec.tasks import is_task, known_tasks
from varstudy.spec.yaml_loader import Document, Path, dotted

NAME = re.compile(r"[A-Za-z][A-Za-z0-9_+\-]*")
# worker settings of the `run:` sections and `--set run.X` (not hashed): the fields of RunSettings
RUN_KEYS = tuple(field.name for field in dataclasses.fields(RunSettings))


class BaseParser:
    """Walks a Document; every check raises a SpecError at the offending key or value."""

    def __init__(self, doc: Document) -> None:
        self.doc = doc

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
        for key in value:
            if allowed is not None and key not in allowed:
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
        if value > SEED_MAX:
            raise self.fail(path, f"{dotted(path)}: expected a seed in [0, {SEED_MAX:,}], found {value}",
                            expected=f"a seed in [0, {SEED_MAX:,}]", found=str(value), at_value=True)
        return value

    def name_list(self, value: Any, path: Path, what: str) -> list[tuple[str, Path]]:
        items = [value] if isinstance(value, str) else value
        if items == []:
            raise self.fail(
                path,
                f"{dotted(path)}: the list of {what}s is empty, so it would expand to no runs",
                expected=f"at least one {what}",
                found="an empty list",
                at_value=True,
            )
        if not isinstance(items, list):
            raise self.fail(path, f"{dotted(path)}: expected a {what} name or a non-empty list of them, "
                            f"found {describe_value(value)}", expected=f"{what} names",
                            found=describe_value(value), at_value=True)
        path_of = (lambda i: path) if isinstance(value, str) else (lambda i: (*path, i))
        return [(self.typed(item, path_of(i), str, f"a {what} name"), path_of(i))
                for i, item in enumerate(items)]

    def check_name(self, name: str, path: Path, what: str) -> None:
        if not NAME.fullmatch(name):
            raise self.fail(path, f"{what} name '{name}': use letters, digits, '_', '-' or '+', starting "
                            "with a letter", expected="a simple name", found=repr(name))

    def overlay(self, body: Mapping[str, Any], path: Path) -> Overlay:
        sections = {
            name: self.layer(name, body.get(name), (*path, name)) for name in ("agent", "env", "budget")
        }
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
        renamed = renamed_message(name) if cls is fieldtypes.SECTIONS["agent"] else None
        if renamed:
            raise self.fail(path, f"{dotted(path)}: {renamed.partition(': ')[2]}", expected=RENAMED[name][0],
                            found=name)
        if name not in known:
            raise self.fail(
                path,
                f"unknown {section} field '{name}' in '{dotted(path[:-1])}'",
                expected=f"a field of {cls.__name__}",
                found=name,
                suggestion=closest(name, known),
            )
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
            elif name == "kernels":
                if value not in KERNELS:
                    raise self.fail(here, f"{dotted(here)}: expected one of {', '.join(KERNELS)}, "
                                    f"found {value!r}", expected=", ".join(KERNELS), found=str(value),
                                    suggestion=closest(str(value), KERNELS), at_value=True)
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

    def task(self, name: str, path: Path, groups: Mapping[str, Any]) -> str:
        if not is_task(name):
            raise self.fail(path, f"unknown task '{name}'", expected="a task or task group name", found=name,
                            suggestion=closest(name, [*known_tasks(), *groups]), at_value=True)
        return name

    def resolve_tasks(self, value: Any, path: Path, groups: Mapping[str, tuple[str, ...]]) -> tuple[str, ...]:
        result: list[str] = []
        for name, here in self.name_list(value, path, "task"):
            result += groups[name] if name in groups else [self.task(name, here, groups)]
        return tuple(dict.fromkeys(result))
