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


def stored_study(
    url: str, study: str, score: Callable[[RunSpec], list[float]], **overrides: object
) -> list[RunSpec]:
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
    runs = stored_study(
        url,
        "tune-lambda",
        lambda r: [
            1000 * r.config.agent.action_penalty + r.config.seeds.seed,
            1000 * r.config.agent.action_penalty + r.config.seeds.seed + 2,
        ],
        seeds=3,
        obs="states",
    )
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


def test_sparse_table_prints_ac_in_the_papers_place_and_rows_by_label(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'v.db'}"
    stored_study(
        url,
        "sparse",
        lambda r: [float(r.config.seeds.seed), r.config.seeds.seed + 2.0],
        seeds=2,
        obs="states",
    )
    table = json.loads(report(url, "--study", "sparse", "--table", "sparse", "-f", "json"))
    rows = [r["method"] for r in table["rows"] if r["metric"] == "mean"]
    # the paper's order and names: baseline (= combined), ssl+ac, ssl+nz, ac+nz, nz, ac, ssl, ssl+nz +ac
    assert rows == ["combined", "ssl+ac", "ssl+nz", "ac+nz", "nz", "ac", "ssl", "ssl+nz+ac"]
    assert any("its 'ac' is avg critic" in note for note in table["notes"])
    critic = json.loads(report(url, "--study", "sparse", "--table", "critic-ablation", "-f", "json"))
    named = [r["method"] for r in critic["rows"] if r["metric"] == "mean"]
    assert "avg critic" in named and "ac" not in named  # its own name in the critic table


def test_every_method_label_reaches_tables_and_the_eval_variance_note_explains_negative_alg(
    tmp_path: Path,
) -> None:
    url = f"sqlite:///{tmp_path / 'v.db'}"
    # ideas: labels from experiments.yaml (`label: both pnorm`, ...); names without a label stay as they are
    stored_study(url, "ideas", lambda r: [float(r.config.seeds.seed)] * 2, seeds=2, obs="states")
    md = report(url, "--study", "ideas", "--table", "ideas", "-f", "md")
    for label in ("both pnorm", "actor pnorm", "layer norm", "lr warmup", "grad clip 1", "grad clip 10",
                  "scale down", "output norm", "spectral", "penalty"):
        assert f"| mean | {label} |" in md
    assert "both_pnorm" not in md and "lr_warmup" not in md
    # eval-variance: every run's episodes 0 and 100 (sample var 5000) but run means 50 +- 1: alg < 0
    url2 = f"sqlite:///{tmp_path / 'e.db'}"
    stored_study(url2, "eval-variance", lambda r: [r.config.seeds.seed % 2, 100.0 + r.config.seeds.seed % 2],
                 seeds=4, obs="states")
    text = json.loads(report(url2, "--study", "eval-variance", "--table", "eval-variance", "-f", "json"))
    assert "alg can be negative" in text["convention"]
    note = next(n for n in text["notes"] if n.startswith("baseline / walker walk"))
    # by hand: per-run var (ddof 1) of {s, 100 + s} = 5000; run means 50, 51, 50, 51: var (ddof 1) = 1/3
    assert (
        f"alg = {1 / 3 - 5000 / 2:.1f} < 0" in note
        and "alg_raw 0.3" in note
        and "sample/|S| = 2500.0" in note
    )
