"""Mean/std tables and rel-std: values by hand, ddof, missing runs per cell, the paper's golden table."""

import numpy as np
import pytest

from tests.frames_helpers import drqv2_evals, evals_frame, runs_frame
from varstudy.analysis.frames import AnalysisError, final_returns, to_rliable
from varstudy.analysis.tables import mean_std_table, rel_std_table

# The appendix table "Variance across tasks" (tab:rel_std_choose_tasks): task, sigma/mu, mu, sigma.
PAPER_REL_STD = [
    ("finger_turn_hard", 0.74, 268.90, 198.36), ("walker_walk", 0.48, 769.66, 371.48),
    ("hopper_hop", 0.36, 221.13, 80.63), ("finger_turn_easy", 0.31, 558.52, 174.19),
    ("acrobot_swingup", 0.31, 177.65, 54.77), ("reacher_hard", 0.22, 628.29, 135.57),
    ("walker_run", 0.20, 538.59, 110.02), ("cup_catch", 0.13, 909.95, 118.06),
    ("finger_spin", 0.12, 860.30, 104.18), ("quadruped_run", 0.12, 446.49, 53.51),
    ("quadruped_walk", 0.12, 732.52, 87.19), ("cartpole_balance_sparse", 0.12, 962.30, 113.10),
    ("reach_duplo", 0.08, 202.51, 16.99), ("cartpole_swingup_sparse", 0.08, 760.11, 60.11),
    ("cheetah_run", 0.07, 710.24, 52.43), ("reacher_easy", 0.05, 931.54, 50.86),
    ("pendulum_swingup", 0.04, 838.49, 36.38), ("hopper_stand", 0.02, 917.85, 20.45),
    ("cartpole_swingup", 0.02, 864.68, 15.47), ("walker_stand", 0.01, 980.72, 5.21),
    ("cartpole_balance", 0.01, 993.45, 5.00),
]


def small_study():
    # baseline/walker: finals 10, 20, 30 (seed 2 has an earlier eval of 99 that must be ignored)
    return evals_frame([
        ("baseline", "walker_walk", 0, 100, [8, 12]), ("baseline", "walker_walk", 1, 100, [20]),
        ("baseline", "walker_walk", 2, 50, [99]), ("baseline", "walker_walk", 2, 100, [30, 30]),
        ("baseline", "hopper_hop", 0, 100, [1]), ("baseline", "hopper_hop", 1, 100, [3]),
        ("baseline", "hopper_hop", 2, 100, [5]),
        ("both_pnorm", "walker_walk", 0, 100, [40]), ("both_pnorm", "walker_walk", 1, 100, [44]),
        ("both_pnorm", "hopper_hop", 0, 100, [2]), ("both_pnorm", "hopper_hop", 1, 100, [2]),
    ])


def test_final_return_is_mean_of_last_evaluation_at_or_before_frame():
    evals = evals_frame([("m", "t", 0, 0, [1, 3]), ("m", "t", 0, 10, [5, 7]), ("m", "t", 0, 20, [100])])
    assert final_returns(evals)["mean_return"].tolist() == [100.0]
    picked = final_returns(evals, frame=15)
    assert picked["mean_return"].tolist() == [6.0] and picked["frame"].tolist() == [10]
    assert final_returns(evals, frame=10)["mean_return"].tolist() == [6.0]


def test_mean_std_by_hand_ddof0_and_ddof1():
    table = mean_std_table(small_study(), name="ideas")
    assert list(table.mean.index) == ["baseline", "both_pnorm"]  # the paper's row order
    assert list(table.mean.columns) == ["hopper_hop", "walker_walk", "avg"]  # the paper's task order
    assert table.mean.loc["baseline", "walker_walk"] == pytest.approx(20.0)
    assert table.std.loc["baseline", "walker_walk"] == pytest.approx(np.sqrt(200 / 3))  # population
    assert table.std.loc["both_pnorm", "hopper_hop"] == 0.0
    assert table.mean.loc["baseline", "avg"] == pytest.approx((20 + 3) / 2)
    assert table.std.loc["baseline", "avg"] == pytest.approx((np.sqrt(200 / 3) + np.sqrt(8 / 3)) / 2)
    assert table.n.loc["baseline", "walker_walk"] == 3 and table.n.loc["both_pnorm", "walker_walk"] == 2
    sample = mean_std_table(small_study(), name="ideas", ddof=1)
    assert sample.std.loc["baseline", "walker_walk"] == pytest.approx(10.0)
    assert sample.std.loc["both_pnorm", "walker_walk"] == pytest.approx(np.sqrt(8))
    assert "ddof=0" in table.convention and "ddof=1" in sample.convention


def test_missing_and_failed_runs_are_counted_per_cell():
    evals = small_study()
    runs = runs_frame(
        evals,
        status={"baseline-hopper_hop-2": "failed"},
        extra=[("both_pnorm", "walker_walk", 2, "diverged"), ("both_pnorm", "walker_walk", 3, "queued")],
    )
    table = mean_std_table(evals, runs, name="ideas")
    assert table.n.loc["baseline", "hopper_hop"] == 2  # the failed run is not used ...
    assert table.mean.loc["baseline", "hopper_hop"] == pytest.approx(2.0)
    assert table.expected.loc["baseline", "hopper_hop"] == 3  # ... and it is counted
    assert table.expected.loc["both_pnorm", "walker_walk"] == 4
    notes = "\n".join(table.notes)
    assert "baseline / hopper_hop: 2 of 3 runs (failed 1)" in notes
    assert "both_pnorm / walker_walk: 2 of 4 runs (diverged 1, queued 1)" in notes


def test_average_is_left_empty_when_a_column_has_no_runs():
    evals = small_study()
    evals = evals[~((evals["method"] == "both_pnorm") & (evals["task"] == "hopper_hop"))]
    table = mean_std_table(evals, name="ideas")
    assert np.isnan(table.mean.loc["both_pnorm", "avg"]) and table.n.loc["both_pnorm", "hopper_hop"] == 0
    assert any("both_pnorm: avg left empty" in note for note in table.notes)


def test_lr_table_has_a_column_per_learning_rate():
    evals = evals_frame([("baseline", "walker_walk", s, 10, [v]) for s, v in [(0, 1), (1, 3)]]
                        + [("combined", "walker_walk", s, 10, [v]) for s, v in [(0, 5), (1, 9)]])
    high = evals.assign(variant="lr=0.003", run_id=evals["run_id"] + "-hi",
                        episode_return=evals["episode_return"] * 10)
    both = __import__("pandas").concat([evals.assign(variant="lr=0.0001"), high])
    table = mean_std_table(both, name="lr")
    assert list(table.mean.columns) == ["lr=0.0001", "lr=0.003"]
    assert table.mean.loc["combined", "lr=0.003"] == pytest.approx(70.0)
    assert table.std.loc["baseline", "lr=0.0001"] == pytest.approx(1.0)


def test_bad_requests_name_what_was_expected():
    with pytest.raises(AnalysisError, match="unknown table 'nope'"):
        mean_std_table(small_study(), name="nope")
    with pytest.raises(AnalysisError, match="lacks column"):
        mean_std_table(small_study().drop(columns=["episode_return"]), name="ideas")
    with pytest.raises(AnalysisError, match="unequal runs per task"):
        to_rliable(final_returns(small_study()), ["both_pnorm"], ["walker_walk", "hopper_hop", "x"])


def test_rel_std_reproduces_the_paper_appendix_table_from_the_published_curves():
    table = rel_std_table(drqv2_evals(), frame=980000)
    table = table[~table["task"].str.startswith("humanoid")]  # not among the paper's 21 tasks
    got = [(r.task, round(r.rel_std, 2), round(r.mean, 2), round(r.std, 2)) for r in table.itertuples()]
    assert got == PAPER_REL_STD
    assert (table["frame"] == 980000).all()
    sample = rel_std_table(drqv2_evals(), frame=980000, ddof=1)
    assert round(sample.set_index("task").loc["walker_walk", "std"], 2) != 371.48  # the paper used ddof=0


def test_variants_name_rows_only_where_a_method_has_several():
    evals = small_study()
    imported = mean_std_table(evals.assign(variant="imported"), name="ideas")
    assert list(imported.mean.index) == ["baseline", "both_pnorm"]
    mixed = evals.assign(variant=evals["seed"].map(lambda s: "x" if s == 0 else ""))
    mixed = mixed[mixed["method"] == "baseline"]
    assert list(mean_std_table(mixed, name="ideas").mean.index) == ["baseline", "baseline x"]


def test_rows_follow_the_papers_order_with_experiments_yaml_names():
    from varstudy.analysis.layouts import LAYOUTS, order_methods

    sparse = [
        "combined_ssl",
        "combined_ac",
        "combined",
        "combined_ssl_nz_ac",
        "combined_ssl_ac",
        "combined_nz",
        "combined_ac_nz",
        "combined_ssl_nz",
    ]
    assert order_methods(sparse, LAYOUTS["sparse"]) == [
        "combined", "combined_ssl_ac", "combined_ssl_nz", "combined_ac_nz", "combined_nz", "combined_ac",
        "combined_ssl", "combined_ssl_nz_ac"]  # tab:sparse_tasks_ablation
    features = [
        "pretrain_small_lr",
        "self_supervised_20k",
        "zeta",
        "baseline",
        "pretrain",
        "self_supervised_10k",
    ]
    assert order_methods(features, LAYOUTS["features"]) == [
        "baseline", "self_supervised_10k", "self_supervised_20k", "pretrain", "pretrain_small_lr", "zeta"]
    assert order_methods(["combined_pp", "combined", "baseline"], LAYOUTS["main"]) == ["baseline", "combined",
                                                                                     "combined_pp"]
