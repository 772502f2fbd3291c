"""What `varstudy report` does with its flags: validate, load the study, build one thing, print/write it."""

from __future__ import annotations

from dataclasses import replace

from matplotlib.figure import Figure
from rich.console import Console

from varstudy.analysis.frames import AnalysisError
from varstudy.output import print_grid, render
from varstudy.report import figures, registry
from varstudy.report import html as html_page
from varstudy.report.notes import shown_notes
from varstudy.report.request import AGAINST, Request, flag_problem
from varstudy.report.study import (
    FIGURES,
    TABLES,
    Options,
    StudyData,
    Unsupported,
    against_figure,
    against_grid,
    compare_grid,
    implied_study,
    open_store,
    open_study,
    seeds_grid,
)

__all__ = ["Options", "Request", "execute"]
BAD_INPUT, UNSUPPORTED = 2, 1


def validate(request: Request, options: Options) -> str | None:
    """The first problem with the flags, as a message naming the flag and what was expected."""
    problem = flag_problem(
        request, frame=options.frame, ddof=options.ddof, reps=options.reps, seed=options.seed
    )
    if problem:
        return problem
    if request.table is not None and request.table not in TABLES:  # the registry's tables
        return f"--table {request.table!r} is not a table; expected one of: {', '.join(TABLES)}"
    if (
        request.figure is not None
        and request.figure not in ("list", AGAINST)
        and request.figure not in FIGURES
    ):
        return (
            f"--figure {request.figure!r} is not a figure; expected one of: {', '.join([*FIGURES, AGAINST])}"
        )
    return None


def execute(request: Request, options: Options, data: StudyData | None = None,
            console: Console | None = None) -> int:
    """Run the request; print the result; return the exit code (0 ok, 1 unsupported, 2 bad input)."""
    console = console or Console()
    errors = Console(stderr=True, soft_wrap=True, markup=False, highlight=False)  # one line per message
    problem = validate(request, options)
    if problem:
        errors.print(f"error: {problem}")
        return BAD_INPUT
    if request.figure == "list":
        console.print("\n".join([*FIGURES, f"{AGAINST} (with --against STUDY)"]))
        return 0
    store = None
    try:
        if data is None or request.against is not None:
            store = open_store(request.db)  # one store for every study this report reads
        if data is None:
            assert store is not None
            if request.study is None:
                flag = "--table" if request.table else "--figure"
                name, why = implied_study(flag, request.table or request.figure, store.study_names())
                errors.print(f"study: {name} ({why}; --study NAME picks another)")
                request = replace(request, study=name)
            assert request.study is not None
            data = open_study(request.study, store=store, in_progress=request.in_progress)  # reads lazily
        if request.against is not None:
            return _produce_against(request, options, data, open_study(request.against, store=store), console)
        return _produce(request, options, data, console)
    except (Unsupported, AnalysisError) as error:
        errors.print(f"error: {error}")
        return UNSUPPORTED if isinstance(error, Unsupported) else BAD_INPUT
    finally:
        if store is not None:
            store.close()


def _produce_against(request: Request, options: Options, data: StudyData, reference: StudyData,
                     console: Console) -> int:
    if request.figure == AGAINST and request.out is not None:
        for path in figures.save(against_figure(data, reference, options), request.out, AGAINST):
            console.print(f"wrote {path}")
        for note in shown_notes(data):
            console.print(f"note: {note}", markup=False, highlight=False, soft_wrap=True)
        return 0
    grid = against_grid(data, reference, options, compact=request.fmt == "table")
    grid = replace(grid, notes=(*grid.notes, *shown_notes(data)))
    if request.fmt == "table" and not console.is_terminal:  # piped: rich's 80 columns would cut every cell
        console.file.write(render(grid, "table"))
    else:
        print_grid(grid, request.fmt, console)
    return 0


def _produce(request: Request, options: Options, data: StudyData, console: Console) -> int:
    if request.html is not None:
        path = html_page.write_study_page(data, request.html, options)
        console.print(f"wrote {path}")
        return 0
    if request.figure is not None and request.out is not None:
        figure = registry.REPORTS[request.figure].build(data, options)
        assert isinstance(figure, Figure)
        for path in figures.save(figure, request.out, request.figure):
            console.print(f"wrote {path}")
        for note in shown_notes(data):
            console.print(f"note: {note}", markup=False, highlight=False, soft_wrap=True)
        return 0
    if request.table is not None:
        name = request.table
        grid = _with_progress(lambda: registry.grid(name, data, options), options.ci)
    elif request.outliers:
        grid = registry.grid("outliers", data, options)
    elif request.reliability:
        grid = registry.grid("reliability", data, options)
    else:
        if request.seeds_needed:
            grid = seeds_grid(data, options, request.width)
        else:
            assert request.compare is not None  # validate() admits exactly one action
            grid = compare_grid(data, options, request.compare[0], request.compare[1])
        grid = replace(grid, notes=(*grid.notes, *shown_notes(data)))  # no method vanishes without a word
    print_grid(grid, request.fmt, console)
    return 0


def _with_progress(build, slow: bool):
    if not slow:
        return build()
    with Console(stderr=True).status("bootstrapping intervals (rliable, seeded) ..."):
        return build()
