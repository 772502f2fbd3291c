"""Reseed correlation (figure reseed, figure correlation over time).

Pairs are runs of one method and task that share `init_seed` and `data_seed` (network
initialisation and seed-frame experience) and differ in `seed`. At each evaluation frame the
Pearson correlation is taken across pairs between the first and the second run of each pair;
the per-task summary averages that correlation over every evaluation frame, frame 0 included.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from varstudy.analysis.frames import AnalysisError, eval_curves

PAIR_KEYS = ["method", "task", "init_seed", "data_seed"]


def pair_runs(curves: pd.DataFrame) -> pd.DataFrame:
    """Label each curve row with its pair and its side (0, 1): pairs share init_seed and data_seed.

    Groups with more than two runs are split into consecutive pairs by seed; a lone run is dropped.
    """
    missing = [c for c in ("init_seed", "data_seed") if c not in curves.columns]
    if missing:
        raise AnalysisError(f"reseed correlation needs column(s) {', '.join(missing)} in the evals frame")
    runs = curves[[*PAIR_KEYS, "run_id", "seed"]].drop_duplicates("run_id")
    runs = runs.sort_values([*PAIR_KEYS, "seed"], kind="stable")
    position = runs.groupby(PAIR_KEYS).cumcount()
    size = runs.groupby(PAIR_KEYS)["run_id"].transform("size")
    runs = runs.assign(side=position % 2, pair=position // 2)
    runs = runs[position < size - size % 2]  # drop the odd run out
    return curves.merge(runs[["run_id", "side", "pair"]], on="run_id")


def correlation_over_time(evals: pd.DataFrame) -> pd.DataFrame:
    """Pearson r across pairs at each evaluation frame: method, task, frame, r, pairs.

    Frames where fewer than 3 pairs have both runs evaluated, or a side has zero variance, get NaN.
    """
    paired = pair_runs(eval_curves(evals))
    keys = ["method", "task", "init_seed", "data_seed", "pair", "frame"]
    wide = paired.pivot_table(index=keys, columns="side", values="mean_return").dropna()
    rows = []
    for (method, task, frame), group in wide.groupby(level=["method", "task", "frame"]):
        x, y = group[0].to_numpy(), group[1].to_numpy()
        rows.append({"method": method, "task": task, "frame": frame, "r": pearson(x, y), "pairs": len(x)})
    return pd.DataFrame(rows, columns=["method", "task", "frame", "r", "pairs"])


def pearson(x: np.ndarray, y: np.ndarray) -> float:
    """Pearson correlation, NaN when undefined (fewer than 3 points or a constant side)."""
    if len(x) < 3 or np.std(x) == 0 or np.std(y) == 0:
        return float("nan")
    return float(np.corrcoef(x, y)[0, 1])


def reseed_correlation(evals: pd.DataFrame) -> pd.DataFrame:
    """Per (method, task): r averaged over every evaluation frame (frame 0 included: "this correlation,
    averaged across all timesteps"), its std and the number of frames where r is defined."""
    over_time = correlation_over_time(evals).dropna(subset=["r"])
    grouped = over_time.groupby(["method", "task"])
    out = grouped["r"].agg(mean_r="mean", std_r="std", frames="size")
    out["pairs"] = grouped["pairs"].max()
    return out.reset_index()
