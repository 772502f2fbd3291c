"""SpecError: one clear message per mistake in an experiments file.

Every error names the file, line and column (1-based) of the offending node, the key path inside
the file, what was expected, what was found and, for a misspelt name, the closest valid one. The
CLI maps a SpecError to exit code 2 and nothing is written anywhere.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Loc:
    """Where a node starts in a file (1-based line and column); line 0 marks a command-line argument."""

    file: str
    line: int
    column: int

    def __str__(self) -> str:
        if self.line == 0:  # a command-line argument rather than a file position
            return self.file
        return f"{self.file}:{self.line}:{self.column}"


class SpecError(ValueError):
    """A mistake in an experiments file (or in a command-line override of it)."""

    def __init__(self, message: str, *, loc: Loc | None = None, key_path: str = "",
                 expected: str = "", found: str = "", suggestion: str | None = None) -> None:
        self.message = message
        self.loc = loc
        self.key_path = key_path
        self.expected = expected
        self.found = found
        self.suggestion = suggestion
        super().__init__(str(self))

    @property
    def file(self) -> str | None:
        return self.loc.file if self.loc else None

    @property
    def line(self) -> int | None:
        return self.loc.line if self.loc else None

    @property
    def column(self) -> int | None:
        return self.loc.column if self.loc else None

    def __str__(self) -> str:
        text = self.message
        if self.loc is not None:
            text += f" ({self.loc})"
        if self.suggestion:
            text += f"; did you mean '{self.suggestion}'?"
        return text


def closest(word: str, candidates: Iterable[str]) -> str | None:
    """The most similar valid name, for a "did you mean" hint (None if nothing is close)."""
    matches = difflib.get_close_matches(str(word), list(candidates), n=1, cutoff=0.6)
    return matches[0] if matches else None


def describe_value(value: object) -> str:
    """How a found value is shown in a message: its repr and, for scalars, its YAML type."""
    kind = {bool: "boolean", int: "integer", float: "number", str: "string", type(None): "null",
            dict: "mapping", list: "list"}.get(type(value), type(value).__name__)
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, list):
        return "a list"
    return f"{value!r} ({kind})"
