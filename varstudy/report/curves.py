"""Learning curves as numbers: per task and method, the mean over runs at each evaluation frame, a
bootstrap band of that mean, and every run's own curve (the web view draws them; `learning-curves`
draws the same frame with matplotlib).

A run's value at a frame is the mean over that evaluation's episodes (analysis.frames' curves). The
band resamples runs with replacement (`reps` times, from `seed`: the same rows give the same band)
and takes the 2.5 and 97.5 percentiles of the resampled means; at a frame that one run reached the
band is that run's value.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import pandas as pd

from varstudy.analysis.frames import by_variant, eval_curves

BAND = (2.5, 97.5)  # percentiles of the bootstrap means: a 95% interval


@dataclass(frozen=True)
class Curve:
    """One method on one task: `frames` (sorted), `mean`, `low`, `high` per frame; `runs`: each run's
    (run_id, seed, frames, returns)."""

    task: str
    method: str
    frames: np.ndarray
    mean: np.ndarray
    low: np.ndarray
    high: np.ndarray
    runs: tuple[tuple[str, int, np.ndarray, np.ndarray], ...]


def curve_bands(evals: pd.DataFrame, *, reps: int = 200, seed: int = 0) -> list[Curve]:
    """Curves of every (task, method) of `evals` (load_evals layout, or one row per evaluation)."""
    curves = by_variant(eval_curves(evals))  # a sweep's variants apart, as the figure draws them
    rng = np.random.default_rng(seed)
    result = []
    for (task, method), cell in curves.groupby(["task", "method"], sort=True):
        wide = cell.pivot_table(index="run_id", columns="frame", values="mean_return", aggfunc="first")
        values = wide.to_numpy(dtype=float)  # runs x frames, NaN where a run has not evaluated yet
        low, high = _band(values, reps, rng)
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(values, axis=0)
        seeds = cell.drop_duplicates("run_id").set_index("run_id")["seed"]
        runs = tuple(
            (str(run), int(seeds[run]), group["frame"].to_numpy(), group["mean_return"].to_numpy(dtype=float))
            for run, group in cell.sort_values(["run_id", "frame"]).groupby("run_id", sort=True)
        )
        result.append(Curve(str(task), str(method), wide.columns.to_numpy(), mean, low, high, runs))
    return result


def _band(values: np.ndarray, reps: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Percentile band of the mean over rows (runs), per column, resampling the rows present there."""
    runs, frames = values.shape
    picks = rng.integers(0, runs, size=(reps, runs))
    resampled = values[picks]  # reps x runs x frames
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # "mean of empty slice": NaN, as intended
        means = np.nanmean(resampled, axis=1)  # a draw of only missing runs: NaN, skipped below
        low, high = np.nanpercentile(means, BAND, axis=0) if runs else (np.full(frames, np.nan),) * 2
    return np.asarray(low), np.asarray(high)
