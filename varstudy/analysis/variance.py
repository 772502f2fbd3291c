"""Evaluation variance (the paper's appendix): algorithm variance vs sample variance, per task.

With runs i in R and evaluation episodes j in S, Var(perf) = sigma_alg^2/|R| + sigma_sample^2/(|R||S|)
(equation eval_var). Estimates from one evaluation per run with |S| episodes each:
  sample = mean over runs of the variance of that run's episode returns (ddof=1: unbiased);
  alg    = variance of the run means (ddof=1) minus sample/|S| (unbiased for E[(mu_i - mu)^2]);
  gain   = sqrt((alg + sample/10) / (alg + sample/100)): how much the std of the run score
           shrinks going from 10 to 100 episodes (equation eval_var_possible_improvement).
`alg_raw` (the plain variance of run means) is kept beside it. With ddof=0 both terms become the
within/between parts of the law of total variance, whose sum is exactly the pooled variance.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from varstudy.analysis.frames import AnalysisError, require, scored_runs


def last_evaluation(evals: pd.DataFrame, frame: int | None = None) -> pd.DataFrame:
    """Each run's episodes of its last evaluation at or before `frame` (p = 0 evaluations only)."""
    evals = require(evals, "evals")
    mask = np.ones(len(evals), dtype=bool)
    if "random_action_prob" in evals.columns:
        mask = np.isclose(np.nan_to_num(evals["random_action_prob"].to_numpy(dtype=float)), 0.0)
    if frame is not None:
        mask &= evals["frame"].to_numpy() <= frame
    small = evals.loc[mask, ["run_id", "frame"]]  # filter on two columns: the frame may be 2M rows
    last = small.groupby("run_id", sort=False)["frame"].transform("max").to_numpy()
    return evals.loc[small.index[small["frame"].to_numpy() == last], ["run_id", "method", "task", "frame",
                                                                       "episode_return"]]


def decompose(returns: pd.DataFrame, ddof: int = 1) -> dict[str, float]:
    """Split the variance of per-episode returns of one task into algorithm and sample parts.

    Args:
      returns: rows of one task's final evaluation: run_id, episode_return (>= 2 episodes per run).
    Returns: sample, alg, alg_raw, total (pooled variance), runs, episodes (per run, min), gain.
    """
    per_run = returns.groupby("run_id")["episode_return"]
    sizes = per_run.size()
    if sizes.min() < 2:
        raise AnalysisError(
            "the evaluation-variance decomposition needs >= 2 episodes per evaluation; "
            f"{int((sizes < 2).sum())} run(s) have {int(sizes.min())} (evaluate with budget.eval_episodes "
            ">= 2; imported curves hold only each evaluation's mean)"
        )
    sample = float(per_run.var(ddof=ddof).mean())
    means = per_run.mean().to_numpy()
    alg_raw = float(np.var(means, ddof=ddof)) if len(means) > ddof else float("nan")
    episodes = float(sizes.mean())
    alg = alg_raw - sample / episodes if ddof == 1 else alg_raw
    total = float(np.var(returns["episode_return"].to_numpy(), ddof=0))
    return {"sample": sample, "alg": alg, "alg_raw": alg_raw, "total": total, "runs": len(means),
            "episodes": int(sizes.min()), "gain": gain_from_more_episodes(alg, sample)}


def gain_from_more_episodes(alg: float, sample: float, few: int = 10, many: int = 100) -> float:
    """sqrt((alg + sample/few) / (alg + sample/many)): equation eval_var_possible_improvement."""
    alg = max(alg, 0.0)
    denominator = alg + sample / many
    return float(np.sqrt((alg + sample / few) / denominator)) if denominator > 0 else float("nan")


def eval_variance_table(evals: pd.DataFrame, runs: pd.DataFrame | None = None, *,
                        frame: int | None = None, ddof: int = 1) -> pd.DataFrame:
    """One row per (method, task): sample, alg, alg_raw, total, runs, episodes, gain."""
    final = scored_runs(last_evaluation(evals, frame), runs, frame)
    rows = [{"method": method, "task": task, **decompose(group, ddof)}
            for (method, task), group in final.groupby(["method", "task"])]
    return pd.DataFrame(rows)


def relative_std(final: pd.DataFrame, ddof: int = 0) -> pd.DataFrame:
    """sigma/mu per (method, task) of a final-returns frame: method, task, rel_std, mean, std, n."""
    grouped = final.groupby(["method", "task"])["mean_return"]
    out = grouped.agg(mean="mean", n="size")
    out["std"] = grouped.agg(lambda s: float(np.std(s.to_numpy(), ddof=ddof)) if len(s) > ddof else np.nan)
    out["rel_std"] = out["std"] / out["mean"]
    return out.reset_index()[["method", "task", "rel_std", "mean", "std", "n"]]
