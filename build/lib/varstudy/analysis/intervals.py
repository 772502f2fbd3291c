"""The one place rliable is called, always seeded.

rliable's bootstrap draws indices from NumPy's *global* generator whatever `random_state` says
(`library.StratifiedBootstrap`), so every call here runs inside `pinned_global_rng(seed)`: the global
state is set from the report's seed and restored afterwards. The same database and seed give the
same intervals, and nothing else in the process sees its global RNG moved.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

DEFAULT_REPS = 2000


@contextlib.contextmanager
def pinned_global_rng(seed: int) -> Iterator[None]:
    """Seed NumPy's global generator for the block, then put the previous state back."""
    saved = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(saved)


def _aggregates(ddof: int) -> dict[str, Callable[[np.ndarray], np.ndarray]]:
    """mean/iqm/median are rliable's; std is the across-run std per task, averaged over tasks."""
    from rliable import metrics

    return {
        "mean": lambda s: np.array([metrics.aggregate_mean(s)]),
        "iqm": lambda s: np.array([metrics.aggregate_iqm(s)]),
        "median": lambda s: np.array([metrics.aggregate_median(s)]),
        "std": lambda s: np.array([np.mean(np.std(s, axis=0, ddof=ddof))]),
    }


@dataclass(frozen=True, slots=True)
class Interval:
    """A point estimate with its (lower, upper) bootstrap interval."""

    point: float
    low: float
    high: float


def interval_estimates(scores: Mapping[str, np.ndarray], statistics: Sequence[str] = ("mean", "std", "iqm"),
                       *, seed: int = 0, reps: int = DEFAULT_REPS, size: float = 0.95,
                       ddof: int = 0) -> dict[str, dict[str, Interval]]:
    """Stratified bootstrap CIs: {method: {statistic: Interval}} for scores {method: (runs x tasks)}.

    `std` is the mean over tasks of the across-run std (ddof); mean/iqm/median are rliable's.
    Each statistic is bootstrapped under its own pinned seed (seed + its position).
    """
    from rliable import library

    functions = _aggregates(ddof)
    out: dict[str, dict[str, Interval]] = {m: {} for m in scores}
    for offset, name in enumerate(statistics):
        with pinned_global_rng(seed + offset):
            points, cis = library.get_interval_estimates(dict(scores), functions[name], reps=reps,
                                                         confidence_interval_size=size)
        for method in scores:
            out[method][name] = Interval(float(points[method][0]), float(cis[method][0, 0]),
                                         float(cis[method][1, 0]))
    return out


def performance_profiles(scores: Mapping[str, np.ndarray], taus: np.ndarray, *, seed: int = 0,
                         reps: int = DEFAULT_REPS) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """rliable score distributions: ({method: P(score > tau)}, {method: (2 x len(taus)) CIs})."""
    from rliable import library

    with pinned_global_rng(seed):
        return library.create_performance_profile(dict(scores), taus, reps=reps)


def probability_of_improvement(x: np.ndarray, y: np.ndarray, *, seed: int = 0,
                               reps: int = DEFAULT_REPS) -> Interval:
    """P(X > Y) averaged over tasks (rliable), for x (runs_x x tasks), y (runs_y x tasks)."""
    from rliable import library, metrics

    def func(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.array([metrics.probability_of_improvement(a, b)])

    with pinned_global_rng(seed):
        points, cis = library.get_interval_estimates({"x,y": (x, y)}, func, reps=reps)
    return Interval(float(points["x,y"][0]), float(cis["x,y"][0, 0]), float(cis["x,y"][1, 0]))
