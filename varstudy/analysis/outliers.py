"""Runs that failed to learn, with the evidence the paper points at (figure grid).

A run is an outlier when its final return is below `fraction` of its task's median final return
(per method). The evidence, from the traces of the early part of training (frames up to
`early_frames`): the actions saturate (median mean |a| >= `saturation`) and the actor gradients
vanish (median actor grad norm below `vanishing` x the median of the other runs of the task).
`separated_at` is the earliest evaluation frame from which the run's return stays below every
non-outlier run of the same task at every later evaluation.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from varstudy.analysis.frames import by_variant, eval_curves, final_returns, usable_runs

EARLY_FRAMES = 100_000  # the evidence reads traces at frames up to this
EVIDENCE_METRICS = ("mean_abs_action", "actor_grad_norm")  # the trace metrics the evidence reads


def _scored(evals: pd.DataFrame, runs: pd.DataFrame | None, fraction: float) -> pd.DataFrame:
    """Final returns of the usable runs with their task median and whether each is an outlier."""
    final = by_variant(final_returns(evals))
    usable = usable_runs(runs)
    if usable is not None:
        final = final[final["run_id"].isin(usable)]
    median = final.groupby(["method", "task"])["mean_return"].transform("median")
    return final.assign(task_median=median, outlier=final["mean_return"] < fraction * median)


def outlier_cells(
    evals: pd.DataFrame, runs: pd.DataFrame | None = None, *, fraction: float = 0.5
) -> list[str]:
    """Ids of the runs in a method x task cell that holds an outlier: the only runs whose curves and
    traces `find_outliers` reads (an outlier's evidence compares it with its cell's other runs)."""
    final = _scored(evals, runs, fraction)
    cells = final.loc[final["outlier"], ["method", "task"]].drop_duplicates()
    return sorted(final.merge(cells, on=["method", "task"])["run_id"])


def find_outliers(
    evals: pd.DataFrame,
    traces: pd.DataFrame | None = None,
    runs: pd.DataFrame | None = None,
    *,
    curves: pd.DataFrame | None = None,
    fraction: float = 0.5,
    early_frames: int = EARLY_FRAMES,
    saturation: float = 0.9,
    vanishing: float = 0.1,
) -> pd.DataFrame:
    """One row per outlier run: run_id, method, task, seed, final_return, task_median,
    early_mean_abs_action, early_actor_grad_norm, others_actor_grad_norm, saturated, vanishing_grad,
    separated_at. `evals` need only hold each run's last evaluation when `curves` (an evals frame with
    every evaluation of at least the `outlier_cells` runs) is given; `traces` need only those runs'."""
    final = _scored(evals, runs, fraction)
    early = _early_traces(traces, early_frames)
    curves = eval_curves(evals if curves is None else curves)
    rows = []
    for _, run in final[final["outlier"]].iterrows():
        peers = final[(final["method"] == run["method"]) & (final["task"] == run["task"])]
        rows.append({"run_id": run["run_id"], "method": run["method"], "task": run["task"],
                     "seed": run["seed"], "final_return": run["mean_return"],
                     "task_median": run["task_median"],
                     **_evidence(run, peers, early, saturation, vanishing),
                     "separated_at": _separated_at(curves, run["run_id"],
                                                   list(peers.loc[~peers["outlier"], "run_id"]))})
    columns = ["run_id", "method", "task", "seed", "final_return", "task_median", "early_mean_abs_action",
               "early_actor_grad_norm", "others_actor_grad_norm", "saturated", "vanishing_grad",
               "separated_at"]
    return pd.DataFrame(rows, columns=columns)


def _early_traces(traces: pd.DataFrame | None, early_frames: int) -> pd.DataFrame | None:
    """Per run: the median mean |a| and actor grad norm over traces at frames <= early_frames."""
    if traces is None or traces.empty:
        return None
    early = traces[traces["frame"] <= early_frames]
    return early.groupby("run_id")[["mean_abs_action", "actor_grad_norm"]].median()


def _evidence(run: pd.Series, peers: pd.DataFrame, early: pd.DataFrame | None, saturation: float,
              vanishing: float) -> dict[str, object]:
    if early is None or run["run_id"] not in early.index:
        return {"early_mean_abs_action": np.nan, "early_actor_grad_norm": np.nan,
                "others_actor_grad_norm": np.nan, "saturated": None, "vanishing_grad": None}
    own = early.loc[run["run_id"]]
    others = early.loc[early.index.isin(peers["run_id"]) & (early.index != run["run_id"]), "actor_grad_norm"]
    others_median = float(others.median()) if len(others) else np.nan
    return {"early_mean_abs_action": float(own["mean_abs_action"]),
            "early_actor_grad_norm": float(own["actor_grad_norm"]),
            "others_actor_grad_norm": others_median,
            "saturated": bool(own["mean_abs_action"] >= saturation),
            "vanishing_grad": bool(own["actor_grad_norm"] < vanishing * others_median)
            if np.isfinite(others_median) else None}


def _separated_at(curves: pd.DataFrame, run_id: str, others: list[str]) -> float:
    """The earliest frame from which `run_id` stays below every other run at every later frame."""
    if not others:
        return np.nan
    wide = curves[curves["run_id"].isin([run_id, *others])].pivot_table(
        index="frame", columns="run_id", values="mean_return").dropna()
    if wide.empty:
        return np.nan
    below = (wide[run_id] < wide[others].min(axis=1)).to_numpy()
    if not below[-1]:
        return np.nan
    # the start of the final all-True stretch
    start = len(below) - int(np.argmin(below[::-1])) if not below.all() else 0
    return float(wide.index[start])
