"""README "Bring your own agent": the agent and the YAML exactly as printed, through `varstudy submit`.

The two code blocks between the byo-agent markers are written to a fresh folder as `my_agent.py` and
`experiments.yaml`; `varstudy submit experiments.yaml --study mine` runs there as its own process on a
SQLite file and the module's local Ray, and the database must hold every record the protocol implies.
"""

from __future__ import annotations

import ast
import json
import os
import re
import subprocess
import sys
from collections.abc import Iterator

import pytest

from agents import plugin
from tests.scheduler_support import ROOT, rows
from varstudy.spec import StudyPlan, expand, load_spec
from varstudy.store import Store

README = (ROOT / "README.md").read_text()


def readme_blocks() -> tuple[str, str]:
    section = README.split("<!-- byo-agent:start -->")[1].split("<!-- byo-agent:end -->")[0]
    python = re.search(r"```python\n(.*?)```", section, re.S)
    yaml = re.search(r"```yaml\n(.*?)```", section, re.S)
    assert python and yaml, "the README's byo-agent section lost a code block"
    return python.group(1), yaml.group(1)


@pytest.fixture
def readme_study(tmp_path, monkeypatch) -> Iterator[StudyPlan]:  # type: ignore[no-untyped-def]
    """The two blocks written to `tmp_path` as the README says, and the study they make, expanded."""
    python, yaml = readme_blocks()
    (tmp_path / "my_agent.py").write_text(python)
    (tmp_path / "experiments.yaml").write_text(yaml)
    monkeypatch.setenv(plugin.PATH_VARIABLE, os.environ.get(plugin.PATH_VARIABLE, ""))  # load_spec adds to it
    monkeypatch.delitem(sys.modules, "my_agent", raising=False)
    try:
        yield expand(load_spec(tmp_path / "experiments.yaml"), "mine")
    finally:
        plugin.resolve.cache_clear()  # the agent of this folder only


def test_the_readme_yaml_is_a_study_of_five_seeds_of_the_readme_agent(readme_study: StudyPlan) -> None:
    """What the README says of its two blocks, read from them: the YAML makes `mine` a study of five
    seeds of one method whose agent is the Python block's `train`, its config (HillClimb) filled from
    the YAML; the Python block needs nothing beyond the standard library, numpy and `agents`."""
    runs = readme_study.runs
    assert sorted(run.config.seeds.seed for run in runs) == [0, 1, 2, 3, 4]
    assert {(run.method, run.config.agent_name) for run in runs} == {("hill_climb", "my_agent:train")}
    spec = plugin.resolve("my_agent:train")
    assert spec.train.__module__ == "my_agent"
    given = {repr(spec.config_of(run.config)) for run in runs}
    assert given == {"HillClimb(noise=0.1)"}  # the config each run's context carries
    imported = {
        (node.module if isinstance(node, ast.ImportFrom) else alias.name).split(".")[0]
        for node in ast.walk(ast.parse(readme_blocks()[0])) if isinstance(node, ast.Import | ast.ImportFrom)
        for alias in node.names
    }
    assert imported <= {"dataclasses", "numpy", "agents"}, imported
    assert "varstudy submit experiments.yaml --study mine" in README


def test_the_readme_agent_runs_as_printed_through_submit(  # type: ignore[no-untyped-def]
    local_ray, tmp_path, readme_study: StudyPlan
) -> None:
    url = f"sqlite:///{tmp_path / 'mine.db'}"
    argv = [
        "submit",
        "experiments.yaml",
        "--study",
        "mine",
        "--db",
        url,
        "--artifacts",
        str(tmp_path / "art"),
        "--address",
        local_ray,
        "--cpus-per-run",
        "1",
        "--quiet",
    ]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    code = (
        "import sys, runpy; sys.argv = ['varstudy', *sys.argv[1:]]; "
        "runpy.run_module('varstudy', run_name='__main__')"
    )
    done = subprocess.run([sys.executable, "-c", code, *argv], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr
    store = Store.open(url, create=False)
    runs = rows(store, "SELECT run_id, status, attempts, config FROM runs ORDER BY seed")
    assert [r[1:3] for r in runs] == [("done", 1)] * 5
    # the runs stored are the study's: their ids hash the agent's name and its config
    assert sorted(r[0] for r in runs) == sorted(readme_study.run_ids)
    assert all(json.loads(r[3])["agent_name"] == "my_agent:train" for r in runs)
    # walker episodes are 1000 frames: 4 training episodes in 4000 frames, evaluations at frames 0, 2000 and
    # 4000 (the budget's end)
    episodes = rows(store, "SELECT r.seed, e.episode, e.frame, e.length FROM episodes e JOIN runs r "
                           "ON e.attempt_id = r.visible_attempt_id ORDER BY r.seed, e.episode")
    assert episodes == [(seed, i, 1000 * (i + 1), 1000) for seed in range(5) for i in range(4)]
    evals = rows(
        store,
        "SELECT r.seed, e.frame, e.episode, e.episode_return FROM eval_episodes e JOIN runs r "
        "ON e.attempt_id = r.visible_attempt_id ORDER BY r.seed, e.frame, e.episode",
    )
    frames = (0, 2000, 4000)
    assert [row[:3] for row in evals] == [(s, f, k) for s in range(5) for f in frames for k in range(2)]
    assert all(row[3] >= 0 for row in evals)
    # seeds differ in their perturbations and env resets, so their last evaluations differ
    finals = {row[0]: row[3] for row in evals if row[1] == 4000}
    assert len(set(finals.values())) > 1, "five seeds gave one and the same result"
