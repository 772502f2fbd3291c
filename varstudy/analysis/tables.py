"""The paper's mean/std tables: a row per method for the mean, a row per method for the std.

Input: an evals frame (and optionally the runs frame, to count missing and failed runs) in the
layout of `frames`. Each cell is a (method, task) pair -- or (method, learning rate) for the lr
table -- over that cell's final returns. The std is the population std (ddof=0), as the paper's
numbers are (checked against its appendix table); ddof=1 on request. Every cell keeps its run count:
a cell with fewer runs than the study holds is flagged in `notes`, never averaged silently.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd

from varstudy.analysis.frames import AnalysisError, final_returns, scored_runs, with_variant
from varstudy.analysis.intervals import interval_estimates
from varstudy.analysis.layouts import LAYOUTS, Layout, order_methods, order_tasks, paper_label
from varstudy.analysis.variance import relative_std

AVERAGE = "avg"


@dataclass(frozen=True)
class MeanStdTable:
    """A paper table. `mean`, `std`: rows x (columns + avg); `n`: runs used per cell (no avg)."""

    name: str
    mean: pd.DataFrame
    std: pd.DataFrame
    n: pd.DataFrame
    expected: pd.DataFrame | None  # runs the study holds per cell (any status); None without runs frame
    scores: pd.DataFrame  # the final returns used: row, column, run_id, seed, frame, mean_return
    notes: tuple[str, ...]
    frame: int | None
    ddof: int

    @property
    def convention(self) -> str:
        """The statement every rendering prints under the table."""
        where = (
            "its last evaluation"
            if self.frame is None
            else f"its last evaluation at or before frame {self.frame}"
        )
        kind = "population std (ddof=0, as the paper)" if self.ddof == 0 else "sample std (ddof=1)"
        return (f"score of a run = mean return over the episodes of {where}; mean and {kind} over runs; "
                f"n = runs per cell; avg = mean over the columns")


def cell_labels(final: pd.DataFrame, layout: Layout, runs: pd.DataFrame | None,
                labels: Mapping[str, str] | None = None) -> pd.DataFrame:
    """Add `row` and `column` labels to a final-returns (or runs) frame for this table's layout.

    A row is named as the paper names it in this table (`paper_label`: 'ac'), else by the method's
    `labels` entry (experiments.yaml's `label:`), else by the method's name."""
    frame = with_variant(final)
    names = frame["method"].map(lambda m: paper_label(m, layout) or (labels or {}).get(m, m))
    if layout.columns_by == "lr":
        column = frame["variant"].where(frame["variant"] != "", other=_lr_labels(frame, runs))
        row = names
    elif layout.columns_by is not None:
        column, row = _agent_field_labels(frame, runs, layout.columns_by), names
    else:
        column = frame["task"]
        # a method's variant is named in its row only where the method has several variants
        several = frame.groupby("method")["variant"].transform("nunique") > 1
        row = names.where(~several | (frame["variant"] == ""), names + " " + frame["variant"])
    return frame.assign(row=row.astype(str), column=column.astype(str))


def _lr_labels(frame: pd.DataFrame, runs: pd.DataFrame | None) -> pd.Series:
    if "lr" in frame.columns:
        lrs = frame["lr"]
    elif runs is not None and "lr" in runs.columns:
        lrs = frame["run_id"].map(runs.set_index("run_id")["lr"])
    else:
        return pd.Series("lr=default", index=frame.index)
    return lrs.map(lambda v: "lr=default" if pd.isna(v) else f"lr={float(v):g}")


SWEPT_LABELS = {"action_penalty": "lambda"}  # the paper's symbol for a swept agent field


def _agent_field_labels(frame: pd.DataFrame, runs: pd.DataFrame | None, name: str) -> pd.Series:
    """'lambda=1e-06' per row: the agent field `name` of each run's stored config (the runs frame's)."""
    if runs is None or "config" not in runs.columns:
        raise AnalysisError(f"a column per {name} needs the runs frame with each run's config")
    values = runs.set_index("run_id")["config"].map(
        lambda text: (json.loads(text) if isinstance(text, str) else text or {}).get("agent", {}).get(name))
    label = SWEPT_LABELS.get(name, name)
    return (
        frame["run_id"]
        .map(values)
        .map(lambda v: f"{label}=default" if v is None else f"{label}={float(v):g}")
    )


def _column_order(columns: list[str], layout: Layout) -> list[str]:
    if layout.columns_by is None:
        return order_tasks(columns, layout)

    def lr_value(label: str) -> float:
        try:
            return float(label.split("=", 1)[1])
        except (IndexError, ValueError):
            return float("inf")

    return sorted(set(columns), key=lambda c: (lr_value(c), c))


def mean_std_table(
    evals: pd.DataFrame,
    runs: pd.DataFrame | None = None,
    *,
    name: str,
    frame: int | None = None,
    ddof: int = 0,
    labels: Mapping[str, str] | None = None,
) -> MeanStdTable:
    """Build the table `name` (one of layouts.MEAN_STD_TABLES) from a study's evals (and runs);
    `labels` names rows by method (see `cell_labels`)."""
    if name not in LAYOUTS:
        raise AnalysisError(f"unknown table {name!r}; expected one of {', '.join(LAYOUTS)}")
    if ddof not in (0, 1):
        raise AnalysisError(f"ddof must be 0 or 1, got {ddof}")
    layout = LAYOUTS[name]
    final = scored_runs(final_returns(evals, frame), runs, frame)
    scores = cell_labels(final, layout, runs, labels)
    rows = _row_order(scores, layout)
    columns = _column_order(list(scores["column"].unique()), layout)
    grouped = scores.groupby(["row", "column"])["mean_return"]
    mean = grouped.mean().unstack().reindex(index=rows, columns=columns)
    std = grouped.agg(lambda s: float(np.std(s.to_numpy(), ddof=ddof)) if len(s) > ddof else np.nan)
    std = std.unstack().reindex(index=rows, columns=columns)
    n = grouped.size().unstack().reindex(index=rows, columns=columns).fillna(0).astype(int)
    expected = _expected(runs, layout, rows, columns, labels)
    notes = _notes(n, expected, runs, layout, scores, frame, labels)
    if layout.note:
        notes.insert(0, layout.note)
    if layout.average:
        mean[AVERAGE] = mean[columns].mean(axis=1, skipna=False)
        std[AVERAGE] = std[columns].mean(axis=1, skipna=False)
        for row in rows:
            if n.loc[row].eq(0).any():
                notes.append(f"{row}: avg left empty (a column has no runs)")
    keep = ["row", "column", "run_id", "seed", "frame", "mean_return"]
    return MeanStdTable(name, mean, std, n, expected, scores[keep].reset_index(drop=True),
                        tuple(notes), frame, ddof)


def _row_order(scores: pd.DataFrame, layout: Layout) -> list[str]:
    """Rows are 'method' or 'method variant': the paper's method order, then the variant."""
    methods = order_methods(scores["method"].unique(), layout)
    pairs = scores[["method", "variant", "row"]].drop_duplicates()
    pairs = pairs.assign(rank=pairs["method"].map({m: i for i, m in enumerate(methods)}))
    return list(dict.fromkeys(pairs.sort_values(["rank", "variant"], kind="stable")["row"]))


def _train_runs(runs: pd.DataFrame) -> pd.DataFrame:
    """The training runs of a runs frame (evaluate runs hold the random-action study)."""
    if "kind" not in runs.columns:
        return runs
    return runs[runs["kind"].fillna("train") == "train"]


def _expected(runs: pd.DataFrame | None, layout: Layout, rows: list[str],
              columns: list[str], labels: Mapping[str, str] | None) -> pd.DataFrame | None:
    if runs is None:
        return None
    labelled = cell_labels(_train_runs(runs), layout, runs, labels)
    counts = labelled.groupby(["row", "column"]).size().unstack()
    return counts.reindex(index=rows, columns=columns).fillna(0).astype(int)


def _notes(
    n: pd.DataFrame,
    expected: pd.DataFrame | None,
    runs: pd.DataFrame | None,
    layout: Layout,
    scores: pd.DataFrame,
    frame: int | None,
    labels: Mapping[str, str] | None,
) -> list[str]:
    """Per-cell flags: fewer runs than the study holds (with their statuses), or uneven run counts."""
    notes: list[str] = []
    statuses = None
    if runs is not None:
        labelled = cell_labels(_train_runs(runs), layout, runs, labels)
        statuses = labelled[~labelled["run_id"].isin(scores["run_id"])]
    for row in n.index:
        for column in n.columns:
            used = int(n.loc[row, column])
            total = int(expected.loc[row, column]) if expected is not None else used
            if used < total and statuses is not None:
                cell = statuses[(statuses["row"] == row) & (statuses["column"] == column)]
                counts = (
                    cell["status"].replace({"done": "done without an evaluation in range"}).value_counts()
                )
                why = ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
                notes.append(f"{row} / {column}: {used} of {total} runs ({why or 'no evaluation'})")
    if runs is not None and "status" in runs.columns:
        status = runs.drop_duplicates("run_id").set_index("run_id")["status"]
        diverged = scores[scores["run_id"].map(status).eq("diverged").to_numpy()]
        for (row, column), cell in diverged.groupby(["row", "column"]):
            first, last = int(cell["frame"].min()), int(cell["frame"].max())
            notes.append(f"{row} / {column}: {len(cell)} of {int(n.loc[row, column])} runs diverged, scored "
                         f"at their last evaluation (frame {first}..{last})")
    counts = {int(v) for v in n.to_numpy().ravel() if v > 0}
    if len(counts) > 1:
        notes.append(f"run counts differ between cells ({', '.join(map(str, sorted(counts)))}): see n")
    if frame is not None:
        early = scores[scores["frame"] < scores["frame"].max()]
        for (row, column), cell in early.groupby(["row", "column"]):
            notes.append(f"{row} / {column}: {len(cell)} run(s) scored at an earlier evaluation "
                         f"(frame {int(cell['frame'].min())}..{int(cell['frame'].max())})")
    return notes


def rel_std_table(evals: pd.DataFrame, runs: pd.DataFrame | None = None, *, frame: int | None = None,
                  ddof: int = 0) -> pd.DataFrame:
    """Tasks ranked by relative std sigma/mu of the final return (the appendix table).

    Returns one row per (method, task): method, task, rel_std, mean, std, n, frame (the latest
    evaluation frame used), sorted by rel_std descending.
    """
    final = scored_runs(final_returns(evals, frame), runs, frame)
    out = relative_std(final, ddof)
    used = final.groupby(["method", "task"])["frame"].max().rename("frame").reset_index()
    out = out.merge(used, on=["method", "task"])
    return out.sort_values(["rel_std", "task"], ascending=[False, True], kind="stable").reset_index(drop=True)


def table_intervals(table: MeanStdTable, *, seed: int = 0, reps: int = 1000,
                    statistics: tuple[str, ...] = ("mean", "std", "iqm")) -> dict[tuple[str, str], dict]:
    """Stratified-bootstrap CIs per cell {(row, column): {statistic: Interval}} (seeded rliable).

    The avg column is a (runs x columns) bootstrap, computed only where every column of the row has
    the same number of runs (rliable's layout); otherwise it is absent.
    """
    cells: dict[str, np.ndarray] = {}
    for (row, column), cell in table.scores.groupby(["row", "column"]):
        cells[f"{row}\x1f{column}"] = cell.sort_values("seed")["mean_return"].to_numpy()[:, None]
    columns = [c for c in table.n.columns]
    for row in table.n.index:
        counts = set(table.n.loc[row, columns])
        if AVERAGE in table.mean.columns and len(counts) == 1 and 0 not in counts:
            cells[f"{row}\x1f{AVERAGE}"] = np.hstack([cells[f"{row}\x1f{c}"] for c in columns])
    estimates = interval_estimates(cells, statistics, seed=seed, reps=reps, ddof=table.ddof)
    return {tuple(key.split("\x1f")): value for key, value in estimates.items()}  # type: ignore[misc]
