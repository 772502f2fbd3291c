"""Every figure returns a Figure with the expected axes and lines; unsupported ones say why."""

import dataclasses

import pytest
from matplotlib.figure import Figure

from tests.frames_helpers import synthetic_study
from varstudy.report import figures
from varstudy.report.study import FIGURES, Options, StudyData, Unsupported

OPTIONS = Options(reps=50)


@pytest.fixture(scope="module")
def study():
    return synthetic_study(seeds=6)


def test_learning_curves_mean_band_and_individual_runs(study):
    figure = FIGURES["learning-curves"](study, OPTIONS)
    assert isinstance(figure, Figure) and len(figure.axes) == 4  # 2 rows x 2 tasks
    top, bottom = figure.axes[0], figure.axes[2]  # walker... sorted tasks: hopper_hop first
    assert len(top.lines) == 2 and len(top.collections) == 2  # a mean line and a std band per method
    assert len(bottom.lines) == 12  # 6 runs x 2 methods


def test_grid_has_the_papers_three_rows_and_a_column_per_run(study):
    figure = FIGURES["grid"](study, OPTIONS)
    assert len(figure.axes) == 3 * 4  # four runs shown, as figure grid: reward, grad norm, |a|
    population = FIGURES["grid-population"](study, OPTIONS)
    assert len(population.axes) == 5 * 6  # every run of the task, the paper's five quantities
    assert [ax.get_ylabel() for ax in population.axes[::6]] == [
        "reward", "mean |a|", "actor weight norm", "actor grad norm", "log10 grad norm"]
    assert len(FIGURES["sparse-motivation"](study, OPTIONS).axes) == 3 * 6
    labels = [ax.get_ylabel() for ax in figure.axes[::4]]
    assert labels == ["reward", "actor grad norm", "mean |a|"]
    titles = [ax.get_title() for ax in figure.axes[:4]]  # each column names its run's seed
    assert all(title.startswith("seed ") for title in titles) and len(set(titles)) == 4


def test_correlation_random_action_q_and_bars(study):
    assert len(FIGURES["reseed"](study, OPTIONS).axes[0].patches) == 4  # 2 methods x 2 tasks, one axes
    assert len(FIGURES["correlation-over-time"](study, OPTIONS).axes[0].lines) == 2 + 1  # tasks + zero line
    random_action = FIGURES["random-action"](study, OPTIONS)
    assert len(random_action.axes) == 1  # only the evaluate runs' task
    assert len(FIGURES["qstab"](study, OPTIONS).axes) == 2  # a panel per method
    assert len(FIGURES["qdiff"](study, OPTIONS).axes[0].lines) == 6
    many = FIGURES["many-tasks"](study, OPTIONS)
    assert len(many.axes) == 2 and len(many.axes[0].patches) == 4


def test_rliable_figures(study):
    profiles = FIGURES["perf-profiles"](study, OPTIONS)
    # all its tasks are high-variance ones
    assert len(profiles.axes) == 1 and len(profiles.axes[0].lines) == 2
    assert len(FIGURES["interval-estimates"](study, OPTIONS).axes) == 3  # mean, iqm, std


def test_perf_profiles_have_the_papers_two_panels():
    """Left: the five high-variance tasks; right: the others (more-tasks' sixteen).

    Each panel is its own rliable set.
    """
    import pandas as pd

    study = synthetic_study(seeds=4, traces=False)
    other = study.evals.assign(
        task=study.evals["task"].map({"hopper_hop": "cheetah_run", "walker_walk": "cup_catch"}),
        run_id=study.evals["run_id"] + "-more",
    )
    runs = pd.concat([study.runs, study.runs.assign(task=study.runs["task"].map(
        {"hopper_hop": "cheetah_run", "walker_walk": "cup_catch"}), run_id=study.runs["run_id"] + "-more")])
    both = StudyData("more", runs, pd.concat([study.evals, other], ignore_index=True))
    figure = FIGURES["perf-profiles"](both, OPTIONS)
    assert len(figure.axes) == 2
    left, right = (ax.get_title() for ax in figure.axes)
    assert left.startswith("the 2 high-variance task(s)") and right.startswith("2 more task(s)")
    assert all(len(ax.lines) == 2 for ax in figure.axes)


def test_q_figures_take_frame_to_show_early_training(study):
    early = FIGURES["qstab"](study, Options(reps=50, frame=15_000))
    late = FIGURES["qstab"](study, OPTIONS)
    assert max(max(line.get_xdata()) for line in early.axes[0].lines) <= 15_000
    assert max(max(line.get_xdata()) for line in late.axes[0].lines) > 15_000


def test_figures_and_tables_show_methods_by_label(study):
    from varstudy.report.study import TABLES

    labelled = StudyData(study.name, study.runs, study.evals, study.episodes, study.traces,
                         labels={"both_pnorm": "both pnorm"})
    legend = [
        t.get_text() for t in FIGURES["learning-curves"](labelled, OPTIONS).axes[0].get_legend().get_texts()
    ]
    assert legend == ["baseline", "both pnorm"]
    assert [ax.get_title().split(":")[0] for ax in FIGURES["qstab"](labelled, OPTIONS).axes] == [
        "baseline",
        "both pnorm",
    ]
    assert [
        t.get_text() for t in FIGURES["perf-profiles"](labelled, OPTIONS).axes[0].get_legend().get_texts()
    ] == ["baseline", "both pnorm"]
    assert {row[1] for row in TABLES["ideas"](labelled, OPTIONS).cells} == {"baseline", "both pnorm"}


def test_unsupported_figures_say_why(study):
    bare = StudyData("bare", study.runs, study.evals, study.episodes, None)
    with pytest.raises(Unsupported, match="no traces"):
        FIGURES["grid"](bare, OPTIONS)
    unpaired = synthetic_study(pairs=False, traces=False, seeds=3)
    with pytest.raises(Unsupported, match="share init_seed and data_seed"):
        FIGURES["reseed"](unpaired, OPTIONS)


def test_save_writes_png_and_pdf(study, tmp_path):
    paths = figures.save(FIGURES["many-tasks"](study, OPTIONS), tmp_path, "many-tasks")
    assert [p.name for p in paths] == ["many-tasks.png", "many-tasks.pdf"]
    assert paths[0].read_bytes()[:4] == b"\x89PNG" and paths[1].read_bytes()[:4] == b"%PDF"


def test_rliable_figures_use_the_largest_rectangular_task_set():
    import pandas as pd

    study = synthetic_study(seeds=6, traces=False)
    # drop two runs of one method on one task: that task no longer has 6 runs of every method
    evals = study.evals[~study.evals["run_id"].isin(["both_pnorm-hopper_hop-0", "both_pnorm-hopper_hop-1"])]
    runs = study.runs[~study.runs["run_id"].isin(["both_pnorm-hopper_hop-0", "both_pnorm-hopper_hop-1"])]
    figure = FIGURES["interval-estimates"](StudyData("s", pd.DataFrame(runs), evals), OPTIONS)
    title = figure.get_suptitle()
    assert "1 task(s)" in title and "left out: hopper_hop" in title and "baseline 6, both_pnorm 6" in title


def test_q_figures_draw_ten_runs_per_method_spread_by_final_return():
    """As the paper (10 seeds per agent): the best and worst runs of each method and evenly spaced ones."""
    many = synthetic_study(seeds=14)
    figure = FIGURES["qstab"](many, OPTIONS)
    assert [len(ax.lines) for ax in figure.axes] == [10, 10]
    final = (
        many.train_evals()
        .query("frame == frame.max()")
        .groupby(["method", "task", "run_id"])["episode_return"]
        .mean()
    )
    task = sorted(many.traces["task"].unique())[0]
    for ax in figure.axes:
        method = ax.get_title().split(":")[0]
        ranked = final.loc[method, task].sort_values(ascending=False)
        drawn = {line.get_ydata()[-1] for line in ax.lines}
        best, worst = (
            many.traces.query("run_id == @run")
            .sort_values("frame")["mean_q"]
            .rolling(10, min_periods=1)
            .mean()
            .iloc[-1]
            for run in (ranked.index[0], ranked.index[-1])
        )
        assert best in drawn and worst in drawn


def test_grid_population_draws_every_run_wrapped_ten_to_a_block_of_rows():
    many = synthetic_study(seeds=23)
    figure = FIGURES["grid-population"](many, OPTIONS)
    assert len(figure.axes) == 5 * 23  # every run of the cell (the paper's figure has all 40), none left out
    titles = [ax.get_title() for ax in figure.axes if ax.get_title()]
    assert len(titles) == 23 and len(set(titles)) == 23  # each run heads its column once
    rows = sorted({round(ax.get_position().y0, 4) for ax in figure.axes})
    columns = sorted({round(ax.get_position().x0, 4) for ax in figure.axes})
    assert len(rows) == 5 * 3 and len(columns) == 10  # 3 blocks of 5 quantities, 10 runs across
    ylabels = [ax.get_ylabel() for ax in figure.axes if ax.get_ylabel()]
    assert ylabels.count("reward") == 3 and ylabels.count("mean |a|") == 3  # each block labels its rows


def test_learning_curves_draw_a_line_per_sweep_variant():
    study = synthetic_study(seeds=3)
    train = study.evals["run_id"].isin(study.train_evals()["run_id"])
    swept = study.evals.copy()
    base = train & (swept["method"] == "baseline")
    swept.loc[base & (swept["seed"] == 0), "variant"] = "lr=0.001"
    figure = figures.learning_curves(swept[train])
    labels = [text.get_text() for text in figure.axes[0].get_legend().get_texts()]
    assert labels == ["baseline", "baseline lr=0.001", "both_pnorm"]  # pooled, there would be two
    assert len(figure.axes[0].lines) == 3


@pytest.mark.parametrize(("rows", "labels"), [
    ("paper-4", ["reward", "actor grad norm", "actor weight norm", "mean |a|"]),  # the combined agent's
    ("abs-action", ["mean |a|"]),  # both pnorm / penalty, all seeds
    ("reward,log_actor_grad_norm", ["reward", "log10 grad norm"]),
])
def test_grid_figures_draw_the_rows_asked_for(study, rows, labels):
    options = dataclasses.replace(OPTIONS, rows=rows)
    figure = FIGURES["grid"](study, options)
    assert len(figure.axes) == len(labels) * 4
    assert [ax.get_ylabel() for ax in figure.axes[::4]] == labels


def test_unknown_grid_rows_are_refused_with_the_known_ones(study):
    with pytest.raises(Unsupported, match=r"--rows 'reward,nope': expected one of paper-3, paper-4"):
        FIGURES["grid"](study, dataclasses.replace(OPTIONS, rows="reward,nope"))


def test_learning_curves_and_random_action_honour_task_and_method(study):
    """Figure 1 draws the tasks given, in that order; Figure 2 right one task; --method picks lines."""
    one = FIGURES["learning-curves"](study, dataclasses.replace(OPTIONS, tasks=("walker_walk",),
                                                                   methods=("baseline",)))
    assert len(one.axes) == 2 and one.axes[0].get_title() == "walker walk"
    assert len(one.axes[0].lines) == 1 and len(one.axes[1].lines) == 6  # one method, its 6 runs
    two = dataclasses.replace(OPTIONS, tasks=("walker_walk", "hopper_hop"))
    both = FIGURES["learning-curves"](study, two)
    assert [ax.get_title() for ax in both.axes[:2]] == ["walker walk", "hopper hop"]
    walker = FIGURES["random-action"](study, dataclasses.replace(OPTIONS, task="walker_walk"))
    assert [ax.get_title() for ax in walker.axes] == ["walker walk"]
    with pytest.raises(Unsupported, match="--task 'cheetah_run': study 'synthetic' has no evaluated runs"):
        FIGURES["learning-curves"](study, dataclasses.replace(OPTIONS, tasks=("cheetah_run",)))
