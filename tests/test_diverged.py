"""Diverged is diverged: a run whose actions or losses become non-finite ends `diverged`, once, never
retried, and the reports and `status` count it as such.

DrQ-v2's combined agent at lr 1e8 (a real tiny states-mode run): its first update makes the actor's
output NaN, and the NaN action is refused before MuJoCo (which would raise PhysicsError, a failure
retried three times). Two plugin agents (tests/diverging_agents.py) diverge their own ways. All through
`varstudy submit` as its own process, on a SQLite file and the module's local Ray.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from agents.config import EnvConfig, ObsMode
from agents.envs import NonFiniteAction, make_env
from tests.frames_helpers import evals_frame, runs_frame
from tests.scheduler_support import ROOT, rows
from varstudy.analysis.tables import mean_std_table
from varstudy.store import Store

SPEC = """
methods:
  combined: {normalization: both_pnorm, action_penalty: 1.0e-6, ssl_steps: 10_000}
  sends_diverged: {agent: "tests.diverging_agents:sends_diverged"}
  nan_action: {agent: "tests.diverging_agents:nan_action"}
studies:
  diverging:
    methods: [combined, sends_diverged, nan_action]
    tasks: [walker_walk]
    seeds: 1
    env: {obs: states}
    agent: {lr: 1.0e8, hidden_dim: 32, feature_dim: 16, batch_size: 32, replay_capacity: 2000,
            num_seed_frames: 1000, num_expl_steps: 500}
    budget: {frames: 2000, eval_every_frames: 1000, eval_episodes: 1}
"""


def varstudy(cwd, *argv: str) -> subprocess.CompletedProcess:  # type: ignore[no-untyped-def]
    env = {k: v for k, v in os.environ.items() if k != "VARSTUDY_DB"}
    return subprocess.run([sys.executable, "-m", "varstudy", *argv], cwd=cwd, capture_output=True, text=True,
                          env={**env, "PYTHONPATH": str(ROOT), "RAY_USAGE_STATS_ENABLED": "0"}, timeout=600)


def test_a_non_finite_action_is_refused_before_the_physics_and_changes_nothing() -> None:
    env = make_env(EnvConfig(task="walker_walk", obs=ObsMode.states), 0)
    env.reset()
    before = env.total_frames
    for bad in (np.nan, np.inf):
        action = np.zeros(env.action_dim)
        action[2] = bad
        with pytest.raises(NonFiniteAction) as caught:
            env.step(action)
        assert caught.value.value == bad or (math.isnan(bad) and math.isnan(caught.value.value))
    assert env.total_frames == before
    env.close()


def test_diverging_runs_end_diverged_once_and_are_counted_as_such(local_ray, tmp_path) -> None:  # type: ignore[no-untyped-def]
    (tmp_path / "experiments.yaml").write_text(SPEC)
    url = f"sqlite:///{tmp_path / 'd.db'}"
    done = varstudy(tmp_path, "submit", "experiments.yaml", "--study", "diverging", "--db", url,
                    "--artifacts", str(tmp_path / "art"), "--address", local_ray, "--cpus-per-run", "1",
                    "--quiet")
    assert "Traceback" not in done.stdout + done.stderr, done.stdout + done.stderr
    store = Store.open(url, create=False)
    runs = {m: r for m, *r in rows(store, "SELECT method, status, attempts, failures, losses, run_id "
                                          "FROM runs")}
    assert {m: tuple(r[:4]) for m, r in runs.items()} == {
        m: ("diverged", 1, 0, 0) for m in ("combined", "sends_diverged", "nan_action")}
    errors = dict(rows(store, "SELECT r.method, a.error FROM attempts a JOIN runs r USING (run_id) "
                              "WHERE a.outcome = 'diverged' AND r.error = a.error"))
    assert errors == {"combined": "diverged at frame 1002 (step 501): action = nan",
                      "sends_diverged": "diverged at frame 1000 (step 500): critic_loss = inf",
                      "nan_action": "diverged at frame 0 (step 0): action = nan"}
    # DrQ-v2's action was NaN after its first update (frame 1,000): the run's records end there
    frames = {m: [f for (f,) in rows(store, "SELECT DISTINCT frame FROM eval_episodes WHERE run_id = :r "
                                            "ORDER BY frame", r=runs[m][4])] for m in runs}
    assert frames == {"combined": [0, 1000], "sends_diverged": [0], "nan_action": [0]}
    status = varstudy(tmp_path, "status", "diverging", "--db", url, "--format", "json")
    assert status.returncode == 0, status.stderr
    counted = {r["method"]: (r["done"], r["failed"], r["diverged"], r["frames_done"])
               for r in json.loads(status.stdout)["rows"]}
    # the record sends_diverged sent after its Diverged (frame 2,000) was dropped: it reached frame 1,000
    assert counted == {"combined": (0, 0, 1, 1002), "sends_diverged": (0, 0, 1, 1000),
                       "nan_action": (0, 0, 1, 0)}
    store.close()


def test_a_diverged_run_counts_in_a_table_at_its_last_evaluation_and_the_table_says_so() -> None:
    evals = evals_frame([
        ("baseline", "walker_walk", 0, 0, [1]), ("baseline", "walker_walk", 0, 100, [10]),
        ("baseline", "walker_walk", 1, 0, [2]), ("baseline", "walker_walk", 1, 100, [30]),
        ("baseline", "walker_walk", 2, 0, [4]),  # diverged after frame 0
    ])
    runs = runs_frame(evals, status={"baseline-walker_walk-2": "diverged"})
    table = mean_std_table(evals, runs, name="ideas")
    assert table.n.loc["baseline", "walker_walk"] == 3  # every seed, as the paper's tables
    assert table.mean.loc["baseline", "walker_walk"] == pytest.approx((10 + 30 + 4) / 3)
    assert "baseline / walker_walk: 1 of 3 runs diverged, scored at their last evaluation (frame 0..0)" in (
        table.notes)
