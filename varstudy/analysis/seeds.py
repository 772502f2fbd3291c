"""How many seeds a claim needs, from the runs at hand.

The bootstrap distribution of the across-run std (resampling the final returns of one cell with
replacement, `reps` times, from a seeded generator) gives an interval for sigma. The number of seeds
for a mean with a two-sided `level` interval of total width `width` is ceil((2 z sigma / width)^2),
with sigma the observed std (and with the upper end of its interval, the cautious answer).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
from scipy import stats

from varstudy.analysis.frames import by_variant, final_returns, usable_runs


def bootstrap_std(values: np.ndarray, *, reps: int = 2000, seed: int = 0, ddof: int = 0) -> np.ndarray:
    """`reps` bootstrap replicates of the std of `values` (a seeded numpy Generator, no global state)."""
    rng = np.random.default_rng(seed)
    samples = rng.choice(values, size=(reps, len(values)), replace=True)
    return np.std(samples, axis=1, ddof=ddof)


def seeds_for_width(sigma: float, width: float, level: float = 0.95) -> int:
    """Seeds so that the normal interval of the mean, +-z sigma/sqrt(n), has total width <= width."""
    if width <= 0:
        raise ValueError(f"width must be positive, got {width}")
    z = float(stats.norm.ppf(0.5 + level / 2))
    return max(2, math.ceil((2 * z * sigma / width) ** 2))


def seeds_needed_table(evals: pd.DataFrame, runs: pd.DataFrame | None = None, *, frame: int | None = None,
                       width: float = 50.0, level: float = 0.95, reps: int = 2000,
                       seed: int = 0) -> pd.DataFrame:
    """Per (method, task): n, mean, std, the std's bootstrap interval, and seeds for `width`."""
    final = by_variant(final_returns(evals, frame))
    usable = usable_runs(runs)
    if usable is not None:
        final = final[final["run_id"].isin(usable)]
    rows = []
    for (method, task), cell in final.groupby(["method", "task"]):
        values = cell.sort_values("seed")["mean_return"].to_numpy()
        sigma = float(np.std(values))
        low, high = np.quantile(
            bootstrap_std(values, reps=reps, seed=seed), [(1 - level) / 2, (1 + level) / 2]
        )
        rows.append({"method": method, "task": task, "n": len(values), "mean": float(values.mean()),
                     "std": sigma, "std_low": float(low), "std_high": float(high),
                     "seeds_needed": seeds_for_width(sigma, width, level),
                     "seeds_needed_cautious": seeds_for_width(float(high), width, level)})
    return pd.DataFrame(rows)
