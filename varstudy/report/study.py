"""The report's builders under one name, split by job (this module holds none of its own):

- `report.data`: `StudyData` (one study's rows, read lazily from the store), `Options`,
  `Unsupported`, opening a study (`open_study`, `load_study`, `implied_study`);
- `report.table_builders`: `TABLES` and the analyses (outliers, seeds needed, reliability, compare,
  against), each returning a `Grid`;
- `report.figure_builders`: `FIGURES`, each returning a matplotlib `Figure`;
- `report.notes`: what a report says of the runs it could not use.

`report.registry` lists all of them by name for the CLI, the static page and `varstudy serve`.
"""

from __future__ import annotations

from varstudy.report.data import (
    Options,
    StudyData,
    Unsupported,
    implied_study,
    load_study,
    method_labels,
    need_curves,
    need_evals,
    open_store,
    open_study,
)
from varstudy.report.figure_builders import (
    FIGURES,
    GRID_POPULATION_COLUMNS,
    GRID_POPULATION_RUNS,
    GRID_RUNS,
    Q_METRICS,
    Q_RUNS_PER_METHOD,
    SPARSE_RUNS,
    against_figure,
    grid_metrics,
    grid_rows,
    prefetch_figures,
    profile_task_sets,
)
from varstudy.report.table_builders import (
    TABLES,
    against_grid,
    against_result,
    best_layout,
    compare_grid,
    outliers_grid,
    reliability_grid,
    seeds_grid,
)

__all__ = [
    "FIGURES", "GRID_POPULATION_COLUMNS", "GRID_POPULATION_RUNS", "GRID_RUNS", "Q_METRICS",
    "Q_RUNS_PER_METHOD", "SPARSE_RUNS", "TABLES", "Options", "StudyData", "Unsupported",
    "against_figure", "against_grid", "against_result", "best_layout", "compare_grid",
    "grid_metrics", "grid_rows", "implied_study", "load_study", "method_labels", "need_curves",
    "need_evals", "open_store", "open_study", "outliers_grid", "prefetch_figures",
    "profile_task_sets", "reliability_grid", "seeds_grid",
]
