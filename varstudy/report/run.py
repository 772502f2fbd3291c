"""What `varstudy report` does with its flags: validate, load the study, build one thing, print/write it."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from rich.console import Console

from varstudy.analysis.frames import AnalysisError
from varstudy.report import figures
from varstudy.report import html as html_page
from varstudy.report.study import (
    FIGURES,
    TABLES,
    Options,
    StudyData,
    Unsupported,
    compare_grid,
    open_study,
    outliers_grid,
    reliability_grid,
    seeds_grid,
)
from varstudy.report.tables import FORMATS, render, rich_table

__all__ = ["Options", "Request", "execute"]
BAD_INPUT, UNSUPPORTED = 2, 1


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


def validate(request: Request, options: Options) -> str | None:
    """The first problem with the flags, as a message naming the flag and what was expected."""
    chosen = [name for name, on in (("--table", request.table), ("--figure", request.figure),
                                    ("--outliers", request.outliers), ("--seeds-needed", request.seeds_needed),
                                    ("--reliability", request.reliability), ("--compare", request.compare),
                                    ("--html", request.html)) if on]
    if len(chosen) != 1:
        return f"give exactly one of --table, --figure, --outliers, --seeds-needed, --reliability, --compare, --html (got {', '.join(chosen) or 'none'})"
    if request.study is None and request.figure != "list":
        return "--study NAME is required (the study the runs were submitted or imported into)"
    if request.table is not None and request.table not in TABLES:
        return f"--table {request.table!r} is not a table; expected one of: {', '.join(TABLES)}"
    if request.figure is not None and request.figure != "list" and request.figure not in FIGURES:
        return f"--figure {request.figure!r} is not a figure; expected one of: {', '.join(FIGURES)}"
    if request.figure not in (None, "list") and request.out is None:
        return "--figure needs --out DIR (PNG and PDF are written there)"
    if request.fmt not in FORMATS:
        return f"--format {request.fmt!r}: expected one of {', '.join(FORMATS)}"
    if options.ddof not in (0, 1):
        return f"--ddof {options.ddof}: expected 0 (population std, as the paper) or 1 (sample std)"
    if options.reps < 10:
        return f"--reps {options.reps}: expected at least 10 bootstrap replications"
    if request.width <= 0:
        return f"--width {request.width}: expected a positive interval width"
    return None


def execute(request: Request, options: Options, data: StudyData | None = None,
            console: Console | None = None) -> int:
    """Run the request; print the result; return the exit code (0 ok, 1 unsupported, 2 bad input)."""
    console = console or Console()
    errors = Console(stderr=True)
    problem = validate(request, options)
    if problem:
        errors.print(f"error: {problem}")
        return BAD_INPUT
    if request.figure == "list":
        console.print("\n".join(FIGURES))
        return 0
    opened = None
    try:
        if data is None:
            assert request.study is not None  # validate() asks for it
            data = opened = open_study(request.study, request.db)  # each builder reads only its rows
        return _produce(request, options, data, console)
    except (Unsupported, AnalysisError) as error:
        errors.print(f"error: {error}")
        return UNSUPPORTED if isinstance(error, Unsupported) else BAD_INPUT
    finally:
        if opened is not None:
            opened.close()


def _produce(request: Request, options: Options, data: StudyData, console: Console) -> int:
    if request.html is not None:
        path = html_page.write_study_page(data, request.html, options)
        console.print(f"wrote {path}")
        return 0
    if request.figure is not None and request.out is not None:
        figure = FIGURES[request.figure](data, options)
        for path in figures.save(figure, request.out, request.figure):
            console.print(f"wrote {path}")
        return 0
    if request.table is not None:
        grid = _with_progress(lambda: TABLES[request.table](data, options), options.ci)
    elif request.outliers:
        grid = outliers_grid(data, options)
    elif request.seeds_needed:
        grid = seeds_grid(data, options, request.width)
    elif request.reliability:
        grid = reliability_grid(data, options)
    else:
        assert request.compare is not None  # validate() admits exactly one action
        grid = compare_grid(data, options, request.compare[0], request.compare[1])
    if request.fmt == "table":
        console.print(rich_table(grid))
    else:
        console.file.write(render(grid, request.fmt))
    return 0


def _with_progress(build, slow: bool):
    if not slow:
        return build()
    with Console(stderr=True).status("bootstrapping intervals (rliable, seeded) ..."):
        return build()
