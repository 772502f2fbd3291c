"""Variance decomposition, reseed correlation, reliability, seeds needed: checked against hand values."""

import numpy as np
import pandas as pd
import pytest

from tests.frames_helpers import evals_frame
from varstudy.analysis.correlation import correlation_over_time, reseed_correlation
from varstudy.analysis.outliers import find_outliers
from varstudy.analysis.reliability import cvar, iqr, reliability_table
from varstudy.analysis.seeds import bootstrap_std, seeds_for_width, seeds_needed_table
from varstudy.analysis.variance import decompose, eval_variance_table, gain_from_more_episodes


def test_decomposition_by_hand_and_the_exact_total_variance_identity():
    returns = pd.DataFrame({"run_id": ["a"] * 3 + ["b"] * 3, "episode_return": [1.0, 2, 3, 5, 7, 9]})
    parts = decompose(returns, ddof=1)
    assert parts["sample"] == pytest.approx((1 + 4) / 2)  # within-run variances 1 and 4
    assert parts["alg_raw"] == pytest.approx(np.var([2, 7], ddof=1))  # 12.5
    assert parts["alg"] == pytest.approx(12.5 - 2.5 / 3)
    exact = decompose(returns, ddof=0)  # law of total variance: between + within = pooled, exactly
    assert exact["alg"] + exact["sample"] == pytest.approx(np.var([1, 2, 3, 5, 7, 9]))


def test_decomposition_recovers_known_algorithm_and_sample_variance():
    rng = np.random.default_rng(7)
    runs, episodes, alg_sd, sample_sd = 4000, 20, 30.0, 100.0
    means = 500 + alg_sd * rng.standard_normal(runs)
    returns = means[:, None] + sample_sd * rng.standard_normal((runs, episodes))
    frame = pd.DataFrame({"run_id": np.repeat(np.arange(runs), episodes), "episode_return": returns.ravel()})
    parts = decompose(frame)
    assert parts["sample"] == pytest.approx(sample_sd**2, rel=0.02)
    assert parts["alg"] == pytest.approx(alg_sd**2, rel=0.06)
    assert parts["alg_raw"] == pytest.approx(alg_sd**2 + sample_sd**2 / episodes, rel=0.06)


def test_gain_matches_the_paper_reacher_value():
    # tab:eval_variance, reacher: sample 176211.9, alg 35231.7 -> eq. eval_var_possible_improvement ~ 1.195
    assert gain_from_more_episodes(35231.7, 176211.9) == pytest.approx(1.195, abs=5e-4)
    assert gain_from_more_episodes(1.0, 0.0) == 1.0


def test_eval_variance_table_per_task_and_refuses_single_episode_evaluations():
    evals = evals_frame([("b", "t", 0, 10, [1, 3]), ("b", "t", 1, 10, [5, 7]), ("b", "t", 1, 0, [100, 0])])
    table = eval_variance_table(evals)
    row = table.iloc[0]
    assert row["sample"] == pytest.approx(2.0) and row["alg_raw"] == pytest.approx(8.0)
    assert row["alg"] == pytest.approx(8.0 - 1.0) and row["runs"] == 2 and row["episodes"] == 2
    with pytest.raises(ValueError, match=">= 2 episodes"):
        eval_variance_table(evals_frame([("b", "t", 0, 10, [1]), ("b", "t", 1, 10, [2])]))


def paired_evals(r_by_frame: dict[int, tuple[np.ndarray, np.ndarray]]) -> pd.DataFrame:
    parts = []
    for frame, (x, y) in r_by_frame.items():
        pair = np.arange(len(x))
        for side, values in ((0, x), (1, y)):
            parts.append(pd.DataFrame({"run_id": [f"p{p}s{side}" for p in pair], "method": "m", "variant": "",
                                       "task": "t", "seed": 100_000 * side + pair, "init_seed": pair,
                                       "data_seed": pair, "frame": frame, "episode": 0,
                                       "episode_return": values}))
    return pd.concat(parts, ignore_index=True)


def test_correlation_on_pairs_with_a_known_correlation():
    rng = np.random.default_rng(3)
    data = {}
    for frame, rho in ((0, 0.0), (10, 0.8), (20, 0.8), (30, -0.5)):
        x = rng.standard_normal(5000)
        data[frame] = (x, rho * x + np.sqrt(1 - rho**2) * rng.standard_normal(5000))
    over_time = correlation_over_time(paired_evals(data)).set_index("frame")["r"]
    assert over_time[10] == pytest.approx(0.8, abs=0.02) and over_time[30] == pytest.approx(-0.5, abs=0.03)
    summary = reseed_correlation(paired_evals(data)).iloc[0]  # every frame, frame 0 included (the paper)
    assert summary["mean_r"] == pytest.approx((0.0 + 0.8 + 0.8 - 0.5) / 4, abs=0.02)
    assert summary["frames"] == 4 and summary["pairs"] == 5000


def test_correlation_by_hand_on_three_pairs():
    data = {10: (np.array([1.0, 2, 3]), np.array([1.0, 3, 2]))}
    r = correlation_over_time(paired_evals(data))["r"].iloc[0]
    assert r == pytest.approx(0.5)  # cov 0.5 / (var 1 * var 1) with ddof=1


def test_reliability_metrics_by_hand():
    assert iqr(np.array([1.0, 2, 3, 4, 5])) == 2.0
    assert cvar(np.array([5.0, 1, 3, 2, 4, 9, 8, 7, 6, 10]), alpha=0.2) == 1.5
    assert cvar(np.array([5.0, 1, 3]), alpha=0.1) == 1.0  # at least one run
    evals = evals_frame([("m", "t", 0, f, [v]) for f, v in [(0, 0), (10, 10), (20, 5), (30, 20)]]
                        + [("m", "t", 1, f, [v]) for f, v in [(0, 0), (10, 2), (20, 4), (30, 6)]])
    row = reliability_table(evals, alpha=0.1).iloc[0]
    assert row["n"] == 2 and row["dispersion_runs"] == pytest.approx(7.0)  # IQR of [20, 6]
    assert row["risk_runs"] == 6.0
    # run 0 diffs 10, -5, 15 -> IQR 10, CVaR -5; run 1 diffs 2, 2, 2 -> IQR 0, CVaR 2; medians:
    assert row["dispersion_time"] == pytest.approx(5.0) and row["risk_time"] == pytest.approx(-1.5)


def test_seeds_needed_by_hand():
    assert seeds_for_width(100.0, 50.0, 0.95) == int(np.ceil((2 * 1.959964 * 100 / 50) ** 2))  # 62
    values = np.array([1.0, 2, 3, 4])
    assert np.array_equal(bootstrap_std(values, seed=1), bootstrap_std(values, seed=1))
    assert bootstrap_std(values, reps=500).max() <= 1.5  # the std of values in [1, 4] is at most 1.5
    evals = evals_frame([("m", "t", s, 10, [v]) for s, v in enumerate([0, 100, 0, 100])])
    row = seeds_needed_table(evals, width=50.0).iloc[0]
    assert row["std"] == 50.0 and row["seeds_needed"] == seeds_for_width(50.0, 50.0)
    assert row["std_low"] <= 50.0 <= row["std_high"] and row["seeds_needed_cautious"] >= row["seeds_needed"]


def test_outliers_are_flagged_with_the_papers_evidence():
    rows, traces = [], []
    for seed in range(4):
        fail = seed == 3
        for frame in (0, 10, 20, 30):
            value = 5 if fail and frame >= 10 else (0 if frame == 0 else 100 * frame / 10)
            rows.append(("baseline", "walker_walk", seed, frame, [value]))
        for frame in (5, 15, 50):
            traces.append(
                {
                    "run_id": f"baseline-walker_walk-{seed}",
                    "method": "baseline",
                    "task": "walker_walk",
                    "seed": seed,
                    "frame": frame,
                    "mean_abs_action": 0.99 if fail else 0.5,
                    "actor_grad_norm": 1e-4 if fail else 0.1,
                }
            )
    table = find_outliers(evals_frame(rows), pd.DataFrame(traces), early_frames=20)
    assert table["run_id"].tolist() == ["baseline-walker_walk-3"]
    row = table.iloc[0]
    assert row["saturated"] and row["vanishing_grad"] and row["early_mean_abs_action"] == pytest.approx(0.99)
    assert row["separated_at"] == 10.0 and row["task_median"] == 300.0


def test_a_sweeps_variants_are_separate_cells():
    """An lr sweep's two variants of one method: seeds needed, reliability and the outliers' medians
    are per variant, never pooled (pooled, the 10s and 100s below would make every low run an outlier)."""
    low = evals_frame([("m", "t", s, 10, [10.0 + s]) for s in range(4)])
    high = evals_frame([("m", "t", s, 10, [100.0 + s]) for s in range(4)])
    high = high.assign(variant="lr=0.001", run_id=high["run_id"] + "-hi")
    evals = pd.concat([low, high], ignore_index=True)
    seeds = seeds_needed_table(evals, width=50.0).set_index("method")
    assert list(seeds.index) == ["m", "m lr=0.001"] and seeds["n"].tolist() == [4, 4]
    assert seeds["std"].tolist() == pytest.approx([np.std([0, 1, 2, 3])] * 2)
    assert reliability_table(evals).set_index("method")["n"].to_dict() == {"m": 4, "m lr=0.001": 4}
    assert find_outliers(evals).empty  # each variant's runs sit at their own median
