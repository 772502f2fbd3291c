"""`varstudy sql`, `import-curves` and `db upgrade/current` through typer's CliRunner, on real databases."""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from tests import paths
from tests.store_runs import tiny_run
from tests.store_support import fill
from varstudy.cli import app
from varstudy.store import Store, StoreError
from varstudy.store.migrate import head_revision

pytest_plugins = ("tests.store_support",)
CURVES = paths.CURVES
ASSETS = Path(__file__).with_name("store_assets")
runner = CliRunner()


@pytest.fixture
def filled(store_url: str) -> str:
    """A database with one done run (two evaluations of two episodes) and one queued run."""
    fill(store_url)
    return store_url


@pytest.fixture
def readable(filled: str) -> Iterator[str]:
    """`filled` as `varstudy sql` connects to it: on PostgreSQL, as a role that only reads."""
    from tests.store_support import pg_reader

    if filled.startswith("sqlite"):
        yield filled
        return
    with pg_reader(filled) as url:
        yield url


def invoke(*args: str, input: str | None = None):  # type: ignore[no-untyped-def]
    return runner.invoke(app, list(args), input=input)


def test_every_command_that_prints_data_takes_the_same_format_and_db(  # type: ignore[no-untyped-def]
    filled: str, readable: str, monkeypatch
) -> None:
    """status, runs, expand, sql and report: one --format (table, csv, json, markdown, latex) and one --db
    (also $VARSTUDY_DB). `varstudy sql` connects as a role that only reads (`readable`)."""
    import io

    import pandas as pd

    spec = str(Path(__file__).resolve().parent.parent / "experiments.yaml")
    result = invoke("status", "s", "--format", "csv", "--db", filled)
    status = pd.read_csv(io.StringIO(result.stdout))
    assert result.exit_code == 0 and (status["done"].sum(), status["queued"].sum()) == (1, 1), result.output
    result = invoke("runs", "--study", "s", "--format", "csv", "--db", filled)
    runs = pd.read_csv(io.StringIO(result.stdout))
    assert sorted(runs["status"]) == ["done", "queued"] and sorted(runs["seed"]) == [0, 1]
    as_json = json.loads(invoke("runs", "--study", "s", "--format", "json", "--db", filled).stdout)
    # --json: the same
    assert json.loads(invoke("runs", "--study", "s", "--json", "--db", filled).stdout) == as_json
    markdown = invoke("runs", "--study", "s", "--format", "markdown", "--db", filled).stdout
    assert markdown.splitlines()[0].startswith("| run_id") and "| done" in markdown
    assert "\\begin{tabular}" in invoke("status", "s", "--format", "latex", "--db", filled).stdout
    expanded = invoke("expand", spec, "--study", "smoke", "--format", "csv", "--db", filled)
    rows = pd.read_csv(io.StringIO(expanded.stdout))
    assert expanded.exit_code == 0 and len(rows) == 4 and set(rows["new"]) == {True}, expanded.output
    # sql (as the reader) and report: the done run's last evaluation, (5 + 9) / 2 at frame 2000
    query = ("sql", "SELECT seed, frame, mean_return FROM final_evals")
    selected = invoke(*query, "--format", "csv", "--db", readable)
    assert selected.exit_code == 0, selected.output
    assert selected.stdout.splitlines() == ["seed,frame,mean_return", "0,2000,7.0"]
    as_rows = json.loads(invoke(*query, "--format", "json", "--db", readable).stdout)
    assert as_rows == [{"seed": 0, "frame": 2000, "mean_return": 7.0}]
    header = invoke(*query, "--format", "markdown", "--db", readable).stdout.splitlines()[0]
    assert [cell.strip() for cell in header.strip("|").split("|")] == ["seed", "frame", "mean_return"]
    assert "0 & 2000 & 7" in invoke(*query, "--format", "latex", "--db", readable).stdout
    rel_std = ("report", "--study", "s", "--table", "rel-std")
    report = invoke(*rel_std, "--format", "csv", "--db", filled)
    assert report.exit_code == 0, report.output
    table = pd.read_csv(io.StringIO(report.stdout))[["task", "mu", "sigma", "n", "frame"]]
    assert table.values.tolist() == [["walker walk", 7.0, 0.0, 1, 2000]]
    assert json.loads(invoke(*rel_std, "--format", "json", "--db", filled).stdout)["rows"] == [
        {"task": "walker walk", "sigma/mu": 0.0, "mu": 7.0, "sigma": 0.0, "n": 1, "frame": 2000}
    ]
    report_markdown = invoke(*rel_std, "--format", "markdown", "--db", filled).stdout.splitlines()
    assert "| walker walk | 0.00 | 7.00 | 0.00 | 1 | 2000 |" in report_markdown
    assert "walker walk & 0.00 & 7.00" in invoke(*rel_std, "--format", "latex", "--db", filled).stdout
    monkeypatch.setenv("VARSTUDY_DB", filled)  # the same database through the environment
    assert pd.read_csv(io.StringIO(invoke("runs", "--study", "s", "--format", "csv").stdout)).equals(runs)
    assert invoke(*rel_std, "--format", "csv").stdout == report.stdout
    monkeypatch.setenv("VARSTUDY_DB", readable)
    assert invoke(*query, "--format", "csv").stdout == selected.stdout
    for command, url in (("runs",), filled), (query, readable), (rel_std, filled):
        refused = invoke(*command, "--format", "yaml", "--db", url)
        assert refused.exit_code == 2 and "--format" in refused.output and "'yaml'" in refused.output, (
            command, refused.output)


def test_sql_prints_rows_in_each_format_with_named_parameters(readable: str) -> None:
    filled = readable
    query = "SELECT seed, frame, mean_return FROM eval_means WHERE seed = :seed ORDER BY frame"
    result = invoke("sql", query, "-p", "seed", "0", "--format", "json", "--db", filled)
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout) == [{"seed": 0, "frame": 0, "mean_return": 2.0},
                                         {"seed": 0, "frame": 2000, "mean_return": 7.0}]
    result = invoke(
        "sql", "-", "--format", "csv", "--db", filled, input="SELECT frame, mean_return FROM final_evals;"
    )
    assert result.stdout.splitlines() == ["frame,mean_return", "2000,7.0"]
    table = invoke(
        "sql", "SELECT status, count(*) AS n FROM runs GROUP BY status ORDER BY status", "--db", filled
    )
    assert "done" in table.stdout and "queued" in table.stdout and table.exit_code == 0
    if filled.startswith("sqlite"):  # reading pragmas work
        pragma = invoke("sql", "PRAGMA table_info(studies)", "-f", "csv", "--db", filled)
        assert pragma.exit_code == 0 and "spec_text" in pragma.stdout


WRITES = [
    ("DELETE FROM runs", "DELETE is refused"),
    ("UPDATE runs SET status = 'done'", "UPDATE is refused"),
    ("DROP TABLE runs", "DROP is refused"),
    ("ATTACH DATABASE 'other.db' AS other", "ATTACH is refused"),
    ("PRAGMA user_version = 7", "a PRAGMA write is refused"),
    ("PRAGMA journal_mode(DELETE)", "a PRAGMA write is refused"),  # no '=': refused by SQLite's authorizer
    ("WITH t AS (SELECT 1) DELETE FROM runs", "is refused"),  # passes the keyword check: the database refuses
    ("WITH t AS (SELECT 1) DELETE FROM runs RETURNING run_id", "DELETE is refused"),  # SQLite's authorizer
    ("PRAGMA foreign_keys = OFF", "a PRAGMA write is refused"),
    ("SELECT 1; DELETE FROM runs", "one statement at a time"),
]


@pytest.fixture(scope="module")
def sqlite_with_a_run(tmp_path_factory: pytest.TempPathFactory) -> str:
    url = f"sqlite:///{tmp_path_factory.mktemp('refusals') / 'v.db'}"
    Store.open(url).submit("s", "", [tiny_run(0)])
    return url


@pytest.fixture(scope="module")
def postgres_with_a_run(pg_database: str) -> Iterator[str]:
    from tests.store_support import fresh_pg_url, pg_reader

    url = fresh_pg_url(pg_database)
    Store.open(url).submit("s", "", [tiny_run(0)])
    with pg_reader(url) as reader:
        yield reader


@pytest.mark.parametrize(("statement", "message"), WRITES)
def test_sql_refuses_every_write_on_sqlite(sqlite_with_a_run: str, statement: str, message: str) -> None:
    result = invoke("sql", statement, "--db", sqlite_with_a_run)
    assert result.exit_code == 1
    assert message in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert (
        invoke("sql", "SELECT count(*) AS n FROM runs", "-f", "csv", "--db", sqlite_with_a_run).stdout
        == "n\n1\n"
    )


@pytest.mark.postgres
@pytest.mark.parametrize(
    ("statement", "message"),
    [
        WRITES[0],
        WRITES[1],
        WRITES[2],
        WRITES[6],
        WRITES[9],
        ("SET default_transaction_read_only = off", "SET is refused"),
    ],
)
def test_sql_refuses_writes_on_postgresql(postgres_with_a_run: str, statement: str, message: str) -> None:
    result = invoke("sql", statement, "--db", postgres_with_a_run)
    assert result.exit_code == 1 and message in result.stderr, result.stderr
    assert (
        invoke("sql", "SELECT count(*) AS n FROM runs", "-f", "csv", "--db", postgres_with_a_run).stdout
        == "n\n1\n"
    )


def test_sql_errors_are_one_line(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'v.db'}"
    Store.open(url).close()
    result = invoke("sql", "SELECT nope FROM runs", "--db", url)
    assert result.exit_code == 1 and "no such column: nope" in result.stderr
    result = invoke("sql", "SELECT 1", "--db", "postgresql+psycopg://postgres@127.0.0.1:1/x")
    assert result.exit_code == 1 and "cannot connect to PostgreSQL" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_import_curves_stores_the_published_drqv2_curves(store_url: str) -> None:
    files = [str(CURVES / "dmc_walker_walk.csv"), str(CURVES / "dmc_cheetah_run.csv")]
    result = invoke(
        "import-curves", *files, "--study", "published", "--method", "drqv2_published", "--db", store_url
    )
    assert result.exit_code == 0, result.output
    expected = pd.concat([pd.read_csv(f) for f in files])
    store = Store.open(store_url)
    evals = store.load_evals("published")
    assert len(evals) == len(expected)
    runs = store.load_runs("published")
    assert len(runs) == expected.groupby(["task", "seed"]).ngroups
    assert set(runs["status"]) == {"done"} and set(runs["variant"]) == {"imported"}
    walker = expected[(expected.task == "walker_walk") & (expected.seed == 1) & (expected.frame == 20000)]
    mine = evals[(evals.task == "walker_walk") & (evals.seed == 1) & (evals.frame == 20000)]
    assert mine["episode_return"].tolist() == walker["episode_reward"].tolist() == [19.84421041330733]
    again = invoke(
        "import-curves", *files, "--study", "published", "--method", "drqv2_published", "--db", store_url
    )
    assert "imported 0 runs (0 evaluation episodes)" in again.stdout
    assert len(store.load_evals("published")) == len(expected)
    store.close()


def test_import_curves_numbers_episodes_and_names_bad_lines(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'v.db'}"
    good = tmp_path / "good.csv"
    good.write_text("task,seed,frame,return,method\nwalker_walk,3,0,1.5,m\nwalker_walk,3,0,2.5,m\nwalker_walk,3,10000,4,m\n")
    assert invoke("import-curves", str(good), "--study", "x", "--db", url).exit_code == 0
    evals = Store.open(url).load_evals("x")
    assert evals[["frame", "episode", "episode_return"]].values.tolist() == [
        [0, 0, 1.5],
        [0, 1, 2.5],
        [10000, 0, 4.0],
    ]
    bad = tmp_path / "bad.csv"
    bad.write_text("task,seed,frame,return\nwalker_walk,3,0,1.5\nwalker_walk,x,10,2\n")
    result = invoke("import-curves", str(bad), "--study", "y", "--method", "m", "--db", url)
    assert (
        result.exit_code == 2
        and f"{bad}:3: column 'seed': expected an integer in [0, 2,147,483,647], found 'x'" in result.stderr
    )
    missing = tmp_path / "missing.csv"
    missing.write_text("task,seed,step,return\nwalker_walk,3,0,1.5\n")
    result = invoke("import-curves", str(missing), "--study", "y", "--method", "m", "--db", url)
    assert result.exit_code == 2 and "missing column 'frame'" in result.stderr
    assert Store.open(url).load_runs("y").empty  # nothing partially written


def test_an_old_database_is_refused_then_upgraded_and_kept_in_use(tmp_path: Path) -> None:
    shutil.copy(ASSETS / "0001_initial.db", tmp_path / "old.db")
    url = f"sqlite:///{tmp_path / 'old.db'}"
    with pytest.raises(
        StoreError, match=f"revision 0001_initial, behind .*run: varstudy db upgrade --db {url}"
    ):
        Store.open(url)
    assert (
        f"0001_initial (this varstudy: {head_revision()}; behind"
        in invoke("db", "current", "--db", url).stdout
    )
    result = invoke("db", "upgrade", "--db", url)
    assert result.exit_code == 0 and f"0001_initial -> {head_revision()}" in result.stdout
    store = Store.open(url)
    evals = store.load_evals("old")
    assert evals[["frame", "episode_return"]].values.tolist() == [
        [0, 10.0],
        [0, 20.0],
        [8000, 30.0],
        [8000, 50.0],
    ]
    final = invoke("sql", "SELECT frame, mean_return FROM final_evals", "-f", "csv", "--db", url)
    assert final.stdout.splitlines() == ["frame,mean_return", "8000,40.0"]
    # no quoting needed
    traced = invoke("sql", "SELECT update_index, frame FROM traces", "-f", "csv", "--db", url)
    assert traced.exit_code == 0 and traced.stdout.splitlines()[0] == "update_index,frame"
    assert len(traced.stdout.splitlines()) == 2  # the old database's one trace row, kept
    [claim] = store.claim("new-scheduler", 60)  # the old queued run is claimable
    assert claim.attempt_number == 1
    assert store.checkpoint_path(evals["run_id"][0], "final") == "/old/final.pt"
    store.close()


READERS = [
    ["status"],
    ["runs"],
    ["report", "--study", "s", "--table", "main"],
    ["sql", "SELECT 1"],
    ["db", "current"],
    ["resume", "s"],
    ["cancel", "s"],
    ["retry", "s"],
    [
        "submit",
        str(Path(__file__).resolve().parents[1] / "experiments.yaml"),
        "--study",
        "smoke",
        "--dry-run",
    ],
]


@pytest.mark.parametrize("command", READERS, ids=lambda c: " ".join(c[:2]))
def test_reading_never_creates_a_database_nor_writes_a_schema_into_an_empty_file(tmp_path: Path,
                                                                                  command: list[str]) -> None:
    missing = tmp_path / "missing.db"
    result = invoke(*command, "--db", f"sqlite:///{missing}")
    assert result.exit_code == 2 and f"no database at {missing}" in result.stderr, result.output
    assert "varstudy db upgrade" in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert not missing.exists()
    empty = tmp_path / "empty.db"
    empty.touch()
    result = invoke(*command, "--db", f"sqlite:///{empty}")
    assert result.exit_code in (0, 2) and "Traceback" not in result.output
    assert empty.stat().st_size == 0  # no schema (nor a WAL header) written into it
    if command[0] not in ("db", "sql"):  # those two read an empty file as it is (blank; no rows)
        assert "holds no varstudy database (it is blank)" in result.stderr, result.output


def test_submit_refuses_a_database_that_would_keep_nothing_and_postgres_urls_must_name_one(
    tmp_path: Path,
) -> None:
    spec = str(Path(__file__).resolve().parents[1] / "experiments.yaml")
    for url in ("sqlite://", "sqlite:///:memory:"):
        result = invoke("submit", spec, "--study", "smoke", "--db", url)
        assert (
            result.exit_code == 2
            and "in-memory database: the runs would train and nothing would be kept" in result.stderr
        )
    result = invoke("submit", spec, "--study", "smoke", "--db", "")
    assert result.exit_code == 2 and "empty database URL" in result.stderr
    result = invoke("status", "--db", "postgresql://postgres@127.0.0.1:5432")
    assert (
        result.exit_code == 2
        and "names no database (libpq would use the user's default one)" in result.stderr
    )


@pytest.mark.postgres
def test_postgres_reading_refuses_a_missing_or_blank_database_and_writes_no_schema(pg_database: str) -> None:
    from sqlalchemy import create_engine, inspect

    from tests.store_support import fresh_pg_url

    url = pg_database.rsplit("/", 1)[0] + "/vs_does_not_exist"
    result = invoke("status", "--db", url)
    assert result.exit_code == 2 and 'database "vs_does_not_exist" does not exist' in result.stderr
    blank = fresh_pg_url(pg_database)
    for command in (["status"], ["report", "--study", "s", "--table", "main"], ["resume", "s"]):
        result = invoke(*command, "--db", blank)
        assert result.exit_code == 2 and "holds no varstudy database (it is blank)" in result.stderr, (
            result.output
        )
    engine = create_engine(blank)
    assert inspect(engine).get_table_names() == []  # nothing migrated into it
    engine.dispose()


@pytest.mark.parametrize(
    ("body", "extra", "message"),
    [
        ("", [], "the file is empty"),
        ("task,seed,frame,return\n", [], "no rows after the header"),
        ("task,seed,frame,return\nwalker_walk,0,0,1.0,9\n", [], ":2: 5 fields where the header has 4"),
        (
            "task,seed,frame,return\nwalker_wlak,0,0,1.0\n",
            [],
            ":2: column 'task': unknown task 'walker_wlak'; did you mean 'walker_walk'?",
        ),
        (
            "task,seed,frame,return\nwalker_walk,0,0,1.0\n",
            ["--method", ""],
            "--method: expected a method name",
        ),
        (
            "task,seed,frame,return,method\nwalker_walk,0,0,1.0,\n",
            ["--study", "p"],
            ":2: column 'method': an empty name",
        ),
        (
            "task,seed,frame,return\nwalker_walk,0,0,\n",
            ["--method", "m"],
            ":2: column 'return': expected a number",
        ),
    ],
)
def test_import_curves_refuses_bad_csvs_before_any_database_exists(
    tmp_path: Path, body: str, extra: list[str], message: str
) -> None:
    csv = tmp_path / "curves.csv"
    csv.write_text(body)
    db = tmp_path / "v.db"
    result = invoke("import-curves", str(csv), "--study", "p", *(extra or ["--method", "m"]), "--db", f"sqlite:///{db}")
    assert result.exit_code == 2 and message in result.stderr, result.output
    assert len(result.stderr.strip().splitlines()) == 1 and not db.exists()


def test_import_curves_accepts_the_published_humanoid_curves_which_are_dm_control_tasks(
    tmp_path: Path,
) -> None:
    if CURVES is None:
        pytest.skip("the published DrQ-v2 curves are not on this machine")
    url = f"sqlite:///{tmp_path / 'v.db'}"
    result = invoke(
        "import-curves", str(CURVES / "dmc_humanoid_run.csv"), "--study", "p", "--method", "m", "--db", url
    )
    assert result.exit_code == 0, result.output
