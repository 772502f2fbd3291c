"""Type-check override values against the config dataclasses' annotations, and range-check them.

agents.config checks ranges (lr > 0, tau in [0, 1], and the sane ranges of agents.config.LIMITS);
it does not stop `hidden_dim: 32.5` or `fast_render: "yes"`. Here each value is checked against its
field's annotation and its LIMITS range before the dataclass is built, so the message says what was
expected at the value's own position; enum and literal choices get a "did you mean" suggestion.
"""

from __future__ import annotations

import enum
import functools
import types
import typing
from typing import Any

from agents.config import AgentConfig, Budget, ConfigError, EnvConfig, LinearSchedule, limit_problem
from varstudy.spec.errors import closest, describe_value

SECTIONS: dict[str, type] = {"agent": AgentConfig, "env": EnvConfig, "budget": Budget}


class FieldProblem(ValueError):
    """A value does not fit its field; carries what was expected and a suggestion."""

    def __init__(
        self, expected: str, found: str, suggestion: str | None = None, message: str | None = None
    ) -> None:
        super().__init__(message or f"expected {expected}, found {found}")
        self.expected = expected
        self.found = found
        self.suggestion = suggestion


@functools.cache
def field_types(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def coerce_field(cls: type, name: str, value: Any) -> Any:
    """The value converted for field `name` of `cls`: ints become floats for float fields, integral
    floats ints for int fields (`frames: 1e6`); the run hash normalises numbers either way."""
    annotation = field_types(cls)[name]
    ok, converted = _accept(annotation, value)
    if ok:
        out_of_range = limit_problem(cls, name, converted, above_only=True)  # below: the config's own message
        if out_of_range:
            raise FieldProblem(*out_of_range)
        # parsed here too, to point at the value
        if annotation is LinearSchedule and isinstance(converted, str):
            try:
                LinearSchedule.parse(converted)
            except ConfigError as error:
                raise FieldProblem(
                    "a schedule", repr(converted), message=str(error).split(": ", 1)[-1]
                ) from None
        return converted
    choices = _choices(annotation)
    suggestion = closest(str(value), choices) if choices and isinstance(value, str) else None
    raise FieldProblem(_describe(annotation), describe_value(value), suggestion)


def _accept(annotation: Any, value: Any) -> tuple[bool, Any]:
    options = _union_members(annotation)
    if options is not None:
        for option in options:
            ok, converted = _accept(option, value)
            if ok:
                return True, converted
        return False, None
    return _accept_one(annotation, value)


def _accept_one(annotation: Any, value: Any) -> tuple[bool, Any]:
    if annotation is type(None):
        return value is None, None
    if annotation is bool:
        return isinstance(value, bool), value
    if isinstance(value, bool):
        return False, None
    if annotation is int:
        if isinstance(value, float) and value.is_integer():
            return True, int(value)
        return isinstance(value, int), value
    if annotation is float:
        return isinstance(value, (int, float)), float(value) if isinstance(value, (int, float)) else None
    if annotation is str:
        return isinstance(value, str), value
    if annotation is LinearSchedule:
        return isinstance(value, (str, int, float)), value
    if isinstance(annotation, type) and issubclass(annotation, enum.Enum):
        return isinstance(value, str) and value in {m.value for m in annotation}, value
    if typing.get_origin(annotation) is typing.Literal:
        return value in typing.get_args(annotation), value
    return False, None


def _union_members(annotation: Any) -> tuple[Any, ...] | None:
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        return typing.get_args(annotation)
    return None


def _choices(annotation: Any) -> list[str]:
    members = _union_members(annotation) or (annotation,)
    found: list[str] = []
    for member in members:
        if isinstance(member, type) and issubclass(member, enum.Enum):
            found += [m.value for m in member]
        elif typing.get_origin(member) is typing.Literal:
            found += [str(a) for a in typing.get_args(member)]
    return found


def _describe(annotation: Any) -> str:
    members = _union_members(annotation)
    if members is not None:
        return " or ".join(_describe(m) for m in members)
    if annotation is type(None):
        return "null"
    if isinstance(annotation, type) and issubclass(annotation, enum.Enum):
        return "one of " + ", ".join(m.value for m in annotation)
    if typing.get_origin(annotation) is typing.Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(annotation))
    names = {bool: "a boolean (true/false)", int: "an integer", float: "a number", str: "a string",
             LinearSchedule: "a schedule like 'linear(1.0,0.1,500000)' or a number"}
    return names.get(annotation, str(annotation))
