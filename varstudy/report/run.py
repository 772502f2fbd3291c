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
    against_figure,
    against_grid,
    compare_grid,
    open_study,
    outliers_grid,
    reliability_grid,
    seeds_grid,
)
from varstudy.report.tables import FORMATS, render, rich_table

__all__ = ["Options", "Request", "execute"]
BAD_INPUT, UNSUPPORTED = 2, 1
AGAINST = "against"  # the figure of --against STUDY (two studies: not in FIGURES, which take one)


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


def validate(request: Request, options: Options) -> str | None:
    """The first problem with the flags, as a message naming the flag and what was expected."""
    chosen = [name for name, on in (("--table", request.table), ("--figure", request.figure),
                                    ("--outliers", request.outliers), ("--seeds-needed", request.seeds_needed),
                                    ("--reliability", request.reliability), ("--compare", request.compare),
                                    ("--html", request.html),
                                    ("--against", request.against is not None and request.figure is None)) if on]
    if len(chosen) != 1:
        return ("give exactly one of --table, --figure, --outliers, --seeds-needed, --reliability, --compare, --html, "
                f"--against (got {', '.join(chosen) or 'none'})")
    if request.figure == AGAINST and request.against is None:
        return f"--figure {AGAINST} needs --against STUDY"
    if request.against is not None and request.figure not in (None, AGAINST):
        return f"--against draws only --figure {AGAINST} (or, without --figure, the table)"
    if request.study is None and request.figure != "list":
        return "--study NAME is required (the study the runs were submitted or imported into)"
    if request.table is not None and request.table not in TABLES:
        return f"--table {request.table!r} is not a table; expected one of: {', '.join(TABLES)}"
    if request.figure is not None and request.figure not in ("list", AGAINST) and request.figure not in FIGURES:
        return f"--figure {request.figure!r} is not a figure; expected one of: {', '.join([*FIGURES, AGAINST])}"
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
        console.print("\n".join([*FIGURES, f"{AGAINST} (with --against STUDY)"]))
        return 0
    opened: list[StudyData] = []
    try:
        if data is None:
            assert request.study is not None  # validate() asks for it
            data = open_study(request.study, request.db)  # each builder reads only its rows
            opened.append(data)
        if request.against is not None:
            opened.append(open_study(request.against, request.db))
            return _produce_against(request, options, data, opened[-1], console)
        return _produce(request, options, data, console)
    except (Unsupported, AnalysisError) as error:
        errors.print(f"error: {error}")
        return UNSUPPORTED if isinstance(error, Unsupported) else BAD_INPUT
    finally:
        for study in opened:
            study.close()


def _produce_against(request: Request, options: Options, data: StudyData, reference: StudyData,
                     console: Console) -> int:
    if request.figure == AGAINST and request.out is not None:
        for path in figures.save(against_figure(data, reference, options), request.out, AGAINST):
            console.print(f"wrote {path}")
        return 0
    grid = against_grid(data, reference, options, compact=request.fmt == "table")
    if request.fmt == "table" and not console.is_terminal:  # piped: rich's 80 columns would cut every cell
        console.file.write(render(grid, "table"))
    else:
        _print(grid, request.fmt, console)
    return 0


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
    _print(grid, request.fmt, console)
    return 0


def _print(grid, fmt: str, console: Console) -> None:
    if fmt == "table":
        console.print(rich_table(grid))
    else:
        console.file.write(render(grid, fmt))


def _with_progress(build, slow: bool):
    if not slow:
        return build()
    with Console(stderr=True).status("bootstrapping intervals (rliable, seeded) ..."):
        return build()
