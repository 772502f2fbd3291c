"""Table rendering: bold best per column, every format, stated conventions, the CLI's validation."""

import io
import json

import numpy as np
from rich.console import Console
from typer.testing import CliRunner

from tests.frames_helpers import drqv2_evals, synthetic_study
from tests.test_analysis_tables import small_study
from varstudy.analysis.tables import mean_std_table, table_intervals
from varstudy.cli import app
from varstudy.output import format_cell, render
from varstudy.report.run import Options, Request, execute
from varstudy.report.study import StudyData
from varstudy.report.tables import best_mask, mean_std_grid


def test_best_mask_max_for_means_min_for_stds_ties_and_nan():
    values = np.array([[1.0, 5.0, np.nan], [3.0, 5.0, 2.0], [2.0, 4.0, np.nan]])
    assert best_mask(values, maximize=True).tolist() == [[False, True, False], [True, True, False],
                                                         [False, False, False]]  # one value: nothing to beat
    assert best_mask(values, maximize=False)[:, 0].tolist() == [True, False, False]


def test_markdown_and_latex_bold_the_paper_way():
    grid = mean_std_grid(mean_std_table(small_study(), name="ideas"))
    md = render(grid, "md")
    # walker: baseline mean 20 vs both_pnorm 42 -> both_pnorm bold; std 8.2 vs 2 -> both_pnorm bold
    assert "| mean | both_pnorm | 2.0 | **42.0** | **22.0** |" in md
    assert "| std | both_pnorm | **0.0** | **2.0** | **1.0** |" in md
    assert "| n | baseline | 3 | 3 |  |" in md
    assert "ddof=0" in md and "its last evaluation;" in md
    assert "at or before frame 100" in render(mean_std_grid(mean_std_table(small_study(), name="ideas",
                                                                           frame=100)), "md")
    latex = render(grid, "latex")
    assert r"$\mu$ & both\_pnorm & 2.0 & \textbf{42.0} & \textbf{22.0} \\" in latex
    assert r"\toprule" in latex and r"$\sigma$" in latex


def test_csv_json_and_rich_formats():
    grid = mean_std_grid(mean_std_table(small_study(), name="ideas", ddof=1))
    csv = render(grid, "csv").splitlines()
    assert csv[0] == "metric,method,hopper hop,walker walk,avg"
    assert csv[1].startswith("mean,baseline,3.0,20.0,11.5")
    payload = json.loads(render(grid, "json"))
    assert payload["ddof"] == 1 and payload["n"]["baseline"]["walker_walk"] == 3
    assert payload["std"]["baseline"]["walker_walk"] == 10.0
    assert payload["bold"][1] == ["walker walk", "avg"]  # both_pnorm's mean row
    text = render(grid, "table")
    assert "both_pnorm" in text and "ddof=1" in text


def test_intervals_in_the_table_are_seeded():
    evals = small_study()
    evals = evals[evals["run_id"] != "both_pnorm-hopper_hop-1"]
    table = mean_std_table(evals, name="ideas")
    first = table_intervals(table, seed=2, reps=60)
    assert first == table_intervals(table, seed=2, reps=60)
    assert ("baseline", "avg") in first and ("both_pnorm", "avg") not in first  # ragged row: no avg CI
    assert first[("baseline", "walker_walk")]["mean"].point == 20.0
    md = render(mean_std_grid(table, first), "md")
    assert "| iqm | baseline |" in md and "20.0 [" in md


def run(request: Request, options: Options, data: StudyData) -> tuple[int, str]:
    out = io.StringIO()
    code = execute(request, options, data, Console(file=out, width=200))
    return code, out.getvalue()


def test_execute_rel_std_from_the_published_curves():
    data = StudyData("drqv2", None, drqv2_evals())
    code, text = run(Request("drqv2", table="rel-std", fmt="csv"), Options(frame=980000), data)
    assert code == 0
    lines = text.splitlines()
    assert lines[1].startswith("finger turn hard,0.737") and "980000" in lines[1]


def test_execute_extras_and_unsupported():
    study = synthetic_study(seeds=4)
    code, text = run(Request(study.name, outliers=True, fmt="json"), Options(), study)
    rows = json.loads(text)["rows"]
    assert code == 0 and {r["run_id"] for r in rows} == {"baseline-walker_walk-3", "baseline-hopper_hop-3"}
    assert all(r["saturated"] and r["vanishing_grad"] for r in rows)
    code, text = run(Request(study.name, reliability=True, fmt="csv"), Options(), study)
    assert code == 0 and text.startswith("method,task,n,dispersion_runs")
    code, text = run(Request(study.name, seeds_needed=True, fmt="csv", width=100), Options(reps=50), study)
    assert code == 0 and "seeds_needed" in text
    code, text = run(
        Request(study.name, compare=("both_pnorm", "baseline"), fmt="md"), Options(reps=30), study
    )
    assert code == 0 and "P(both_pnorm > baseline)" in text
    imported = StudyData("drqv2", None, drqv2_evals())
    assert run(Request("drqv2", table="eval-variance"), Options(), imported)[0] == 1


def test_cli_rejects_bad_flags_before_touching_the_database(tmp_path):
    runner = CliRunner()
    db = f"sqlite:///{tmp_path / 'none.db'}"
    result = runner.invoke(app, ["report", "--study", "s", "--table", "bogus", "--db", db])
    assert result.exit_code == 2 and "not a table" in result.output and "rel-std" in result.output
    result = runner.invoke(app, ["report", "--study", "s", "--table", "main", "--ddof", "2", "--db", db])
    assert result.exit_code == 2 and "--ddof 2" in result.output
    result = runner.invoke(app, ["report", "--study", "s", "--figure", "grid", "--db", db])
    assert result.exit_code == 2 and "--out" in result.output
    result = runner.invoke(app, ["report", "--study", "s", "--db", db])
    assert result.exit_code == 2 and "exactly one" in result.output
    result = runner.invoke(app, ["report", "--table", "main", "--db", db])  # no --study: the database is read
    assert result.exit_code == 2 and "none.db" in result.output and "Traceback" not in result.output
    result = runner.invoke(app, ["report", "--figure", "list"])
    assert result.exit_code == 0 and "perf-profiles" in result.output.split()
    assert not (tmp_path / "none.db").exists()


def test_cell_formatting():
    assert format_cell(1.05e-5, 2, small_as_scientific=True) == "1.0e-05"  # diagnostics keep tiny values
    assert format_cell(0.04, 1) == "0.0"  # paper tables round as the paper does
    assert format_cell((20.0, 15.25, 24.75), 1) == "20.0 [15.2, 24.8]"
    assert format_cell(float("nan"), 1) == "" and format_cell(None, 1) == "" and format_cell(3, 1) == "3"
    assert format_cell(True, 1) == "yes"


def test_eval_variance_is_the_papers_two_rows_in_its_column_order_and_extras_on_request():
    from varstudy.report.study import TABLES
    from varstudy.report.study import Options as StudyOptions

    study = synthetic_study(seeds=3, tasks=("reacher_hard", "walker_walk", "acrobot_swingup", "cheetah_run"))
    grid = TABLES["eval-variance"](study, StudyOptions())
    # the appendix: walker, hopper hop, finger turn, acrobot, reacher (the ones present), then others
    assert grid.header == ("method", "quantity", "walker walk", "acrobot swingup", "reacher hard",
                           "cheetah run")
    assert [row[1] for row in grid.cells] == ["sample", "alg"] * 2  # two methods, the paper's two rows
    extra = TABLES["eval-variance"](study, StudyOptions(extra_rows=True))
    assert [row[1] for row in extra.cells][:6] == ["sample", "alg", "alg_raw", "gain 10->100 episodes",
                                                   "runs", "episodes"]
    assert extra.cells[0] == grid.cells[0] and extra.cells[1] == grid.cells[1]  # same numbers
