"""The report's paper-specific content on runs stored in a real database: the lambda table, labels,
the sparse table's ac row, and the notes the paper's estimators need."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from agents.records import EvalRecord
from varstudy.cli import app
from varstudy.runspec import RunSpec
from varstudy.spec import Overrides, expand, load_spec
from varstudy.store import Store

ROOT = Path(__file__).resolve().parent.parent
runner = CliRunner()


def stored_study(url: str, study: str, score: Callable[[RunSpec], list[float]], **overrides: object) -> list[RunSpec]:
    """Queue experiments.yaml's `study` and finish every run with one evaluation at its last frame whose
    episode returns are score(run): stored runs without training, read back by the report as any."""
    plan = expand(load_spec(ROOT / "experiments.yaml"), study, Overrides(**overrides))  # type: ignore[arg-type]
    store = Store.open(url)
    store.submit(study, plan.spec_text, plan.runs)
    by_id = {r.run_id: r for r in plan.runs}
    claims = store.claim("test", 60, limit=len(plan.runs))
    for claim in claims:
        run = by_id[claim.run_id]
        frame = run.config.budget.frames
        store.finish_attempt(claim.attempt_id, "done", env_info={"frames_done": frame},
                             records=[EvalRecord(frame, frame // 2, tuple(score(run)))])
    store.close()
    return list(plan.runs)


def report(url: str, *args: str) -> str:
    result = runner.invoke(app, ["report", "--db", url, *args])
    assert result.exit_code == 0, result.output
    return result.output


def test_tune_lambda_table_has_a_column_per_lambda_with_hand_computed_stats(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'v.db'}"
    runs = stored_study(url, "tune-lambda", lambda r: [1000 * r.config.agent.action_penalty + r.config.seeds.seed,
                                                       1000 * r.config.agent.action_penalty + r.config.seeds.seed + 2],
                        seeds=3, obs="states")
    assert len(runs) == 3 + 6 * 3
    rows = json.loads(report(url, "--study", "tune-lambda", "--table", "tune-lambda", "-f", "json"))
    header = ["metric", "method", "lambda=0", "lambda=1e-06", "lambda=1e-05", "lambda=0.0001", "lambda=0.001",
              "lambda=0.01", "lambda=0.1"]
    assert rows["columns"] == header
    mean = {(r["metric"], r["method"]): r for r in rows["rows"]}
    # seed s, lambda l: episodes 1000 l + s and 1000 l + s + 2, run score 1000 l + s + 1; seeds 0..2
    assert mean[("mean", "baseline")]["lambda=0"] == pytest.approx(2.0)
    assert mean[("mean", "baseline")]["lambda=0.1"] is None
    for value in (1e-6, 1e-5, 1e-4, 1e-3, 1e-2, 1e-1):
        assert mean[("mean", "penalty")][f"lambda={value:g}"] == pytest.approx(1000 * value + 2.0)
        assert mean[("std", "penalty")][f"lambda={value:g}"] == pytest.approx(np.std([0, 1, 2]))
        assert mean[("n", "penalty")][f"lambda={value:g}"] == 3
