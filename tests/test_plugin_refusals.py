"""Only agents are agents: a method's `agent:` that names no @agent function, or a module that cannot be
imported, is one positioned line and exit 2 from validate, expand and submit (and submit --dry-run),
with nothing queued.

The broken modules are tests/agent_assets/ (the syntax error as a .txt, copied beside the file as a
.py: a module found in the working directory, as the README's own example is). Every case runs the
real console script (tests/cli_runner.py forks it) in its own folder with an empty database.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import sqlite3
import subprocess
import sys
from contextlib import closing
from pathlib import Path

import pytest

from agents import plugin
from tests.paths import ROOT
from varstudy.store import Store

ASSETS = ROOT / "tests" / "agent_assets"
RUNNER = ROOT / "tests" / "cli_runner.py"
SPEC = """methods:
  base: {}
  bad: {agent: "AGENT"}
studies:
  s:
    methods: [bad, base]
    tasks: [walker_walk]
    seeds: 1
    env: {obs: states}
    budget: {frames: 8000}
"""
NOT_AN_AGENT = ("is not marked @agent: an agent is a function train(context, emit) declared with "
                "@agent(config=...) of agents.plugin")
FROZEN = "expected a frozen dataclass (@dataclass(frozen=True)), found"


def asset(name: str) -> str:
    return str(ASSETS / f"{name}.py")


# agent as written -> what the one line says after "methods.bad.agent: agent AGENT" (CWD: the case's folder)
BROKEN = {
    "os:system": f" {NOT_AN_AGENT}",
    "builtins:print": f" {NOT_AN_AGENT}",
    "tests.agent_assets.undecorated:train": f" {NOT_AN_AGENT}",
    "syntax_error:train": ": importing syntax_error failed at CWD/syntax_error.py:6: SyntaxError: "
                          "'(' was never closed",
    "tests.agent_assets.raises_on_import:train": ": importing tests.agent_assets.raises_on_import failed at "
                                                 f"{asset('raises_on_import')}:6: KeyError: 'width'",
    "tests.agent_assets.config_plain_class:train": ": importing tests.agent_assets.config_plain_class failed "
                                                   f"at {asset('config_plain_class')}:10: TypeError: "
                                                   f"agent(config=Knobs): {FROZEN} a plain class",
    "tests.agent_assets.config_not_frozen:train": ": importing tests.agent_assets.config_not_frozen failed "
                                                  f"at {asset('config_not_frozen')}:13: TypeError: "
                                                  f"agent(config=Knobs): {FROZEN} a dataclass that is not "
                                                  "frozen",
    ":train": ": expected 'module:function' with both parts, found ':train'",
}
COMMANDS = {
    "validate": ["validate", "experiments.yaml"],
    "expand": ["expand", "experiments.yaml", "--study", "s"],
    "submit --dry-run": ["submit", "experiments.yaml", "--study", "s", "--dry-run", "--db", "sqlite:///v.db"],
    "submit": ["submit", "experiments.yaml", "--study", "s", "--db", "sqlite:///v.db", "--quiet"],
}


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[str, str], tuple[dict, Path]]:
    cases, folders = [], []
    for name in BROKEN:
        for command, argv in COMMANDS.items():
            folder = tmp_path_factory.mktemp("refused")
            (folder / "experiments.yaml").write_text(SPEC.replace("AGENT", name))
            shutil.copy(ASSETS / "syntax_error.py.txt", folder / "syntax_error.py")
            Store.open(f"sqlite:///{folder / 'v.db'}").close()  # an empty study database
            cases.append({"argv": argv, "cwd": str(folder)})
            folders.append(((name, command), folder))
    env = {**{k: v for k, v in os.environ.items() if k != "VARSTUDY_DB"}, "PYTHONPATH": str(ROOT),
           "RAY_USAGE_STATS_ENABLED": "0", "COLUMNS": "300"}
    done = subprocess.run([sys.executable, str(RUNNER)], input=json.dumps(cases), capture_output=True,
                          text=True, env=env, timeout=600, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    results = json.loads(done.stdout)
    return {key: (result, folder) for (key, folder), result in zip(folders, results, strict=True)}


@pytest.mark.parametrize("command", COMMANDS)
@pytest.mark.parametrize("name", BROKEN)
def test_a_broken_or_unmarked_agent_is_one_positioned_line_exit_2_and_nothing_queued(
    outcomes: dict[tuple[str, str], tuple[dict, Path]], name: str, command: str
) -> None:
    result, folder = outcomes[(name, command)]
    said = BROKEN[name].replace("CWD", str(folder))
    assert result["stderr"] == f"error: methods.bad.agent: agent {name}{said} (experiments.yaml:3:16)\n"
    assert result["code"] == 2 and "Traceback" not in result["stdout"]
    with closing(sqlite3.connect(folder / "v.db")) as db:  # nothing queued, no study recorded
        counts = db.execute("SELECT (SELECT count(*) FROM runs), (SELECT count(*) FROM studies)").fetchone()
    assert counts == (0, 0)


def test_an_unfrozen_config_is_refused_where_it_is_declared() -> None:
    for config in (dict, 3):
        with pytest.raises(TypeError, match=re.escape(FROZEN)):
            plugin.agent(config=config)  # type: ignore[arg-type]


def test_the_sb3_entry_points_are_marked_agents_with_frozen_configs() -> None:
    for name in ("sb3-sac", "sb3-td3", "sb3-ppo"):
        spec = plugin.resolve(name)
        assert spec.config is not None and spec.config.__dataclass_params__.frozen  # type: ignore[attr-defined]
        assert spec.train is plugin.resolve(f"agents.sb3:{name.removeprefix('sb3-')}").train
