"""A pretrain study's encoder source chosen by its rule among a real, trained source study's runs.

The source study trains three tiny states-mode runs for real (Ray, dm-control, the agent); the rule
(`choose: smallest-above-mean`) is checked against the choice computed here by hand from the rows
of the database's final_evals view.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from tests.scheduler_support import count, rows, submit_args
from varstudy.cli import app
from varstudy.cli.sources import StoreSources
from varstudy.runspec import Dependency, RunSpec
from varstudy.spec import Overrides, expand, parse_spec
from varstudy.spec.choose import Candidate, SourceError, SourcePending, choose

SPEC = """\
version: 1
defaults:
  env: {obs: states}
  agent: {hidden_dim: 32, feature_dim: 16, encoder_channels: 16, ssl_head_dim: 32, batch_size: 32,
          replay_capacity: 2000, num_seed_frames: 1000, num_expl_steps: 500}
  budget: {frames: 2000, eval_every_frames: 1000, eval_episodes: 1}
  run: {trace_every_updates: 50, checkpoint_frames: [], resumable_every_frames: null}
methods:
  baseline: {}
  pretrain: {encoder_init: pretrained}
studies:
  source:
    methods: [baseline]
    tasks: [walker_walk]
    seeds: 3
  features:
    methods: [pretrain]
    tasks: [walker_walk]
    seeds: {start: 50, count: 1}
    pretrained_encoder: {study: source, method: baseline, choose: smallest-above-mean,
                         checkpoint: fraction=0.5}
"""
runner = CliRunner()


def submit(spec: Path, study: str, url: str, artifacts: Path, address: str) -> object:
    return runner.invoke(app, submit_args(url, artifacts, address, study=study, spec=spec))


def test_the_rule_picks_the_smallest_return_above_the_mean_once_every_source_run_is_done(
        local_ray, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    spec_file, url, artifacts = (
        tmp_path / "experiments.yaml",
        f"sqlite:///{tmp_path / 'v.db'}",
        tmp_path / "art",
    )
    spec_file.write_text(SPEC)
    plan = expand(parse_spec(SPEC), "source", Overrides())
    # episode 1 of 2: what features' rule needs of every source run
    assert plan.settings.checkpoint_frames == (1000,)

    early = submit(spec_file, "features", url, artifacts, local_ray)  # the source study is not there yet
    assert early.exit_code == 1, early.output
    text = " ".join(early.output.split())
    assert (
        "1 run(s) (pretrain) not queued yet" in text
        and "3 of 3 of study 'source''s 3 'baseline' runs" in text
    )
    assert "submit study 'source'" in text and "nothing to queue yet" in text
    from varstudy.store import Store

    store = Store.open(url)
    assert count(store, "runs") == 0

    done = submit(spec_file, "source", url, artifacts, local_ray)
    assert done.exit_code == 0, done.output
    finals = rows(
        store,
        "SELECT r.run_id, r.seed, f.mean_return FROM final_evals f JOIN runs r USING (run_id) "
        "JOIN study_runs s USING (run_id) WHERE s.study = 'source'",
    )
    assert len(finals) == 3 and len({value for _, _, value in finals}) == 3
    mean = sum(value for _, _, value in finals) / 3
    expected = min((value, seed, run_id) for run_id, seed, value in finals if value > mean)[2]

    later = submit(spec_file, "features", url, artifacts, local_ray)
    assert later.exit_code == 0, later.output
    assert f"pretrained encoder source, walker_walk: {expected}" in later.output.replace("\n", " ")
    (pretrain_id, status), = rows(store, "SELECT run_id, status FROM runs WHERE method = 'pretrain'")
    assert status == "done"
    assert rows(store, "SELECT depends_on_run_id, checkpoint FROM run_dependencies WHERE run_id = :r",
                r=pretrain_id) == [(expected, "frame=1000")]
    # the id is the content hash of the config and the chosen dependency: the same on every submit
    pretrain = next(r for r in expand(parse_spec(SPEC), "features", Overrides(), StoreSources(store)).runs
                    if r.method == "pretrain")
    assert pretrain.run_id == pretrain_id == RunSpec(pretrain.config, "pretrain",
                                                     depends_on=(Dependency(expected, "frame=1000"),)).run_id
    again = submit(spec_file, "features", url, artifacts, local_ray)
    assert again.exit_code == 0 and "0 runs queued, 1 already in the database" in again.output, again.output
    assert count(store, "runs") == 4
    store.close()


def test_the_rule_waits_for_unfinished_runs_and_scores_only_done_ones() -> None:
    runs = [Candidate("a", 0, "done", 10.0), Candidate("b", 1, "done", 30.0), Candidate("c", 2, "done", 20.0),
            Candidate("d", 3, "done", 40.0), Candidate("e", 4, "failed", None)]
    chosen = choose("smallest-above-mean", runs, "runs")
    # 30 is the smallest above 25; the failed run is not scored
    assert (chosen.run_id, chosen.mean) == ("b", 25.0)
    with pytest.raises(SourcePending, match="1 of 2 of runs are not finished \\(running\\)"):
        choose("smallest-above-mean", [runs[0], Candidate("f", 5, "running", None)], "runs")
    with pytest.raises(SourcePending, match="not in the database"):
        choose("smallest-above-mean", [runs[0], Candidate("g", 6, None, None)], "runs")
    with pytest.raises(SourceError, match="none of runs finished with a finite final return"):
        choose("smallest-above-mean", [runs[4]], "runs")
    tied = [Candidate("x", 7, "done", 5.0), Candidate("y", 2, "done", 5.0)]
    # none above: the lowest seed of the best
    assert choose("smallest-above-mean", tied, "runs").run_id == "y"


def test_choose_and_seed_exclude_each_other_and_the_rule_is_named() -> None:
    from varstudy.spec import SpecError

    with pytest.raises(
        SpecError, match="give `seed` \\(a fixed source run\\) or `choose` \\(a rule\\), not both"
    ):
        parse_spec(SPEC.replace("choose: smallest-above-mean", "choose: smallest-above-mean, seed: 0"))
    with pytest.raises(SpecError, match="choose: expected one of smallest-above-mean, found 'best'"):
        parse_spec(SPEC.replace("choose: smallest-above-mean", "choose: best"))
