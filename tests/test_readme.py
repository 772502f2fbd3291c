"""The README cannot rot: every command is documented, its examples run, its tables are generated."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest
import typer.main
from typer.testing import CliRunner

from agents.fielddocs import readme_tables
from tests import paths
from varstudy.cli import app

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
CURVES = paths.CURVES


def _command_names() -> list[str]:
    group = typer.main.get_group(app)
    names = []
    for name, command in group.commands.items():
        sub = getattr(command, "commands", None)
        names += [f"{name} {child}" for child in sub] if sub else [name]
    return names


@pytest.mark.parametrize("command", _command_names())
def test_every_command_is_in_the_readme_and_has_help(command: str) -> None:
    assert f"varstudy {command}" in README, f"README does not mention `varstudy {command}`"
    result = CliRunner().invoke(app, [*command.split(), "--help"])
    assert result.exit_code == 0 and "Example" in result.output


def test_the_agent_switch_tables_are_the_generated_ones() -> None:
    block = README.split("<!-- fielddocs:start -->\n")[1].split("\n<!-- fielddocs:end -->")[0]
    assert block == readme_tables(), "regenerate with: python -m agents.fielddocs"


def _sql_blocks() -> list[str]:
    return re.findall(r"```sql\n(.*?)```", README, flags=re.S)


@pytest.fixture(scope="module")
def curves_db(tmp_path_factory: pytest.TempPathFactory) -> str:
    if not CURVES.is_dir():
        pytest.skip(f"published curves not found at {CURVES}")
    url = f"sqlite:///{tmp_path_factory.mktemp('readme') / 'readme.db'}"
    files = [str(CURVES / "dmc_walker_walk.csv"), str(CURVES / "dmc_cheetah_run.csv")]
    result = CliRunner().invoke(app, ["import-curves", *files, "--study", "drqv2", "--method", "drqv2", "--db", url])
    assert result.exit_code == 0, result.output
    return url


def test_the_readme_has_the_five_queries() -> None:
    assert len(_sql_blocks()) >= 5


@pytest.mark.parametrize("index", range(5))
def test_each_readme_query_runs(curves_db: str, index: int) -> None:
    query = _sql_blocks()[index]
    result = CliRunner().invoke(app, ["sql", query, "--format", "json", "--db", curves_db])
    assert result.exit_code == 0, result.output
    if index == 0:  # final return per method and task: the imported runs are there
        assert "walker_walk" in result.output and "cheetah_run" in result.output


@pytest.mark.parametrize(("line", "expected"), [
    ("varstudy validate experiments.yaml", "smoke"),
    ("varstudy expand experiments.yaml --study main --seeds 3 --obs states --set budget.frames=20000", "30 runs"),
])
def test_readme_example_commands_run(line: str, expected: str, monkeypatch: pytest.MonkeyPatch) -> None:
    assert line in README
    monkeypatch.chdir(ROOT)
    result = CliRunner().invoke(app, shlex.split(line)[1:])
    assert result.exit_code == 0, result.output
    assert expected in result.output
