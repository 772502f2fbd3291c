"""Reading an experiments file as text within the caps of limits.py, before any YAML is parsed."""

from __future__ import annotations

from pathlib import Path

from varstudy.spec.errors import Loc, SpecError
from varstudy.spec.limits import MAX_FILE_BYTES
from varstudy.textfile import TextProblem
from varstudy.textfile import read_text as read_capped


def read_text(path: Path, shown: str) -> str:
    """The file's text; SpecError at the file (or the line and column) if it is missing, over the
    size cap (at most MAX_FILE_BYTES + 1 bytes are read: `/dev/zero` ends at once), binary or not UTF-8."""
    try:
        return read_capped(path, MAX_FILE_BYTES, "an experiments file (YAML)")
    except TextProblem as problem:
        message = f"no such file: {path}" if str(problem).startswith("no such file") else f"{path}: {problem}"
        raise SpecError(message, loc=Loc(shown, problem.line, problem.column), expected="an experiments file",
                        found=str(problem)) from None
