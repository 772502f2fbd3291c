"""Field documentation read from the comment beside each config default, or on the line above it
where the line would be too long (one source for the docs).

`python -m agents.fielddocs` prints the README's table of agent switches; a test keeps the README
equal to it, so the documentation cannot drift from the defaults.
"""

from __future__ import annotations

import inspect
import re
from dataclasses import MISSING, fields

from agents.config import AgentConfig, Budget, EnvConfig

_FIELD_LINE = re.compile(r"^\s+(\w+):[^=]+=\s*(.+?)\s*(?:#\s*(.*))?$")
_COMMENT_LINE = re.compile(r"^\s+#\s*(.*)$")


def field_docs(cls: type) -> list[tuple[str, str, str]]:
    """(name, default as written, comment) for every field of a config dataclass."""
    comments: dict[str, str] = {}
    above = ""  # a comment line just above a field documents it when the field's line has none
    for line in inspect.getsource(cls).splitlines():
        match = _FIELD_LINE.match(line)
        if match:
            comments[match.group(1)] = match.group(3) or above
        comment = _COMMENT_LINE.match(line)
        above = comment.group(1) if comment and not comment.group(1).startswith("---") else ""
    rows = []
    for f in fields(cls):
        factory = f.default_factory
        default = f.default if f.default is not MISSING else factory() if callable(factory) else MISSING
        shown = (
            default.value
            if hasattr(default, "value")
            else repr(default)
            if isinstance(default, str)
            else default
        )
        rows.append((f.name, str(shown), comments.get(f.name, "")))
    return rows


def markdown_table(cls: type) -> str:
    lines = ["| field | default | meaning |", "| --- | --- | --- |"]
    lines += [f"| `{name}` | `{default}` | {doc} |" for name, default, doc in field_docs(cls)]
    return "\n".join(lines)


def readme_tables() -> str:
    parts = []
    for title, cls in (("agent", AgentConfig), ("env", EnvConfig), ("budget", Budget)):
        parts.append(f"`{title}.*` ({cls.__name__}):\n\n{markdown_table(cls)}")
    return "\n\n".join(parts)


if __name__ == "__main__":
    print(readme_tables())
