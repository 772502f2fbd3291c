"""Reliability metrics of Chan et al. 2020 ("Measuring the reliability of RL algorithms").

Across runs (of the final returns of one method on one task):
  dispersion across runs (DR) = inter-quartile range of the final returns;
  risk across runs (RR)       = CVaR_alpha: mean of the worst ceil(alpha * n) final returns.
Across time (within each run, on its evaluation curve, detrended by first differences):
  dispersion across time (DT) = IQR of the run's successive differences;
  risk across time (RT)       = CVaR_alpha of those differences (the worst drops);
each summarised by the median over runs. Higher DR/DT = less reliable; lower RR/RT = riskier.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from varstudy.analysis.frames import by_variant, eval_curves, final_returns, usable_runs


def iqr(values: np.ndarray) -> float:
    """Inter-quartile range (linear interpolation of the quartiles, NumPy's default)."""
    if len(values) == 0:
        return float("nan")
    q75, q25 = np.percentile(values, [75, 25])
    return float(q75 - q25)


def cvar(values: np.ndarray, alpha: float = 0.1) -> float:
    """Conditional value at risk of the lower tail: the mean of the worst ceil(alpha * n) values."""
    if len(values) == 0:
        return float("nan")
    worst = max(1, math.ceil(alpha * len(values)))
    return float(np.mean(np.sort(values)[:worst]))


def _across_time(curve: np.ndarray, alpha: float) -> tuple[float, float]:
    diffs = np.diff(curve)
    if len(diffs) == 0:
        return float("nan"), float("nan")
    return iqr(diffs), cvar(diffs, alpha)


def reliability_table(evals: pd.DataFrame, runs: pd.DataFrame | None = None, *, frame: int | None = None,
                      alpha: float = 0.1, curves: pd.DataFrame | None = None) -> pd.DataFrame:
    """One row per (method, task): n, dispersion_runs, risk_runs, dispersion_time, risk_time.

    `curves`: an evals frame with every evaluation (default `evals`), when `evals` holds only the
    final ones (each run's last evaluation at or before `frame`)."""
    usable = usable_runs(runs)
    final = by_variant(final_returns(evals, frame))
    curves = eval_curves(evals if curves is None else curves)
    if frame is not None:
        curves = curves[curves["frame"] <= frame]
    if usable is not None:
        final, curves = final[final["run_id"].isin(usable)], curves[curves["run_id"].isin(usable)]
    per_run = [(run_id, *_across_time(c.sort_values("frame")["mean_return"].to_numpy(), alpha))
               for run_id, c in curves.groupby("run_id")]
    time = pd.DataFrame(per_run, columns=["run_id", "dt", "rt"])
    final = final.merge(time, on="run_id", how="left")
    rows = []
    for (method, task), cell in final.groupby(["method", "task"]):
        returns = cell["mean_return"].to_numpy()
        rows.append({"method": method, "task": task, "n": len(cell), "dispersion_runs": iqr(returns),
                     "risk_runs": cvar(returns, alpha), "dispersion_time": float(cell["dt"].median()),
                     "risk_time": float(cell["rt"].median())})
    return pd.DataFrame(rows)
