"""Comparing two methods properly, per task and overall.

- probability of improvement P(A > B) with its stratified-bootstrap interval (rliable, seeded
  through `intervals`), over the tasks both methods have with equal run counts;
- Mann-Whitney U rank test per task (two-sided) with effect sizes: the common-language effect
  size U/(n_a n_b) = P(A > B) + P(A = B)/2, and the rank-biserial correlation 2 CL - 1;
- AdaStop (Mathieu et al. 2023, the `adastop` package): a sequential permutation test replayed over
  the runs at hand in `interims` blocks; "continue" at the end means more seeds are needed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import stats

from varstudy.analysis.frames import AnalysisError, final_returns, to_rliable, usable_runs
from varstudy.analysis.intervals import Interval, probability_of_improvement


@dataclass(frozen=True)
class Comparison:
    """Per-task tests (`tasks`) and the overall probability of improvement (None if not computable)."""

    a: str
    b: str
    tasks: pd.DataFrame
    improvement: Interval | None
    notes: tuple[str, ...]


def rank_test(x: np.ndarray, y: np.ndarray) -> dict[str, float]:
    """Two-sided Mann-Whitney U of x vs y with common-language and rank-biserial effect sizes."""
    result = stats.mannwhitneyu(x, y, alternative="two-sided")
    common_language = float(result.statistic) / (len(x) * len(y))
    return {"u": float(result.statistic), "p_value": float(result.pvalue),
            "p_a_beats_b": common_language, "rank_biserial": 2 * common_language - 1}


ADASTOP_MAX_BLOCK = 33  # comb(66, 33) < 2**63 <= comb(68, 34)


def adastop_decision(x: np.ndarray, y: np.ndarray, *, interims: int = 2, alpha: float = 0.05,
                     seed: int = 0) -> str:
    """Replay AdaStop over x, y in `interims` equal blocks (more when a block would exceed
    ADASTOP_MAX_BLOCK runs): larger|smaller|equal|continue, or why not."""
    try:
        from adastop import MultipleAgentsComparator
    except ImportError as error:  # an optional dependency: say why instead of failing the report
        return f"unavailable ({error})"
    # adastop takes np.log of comb(2n, n) for a block of n runs, which overflows to a Python int that
    # numpy cannot take the log of once n > ADASTOP_MAX_BLOCK: more runs get more interims instead
    interims = max(interims, math.ceil(min(len(x), len(y)) / ADASTOP_MAX_BLOCK))
    per_block = min(len(x), len(y)) // interims
    if per_block < 2:
        return f"too few runs ({min(len(x), len(y))} < {2 * interims})"
    comparator = MultipleAgentsComparator(n=per_block, K=interims, B=10_000, alpha=alpha, seed=seed)
    for k in range(interims):
        upto = (k + 1) * per_block
        comparator.partial_compare({"a": np.asarray(x[:upto]), "b": np.asarray(y[:upto])}, verbose=False)
        if comparator.is_finished:
            break
    decision = next(iter(comparator.decisions.values()))
    return "continue (more seeds needed)" if decision == "continue" else str(decision)


def compare_methods(evals: pd.DataFrame, a: str, b: str, runs: pd.DataFrame | None = None, *,
                    frame: int | None = None, seed: int = 0, reps: int = 2000) -> Comparison:
    """Compare method `a` with method `b` on every task both have."""
    final = final_returns(evals, frame)
    usable = usable_runs(runs)
    if usable is not None:
        final = final[final["run_id"].isin(usable)]
    present = set(final["method"])
    for method in (a, b):
        if method not in present:
            raise AnalysisError(
                f"method {method!r} has no finished runs; present: {', '.join(sorted(present))}"
            )
    tasks = sorted(
        set(final.loc[final["method"] == a, "task"]) & set(final.loc[final["method"] == b, "task"])
    )
    rows = []
    for task in tasks:
        x = _values(final, a, task)
        y = _values(final, b, task)
        rows.append({"task": task, "n_a": len(x), "n_b": len(y), "mean_a": x.mean(), "mean_b": y.mean(),
                     **rank_test(x, y), "adastop": adastop_decision(x, y, seed=seed)})
    notes: list[str] = []
    try:
        scores = to_rliable(final, [a, b], tasks)
        improvement = probability_of_improvement(scores[a], scores[b], seed=seed, reps=reps)
    except AnalysisError as error:
        improvement = None
        notes.append(f"probability of improvement not computed: {error}")
    return Comparison(a, b, pd.DataFrame(rows), improvement, tuple(notes))


def _values(final: pd.DataFrame, method: str, task: str) -> np.ndarray:
    cell = final[(final["method"] == method) & (final["task"] == task)].sort_values("seed")
    return cell["mean_return"].to_numpy(dtype=float)
