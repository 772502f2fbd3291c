"""`varstudy submit/resume/status/runs/cancel/retry` on a real SQLite file, without training.

Bad input exits 2 with a message naming what is wrong and changes nothing; the queue commands read
and guardedly update the store only (they work with no scheduler attached).
"""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from tests.scheduler_support import count, rows
from varstudy.cli import app
from varstudy.spec import Overrides, expand, load_spec
from varstudy.store import Store

ROOT = Path(__file__).resolve().parent.parent
SPEC = str(ROOT / "experiments.yaml")
runner = CliRunner()


def test_submit_rejects_bad_input_before_touching_the_database(tmp_path: Path) -> None:
    db = tmp_path / "v.db"
    url = f"sqlite:///{db}"
    result = runner.invoke(app, ["submit", SPEC, "--study", "smokey", "--db", url])
    assert result.exit_code == 2 and "smokey" in result.output
    result = runner.invoke(
        app, ["submit", SPEC, "--study", "smoke", "--set", "budget.framez=10", "--db", url]
    )
    assert result.exit_code == 2 and "framez" in result.output
    result = runner.invoke(app, ["submit", SPEC, "--study", "smoke", "--cpus-per-run", "-1", "--db", url])
    assert result.exit_code == 2 and "cpus_per_run" in result.output
    assert not db.exists()
    result = runner.invoke(app, ["resume", "nothing", "--db", url])  # resume never creates a database
    assert result.exit_code == 2 and f"no database at {db}" in result.output and not db.exists()
    Store.open(url).close()
    result = runner.invoke(app, ["resume", "nothing", "--db", url])
    assert result.exit_code == 2 and "no study named 'nothing'" in result.output


def test_dry_run_queues_nothing_and_creates_no_database(tmp_path: Path) -> None:
    db = tmp_path / "v.db"
    url = f"sqlite:///{db}"
    result = runner.invoke(app, ["submit", SPEC, "--study", "smoke", "--dry-run", "--db", url])
    assert result.exit_code == 2 and f"no database at {db}" in result.stderr and not db.exists()
    Store.open(url).close()
    result = runner.invoke(app, ["submit", SPEC, "--study", "smoke", "--dry-run", "--db", url])
    assert result.exit_code == 0 and "4 runs" in result.output
    assert count(Store.open(url), "runs") == 0


def test_release_freed_memory_is_an_option_the_detached_scheduler_keeps(tmp_path: Path) -> None:
    from varstudy.cli.submit import _execution_args, _options

    assert not _options(tmp_path, 45.0, 1.0, 0.0, None, keep_freed_memory=False).keep_freed_memory
    assert _options(tmp_path, 45.0, 1.0, 0.0, None, keep_freed_memory=True).keep_freed_memory
    released = _execution_args(None, 1.0, 0.0, None, tmp_path, 45.0, None, keep_freed_memory=False)
    assert "--release-freed-memory" in released
    assert "--release-freed-memory" not in _execution_args(None, 1.0, 0.0, None, tmp_path, 45.0, None)
    url = f"sqlite:///{tmp_path / 'v.db'}"
    Store.open(url).close()
    result = runner.invoke(app, ["submit", SPEC, "--study", "smoke", "--dry-run", "--release-freed-memory",
                                 "--db", url])
    assert result.exit_code == 0, result.output


def test_status_runs_cancel_retry_read_the_store(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'v.db'}"
    store = Store.open(url)
    plan = expand(load_spec(SPEC), "smoke", Overrides())
    store.submit("smoke", plan.spec_text, plan.runs, max_attempts=1)
    claimed = store.claim("someone", 60, limit=2)
    store.write_records(claimed[0].attempt_id, [])
    store.finish_attempt(claimed[0].attempt_id, "done", env_info={"frames_done": 2000})
    result = runner.invoke(app, ["status", "smoke", "--db", url, "--json"])
    assert result.exit_code == 0, result.output
    status = json.loads(result.output)
    assert status["frames_total"] == 8000 and status["frames_done"] == 2000
    by_method = {(r["method"], r["done"], r["running"], r["queued"]) for r in status["rows"]}
    assert sum(r["done"] for r in status["rows"]) == 1 and sum(r["running"] for r in status["rows"]) == 1
    assert sum(r["queued"] for r in status["rows"]) == 2 and len(by_method) == 2
    table = runner.invoke(app, ["status", "smoke", "--db", url])
    assert "frames 2,000/8,000" in table.output and "ETA" in table.output
    listed = json.loads(runner.invoke(app, ["runs", "--study", "smoke", "--status", "done", "--db", url,
                                            "--json"]).output)
    assert [r["run_id"] for r in listed] == [claimed[0].run_id]
    bad = runner.invoke(app, ["runs", "--status", "finished", "--db", url])
    assert bad.exit_code == 2 and "expected one of" in bad.output
    store.finish_attempt(claimed[1].attempt_id, "failed", error="boom")
    cancelled = runner.invoke(app, ["cancel", "smoke", "--db", url]).output
    assert "study smoke: 0 running runs asked to stop, 2 queued runs cancelled" in cancelled, cancelled
    assert "1 failed run queued again" in runner.invoke(app, ["retry", "smoke", "--db", url]).output
    assert dict(rows(store, "SELECT status, count(*) FROM runs GROUP BY status")) == {
        "done": 1, "queued": 1, "cancelled": 2}
    assert runner.invoke(app, ["cancel", "nope", "--db", url]).exit_code == 2


def test_cancel_and_retry_take_one_method_task_or_run(tmp_path: Path) -> None:
    """`cancel`/`retry --method/--task/--run` touch the runs they name and no other; a filter naming
    nothing of the study is refused (exit 2, what the study has) and changes nothing."""
    url = f"sqlite:///{tmp_path / 'v.db'}"
    store = Store.open(url)
    plan = expand(load_spec(SPEC), "smoke", Overrides())
    store.submit("smoke", plan.spec_text, plan.runs, max_attempts=1)
    statuses = "SELECT method, seed, status FROM runs ORDER BY method, seed"

    result = runner.invoke(app, ["cancel", "smoke", "--method", "combined", "--db", url])
    assert result.exit_code == 0 and "0 running runs asked to stop, 2 queued runs cancelled" in result.output
    assert rows(store, statuses) == [("baseline", 0, "queued"), ("baseline", 1, "queued"),
                                     ("combined", 0, "cancelled"), ("combined", 1, "cancelled")]
    for flag, value, held in (("--task", "walker_run", "walker_walk"),
                              ("--method", "baseline2", "baseline, combined"),
                              ("--run", "r1-nope", plan.runs[0].run_id)):
        for command in ("cancel", "retry"):
            bad = runner.invoke(app, [command, "smoke", flag, value, "--db", url])
            assert bad.exit_code == 2, bad.output
            assert f"{flag}: study 'smoke' has no run with" in bad.output and repr(value) in bad.output
            assert held in bad.output
    assert [status for *_, status in rows(store, statuses)] == ["queued", "queued", "cancelled", "cancelled"]

    combined_seed_1 = next(run.run_id for run in plan.runs
                           if (run.method, run.config.seeds.seed) == ("combined", 1))
    assert "0 failed runs queued again" in runner.invoke(app, ["retry", "smoke", "--run", combined_seed_1,
                                                                "--db", url]).output
    result = runner.invoke(app, ["retry", "smoke", "--run", combined_seed_1, "--cancelled", "--db", url])
    assert "1 failed or cancelled run queued again" in result.output, result.output
    result = runner.invoke(app, ["cancel", "smoke", "--task", "walker_walk", "--method", "baseline",
                                 "--db", url])
    assert "2 queued runs cancelled" in result.output
    assert rows(store, statuses) == [("baseline", 0, "cancelled"), ("baseline", 1, "cancelled"),
                                     ("combined", 0, "cancelled"), ("combined", 1, "queued")]
