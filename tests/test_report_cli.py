"""End to end through the store: import the published curves, then `varstudy report` from the DB."""

import json

from typer.testing import CliRunner

from tests.frames_helpers import CURVES
from tests.test_analysis_tables import PAPER_REL_STD
from varstudy.cli import app

TASKS = [task for task, *_ in PAPER_REL_STD]


def test_import_curves_then_rel_std_reproduces_the_paper_table(tmp_path):
    runner = CliRunner()
    db = f"sqlite:///{tmp_path / 'golden.db'}"
    files = [f"{CURVES}/dmc_{task}.csv" for task in TASKS]  # the paper's 21 tasks (no humanoid)
    result = runner.invoke(
        app, ["import-curves", *files, "--study", "drqv2", "--method", "baseline", "--db", db]
    )
    assert result.exit_code == 0, result.output
    result = runner.invoke(app, ["report", "--study", "drqv2", "--table", "rel-std", "--frame", "980000",
                                 "--format", "json", "--db", db])
    assert result.exit_code == 0, result.output
    rows = json.loads(result.output)["rows"]
    got = [(r["task"].replace(" ", "_"), round(r["sigma/mu"], 2), round(r["mu"], 2), round(r["sigma"], 2))
           for r in rows]
    assert got == PAPER_REL_STD
    result = runner.invoke(app, ["report", "--study", "drqv2", "--table", "rel-std", "--frame", "980000",
                                 "--format", "md", "--db", db])
    assert "| finger turn hard | 0.74 | 268.90 | 198.36 | 10 | 980000 |" in result.output
    assert "| cartpole balance | 0.01 | 993.45 | 5.00 | 10 | 980000 |" in result.output


def test_a_table_without_study_reads_the_study_of_its_name_or_the_only_one_and_says_which(tmp_path):
    runner = CliRunner()
    db = f"sqlite:///{tmp_path / 'two.db'}"
    files = [f"{CURVES}/dmc_{task}.csv" for task in TASKS]
    assert (
        runner.invoke(
            app, ["import-curves", *files, "--study", "drqv2", "--method", "b", "--db", db]
        ).exit_code
        == 0
    )
    result = runner.invoke(
        app, ["report", "--table", "rel-std", "--frame", "980000", "--format", "json", "--db", db]
    )
    assert result.exit_code == 0, result.output
    assert "study: drqv2 (the database's only study" in result.stderr
    assert len(json.loads(result.stdout)["rows"]) == len(TASKS)  # stdout stays the data alone
    one = [f"{CURVES}/dmc_{TASKS[0]}.csv"]
    assert (
        runner.invoke(
            app, ["import-curves", *one, "--study", "rel-std", "--method", "b", "--db", db]
        ).exit_code
        == 0
    )
    result = runner.invoke(
        app, ["report", "--table", "rel-std", "--frame", "980000", "--format", "json", "--db", db]
    )
    assert result.exit_code == 0 and "study: rel-std (the study named like --table rel-std" in result.stderr
    assert len(json.loads(result.stdout)["rows"]) == 1  # the study of the table's name, not the other
    result = runner.invoke(app, ["report", "--table", "main", "--db", db])
    assert result.exit_code == 1
    assert (
        "which study? pass --study NAME (the database holds 2 studies: drqv2, rel-std; none is named 'main')"
        in " ".join(result.stderr.split())
    )


def _two_published_tasks(tmp_path) -> str:  # type: ignore[no-untyped-def]
    """A database holding study `s`: the published walker walk and hopper hop curves as `baseline`."""
    db = f"sqlite:///{tmp_path / 'curves.db'}"
    files = [f"{CURVES}/dmc_{task}.csv" for task in ("walker_walk", "hopper_hop")]
    result = CliRunner().invoke(app, ["import-curves", *files, "--study", "s", "--method", "baseline",
                                      "--db", db])
    assert result.exit_code == 0, result.output
    return db


def test_report_main_table_and_figure_from_the_database(tmp_path):
    runner = CliRunner()
    db = _two_published_tasks(tmp_path)
    result = runner.invoke(
        app, ["report", "--study", "s", "--table", "main", "--frame", "980000", "-f", "csv", "--db", db]
    )
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert lines[0] == "metric,method,hopper hop,walker walk,avg"
    mean = dict(zip(lines[0].split(","), lines[1].split(","), strict=True))
    assert round(float(mean["walker walk"]), 2) == 769.66 and round(float(mean["hopper hop"]), 2) == 221.13
    assert lines[-1] == "n,baseline,9,10,"
    result = runner.invoke(app, ["report", "--study", "s", "--figure", "learning-curves", "--out",
                                 str(tmp_path / "figs"), "--db", db])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "figs" / "learning-curves.png").exists() and (
        tmp_path / "figs" / "learning-curves.pdf"
    ).exists()
    result = runner.invoke(app, ["report", "--study", "nope", "--table", "main", "--db", db])
    assert result.exit_code == 1 and "study 'nope' has no runs" in result.output


def test_two_report_runs_give_identical_intervals_and_the_html_page(tmp_path):
    runner = CliRunner()
    db = _two_published_tasks(tmp_path)
    command = ["report", "--study", "s", "--table", "main", "--frame", "980000", "--ci", "--reps", "40",
               "--seed", "7", "-f", "json", "--db", db]
    first, second = runner.invoke(app, command), runner.invoke(app, command)
    assert first.exit_code == 0, first.output
    assert first.output == second.output
    walker = json.loads(first.output)["rows"][0]["walker walk"]
    assert walker["low"] < walker["point"] < walker["high"] and round(walker["point"], 2) == 769.66
    result = runner.invoke(app, ["report", "--study", "s", "--html", str(tmp_path / "site"), "--reps", "20",
                                 "--frame", "980000", "--db", db])
    assert result.exit_code == 0, result.output
    page = (tmp_path / "site" / "s.html").read_text()
    assert "<h2>table ideas</h2>" in page and 'alt="learning-curves"' in page
    assert "figure grid: study &#x27;s&#x27; has no traces" in page


def _failed_runs(url: str, study: str) -> None:
    """Three actor_pnorm runs of `study`: two failed, one cancelled (none finished)."""
    from tests.store_runs import tiny_run
    from varstudy.store import Store

    store = Store.open(url)
    store.submit(
        study,
        "spec",
        [tiny_run(i, method="actor_pnorm", normalization="actor_pnorm") for i in range(3)],
        max_attempts=1,
    )
    for claim in store.claim("x", 60, limit=2):
        store.finish_attempt(claim.attempt_id, "failed", error="boom")
    store.cancel(study)
    store.close()


def test_a_method_whose_runs_all_failed_is_named_in_a_note_and_an_all_failed_study_says_so(tmp_path):
    runner = CliRunner()
    db = f"sqlite:///{tmp_path / 'f.db'}"
    assert runner.invoke(app, ["import-curves", f"{CURVES}/dmc_walker_walk.csv", "--study", "s", "--method",
                               "baseline", "--db", db]).exit_code == 0
    _failed_runs(db, "s")
    _failed_runs(db, "allfail")
    result = runner.invoke(app, ["report", "--study", "s", "--table", "main", "--frame", "980000", "-f", "md",
                                 "--db", db])
    assert result.exit_code == 0, result.output
    assert (
        "method 'actor_pnorm' is left out: none of its 3 runs finished (1 cancelled, 2 failed)"
        in result.output
    )
    result = runner.invoke(app, ["report", "--study", "allfail", "--table", "main", "--db", db])
    assert result.exit_code == 1
    assert result.stderr.strip() == (
        "error: study 'allfail': all 3 runs failed or were cancelled (1 cancelled, "
        "2 failed); nothing to report (see `varstudy runs --study allfail --status "
        "failed`, requeue with `varstudy retry allfail`)"
    )


def test_report_flags_are_checked_and_out_never_overwrites_a_file(tmp_path):
    runner = CliRunner()
    existing = tmp_path / "figure.png"
    existing.write_text("keep me")
    db = f"sqlite:///{tmp_path / 'none.db'}"
    cases = [(["--table", "main", "--frame", "-1"], "--frame -1: expected a frame in [0, 2,000,000,000]"),
             (["--table", "main", "--ddof", "7"], "--ddof 7: expected 0"),
             (["--table", "main", "--reps", "5"], "--reps 5: expected between 10 and 100,000"),
             (["--table", "main", "--seed", "-2"], "--seed -2: expected a seed in [0, 4,294,967,295]"),
             (["--figure", "learning-curves", "--out", str(existing)], "a file of that name exists"),
             (["--html", str(existing)], "a file of that name exists"),
             (["--table", "main", "--out", str(tmp_path)], "--out DIR is where --figure writes")]
    for flags, message in cases:
        result = runner.invoke(app, ["report", "--study", "s", *flags, "--db", db])
        assert result.exit_code == 2 and message in result.stderr, (flags, result.output)
    assert existing.read_text() == "keep me" and not (tmp_path / "none.db").exists()
