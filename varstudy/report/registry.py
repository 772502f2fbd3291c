"""Every report varstudy makes, by name: what it is, what it reads, and the one function that builds it.

The CLI (`varstudy report`), the static page (`report --html`) and the web view (`varstudy serve`)
all build a report through `REPORTS[name].build(data, options)`, so one place computes each table:
a table, analysis or comparison returns a `Grid` (its rows with caption and notes), a figure a
matplotlib `Figure`. `paper_tables` says which of the paper's tables apply to a study.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Literal

from matplotlib.figure import Figure

from varstudy.output import Grid
from varstudy.report.notes import shown_notes
from varstudy.report.study import (
    FIGURES,
    TABLES,
    Options,
    StudyData,
    best_layout,
    outliers_grid,
    reliability_grid,
    seeds_grid,
)

Kind = Literal["table", "figure", "analysis"]
FINAL = "each run's last evaluation at or before --frame"
CURVES = "every evaluation of the runs"
TRACES = "traces of the chosen runs"


@dataclass(frozen=True)
class Report:
    """One report: `build(data, options)` raises study.Unsupported with the reason when the study's
    runs cannot give it."""

    name: str
    kind: Kind
    reads: str
    build: Callable[[StudyData, Options], Grid | Figure]


_FIGURE_READS = {
    "learning-curves": CURVES, "reseed": CURVES, "correlation-over-time": CURVES,
    "random-action": "every evaluation of the evaluate runs", "many-tasks": FINAL, "perf-profiles": FINAL,
    "interval-estimates": FINAL,
}

REPORTS: dict[str, Report] = {
    **{name: Report(name, "table", FINAL, build) for name, build in TABLES.items()},
    "outliers": Report("outliers", "analysis", f"{FINAL}; curves and early traces of outliers' cells",
                       outliers_grid),
    "seeds-needed": Report("seeds-needed", "analysis", FINAL, seeds_grid),
    "reliability": Report("reliability", "analysis", f"{FINAL}; {CURVES}", reliability_grid),
    **{name: Report(name, "figure", _FIGURE_READS.get(name, TRACES), build)
       for name, build in FIGURES.items()},
}


def grid(name: str, data: StudyData, options: Options) -> Grid:
    """Table or analysis `name` as every client shows it: its rows, caption and notes, and a note for
    each method or cell none of whose runs finished (no method vanishes without a word)."""
    built = REPORTS[name].build(data, options)
    if not isinstance(built, Grid):
        raise TypeError(f"{name!r} is a figure, not a table")
    return replace(built, notes=(*built.notes, *shown_notes(data)))


def paper_tables(data: StudyData) -> list[str]:
    """The paper's tables that apply to the study: the layout its methods match best (its own name when
    it is one), the lr table where runs sweep lr, then rel-std and eval-variance."""
    names = [best_layout(data), "rel-std", "eval-variance"]
    if "lr" not in names and data.final_evals()["variant"].fillna("").astype(str).str.startswith("lr=").any():
        names.insert(1, "lr")
    return names
