"""rliable through the one seeded helper: identical CIs across calls, global RNG untouched; compare."""

import numpy as np
import pytest

from tests.frames_helpers import evals_frame
from varstudy.analysis.compare import adastop_decision, compare_methods, rank_test
from varstudy.analysis.intervals import interval_estimates, performance_profiles, probability_of_improvement

SCORES = {
    "a": np.array([[1.0, 10], [2, 20], [3, 30], [4, 40]]),
    "b": np.array([[5.0, 50], [6, 60], [7, 70], [8, 80]]),
}


def test_seeded_intervals_are_identical_across_calls_and_change_with_the_seed():
    first = interval_estimates(SCORES, seed=3, reps=300)
    np.random.seed(123)  # whatever the caller did to the global generator before ...
    np.random.random(17)
    second = interval_estimates(SCORES, seed=3, reps=300)
    assert first == second
    assert interval_estimates(SCORES, seed=4, reps=300) != first


def test_the_helper_restores_the_global_generator():
    np.random.seed(5)
    expected = np.random.random(3)
    np.random.seed(5)
    interval_estimates(SCORES, ("mean",), seed=0, reps=50)
    assert np.array_equal(np.random.random(3), expected)


def test_point_estimates_by_hand():
    result = interval_estimates(SCORES, seed=0, reps=200)
    assert result["a"]["mean"].point == pytest.approx(np.mean(SCORES["a"]))  # 13.75
    assert result["a"]["std"].point == pytest.approx((np.std([1, 2, 3, 4]) + np.std([10, 20, 30, 40])) / 2)
    assert result["a"]["mean"].low <= 13.75 <= result["a"]["mean"].high
    profiles, cis = performance_profiles(SCORES, np.array([0.0, 4.5, 100]), seed=0, reps=100)
    assert profiles["a"].tolist() == [1.0, 0.5, 0.0]  # fraction of all scores above tau
    assert cis["a"].shape == (2, 3)


def test_probability_of_improvement_of_dominating_scores():
    improvement = probability_of_improvement(SCORES["b"], SCORES["a"], seed=0, reps=40)
    assert improvement.point == 1.0 and improvement.low == 1.0
    assert probability_of_improvement(SCORES["b"], SCORES["a"], seed=0, reps=40) == improvement


def test_rank_test_effect_sizes_by_hand():
    result = rank_test(np.array([1.0, 4, 5]), np.array([2.0, 3]))
    # pairs a > b: 4>2, 4>3, 5>2, 5>3 -> U = 4 of 6
    assert result["u"] == 4.0 and result["p_a_beats_b"] == pytest.approx(4 / 6)
    assert result["rank_biserial"] == pytest.approx(2 * 4 / 6 - 1)


def test_compare_two_methods_per_task_and_overall():
    rows = [("base", "t1", s, 10, [v]) for s, v in enumerate([1, 2, 3, 4, 5, 6])]
    rows += [("comb", "t1", s, 10, [v]) for s, v in enumerate([10, 11, 12, 13, 14, 15])]
    result = compare_methods(evals_frame(rows), "comb", "base", seed=1, reps=40)
    row = result.tasks.iloc[0]
    assert row["p_a_beats_b"] == 1.0 and row["n_a"] == 6 and row["p_value"] < 0.01
    assert result.improvement.point == 1.0
    assert row["adastop"] in ("larger", "continue (more seeds needed)") or row["adastop"].startswith(
        "unavailable"
    )
    with pytest.raises(ValueError, match="'nope' has no finished runs"):
        compare_methods(evals_frame(rows), "nope", "base")


def test_adastop_decides_on_a_hundred_runs_per_method():
    """adastop overflows on blocks of more than 33 runs once it goes past its first interim (close
    methods): the replay splits 90-100 runs into more interims."""
    rng = np.random.default_rng(0)
    better, worse = rng.normal(1.0, 0.3, size=100), rng.normal(0.0, 0.3, size=90)
    assert adastop_decision(better, worse, seed=0) == "larger"
    assert adastop_decision(worse, better, seed=0) == "smaller"
    same_a, same_b = rng.normal(0.0, 1.0, size=100), rng.normal(0.0, 1.0, size=90)
    assert adastop_decision(same_a, same_b, seed=0) in ("equal", "continue (more seeds needed)")
