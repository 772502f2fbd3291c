"""One study's runs against another study's, at the evaluation frames both have.

The question "does our agent learn as the published one does?" is answered per task and frame:
the reference study's runs give a distribution (n, mean, std, min, max) and each of our runs is
placed in it, by its percentile and by whether it lies within the reference's [min, max].

Only frames that both studies evaluated are compared (the published DrQ-v2 curves are evaluated
every 20,000 frames, our runs every 10,000: they meet at 0, 20,000, 40,000, ...); nothing is
interpolated. A run's return at a frame is the mean over that evaluation's episodes
(`frames.eval_curves`). Only runs whose status counts (`frames.usable_runs`) are used on both sides.

Percentile of a return x among reference values r_1..r_n: 100 * (#{r_i < x} + #{r_i = x} / 2) / n
(scipy's `percentileofscore(kind="mean")`): 50 when x equals every reference value.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from varstudy.analysis.frames import AnalysisError, eval_curves, usable_runs
from varstudy.vocabulary import IN_PROGRESS

WITHIN, BELOW, ABOVE = "within", "below min", "above max"


@dataclass(frozen=True)
class AgainstResult:
    """`rows`: one row per task x common frame x our run (columns in `COLUMNS`); `reference` and
    `ours`: the curves drawn by the figure (eval_curves layout); `notes`: what was left out."""

    rows: pd.DataFrame
    reference: pd.DataFrame
    ours: pd.DataFrame
    notes: tuple[str, ...]


COLUMNS = ("task", "frame", "ref_n", "ref_mean", "ref_std", "ref_min", "ref_max", "method", "seed", "return",
           "ref_below", "percentile", "verdict")


def percentile_in(reference: np.ndarray, value: float) -> float:
    """Mid-rank percentile of `value` among `reference` (see the module docstring)."""
    below = float(np.sum(reference < value))
    equal = float(np.sum(reference == value))
    return 100.0 * (below + equal / 2.0) / len(reference)


def verdict(value: float, low: float, high: float) -> str:
    if not np.isfinite(value):
        return "not finite"
    return BELOW if value < low else ABOVE if value > high else WITHIN


# curves compared frame by frame with runs that trained to the end: a diverged run's curve stops where it
# diverged (the tables count it, at its last evaluation; here it is not compared)
COMPARED_STATUS = ("done",)


def _curves(evals: pd.DataFrame, runs: pd.DataFrame | None, tasks: Sequence[str] | None,
            statuses: Sequence[str] = COMPARED_STATUS) -> pd.DataFrame:
    curves = eval_curves(evals)
    usable = usable_runs(runs, statuses)
    if usable is not None:
        curves = curves[curves["run_id"].isin(usable)]
    if tasks is not None:
        curves = curves[curves["task"].isin(set(tasks))]
    return curves.reset_index(drop=True)


def compare_against(evals: pd.DataFrame, reference_evals: pd.DataFrame, runs: pd.DataFrame | None = None,
                    reference_runs: pd.DataFrame | None = None, *, tasks: Sequence[str] | None = None,
                    ddof: int = 0, names: tuple[str, str] = ("ours", "reference"),
                    in_progress: bool = False) -> AgainstResult:
    """Place each of our runs (`evals`) in the reference runs' distribution at every common frame.

    `evals` / `reference_evals`: load_evals-layout frames (one row per evaluation episode, or one per
    evaluation holding its mean); `runs` / `reference_runs`: their runs frames (statuses), optional.
    `ddof` is the std's (0: population, the report's default). `in_progress`: our unfinished runs
    count too (`evals` then holds their latest attempts' evaluations), each named in a note. Raises
    AnalysisError when the two have no task, or no frame of a shared task, in common.
    """
    statuses = (*COMPARED_STATUS, *IN_PROGRESS) if in_progress else COMPARED_STATUS
    ours, reference = _curves(evals, runs, tasks, statuses), _curves(reference_evals, reference_runs, tasks)
    common_tasks = sorted(set(ours["task"]) & set(reference["task"]))
    if not common_tasks:
        raise AnalysisError(f"no task has finished runs in both {names[0]} ({_listed(ours['task'])}) and "
                            f"{names[1]} ({_listed(reference['task'])})")
    notes = _left_out_tasks(ours, reference, common_tasks, names)
    rows = []
    for task in common_tasks:
        mine, theirs = ours[ours["task"] == task], reference[reference["task"] == task]
        frames = sorted(set(mine["frame"]) & set(theirs["frame"]))
        only = sorted(set(mine["frame"]) - set(theirs["frame"]))
        if only:
            notes.append(f"{task}: frames only {names[0]} evaluated, not compared: {_frames(only)}")
        for frame in frames:
            rows += _frame_rows(
                task, frame, mine[mine["frame"] == frame], theirs[theirs["frame"] == frame], ddof
            )
    if not rows:
        raise AnalysisError(
            f"{names[0]} and {names[1]} share no evaluation frame on {', '.join(common_tasks)}"
        )
    notes += _summaries(pd.DataFrame(rows, columns=list(COLUMNS)))
    if in_progress and runs is not None:
        notes += _unfinished(ours, runs)
    methods = sorted(set(reference["method"]))
    if len(methods) > 1:
        notes.insert(0, f"{names[1]} pools the methods {', '.join(methods)}")
    keep = ours["task"].isin(common_tasks), reference["task"].isin(common_tasks)
    return AgainstResult(pd.DataFrame(rows, columns=list(COLUMNS)), reference[keep[1]].reset_index(drop=True),
                         ours[keep[0]].reset_index(drop=True), tuple(notes))


def _frame_rows(task: str, frame: int, mine: pd.DataFrame, theirs: pd.DataFrame, ddof: int) -> list[dict]:
    values = theirs["mean_return"].to_numpy(dtype=float)
    values = values[np.isfinite(values)]
    if len(values) == 0:
        return []
    std = float(np.std(values, ddof=ddof)) if len(values) > ddof else float("nan")
    low, high = float(values.min()), float(values.max())
    reference = {"task": task, "frame": int(frame), "ref_n": len(values), "ref_mean": float(values.mean()),
                 "ref_std": std, "ref_min": low, "ref_max": high}
    rows = []
    for run in mine.sort_values(["method", "seed", "run_id"]).itertuples(index=False):
        value = float(run.mean_return)
        finite = bool(np.isfinite(value))
        rows.append({**reference, "method": run.method, "seed": int(run.seed), "return": value,
                     "ref_below": int(np.sum(values < value)) if finite else None,
                     "percentile": percentile_in(values, value) if finite else float("nan"),
                     "verdict": verdict(value, low, high)})
    return rows


def _summaries(rows: pd.DataFrame) -> list[str]:
    """One line per task and frame: how many of our runs lie within the reference range."""
    lines = []
    for (task, frame), cell in rows.groupby(["task", "frame"], sort=True):
        within = int((cell["verdict"] == WITHIN).sum())
        lines.append(f"{task} at frame {frame}: {within} of {len(cell)} run(s) within the reference "
                     f"range (median percentile {float(np.nanmedian(cell['percentile'])):.0f})"
                     if cell["percentile"].notna().any() else f"{task} at frame {frame}: no finite return")
    return lines


def _left_out_tasks(ours: pd.DataFrame, reference: pd.DataFrame, common: list[str],
                    names: tuple[str, str]) -> list[str]:
    only = sorted(set(ours["task"]) - set(common))
    return [f"tasks only {names[0]} has, not compared: {', '.join(only)}"] if only else []


def _listed(tasks: pd.Series) -> str:
    names = sorted(set(tasks))
    return ", ".join(names) if names else "none"


def _frames(frames: list[int]) -> str:
    shown = ", ".join(str(int(f)) for f in frames[:8])
    return shown + (f", ... ({len(frames)} in all)" if len(frames) > 8 else "")


def _unfinished(ours: pd.DataFrame, runs: pd.DataFrame) -> list[str]:
    """One note per unfinished run compared: provisional, read up to its latest evaluation."""
    shown = runs[runs["run_id"].isin(set(ours["run_id"])) & runs["status"].isin(IN_PROGRESS)]
    last = ours.groupby("run_id")["frame"].max()
    return [
        f"in progress: {run.task} seed {run.seed} has not finished ({run.status}, "
        f"{int(run.frames_done):,} frames trained); its latest attempt's evaluations up to frame "
        f"{int(last[run.run_id]):,} are compared"
        for run in shown.drop_duplicates("run_id").sort_values(["task", "seed"]).itertuples(index=False)
    ]
