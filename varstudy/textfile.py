"""Reading a text file that a person hands varstudy (an experiments file, a CSV of curves), with a cap.

At most `cap + 1` bytes are ever read (a regular file's size is checked first), so `/dev/zero` or a
runaway generated file ends at once with a message instead of filling memory; a NUL byte or bytes
that are not UTF-8 are reported at their line and column. The spec and the store wrap a
`TextProblem` in their own error, naming the file.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path


class TextProblem(ValueError):
    """Why a file is not readable text; `line`/`column` are 1-based, 0 when the whole file is at fault."""

    def __init__(self, message: str, line: int = 0, column: int = 0) -> None:
        super().__init__(message)
        self.line, self.column = line, column


def read_text(path: Path, cap: int, what: str) -> str:
    """The UTF-8 text of `path` (`what` it should be, for messages), or TextProblem."""
    data = _read_capped(path, cap, what)
    if len(data) > cap:
        raise TextProblem(f"more than {cap:,} bytes, over the cap for {what}")
    nul = data.find(b"\0")
    if nul >= 0:
        raise TextProblem(
            f"a NUL byte: {what} is text, and this looks like a binary file", *position(data, nul)
        )
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as error:
        raise TextProblem(f"not UTF-8: byte 0x{data[error.start]:02x} cannot start or continue a character "
                          "(save the file as UTF-8)", *position(data, error.start)) from None


def _read_capped(path: Path, cap: int, what: str) -> bytes:
    if path.is_dir():
        raise TextProblem(f"is a directory; expected {what}")
    try:
        with open(path, "rb") as handle:
            info = os.fstat(handle.fileno())
            if stat.S_ISREG(info.st_mode) and info.st_size > cap:
                raise TextProblem(f"{info.st_size:,} bytes, over the cap of {cap:,} for {what}")
            return handle.read(cap + 1)
    except FileNotFoundError:
        raise TextProblem(f"no such file; expected {what}") from None
    except OSError as error:
        raise TextProblem(f"cannot read it: {error.strerror or error}") from None


def position(data: bytes, offset: int) -> tuple[int, int]:
    """1-based line and column (in characters) of byte `offset`."""
    start = data.rfind(b"\n", 0, offset) + 1
    return data.count(b"\n", 0, offset) + 1, len(data[start:offset].decode("utf-8", errors="replace")) + 1
