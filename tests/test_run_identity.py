"""A run's identity survives change: today's ids stay, and a new field enters the hash only off its default.

tests/golden/run_ids.json holds every study of experiments.yaml (as written, and shrunk as the README
shrinks them for a CPU) with each run's id and the first 16 hex digits of its checkpoint config hash,
as the code before agents/identity.py made them. Regenerate it only when identity changes on purpose
(a new HASH_PREFIX), never to make this test pass.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from agents.config import AgentConfig, EnvConfig, RunConfig
from agents.loop import config_hash
from agents.plugin import AgentSpec
from agents.sb3 import SacConfig
from varstudy.runspec import RunSpec
from varstudy.spec import Overrides, expand, load_spec

ROOT = Path(__file__).resolve().parent.parent
GOLDEN = json.loads((ROOT / "tests" / "golden" / "run_ids.json").read_text())
SHRUNK = " --seeds 2 --obs states --set budget.frames=20000"


@pytest.fixture(scope="module")
def spec():
    return load_spec(ROOT / "experiments.yaml")


def _plan(spec, label: str):
    name, shrunk = label.removesuffix(SHRUNK), label.endswith(SHRUNK)
    overrides = Overrides(sets=("budget.frames=20000",), seeds=2, obs="states") if shrunk else Overrides()
    return expand(spec, name, overrides, max_runs=100_000)


def test_the_golden_list_covers_the_studies_the_issue_names():
    for study in ("smoke", "quick", "main", "ideas", "lr-cpu", "pixels-cpu", "sac-vs-drqv2-cpu"):
        assert GOLDEN[study] and GOLDEN[study + SHRUNK]


@pytest.mark.parametrize("label", sorted(GOLDEN))
def test_every_run_id_and_checkpoint_hash_is_what_it_was(spec, label):
    now = [[run.run_id, config_hash(run.config)[:16]] for run in _plan(spec, label).runs]
    assert now == GOLDEN[label]


@dataclasses.dataclass(frozen=True, slots=True)
class ExtendedAgent(AgentConfig):
    """DrQ-v2's config with one field added, as a contributor would add it."""

    new_knob: float = 0.5


@dataclasses.dataclass(frozen=True, slots=True)
class ExtendedEnv(EnvConfig):
    new_env_knob: str = "off"


def _extended(config: RunConfig, **values) -> RunConfig:
    agent = ExtendedAgent(**{f.name: getattr(config.agent, f.name) for f in dataclasses.fields(AgentConfig)},
                          **{k: v for k, v in values.items() if k == "new_knob"})
    env = ExtendedEnv(**{f.name: getattr(config.env, f.name) for f in dataclasses.fields(EnvConfig)},
                      **{k: v for k, v in values.items() if k == "new_env_knob"})
    return dataclasses.replace(config, agent=agent, env=env)


@pytest.mark.parametrize("study", ["smoke", "main", "ideas", "random-action"])
def test_a_new_field_at_its_default_changes_no_id_and_no_checkpoint_hash(spec, study):
    for run in _plan(spec, study).runs:
        extended = _extended(run.config)
        assert RunSpec(extended, run.method, depends_on=run.depends_on).run_id == run.run_id
        assert config_hash(extended) == config_hash(run.config)


@pytest.mark.parametrize("values", [{"new_knob": 0.7}, {"new_env_knob": "on"}])
def test_a_new_field_off_its_default_is_a_new_run(spec, values):
    runs = _plan(spec, "smoke").runs
    changed = {RunSpec(_extended(run.config, **values), run.method).run_id for run in runs}
    assert changed.isdisjoint(run.run_id for run in runs) and len(changed) == len(runs)
    assert all(config_hash(_extended(run.config, **values)) != config_hash(run.config) for run in runs)


@dataclasses.dataclass(frozen=True, slots=True)
class ExtendedSac(SacConfig):
    new_knob: int = 3


def _sac_hashed(config_type: type, values: dict) -> dict:
    return AgentSpec("sb3-sac", lambda context, emit: None, config_type, 1).hashed_params(values)


def test_a_plugin_config_gains_a_field_without_changing_its_runs():
    lr = {"learning_rate": 1e-3}
    assert _sac_hashed(ExtendedSac, lr) == _sac_hashed(SacConfig, lr)
    assert _sac_hashed(ExtendedSac, {"new_knob": 4}) == {**_sac_hashed(SacConfig, {}), "new_knob": 4}
    stored = AgentSpec("sb3-sac", lambda context, emit: None, ExtendedSac, 1).values({})
    assert stored.values()["new_knob"] == 3  # stored with the run all the same, defaults filled in


def _varstudy(*argv: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    command = [str(Path(sys.executable).with_name("varstudy")), *argv]
    return subprocess.run(command, cwd=cwd, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "RAY_USAGE_STATS_ENABLED": "0"})


def test_a_database_of_the_previous_version_upgrades_and_its_resubmit_trains_nothing(tmp_path):
    """tests/store_assets/smoke-done-8ec406a.db: `varstudy submit experiments.yaml --study smoke` by the
    code at 8ec406a (schema 0008), before run identity moved to agents/identity.py."""
    db = tmp_path / "smoke.db"
    shutil.copy(ROOT / "tests" / "store_assets" / "smoke-done-8ec406a.db", db)
    url = f"sqlite:///{db}"
    before = _rows(db, "SELECT run_id, status FROM runs ORDER BY run_id")
    assert [status for _, status in before] == ["done"] * 4
    upgraded = _varstudy("db", "upgrade", "--db", url, cwd=ROOT)
    assert upgraded.returncode == 0, upgraded.stderr
    planned = _varstudy("expand", "experiments.yaml", "--study", "smoke", "--db", url, "--format", "json",
                        cwd=ROOT)
    assert planned.returncode == 0, planned.stderr
    rows = json.loads(planned.stdout)["runs"]
    assert sorted(row["run_id"] for row in rows) == [run_id for run_id, _ in before]
    assert not any(row["new"] for row in rows), rows
    again = _varstudy("submit", "experiments.yaml", "--study", "smoke", "--db", url,
                      "--artifacts", str(tmp_path / "artifacts"), cwd=ROOT)
    assert again.returncode == 0, again.stderr
    assert _rows(db, "SELECT run_id, status FROM runs ORDER BY run_id") == before
    assert _rows(db, "SELECT count(*) FROM attempts") == [(4,)]


def _rows(db: Path, sql: str) -> list[tuple]:
    with sqlite3.connect(db) as connection:
        return connection.execute(sql).fetchall()
