"""Safe YAML loading that remembers where every key and value came from.

PyYAML's `safe_load` forgets positions, silently keeps the last of two equal keys and reads `1e-4`
as a string (YAML 1.1). This module composes the node tree with `SafeLoader` (nothing is ever
constructed, so no tag can build a Python object), then converts it itself: duplicate keys are an
error, anchors/aliases and non-core tags are rejected, and plain scalars are resolved with YAML
1.2's core rules (`1e-4` and `0.0001` are the same float; `yes` is a string, not a boolean).
The result is plain data plus a table from key path to file position, which the schema uses to
point at the exact line and column of any mistake.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import yaml

from varstudy.spec.errors import Loc, SpecError

Path = tuple[str | int, ...]

_CORE = "tag:yaml.org,2002:"
_ALLOWED_TAGS = {_CORE + name for name in ("str", "int", "float", "bool", "null", "map", "seq")}
_NULL = {"", "~", "null", "Null", "NULL"}
_BOOL = {"true": True, "True": True, "TRUE": True, "false": False, "False": False, "FALSE": False}
_INT = re.compile(r"[-+]?(0|[1-9][0-9_]*)")
_HEX_OCT = re.compile(r"0x[0-9a-fA-F_]+|0o[0-7_]+")
_FLOAT = re.compile(r"[-+]?(\.[0-9]+|[0-9][0-9_]*(\.[0-9_]*)?)([eE][-+]?[0-9]+)?")
_SPECIAL_FLOAT = {".inf": float("inf"), "+.inf": float("inf"), "-.inf": float("-inf"), ".nan": float("nan")}


@dataclass(frozen=True)
class Document:
    """Plain data (dicts, lists, scalars) and where each part of it was written."""

    data: Any
    text: str
    file: str
    value_locs: Mapping[Path, Loc]
    key_locs: Mapping[Path, Loc]

    def loc(self, path: Path) -> Loc:
        """The key's position if `path` ends in a mapping key, else the value's; else the nearest parent's."""
        for end in range(len(path), -1, -1):
            prefix = tuple(path[:end])
            if prefix in self.key_locs:
                return self.key_locs[prefix]
            if prefix in self.value_locs:
                return self.value_locs[prefix]
        return Loc(self.file, 1, 1)

    def value_loc(self, path: Path) -> Loc:
        return self.value_locs.get(tuple(path)) or self.loc(path)


class _Loader(yaml.SafeLoader):
    """SafeLoader that refuses anchors and aliases and records which tags were written explicitly."""

    def compose_node(self, parent: Any, index: Any) -> Any:
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent):
            raise _Refused(f"alias '*{event.anchor}' is not allowed", event.start_mark)
        if getattr(event, "anchor", None):
            raise _Refused(f"anchor '&{event.anchor}' is not allowed", event.start_mark)
        explicit = getattr(event, "tag", None) not in (None, "!")
        node = super().compose_node(parent, index)
        node.explicit_tag = explicit
        return node


class _Refused(Exception):
    def __init__(self, message: str, mark: Any) -> None:
        super().__init__(message)
        self.mark = mark


_ALIAS_HINT = ("anchors and aliases are not supported (safe, position-preserving loading); "
               "share overrides between methods with `extends:` instead")


def load_document(text: str, file: str) -> Document:
    """Parse `text` (named `file` in messages) into a Document; every problem is a SpecError."""
    try:
        root = yaml.compose(text, Loader=_Loader)
    except _Refused as refused:
        raise SpecError(f"{refused}: {_ALIAS_HINT}", loc=_loc(file, refused.mark)) from None
    except yaml.MarkedYAMLError as error:
        mark = error.problem_mark or error.context_mark
        problem = ", ".join(part for part in (error.context, error.problem) if part) or "invalid YAML"
        raise SpecError(f"YAML syntax error: {problem}", loc=_loc(file, mark),
                        expected="valid YAML", found=problem) from None
    except yaml.YAMLError as error:
        raise SpecError(f"YAML syntax error: {error}", loc=Loc(file, 1, 1)) from None
    if root is None:
        raise SpecError("the file is empty: expected a mapping with defaults, methods, tasks, studies",
                        loc=Loc(file, 1, 1), expected="a mapping", found="nothing")
    converter = _Converter(file)
    data = converter.convert(root, ())
    return Document(data, text, file, converter.value_locs, converter.key_locs)


def _loc(file: str, mark: Any) -> Loc:
    if mark is None:
        return Loc(file, 1, 1)
    return Loc(file, mark.line + 1, mark.column + 1)


class _Converter:
    """Node tree -> plain data, recording positions and rejecting what safe loading must not allow."""

    def __init__(self, file: str) -> None:
        self.file = file
        self.value_locs: dict[Path, Loc] = {}
        self.key_locs: dict[Path, Loc] = {}

    def convert(self, node: Any, path: Path) -> Any:
        self.value_locs[path] = _loc(self.file, node.start_mark)
        if node.tag not in _ALLOWED_TAGS:
            raise SpecError(
                f"tag '{node.tag.replace(_CORE, '!!')}' is not allowed: experiments files are loaded "
                "safely and may only hold plain mappings, lists, strings and numbers",
                loc=self.value_locs[path], key_path=_dotted(path), expected="an untagged value",
                found=node.tag)
        if isinstance(node, yaml.MappingNode):
            return self._mapping(node, path)
        if isinstance(node, yaml.SequenceNode):
            return [self.convert(item, (*path, i)) for i, item in enumerate(node.value)]
        return self._scalar(node, path)

    def _mapping(self, node: yaml.MappingNode, path: Path) -> dict[str, Any]:
        result: dict[str, Any] = {}
        for key_node, value_node in node.value:
            if not isinstance(key_node, yaml.ScalarNode):
                raise SpecError("mapping keys must be plain names", loc=_loc(self.file, key_node.start_mark),
                                key_path=_dotted(path), expected="a name", found="a mapping or list")
            key = str(key_node.value)
            key_loc = _loc(self.file, key_node.start_mark)
            if key in result:
                first = self.key_locs[(*path, key)]
                where = f" in '{_dotted(path)}'" if path else " at the top level"
                raise SpecError(f"duplicate key '{key}'{where} (first written at line {first.line}); "
                                "YAML would silently keep only the last one",
                                loc=key_loc, key_path=_dotted((*path, key)), expected="unique keys",
                                found=f"'{key}' twice")
            self.key_locs[(*path, key)] = key_loc
            result[key] = self.convert(value_node, (*path, key))
        return result

    def _scalar(self, node: yaml.ScalarNode, path: Path) -> Any:
        text = node.value
        if node.explicit_tag:
            return self._tagged(node, path)
        if node.style in ("'", '"', "|", ">"):
            return text
        return resolve_plain(text)

    def _tagged(self, node: yaml.ScalarNode, path: Path) -> Any:
        tag = node.tag.removeprefix(_CORE)
        if tag == "str":
            return node.value
        value = resolve_plain(node.value)
        kinds: dict[str, type | tuple[type, ...]] = {"int": int, "float": (int, float), "bool": bool,
                                                     "null": type(None)}
        wanted = kinds[tag]
        if isinstance(value, bool) and tag != "bool" or not isinstance(value, wanted):
            raise SpecError(f"value {node.value!r} does not match its tag !!{tag}",
                            loc=self.value_locs[path], key_path=_dotted(path), expected=tag, found=node.value)
        return float(value) if tag == "float" else value  # type: ignore[arg-type]


def resolve_plain(text: str) -> Any:
    """YAML 1.2 core-schema resolution of an unquoted scalar (underscores allowed in numbers)."""
    if text in _NULL:
        return None
    if text in _BOOL:
        return _BOOL[text]
    if _INT.fullmatch(text):
        return int(text.replace("_", ""))
    if _HEX_OCT.fullmatch(text):
        return int(text.replace("_", ""), 0)
    if _FLOAT.fullmatch(text):
        return float(text.replace("_", ""))
    if text.lower() in _SPECIAL_FLOAT:
        return _SPECIAL_FLOAT[text.lower()]
    return text


def _dotted(path: Path) -> str:
    text = ""
    for part in path:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else str(part))
    return text


dotted = _dotted
