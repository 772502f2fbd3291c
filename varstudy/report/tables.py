"""Render analysis tables: terminal (rich), markdown, latex, csv, json.

Everything goes through one `Grid` (header, rows of cells, a bold mask, a caption, notes), so every
format shows the same numbers. In mean/std tables the best value of each column is bold: the max
of the mean rows, the min of the std rows (as the paper bolds). Every rendering states the
conventions (frame, ddof, n) under the table.
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from varstudy.analysis.layouts import task_label
from varstudy.analysis.tables import MeanStdTable
from varstudy.report.request import FORMATS  # one list, where the CLI checks it before importing this


@dataclass(frozen=True)
class Grid:
    """A rendered-to-be table: `cells[i][j]` is a number, a string or None (empty)."""

    title: str
    header: tuple[str, ...]
    cells: tuple[tuple[object, ...], ...]
    bold: tuple[tuple[bool, ...], ...]
    caption: str = ""
    notes: tuple[str, ...] = ()
    digits: int = 1
    extra: Mapping[str, object] = field(default_factory=dict)  # JSON-only structured content
    small_as_scientific: bool = False  # 1.2e-05 instead of 0.00 (diagnostics; never in paper tables)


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
    """Any result frame as a grid (eval-variance, rel-std, reliability, outliers, seeds, compare)."""
    cells = tuple(tuple(_plain(v) for v in row) for row in frame.itertuples(index=False))
    bold = tuple((False,) * len(frame.columns) for _ in cells)
    return Grid(title, tuple(map(str, frame.columns)), cells, bold, caption, tuple(notes), digits,
                small_as_scientific=True)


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


def format_cell(value: object, digits: int, small_as_scientific: bool = False) -> str:
    """A number with `digits` decimals; (point, low, high) as 'point [low, high]'; None/NaN as ''.

    With `small_as_scientific`, a non-zero value that would print as 0 gets two significant digits.
    """
    if value is None:
        return ""
    if isinstance(value, tuple):
        point, low, high = value
        return f"{format_cell(point, digits)} [{format_cell(low, digits)}, {format_cell(high, digits)}]"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if small_as_scientific and value != 0 and abs(value) < 0.5 * 10 ** -digits:
            return f"{value:.1e}"
        return "" if math.isnan(value) else f"{value:.{digits}f}"
    return str(value)


def render(grid: Grid, fmt: str) -> str:
    """The grid as text in one of FORMATS ('table' = rich, rendered without colour to a string)."""
    renderers = {"table": render_rich, "md": render_markdown, "markdown": render_markdown,
                 "latex": render_latex, "csv": render_csv, "json": render_json}
    if fmt not in renderers:
        raise ValueError(f"unknown format {fmt!r}; expected one of {', '.join(FORMATS)}")
    return renderers[fmt](grid)


def rich_table(grid: Grid):
    """A rich Table (bold cells styled bold) for printing to a terminal."""
    from rich.table import Table

    table = Table(title=grid.title, caption=_caption(grid), caption_justify="left")
    for name in grid.header:
        table.add_column(name, justify="left" if name in ("metric", "method", "task") else "right")
    for row, mask in zip(grid.cells, grid.bold, strict=True):
        table.add_row(*(f"[bold]{_text(grid, v)}[/bold]" if b else _text(grid, v)
                        for v, b in zip(row, mask, strict=True)))
    return table


def render_rich(grid: Grid) -> str:
    from rich.console import Console

    buffer = io.StringIO()
    console = Console(file=buffer, width=max(100, 14 * len(grid.header)), color_system=None)
    console.print(rich_table(grid))
    return buffer.getvalue()


def _caption(grid: Grid) -> str:
    return "\n".join([grid.caption, *(f"note: {n}" for n in grid.notes)]).strip()


def _text(grid: Grid, value: object) -> str:
    return format_cell(value, grid.digits, grid.small_as_scientific)


def _cells(grid: Grid, bold_open: str, bold_close: str, escape=lambda s: s) -> list[list[str]]:
    return [
        [
            f"{bold_open}{escape(_text(grid, v))}{bold_close}" if b else escape(_text(grid, v))
            for v, b in zip(row, mask, strict=True)
        ]
        for row, mask in zip(grid.cells, grid.bold, strict=True)
    ]


def render_markdown(grid: Grid) -> str:
    lines = [f"**{grid.title}**", "", "| " + " | ".join(grid.header) + " |",
             "|" + "|".join(" --- " for _ in grid.header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in _cells(grid, "**", "**")]
    lines += ["", *(f"_{line}_" for line in _caption(grid).splitlines())]
    return "\n".join(lines) + "\n"


def _latex_escape(text: str) -> str:
    for a, b in (("\\", r"\textbackslash{}"), ("_", r"\_"), ("%", r"\%"), ("&", r"\&"), ("#", r"\#")):
        text = text.replace(a, b)
    return text


def render_latex(grid: Grid) -> str:
    """booktabs tabular as the paper's tables: $\\mu$/$\\sigma$ metric names, \\textbf for the best."""
    symbols = {"mean": r"$\mu$", "std": r"$\sigma$", "n": r"$n$", "iqm": "IQM"}
    cells = _cells(grid, r"\textbf{", "}", _latex_escape)
    if grid.header[:1] == ("metric",):
        cells = [[symbols.get(row[0], row[0]), *row[1:]] for row in cells]
    lines = [r"\begin{tabular}{" + "l" * len(grid.header) + "}", r"\toprule",
             " & ".join(_latex_escape(h) for h in grid.header) + r" \\", r"\midrule"]
    previous = None
    for row in cells:
        if previous is not None and grid.header[:1] == ("metric",) and row[0] != previous:
            lines.append(r"\midrule")
        previous = row[0]
        lines.append(" & ".join(row) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}"]
    lines += [f"% {line}" for line in _caption(grid).splitlines()]
    return "\n".join(lines) + "\n"


def render_csv(grid: Grid) -> str:
    """Full-precision numbers (machine-readable); intervals as 'point [low, high]'."""
    def plain(value: object) -> object:
        return format_cell(value, 6) if isinstance(value, tuple) else _json_number(value)

    frame = pd.DataFrame(
        [[plain(v) for v in row] for row in grid.cells], columns=list(grid.header), dtype=object
    )
    return frame.to_csv(index=False)


def render_json(grid: Grid) -> str:
    rows = [{h: _json_value(v) for h, v in zip(grid.header, row, strict=True)} for row in grid.cells]
    best = [[h for h, b in zip(grid.header, mask, strict=True) if b] for mask in grid.bold]
    payload = {"title": grid.title, "convention": grid.caption, "notes": list(grid.notes),
               "columns": list(grid.header), "rows": rows, "bold": best, **grid.extra}
    return json.dumps(payload, indent=2, default=str) + "\n"


def _json_value(value: object) -> object:
    if isinstance(value, tuple):
        return {
            "point": _json_number(value[0]),
            "low": _json_number(value[1]),
            "high": _json_number(value[2]),
        }
    return _json_number(value)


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
