"""The README cannot rot: every command is documented, its examples run, its tables are generated."""

from __future__ import annotations

import glob
import json
import re
import shlex
from collections.abc import Iterator

import pytest
import typer.main
from typer.testing import CliRunner

from agents.fielddocs import readme_tables
from tests import paths
from tests.test_analysis_tables import PAPER_REL_STD
from varstudy.cli import app

ROOT = paths.ROOT
README = (ROOT / "README.md").read_text()
CURVES = paths.CURVES
# Markdown whose examples a user runs from the root of a clone: every repository path they name exists.
USER_DOCS = ("README.md", "docker/README.md", "data/drqv2-curves/README.md")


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


def _section(title: str) -> str:
    return README.split(f"\n## {title}\n")[1].split("\n## ")[0]


def _bash_lines(text: str) -> list[str]:
    blocks = re.findall(r"```bash\n(.*?)```", text, flags=re.S)
    return [line for block in blocks for line in block.splitlines()]


def _expand(line: str) -> list[str]:
    """A README command line as the shell would pass it from the repository root (globs expanded)."""
    words = shlex.split(line, comments=True)
    assert words[0] == "varstudy", line
    args = []
    for word in words[1:]:
        if any(char in word for char in "*?["):
            matches = sorted(glob.glob(word, root_dir=ROOT))
            assert matches, f"README's {word} matches no file of the repository"
            args += matches
        else:
            args.append(word)
    return args


@pytest.fixture(scope="module")
def curves_db(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """The database the README's "Importing published curves" block makes, run from the repository root."""
    url = f"sqlite:///{tmp_path_factory.mktemp('readme') / 'readme.db'}"
    (line, _) = _bash_lines(_section("Importing published curves"))
    with pytest.MonkeyPatch.context() as patch:
        patch.chdir(ROOT)
        result = CliRunner().invoke(app, [*_expand(line), "--db", url])
    assert result.exit_code == 0, result.output
    assert "imported 227 runs" in result.output  # every published file: 24 tasks, 8 to 10 seeds each
    yield url


def test_the_readme_imports_the_repository_curves_and_reproduces_the_paper_table(curves_db: str) -> None:
    (_, line) = _bash_lines(_section("Importing published curves"))
    result = CliRunner().invoke(app, [*_expand(line), "--db", curves_db], env={"COLUMNS": "120"})
    assert result.exit_code == 0, result.output
    rows = {cells[0]: cells[1:] for row in result.output.splitlines()
            if len(cells := [cell.strip() for cell in row.strip("│").split("│")]) == 6}
    for task, rel_std, mu, sigma in PAPER_REL_STD:
        assert rows[task.replace("_", " ")][:3] == [f"{rel_std:.2f}", f"{mu:.2f}", f"{sigma:.2f}"], task


def _repository_paths(text: str) -> set[str]:
    """Paths in a Markdown text that start at a top-level folder of the repository (`data/...`)."""
    tops = [path.name for path in ROOT.iterdir() if path.is_dir() and not path.name.startswith(".")]
    folders = "|".join(map(re.escape, tops))
    pattern = rf"(?<![\w./-])((?:{folders})(?:/[\w.*\[\]-]*)+)"
    return {match.rstrip(".") for match in re.findall(pattern, text)}


@pytest.mark.parametrize("name", USER_DOCS)
def test_the_paths_the_user_docs_name_are_in_the_repository(name: str) -> None:
    text = (ROOT / name).read_text()
    outside = re.findall(r"(?<![\w.])\.\./\S*|(?<![\w.])/(?:work|root|home)/\S*", text)
    assert not outside, f"{name} refers to paths outside the repository: {outside}"
    named = _repository_paths(text)
    assert named, f"{name}: no repository path found; is the pattern broken?"
    missing = [path for path in sorted(named) if not glob.glob(path, root_dir=ROOT)]
    assert not missing, f"{name} names paths that a clone lacks: {missing}"


def test_the_curves_carry_their_licence_and_attribution() -> None:
    assert len(list(CURVES.glob("dmc_*.csv"))) == 24
    assert (CURVES / "LICENSE").read_text().startswith("MIT License")
    assert "facebookresearch/drqv2" in (CURVES / "README.md").read_text()
    assert "c0c650b7" in (CURVES / "README.md").read_text()


def test_the_readme_has_the_five_queries() -> None:
    assert len(_sql_blocks()) >= 5


@pytest.fixture(scope="module")
def known_db(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, str]:
    """Two runs whose every row is known: run a (the smaller run id) done at once, |a| 0.97,
    evaluations 2 then 7; run b failed once ("boom"), then done, |a| 0.5, evaluation 3; both attempts
    that finished ran on host h1. Returns (url, run a's id)."""
    from agents.records import EvalRecord, TraceRecord
    from tests.store_runs import tiny_run
    from varstudy.columns import TRACE_METRICS
    from varstudy.store import Store

    url = f"sqlite:///{tmp_path_factory.mktemp('known') / 'known.db'}"
    store = Store.open(url)
    store.submit("s", "spec", [tiny_run(0), tiny_run(1)], max_attempts=2)

    def traces(abs_action: float) -> list[TraceRecord]:
        return [TraceRecord(frame, frame // 2, update, **{name: 0.0 for name in TRACE_METRICS}
                            | {"mean_abs_action": abs_action}) for update, frame in ((1, 4000), (2, 6000))]

    ids = {claim.run_id: claim for claim in store.claim("a", 60, limit=2)}
    first, second = sorted(ids)
    store.write_records(
        ids[first].attempt_id,
        [EvalRecord(0, 0, (1.0, 3.0)), EvalRecord(2000, 1000, (5.0, 9.0)), *traces(0.97)],
    )
    store.finish_attempt(ids[first].attempt_id, "done", env_info={"host": "h1", "device": "cpu",
                                                                  "frames_per_second": 100.0})
    store.finish_attempt(ids[second].attempt_id, "failed", error="Traceback ...\nValueError: boom")
    [retry] = store.claim("a", 60)
    store.write_records(retry.attempt_id, [EvalRecord(2000, 1000, (2.0, 4.0)), *traces(0.5)])
    store.finish_attempt(
        retry.attempt_id, "done", env_info={"host": "h1", "device": "cpu", "frames_per_second": 50.0}
    )
    store.close()
    return url, first


def _query(url: str, index: int) -> list[dict[str, object]]:
    result = CliRunner().invoke(app, ["sql", _sql_blocks()[index], "--format", "json", "--db", url])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def test_each_readme_query_returns_the_rows_it_promises(known_db: tuple[str, str]) -> None:
    url, run_a = known_db
    final, saturated, episodes, failed, throughput = (_query(url, i) for i in range(5))
    assert final == [
        {"method": "baseline", "variant": "", "task": "walker_walk", "runs": 2, "mean_return": 5.0}
    ]
    assert [(row["run_id"], row["mean_abs_action"]) for row in saturated] == [(run_a, 0.97)]
    assert [(row["frame"], row["episode"], row["episode_return"]) for row in episodes] == \
        [(0, 0, 1.0), (0, 1, 3.0), (2000, 0, 5.0), (2000, 1, 9.0)]  # MIN(run_id) is run a here
    assert [(row["number"], row["outcome"]) for row in failed] == [(1, "failed")]
    assert "ValueError: boom" in str(failed[0]["error"])
    assert throughput == [{"host": "h1", "device": "cpu", "attempts": 2, "frames_per_second": 75.0}]


def test_the_readme_queries_run_on_the_published_curves_too(curves_db: str) -> None:
    final = _query(curves_db, 0)
    assert {row["task"] for row in final} >= {"walker_walk", "cheetah_run"} and len(final) == 24


@pytest.mark.parametrize(
    ("line", "expected"),
    [
        ("varstudy validate experiments.yaml", "smoke"),
        (
            "varstudy expand experiments.yaml --study main --seeds 3 --obs states --set budget.frames=20000",
            "30 runs",
        ),
    ],
)
def test_readme_example_commands_run(line: str, expected: str, monkeypatch: pytest.MonkeyPatch) -> None:
    assert line in README
    monkeypatch.chdir(ROOT)
    result = CliRunner().invoke(app, shlex.split(line)[1:])
    assert result.exit_code == 0, result.output
    assert expected in result.output


def _matrix_tests() -> list[tuple[str, str, str]]:
    """(file, test, parameters) for each test the Reliability fault matrix names; `::name` is the
    cell's previous file, `[a, b × c, d]` the parameter ids (cross product), `[a, b]` one list."""
    found = []
    for row in _section("Reliability").splitlines():
        if not row.startswith("| ") or row.startswith(("| fault", "| ---")):
            continue
        cell, file = row.rstrip(" |").rsplit(" | ", 1)[1], ""
        for named, test, params in re.findall(r"`(test_\w+\.py)?::(test_\w+)(?:\[([^\]]*)\])?`", cell):
            file = named or file
            found.append((file, test, params))
    return found


def test_every_test_the_fault_matrix_names_exists_with_its_parameters() -> None:
    import subprocess
    import sys

    named = _matrix_tests()
    assert len(named) >= 15, named
    files = sorted({file for file, _, _ in named})
    listed = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider",
                             *(f"tests/{f}" for f in files)], cwd=ROOT, capture_output=True, text=True).stdout
    ids = set(re.findall(r"^tests/(.+)$", listed, flags=re.M))
    for file, test, params in named:
        groups = [[p.strip() for p in group.split(",")] for group in params.split(" × ")] if params else []
        wanted = {"-".join(combo) for combo in _product(groups)} if groups else set()
        got = {i.split("[", 1)[1].rstrip("]") if "[" in i else "" for i in ids
               if i.split("[", 1)[0] == f"{file}::{test}"}
        assert got, f"README's fault matrix names {file}::{test}, which does not exist"
        assert wanted <= got or not wanted, (
            f"{file}::{test}: README says [{params}], the test has {sorted(got)}"
        )


def _product(groups: list[list[str]]) -> list[tuple[str, ...]]:
    import itertools

    return list(itertools.product(*groups))
