"""One `varstudy report` invocation and the checks of its flags that need no data (cheap to import:
the CLI checks them before it loads the analysis, so a bad flag fails at once)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from agents.config import FRAMES_MAX
from varstudy.output import Format

FORMATS = (*(fmt.value for fmt in Format), "md")  # the CLI's one --format vocabulary, and md for markdown
MAX_REPS = 100_000  # rliable's bootstrap: 100k replications take minutes already
MAX_SEED = 2**32 - 1  # numpy's seeds


@dataclass(frozen=True)
class Request:
    """One report invocation: the study and exactly one thing to produce."""

    study: str | None
    table: str | None = None
    figure: str | None = None
    out: Path | None = None
    fmt: str = "table"
    outliers: bool = False
    seeds_needed: bool = False
    width: float = 50.0
    reliability: bool = False
    compare: tuple[str, str] | None = None
    html: Path | None = None
    db: str | None = None
    against: str | None = None  # a second study of the same database: --figure against, or the table
    in_progress: bool = False  # --against: our unfinished runs too, through their latest attempts


AGAINST = "against"  # the figure of --against STUDY (two studies: not in FIGURES, which take one)


def flag_problem(request: Request, *, frame: int | None, ddof: int, reps: int, seed: int) -> str | None:
    """The first problem with the flags that needs no study (names of tables and figures: run.validate)."""
    chosen = [
        name
        for name, on in (
            ("--table", request.table),
            ("--figure", request.figure),
            ("--outliers", request.outliers),
            ("--seeds-needed", request.seeds_needed),
            ("--reliability", request.reliability),
            ("--compare", request.compare),
            ("--html", request.html),
            ("--against", request.against is not None and request.figure is None),
        )
        if on
    ]
    if len(chosen) != 1:
        return (
            "give exactly one of --table, --figure, --outliers, --seeds-needed, --reliability, --compare, "
            f"--html, --against (got {', '.join(chosen) or 'none'})"
        )
    if request.figure == AGAINST and request.against is None:
        return f"--figure {AGAINST} needs --against STUDY"
    if request.in_progress and request.against is None:
        return "--in-progress goes with --against (a table counts finished runs only)"
    if request.against is not None and request.figure not in (None, AGAINST):
        return f"--against draws only --figure {AGAINST} (or, without --figure, the table)"
    if request.figure not in (None, "list") and request.out is None:
        return "--figure needs --out DIR (PNG and PDF are written there)"
    if request.fmt not in FORMATS:
        return f"--format {request.fmt!r}: expected one of {', '.join(FORMATS)}"
    if ddof not in (0, 1):
        return f"--ddof {ddof}: expected 0 (population std, as the paper) or 1 (sample std)"
    if frame is not None and not 0 <= frame <= FRAMES_MAX:
        return f"--frame {frame}: expected a frame in [0, {FRAMES_MAX:,}]"
    if not 10 <= reps <= MAX_REPS:
        return f"--reps {reps}: expected between 10 and {MAX_REPS:,} bootstrap replications"
    if not 0 <= seed <= MAX_SEED:
        return f"--seed {seed}: expected a seed in [0, {MAX_SEED:,}]"
    if not (math.isfinite(request.width) and request.width > 0):
        return f"--width {request.width}: expected a positive interval width"
    return _path_problem(request)


def _path_problem(request: Request) -> str | None:
    if request.study is not None and not request.study.strip():
        return "--study: expected a study name, found an empty string"
    if request.out is not None and request.figure in (None, "list"):
        return "--out DIR is where --figure writes its PNG and PDF; give --figure NAME too"
    for flag, path in (("--out", request.out), ("--html", request.html)):
        if path is not None and path.exists() and not path.is_dir():
            return f"{flag} {path}: a file of that name exists; expected a directory (it is not overwritten)"
    if request.compare is not None and request.compare[0] == request.compare[1]:
        return f"--compare {request.compare[0]} {request.compare[1]}: expected two different methods"
    return None
