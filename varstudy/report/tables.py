"""Lay the analysis' tables out as the paper prints them: each builder returns a `Grid`.

The grid (header, rows of cells, a bold mask, a caption, notes) is rendered in every format by
varstudy.output, so every format, the HTML page and `varstudy serve` show the same numbers. In
mean/std tables the best value of each column is bold: the max of the mean rows, the min of the std
rows (as the paper bolds). Every grid states its conventions (frame, ddof, n) in its caption.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd

from varstudy.analysis.layouts import task_label
from varstudy.analysis.tables import MeanStdTable
from varstudy.output import Grid, frame_to_grid


def best_mask(values: np.ndarray, maximize: bool) -> np.ndarray:
    """Per column, True where a finite value equals the column's best (ties all bold)."""
    mask = np.zeros(values.shape, dtype=bool)
    for j in range(values.shape[1]):
        column = values[:, j]
        finite = np.isfinite(column)
        if finite.sum() < 2:  # a column with one value has nothing to beat
            continue
        best = np.nanmax(column) if maximize else np.nanmin(column)
        mask[:, j] = finite & np.isclose(column, best, rtol=0, atol=1e-12)
    return mask


def mean_std_grid(table: MeanStdTable, intervals: Mapping | None = None) -> Grid:
    """The paper's layout: metric, method, a column per task (or lr), avg; then the n rows."""
    columns = list(table.mean.columns)
    rows: list[tuple[object, ...]] = []
    bold: list[tuple[bool, ...]] = []
    for metric, frame, maximize in (("mean", table.mean, True), ("std", table.std, False)):
        values = frame.to_numpy(dtype=float)
        mask = best_mask(values, maximize)
        for i, method in enumerate(frame.index):
            cells = [
                _with_interval(values[i, j], intervals, method, c, metric) for j, c in enumerate(columns)
            ]
            rows.append((metric, method, *cells))
            bold.append((False, False, *mask[i]))
    if intervals:
        rows, bold = _iqm_rows(table, intervals, columns, rows, bold)
    for method in table.n.index:
        counts = [int(table.n.loc[method, c]) if c in table.n.columns else None for c in columns]
        rows.append(("n", method, *counts))
        bold.append((False,) * (len(columns) + 2))
    header = ("metric", "method", *(task_label(c) for c in columns))
    extra = {"mean": _jsonable(table.mean), "std": _jsonable(table.std), "n": _jsonable(table.n),
             "expected": _jsonable(table.expected) if table.expected is not None else None,
             "frame": table.frame, "ddof": table.ddof}
    return Grid(f"table {table.name}", header, tuple(rows), tuple(bold), table.convention, table.notes,
                extra=extra)


def _with_interval(value: float, intervals: Mapping | None, row: str, column: str, metric: str) -> object:
    if not intervals or (row, column) not in intervals:
        return value
    ci = intervals[(row, column)][metric]
    return (value, ci.low, ci.high)


def _iqm_rows(table, intervals, columns, rows, bold):
    for method in table.n.index:
        cells = []
        for column in columns:
            ci = intervals.get((method, column), {}).get("iqm")
            cells.append((ci.point, ci.low, ci.high) if ci else None)
        rows.append(("iqm", method, *cells))
        bold.append((False,) * (len(columns) + 2))
    return rows, bold


def frame_grid(frame: pd.DataFrame, title: str, caption: str = "", notes: Sequence[str] = (),
               digits: int = 2) -> Grid:
    """Any result frame as a grid (rel-std, reliability, outliers, seeds, compare): `digits` decimals,
    tiny diagnostics in scientific notation."""
    return frame_to_grid(frame, title, caption, notes, digits, small_as_scientific=True)


def _plain(value: object) -> object:
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.floating,)):
        return float(value)
    if isinstance(value, (np.bool_,)):
        return bool(value)
    return value


def _jsonable(frame: pd.DataFrame) -> dict:
    return {str(r): {str(c): _json_number(frame.loc[r, c]) for c in frame.columns} for r in frame.index}


def _json_number(value: object) -> object:
    value = _plain(value)
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def rel_std_grid(table: pd.DataFrame) -> Grid:
    """The appendix table 'Variance across tasks': task, sigma/mu, mu, sigma (two decimals), n, frame."""
    columns = ["task", "rel_std", "mean", "std", "n", "frame"]
    if table["method"].nunique() > 1:
        columns.insert(0, "method")
    shown = table[columns].assign(task=table["task"].map(task_label))
    grid = frame_grid(shown.rename(columns={"rel_std": "sigma/mu", "mean": "mu", "std": "sigma"}),
                      "table rel-std", digits=2)
    frames = sorted(set(table["frame"]))
    caption = ("tasks ranked by relative std sigma/mu of the final return; population std (ddof=0); "
               "score = mean return of each run's last evaluation at or before the frame shown")
    notes = (f"evaluation frames used: {', '.join(map(str, frames))}",) if len(frames) > 1 else ()
    return Grid(grid.title, grid.header, grid.cells, grid.bold, caption, notes, 2,
                {"records": json.loads(table.to_json(orient="records"))})


EVAL_VARIANCE_TASKS = ("walker_walk", "hopper_hop", "finger_turn_hard", "acrobot_swingup", "reacher_hard")
EVAL_VARIANCE_EXTRA = ("alg_raw", "gain", "runs", "episodes")


def eval_variance_grid(table: pd.DataFrame, extra_rows: bool = False) -> Grid:
    """The appendix table as printed: rows sample and alg per method, a column per task in the paper's
    order (walker, hopper hop, finger turn, acrobot, reacher; other tasks after, by name); with
    `extra_rows` also alg_raw, gain, runs and episodes."""
    rows = ["sample", "alg", *(EVAL_VARIANCE_EXTRA if extra_rows else ())]
    labels = {"gain": "gain 10->100 episodes"}
    present = set(table["task"].unique())
    tasks = [t for t in EVAL_VARIANCE_TASKS if t in present] + sorted(present - set(EVAL_VARIANCE_TASKS))
    header = ["method", "quantity", *(task_label(t) for t in tasks)]
    cells = []
    for method, group in table.groupby("method"):
        group = group.set_index("task").reindex(tasks)
        for row in rows:
            values = [_plain(v) for v in group[row]]
            cells.append((method, labels.get(row, row), *values))
    caption = ("sample = mean over runs of the per-run variance of episode returns; alg = variance of run "
               "means minus sample/|S| (alg_raw: without the correction); gain = sqrt((alg + sample/10) / "
               "(alg + sample/100)), eq. eval_var_possible_improvement; alg can be negative: the correction "
               "makes it unbiased, and when runs differ less than their episodes do, sampling noise can "
               "take it below 0 (the gain then counts it as 0)"
               + ("" if extra_rows else "; rows alg_raw, gain, runs, episodes: --extra-rows"))
    negative = table[table["alg"] < 0]
    notes = tuple(
        f"{row.method} / {task_label(row.task)}: alg = {row.alg:.1f} < 0 (alg_raw {row.alg_raw:.1f} < "
        f"sample/|S| = {row.alg_raw - row.alg:.1f}): the runs' spread is within episode noise; "
        "read it as an algorithm variance near 0"
        for row in negative.itertuples(index=False)
    )
    bold = tuple((False,) * len(header) for _ in cells)
    return Grid("table eval-variance", tuple(header), tuple(cells), bold, caption, notes, 1,
                {"records": json.loads(table.to_json(orient="records"))})
