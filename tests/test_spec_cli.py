"""`varstudy validate` / `varstudy expand` through typer's CliRunner, and the dry-run description."""

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from varstudy.cli import app
from varstudy.spec import Overrides, describe_plan, expand, load_spec
from varstudy.spec.describe import PIXEL_GPU_HOURS_PER_MILLION_FRAMES

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENTS = str(ROOT / "experiments.yaml")
runner = CliRunner()


def test_validate_accepts_the_repository_file() -> None:
    result = runner.invoke(app, ["validate", EXPERIMENTS])
    assert result.exit_code == 0, result.output
    studies = len(load_spec(ROOT / "experiments.yaml").studies)
    assert studies >= 16 and f"{studies} studies - valid" in result.output and "ideas" in result.output


def test_validate_exits_2_with_the_position_of_the_mistake(tmp_path: Path) -> None:
    bad = tmp_path / "experiments.yaml"
    bad.write_text(
        (ROOT / "experiments.yaml")
        .read_text()
        .replace(
            "methods: [baseline, penalty, actor_pnorm, both_pnorm,",
            "methods: [baseline, penalty, actor_pnorm, both_pnrom,",
        )
    )
    result = runner.invoke(app, ["validate", str(bad)])
    assert result.exit_code == 2
    assert "error: unknown method 'both_pnrom' in study 'ideas' (" in result.stderr
    assert result.stderr.strip().endswith("did you mean 'both_pnorm'?")
    missing = runner.invoke(app, ["validate", str(tmp_path / "nope.yaml")])
    assert missing.exit_code == 2 and "no such file" in missing.stderr


def test_expand_prints_the_dry_run_without_a_database(tmp_path: Path) -> None:
    db = tmp_path / "varstudy.db"
    result = runner.invoke(app, ["expand", EXPERIMENTS, "--study", "ideas", "--seeds", "3", "--obs", "states",
                                 "--set", "budget.frames=20000", "--db", f"sqlite:///{db}"])
    assert result.exit_code == 0, result.output
    assert "study ideas: 165 runs (165 new, 0 already in the database)" in result.output
    assert "no database at" in result.output and "every run counted as new" in result.output
    assert not db.exists()  # expand never creates a database


def test_expand_json_lists_every_run(tmp_path: Path) -> None:
    result = runner.invoke(app, ["expand", EXPERIMENTS, "--study", "smoke", "--format", "json"])
    assert result.exit_code == 0, result.output
    body = json.loads(result.stdout)
    assert body["totals"]["runs"] == 4 and body["totals"]["frames"] == 4 * 2000
    assert {(r["method"], r["seed"]) for r in body["runs"]} == {
        ("baseline", 0),
        ("baseline", 1),
        ("combined", 0),
        ("combined", 1),
    }
    assert all(r["run_id"].startswith("r1-") and r["new"] for r in body["runs"])
    plan = expand(load_spec(EXPERIMENTS), "smoke")
    assert [r["run_id"] for r in body["runs"]] == list(plan.run_ids)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--study", "idaes"], "unknown study 'idaes' (--study); did you mean 'ideas'?"),
        (["--study", "ideas", "--set", "agent.lrr=1"], "did you mean 'agent.lr'?"),
        (
            ["--study", "ideas", "--set", "budget.frames=100"],
            "budget.frames: 100 is below agent.num_seed_frames (4000)",
        ),
        (["--study", "ideas", "--seeds", "0"], "--seeds: expected a positive integer, found 0"),
        (
            ["--study", "pixels-cpu", "--task", "cartpole_balanse"],
            "study 'pixels-cpu' has no task 'cartpole_balanse' (it has cartpole_balance, "
            "cartpole_balance_sparse) (--task cartpole_balanse); did you mean 'cartpole_balance'?",
        ),
        (["--study", "ideas", "--method", "baseline", "--method", "clip"], "has no method 'clip'"),
        (
            ["--study", "reseed", "--seeds", "11"],
            "--seeds 11: this study lists only 10 init/data pairs explicitly",
        ),
    ],
)
def test_expand_exits_2_on_bad_arguments(args: list[str], message: str) -> None:
    result = runner.invoke(app, ["expand", EXPERIMENTS, *args])
    assert result.exit_code == 2, result.output
    assert message in result.stderr


def test_describe_counts_new_and_existing_and_estimates_compute() -> None:
    spec = load_spec(EXPERIMENTS)
    plan = expand(spec, "main", Overrides(seeds=2))
    existing = set(plan.run_ids[:5]) | {"r1-not-in-this-plan"}
    description = describe_plan(plan, existing)
    totals = description.totals
    assert (totals["runs"], totals["new"], totals["existing"]) == (20, 15, 5)
    assert totals["frames"] == 20 * 1_000_000 and totals["new_frames"] == 15 * 1_000_000
    assert totals["gpu_hours"] == pytest.approx(15 * PIXEL_GPU_HOURS_PER_MILLION_FRAMES)
    assert totals["cpu_hours"] == 0
    rows = {(r["method"], r["task"]): r for r in description.rows}
    assert len(rows) == 2 * 5 and all(r["runs"] == 2 for r in rows.values())
    states = describe_plan(expand(spec, "quick"), set()).totals
    assert states["gpu_hours"] == 0 and 0 < states["cpu_hours"] < 1
    assert description.to_frame().shape == (10, 8)


def test_expand_counts_stored_runs_when_the_store_exists(tmp_path: Path) -> None:
    store_module = pytest.importorskip("varstudy.store", reason="the store lands on another branch")
    url = f"sqlite:///{tmp_path / 'v.db'}"
    plan = expand(
        load_spec(EXPERIMENTS), "verify", Overrides(seeds=1, obs="states", sets=("budget.frames=20000",))
    )
    store_module.Store.open(url).submit("verify", plan.spec_text, plan.runs)
    result = runner.invoke(app, ["expand", EXPERIMENTS, "--study", "main", "--seeds", "1", "--obs", "states",
                                 "--set", "budget.frames=20000", "--db", url])
    assert result.exit_code == 0, result.output
    assert "study main: 10 runs (5 new, 5 already in the database)" in result.output


def test_task_and_method_narrow_a_study_to_their_runs_and_what_those_depend_on(tmp_path: Path) -> None:
    """`--task` / `--method` keep the matching runs with unchanged ids, plus the runs they depend on, so
    one task of a study can train first and the rest join it later with one submit of the whole study."""
    spec = load_spec(EXPERIMENTS)
    whole = expand(spec, "random-action", Overrides(seeds=2))
    task = whole.runs[0].task
    narrow = expand(spec, "random-action", Overrides(seeds=2, tasks=(task,)))
    evaluated = [r for r in whole.runs if r.task == task and r.config.kind == "evaluate"]
    assert len(evaluated) == 2 * 11 and {r.run_id for r in evaluated} <= set(narrow.run_ids)
    sources = {d.run_id for r in evaluated for d in r.depends_on}
    assert len(sources) == 2 and set(narrow.run_ids) == {r.run_id for r in evaluated} | sources
    assert {r.task for r in narrow.runs} == {task} and narrow.overrides == ("--seeds 2", f"--task {task}")
    methods = expand(spec, "ideas", Overrides(seeds=1, methods=("baseline", "penalty")))
    assert {r.method for r in methods.runs} == {"baseline", "penalty"}
    assert len(methods.runs) == 2 * 5  # two methods, five tasks, one seed
    both = expand(spec, "ideas", Overrides(seeds=1, methods=("baseline",), tasks=(task,)))
    assert [(r.method, r.task) for r in both.runs] == [("baseline", task)]

    store_module = pytest.importorskip("varstudy.store")
    store = store_module.Store.open(f"sqlite:///{tmp_path / 'v.db'}")
    first = store.submit("random-action", narrow.spec_text, narrow.runs)
    rest = store.submit("random-action", whole.spec_text, whole.runs)
    assert (first.new, first.existing) == (len(narrow.runs), 0)
    assert (rest.new, rest.existing) == (len(whole.runs) - len(narrow.runs), len(narrow.runs))
    store.close()
