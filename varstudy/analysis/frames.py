"""The one frame layout the analysis reads, and the adapters every statistic starts from.

The store's loaders (`Store.load_runs/load_evals/load_episodes/load_traces`) hand the analysis tidy
pandas frames with the columns of varstudy/columns.py (the README's "Querying runs" names). Everything in
`varstudy.analysis` is a pure function of such frames: no SQL, no Ray, no torch.

Final-return convention (the paper's tables): a run's score at frame F is the mean over the episodes
of its last evaluation at or before F (F = None: its last evaluation). The frame actually used is
kept per run, so a report can say when a run stopped before F. Runs that finished count: `done` and
`diverged` (a diverged run's last evaluation is its score, and the tables say how many diverged).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
import pandas as pd

from varstudy.vocabulary import COMPLETED

# Columns the analysis actually needs from each frame (the rest may be absent in hand-made frames).
REQUIRED = {
    "evals": ("run_id", "method", "task", "seed", "frame", "episode", "episode_return"),
    "runs": ("run_id", "method", "task", "seed", "status"),
    "traces": ("run_id", "method", "task", "seed", "frame"),
    "episodes": ("run_id", "method", "task", "seed", "frame", "reward"),
}
# a run counts in a table once it finished: done, or diverged (the paper's tables are over every seed, and a
# run that diverged is one of them, scored at its last evaluation, as any run that stopped before a frame F)
USABLE_STATUS = COMPLETED


class AnalysisError(ValueError):
    """A frame that does not have what a statistic needs; the message names the column or cell."""


def require(frame: pd.DataFrame, kind: str, extra: Iterable[str] = ()) -> pd.DataFrame:
    """Check that `frame` has the columns of a `kind` frame (see REQUIRED); return it unchanged."""
    missing = [c for c in (*REQUIRED[kind], *extra) if c not in frame.columns]
    if missing:
        raise AnalysisError(f"{kind} frame lacks column(s) {', '.join(missing)}; "
                            f"expected the store's load_{kind} layout: {', '.join(REQUIRED[kind])}")
    return frame


def with_variant(frame: pd.DataFrame) -> pd.DataFrame:
    """Add an empty `variant` column where a hand-made frame has none (the store always has one)."""
    if "variant" in frame.columns:
        return frame.assign(variant=frame["variant"].fillna("").astype(str))
    return frame.assign(variant="")


META_COLUMNS = ("run_id", "method", "variant", "task", "seed", "init_seed", "data_seed")


def _p_mask(evals: pd.DataFrame, random_action_prob: float | None) -> np.ndarray:
    """Rows whose random-action probability is `random_action_prob` (None: every row)."""
    if random_action_prob is None or "random_action_prob" not in evals.columns:
        return np.ones(len(evals), dtype=bool)
    p = evals["random_action_prob"].to_numpy(dtype=float)
    return np.isclose(np.nan_to_num(p), random_action_prob)


def _select_p(evals: pd.DataFrame, random_action_prob: float | None) -> pd.DataFrame:
    evals = require(evals, "evals")
    mask = _p_mask(evals, random_action_prob)
    return evals if mask.all() else evals[mask]


def _reduce(evals: pd.DataFrame) -> pd.DataFrame:
    """Mean over episodes per (run, frame), then the run's metadata joined back (cheap: one row per run)."""
    grouped = evals.groupby(["run_id", "frame"], sort=True)["episode_return"]
    out = grouped.agg(n_episodes="size", mean_return="mean").reset_index()
    meta = [c for c in META_COLUMNS if c in evals.columns]
    runs = evals.drop_duplicates("run_id")[meta]
    out = with_variant(out.merge(runs, on="run_id", how="left"))
    return out[[*[c for c in (*META_COLUMNS,) if c in out.columns], "frame", "n_episodes", "mean_return"]]


def eval_curves(evals: pd.DataFrame, random_action_prob: float | None = 0.0) -> pd.DataFrame:
    """One row per run x evaluation: the mean return over that evaluation's episodes.

    Returns columns run_id, method, variant, task, seed, frame, n_episodes, mean_return (and
    init_seed/data_seed when present), sorted by run and frame. `random_action_prob` keeps only the
    evaluations with that p (None keeps all; the random-action study groups by it itself).
    """
    return _reduce(_select_p(evals, random_action_prob))


def final_returns(evals: pd.DataFrame, frame: int | None = None,
                  random_action_prob: float | None = 0.0) -> pd.DataFrame:
    """Each run's final return: the mean over the episodes of its last evaluation at or before `frame`.

    Returns one row per run with the eval_curves columns plus `frame` (the evaluation used).
    Runs without any evaluation at or before `frame` are absent (tables count them as missing).
    """
    evals = require(evals, "evals")
    mask = _p_mask(evals, random_action_prob)
    if frame is not None:
        mask &= evals["frame"].to_numpy() <= frame
    # pick the rows on three columns only: copying every column of a 2M-row frame is the slow part
    small = evals.loc[mask, ["run_id", "frame"]]
    last = small.groupby("run_id", sort=False)["frame"].transform("max").to_numpy()
    chosen = evals.loc[small.index[small["frame"].to_numpy() == last]]
    return _reduce(chosen).reset_index(drop=True)


def by_variant(final: pd.DataFrame) -> pd.DataFrame:
    """`method` labelled with its sweep variant ('baseline lr=0.001') where a run has one, so that
    per-cell statistics (seeds needed, reliability, outliers) never pool a sweep's values; a run
    without a variant keeps its method's name."""
    if "variant" not in final.columns:
        return final
    variant = final["variant"].fillna("").astype(str)
    if not (variant != "").any():
        return final
    labels = np.where(variant != "", final["method"].astype(str) + " " + variant, final["method"].astype(str))
    return final.assign(method=labels)


def usable_runs(runs: pd.DataFrame | None, statuses: Sequence[str] = USABLE_STATUS) -> set[str] | None:
    """Ids of the training runs whose status counts in a table (None without a runs frame: all count).

    Evaluate-kind runs (the random-action study) are never scored as training runs.
    """
    if runs is None:
        return None
    runs = require(runs, "runs")
    usable = runs["status"].isin(statuses)
    if "kind" in runs.columns:
        usable &= runs["kind"].fillna("train") == "train"
    return set(runs.loc[usable, "run_id"])


def scored_runs(final: pd.DataFrame, runs: pd.DataFrame | None, frame: int | None) -> pd.DataFrame:
    """Keep the rows of runs whose status counts (see `usable_runs`); an empty result is an error."""
    usable = usable_runs(runs)
    if usable is not None:
        final = final[final["run_id"].isin(usable)]
    if final.empty:
        raise AnalysisError(f"no finished run has an evaluation at or before frame {frame}")
    return final


def to_rliable(final: pd.DataFrame, methods: Sequence[str] | None = None,
               tasks: Sequence[str] | None = None, value: str = "mean_return") -> dict[str, np.ndarray]:
    """rliable's score dict: {method: array (runs x tasks)} from a final-returns frame.

    Runs are ordered by seed within a task. rliable needs as many runs in every task of a method;
    a ragged method raises AnalysisError naming the counts (never silently truncated).
    """
    methods = list(methods) if methods is not None else sorted(final["method"].unique())
    tasks = list(tasks) if tasks is not None else sorted(final["task"].unique())
    scores: dict[str, np.ndarray] = {}
    for method in methods:
        columns = []
        for task in tasks:
            cell = final[(final["method"] == method) & (final["task"] == task)].sort_values("seed")
            columns.append(cell[value].to_numpy(dtype=float))
        counts = {task: len(c) for task, c in zip(tasks, columns, strict=True)}
        if len(set(counts.values())) != 1 or 0 in counts.values():
            raise AnalysisError(f"method {method!r} has unequal runs per task {counts}; rliable needs a "
                                "(runs x tasks) array: select tasks with equal counts")
        scores[method] = np.stack(columns, axis=1)
    return scores
