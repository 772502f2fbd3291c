"""Malformed command lines and files, through the real CLI: exit 2 or 1, one line, no traceback,
nothing changed.

Every case runs as its own process (tests/cli_runner.py forks the console script's `main` once the
CLI is imported; two cases also run as plain `python -m varstudy` to show the two agree) in its own
directory holding a copy of a small real database (a done run with evaluations, a failed one, a
queued one) and the input files. For every case: the exit code is 2 (usage or input) or 1
(environment), stderr is exactly one line starting with "error:", "Traceback" appears nowhere, the
database file is the same bytes (sha256), and no file appeared (a SQLite reader's -wal/-shm aside).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from agents.digest import file_sha256
from agents.records import EvalRecord
from tests import paths
from tests.store_runs import tiny_run
from varstudy.store import Store

# one worker runs the module: its `outcomes` fixture (every case, in one forking process) is
# computed once, not once per worker that draws one of its tests
pytestmark = pytest.mark.xdist_group("cli-fuzz")

ROOT = Path(__file__).resolve().parents[1]
RUNNER = Path(__file__).with_name("cli_runner.py")
CURVE = paths.CURVES / "dmc_cartpole_balance.csv"

TINY_SPEC = """version: 1
methods:
  baseline: {}
studies:
  tiny:
    methods: [baseline]
    tasks: [cartpole_balance]
    seeds: 2
    env: {obs: states}
    budget: {frames: 8000, eval_every_frames: 2000, eval_episodes: 2}
"""


def spec_with(**lines: str) -> str:
    """TINY_SPEC with `key: value` lines added to the study (a quick way to write one bad value)."""
    return TINY_SPEC + "".join(f"    {key}: {value}\n" for key, value in lines.items())


DEEP_FLOW = "version: 1\nmethods: " + "[" * 200 + "]" * 200 + "\n"
DEEP_BLOCK = "version: 1\nmethods:\n" + "".join("  " * (i + 1) + f"k{i}:\n" for i in range(60)) + "\n"
LAUGHS = "a: &a [x, x, x, x, x, x, x, x, x]\n" + "".join(
    f"{chr(98 + i)}: &{chr(98 + i)} [*{chr(97 + i)}, *{chr(97 + i)}, *{chr(97 + i)}, *{chr(97 + i)}]\n"
    for i in range(9))

FILES: dict[str, str | bytes] = {
    "tiny.yaml": TINY_SPEC,
    "empty.yaml": "",
    "list.yaml": "- 1\n- 2\n",
    "syntax.yaml": "version: 1\nmethods: {baseline: {}\nstudies: [\n",
    "tabs.yaml": "version: 1\nmethods:\n\tbaseline: {}\n",
    "dupe.yaml": TINY_SPEC + "methods: {}\n",
    "unknown-key.yaml": TINY_SPEC + "studis: {}\n",
    "python-tag.yaml": "version: 1\nmethods: !!python/object/apply:os.system [echo hacked]\n",
    "laughs.yaml": LAUGHS,
    "deep-flow.yaml": DEEP_FLOW,
    "deep-block.yaml": DEEP_BLOCK,
    "hidden.yaml": spec_with(agent="{hidden_dim: 10000000000}"),
    "frames.yaml": TINY_SPEC.replace("frames: 8000", "frames: 1e100"),
    "digits.yaml": TINY_SPEC.replace("frames: 8000", "frames: 1" + "0" * 5000),
    "image.yaml": spec_with(env="{obs: pixels, image_size: 100000}").replace("    env: {obs: states}\n", ""),
    "seeds.yaml": TINY_SPEC.replace("seeds: 2", "seeds: 1000000000000"),
    "seed-value.yaml": TINY_SPEC.replace("seeds: 2", "seeds: [99999999999999999999]"),
    "seed-range.yaml": TINY_SPEC.replace("seeds: 2", "seeds: {start: 2147483647, count: 3}"),
    "schedule.yaml": spec_with(agent="{stddev_schedule: 'linear(1.0,0.1,1e400)'}"),
    "schedule0.yaml": spec_with(agent="{stddev_schedule: 'linear(1.0,0.1,0)'}"),
    "nul.yaml": b"version: 1\nmethods:\x00\n",
    "latin1.yaml": "version: 1\nmethods:\n  caf\u00e9: {}\n".encode("latin-1"),
    "big.yaml": "# " + "x" * (1 << 20) + "\n",
    "empty.csv": "",
    "header.csv": "task,seed,frame,return\n",
    "wide.csv": "task,seed,frame,return\ncartpole_balance,0,0,1.0,7\n",
    "task.csv": "task,seed,frame,return\ncartpole_balanse,0,0,1.0\n",
    "number.csv": "task,seed,frame,return\ncartpole_balance,0,ten,1.0\n",
    "huge-seed.csv": "task,seed,frame,return\ncartpole_balance,1e30,0,1.0\n",
    "twice.csv": "task,seed,frame,return,episode\ncartpole_balance,0,0,1.0,0\ncartpole_balance,0,0,2.0,0\n",
    "latin1.csv": "task,seed,frame,return,method\ncartpole_balance,0,0,1.0,caf\u00e9\n".encode("latin-1"),
    "figure.png": "not a directory",
}
DIRS = ("adir",)

DB, MISSING = "sqlite:///v.db", "sqlite:///missing.db"
S = "tiny.yaml"
CASES: list[tuple[str, list[str]]] = [
    # --- usage: unknown commands and flags, bad values of every option type ---
    ("unknown command", ["frobnicate"]),
    ("unknown top flag", ["--nope"]),
    ("missing argument", ["submit"]),
    ("unknown submit flag", ["submit", S, "--study", "tiny", "--nope", "--db", DB]),
    ("submit --timeout -1", ["submit", S, "--study", "tiny", "--timeout", "-1", "--db", DB]),
    ("negative --seeds", ["expand", S, "--study", "tiny", "--seeds", "-3"]),
    ("--seeds abc", ["submit", S, "--study", "tiny", "--seeds", "abc", "--db", DB]),
    ("--seeds huge", ["submit", S, "--study", "tiny", "--seeds", "1000000000000", "--dry-run", "--db", DB]),
    ("--max-parallel 0", ["submit", S, "--study", "tiny", "--max-parallel", "0", "--db", DB]),
    ("--cpus-per-run -1", ["submit", S, "--study", "tiny", "--cpus-per-run", "-1", "--db", DB]),
    ("--lease 0", ["resume", "s", "--lease", "0", "--db", DB]),
    ("--gpus-per-run nan", ["submit", S, "--study", "tiny", "--gpus-per-run", "nan", "--db", DB]),
    ("--max-runs 0", ["expand", S, "--study", "tiny", "--max-runs", "0"]),
    ("--max-runs 1", ["submit", S, "--study", "tiny", "--max-runs", "1", "--db", DB]),
    ("--obs nope", ["submit", S, "--study", "tiny", "--obs", "nope", "--db", DB]),
    ("--format nope (expand)", ["expand", S, "--study", "tiny", "--format", "nope"]),
    ("unknown study", ["submit", S, "--study", "tiyn", "--db", DB]),
    ("--set without =", ["submit", S, "--study", "tiny", "--set", "budget.frames", "--db", DB]),
    ("--set unknown key", ["submit", S, "--study", "tiny", "--set", "budget.framez=10", "--db", DB]),
    ("--set not a number", ["submit", S, "--study", "tiny", "--set", "budget.frames=abc", "--db", DB]),
    ("--set 1e100 frames", ["submit", S, "--study", "tiny", "--set", "budget.frames=1e100", "--db", DB]),
    ("--set hidden_dim 1e10", ["submit", S, "--study", "tiny", "--set", "agent.hidden_dim=1e10", "--db", DB]),
    ("--set 5000 digits", ["expand", S, "--study", "tiny", "--set", "budget.frames=1" + "0" * 5000]),
    ("--set below seed frames", ["submit", S, "--study", "tiny", "--set", "budget.frames=100", "--db", DB]),
    ("--set run.x=-1", ["expand", S, "--study", "tiny", "--set", "run.trace_every_updates=-1"]),
    # --- experiments files: missing, not files, not text, malformed, hostile, out of range ---
    ("missing file", ["validate", "nope.yaml"]),
    ("directory as file", ["validate", "adir"]),
    ("/dev/zero", ["validate", "/dev/zero"]),
    ("NUL byte", ["validate", "nul.yaml"]),
    ("not UTF-8", ["validate", "latin1.yaml"]),
    ("over the size cap", ["validate", "big.yaml"]),
    ("empty file", ["validate", "empty.yaml"]),
    ("a list, not a mapping", ["validate", "list.yaml"]),
    ("syntax error", ["validate", "syntax.yaml"]),
    ("tab indentation", ["validate", "tabs.yaml"]),
    ("duplicate key", ["validate", "dupe.yaml"]),
    ("unknown key", ["validate", "unknown-key.yaml"]),
    ("python tag", ["validate", "python-tag.yaml"]),
    ("billion laughs", ["validate", "laughs.yaml"]),
    ("deep flow nesting", ["validate", "deep-flow.yaml"]),
    ("deep block nesting", ["validate", "deep-block.yaml"]),
    ("hidden_dim 1e10", ["validate", "hidden.yaml"]),
    ("frames 1e100", ["validate", "frames.yaml"]),
    ("5000-digit number", ["validate", "digits.yaml"]),
    ("image_size 100000", ["validate", "image.yaml"]),
    ("10^12 seeds", ["validate", "seeds.yaml"]),
    ("seed over 2^31", ["validate", "seed-value.yaml"]),
    ("seed range past 2^31", ["validate", "seed-range.yaml"]),
    ("schedule of 1e400 steps", ["validate", "schedule.yaml"]),
    ("schedule of 0 steps", ["validate", "schedule0.yaml"]),
    ("submit a hostile file", ["submit", "laughs.yaml", "--study", "tiny", "--db", DB]),
    # --- databases: missing, in memory, empty or malformed URLs ---
    ("status, missing db", ["status", "--db", MISSING]),
    ("runs, missing db", ["runs", "--db", MISSING]),
    ("report, missing db", ["report", "--study", "s", "--table", "main", "--db", MISSING]),
    ("sql, missing db", ["sql", "SELECT 1", "--db", MISSING]),
    ("db current, missing db", ["db", "current", "--db", MISSING]),
    ("resume, missing db", ["resume", "s", "--db", MISSING]),
    ("cancel, missing db", ["cancel", "s", "--db", MISSING]),
    ("retry, missing db", ["retry", "s", "--db", MISSING]),
    ("dry run, missing db", ["submit", S, "--study", "tiny", "--dry-run", "--db", MISSING]),
    ("db is a directory", ["status", "--db", "sqlite:///adir"]),
    ("submit in memory", ["submit", S, "--study", "tiny", "--db", "sqlite://"]),
    ("submit :memory:", ["submit", S, "--study", "tiny", "--db", "sqlite:///:memory:"]),
    ("status in memory", ["status", "--db", "sqlite://"]),
    ("empty --db", ["submit", S, "--study", "tiny", "--db", ""]),
    ("no :// in --db", ["status", "--db", "v.db"]),
    ("unknown backend", ["status", "--db", "mysql://u@h/db"]),
    ("postgres without a db name", ["submit", S, "--study", "tiny", "--db", "postgresql://postgres@127.0.0.1:5432"]),
    ("postgres down", ["status", "--db", "postgresql+psycopg://postgres@127.0.0.1:1/x"]),
    ("no such study (status)", ["status", "nope", "--db", DB]),
    ("no such study (resume)", ["resume", "nope", "--db", DB]),
    ("no such study (cancel)", ["cancel", "nope", "--db", DB]),
    ("bad --status", ["runs", "--status", "finished", "--db", DB]),
    ("sql write refused", ["sql", "DELETE FROM runs", "--db", DB]),
    ("db subcommand unknown", ["db", "nope"]),
    # --- import-curves: nothing written, no database created ---
    ("csv empty", ["import-curves", "empty.csv", "--study", "p", "--method", "m", "--db", DB]),
    ("csv header only", ["import-curves", "header.csv", "--study", "p", "--method", "m", "--db", DB]),
    ("csv wide row", ["import-curves", "wide.csv", "--study", "p", "--method", "m", "--db", DB]),
    ("csv unknown task", ["import-curves", "task.csv", "--study", "p", "--method", "m", "--db", MISSING]),
    ("csv not a number", ["import-curves", "number.csv", "--study", "p", "--method", "m", "--db", DB]),
    ("csv seed 1e30", ["import-curves", "huge-seed.csv", "--study", "p", "--method", "m", "--db", DB]),
    ("csv episode twice", ["import-curves", "twice.csv", "--study", "p", "--method", "m", "--db", DB]),
    ("csv not UTF-8", ["import-curves", "latin1.csv", "--study", "p", "--db", DB]),
    ("csv /dev/zero", ["import-curves", "/dev/zero", "--study", "p", "--method", "m", "--db", DB]),
    ("csv missing", ["import-curves", "nope.csv", "--study", "p", "--method", "m", "--db", MISSING]),
    ("csv directory", ["import-curves", "adir", "--study", "p", "--method", "m", "--db", DB]),
    ("empty --method", ["import-curves", str(CURVE), "--study", "p", "--method", "", "--db", MISSING]),
    ("empty --study", ["import-curves", str(CURVE), "--study", "", "--method", "m", "--db", MISSING]),
    ("no method column", ["import-curves", str(CURVE), "--study", "p", "--db", MISSING]),
    # --- report: flags validated, --out never overwrites a file ---
    ("--frame abc", ["report", "--study", "s", "--table", "main", "--frame", "abc", "--db", DB]),
    ("--frame -1", ["report", "--study", "s", "--table", "main", "--frame", "-1", "--db", DB]),
    ("--format nope", ["report", "--study", "s", "--table", "main", "--format", "nope", "--db", DB]),
    ("--ddof 7", ["report", "--study", "s", "--table", "main", "--ddof", "7", "--db", DB]),
    ("--reps 5", ["report", "--study", "s", "--table", "main", "--reps", "5", "--db", DB]),
    ("--reps huge", ["report", "--study", "s", "--table", "main", "--reps", "1000000000", "--db", DB]),
    ("--seed -1", ["report", "--study", "s", "--table", "main", "--seed", "-1", "--db", DB]),
    ("--width nan", ["report", "--study", "s", "--seeds-needed", "--width", "nan", "--db", DB]),
    ("--table nope", ["report", "--study", "s", "--table", "nope", "--db", DB]),
    ("no report action", ["report", "--study", "s", "--db", DB]),
    ("two report actions", ["report", "--study", "s", "--table", "main", "--outliers", "--db", DB]),
    ("--out onto a file", ["report", "--study", "s", "--figure", "learning-curves", "--out", "figure.png",
                           "--db", DB]),
    ("--html onto a file", ["report", "--study", "s", "--html", "figure.png", "--db", DB]),
    ("--compare a a", ["report", "--study", "s", "--compare", "baseline", "baseline", "--db", DB]),
    ("report unknown study", ["report", "--study", "nope", "--table", "main", "--db", DB]),
]


def _filled_database(path: Path) -> None:
    """Study s: one done run with two evaluations, one failed run, one queued run (WAL folded in)."""
    store = Store.open(f"sqlite:///{path}")
    store.submit("s", "spec", [tiny_run(0), tiny_run(1), tiny_run(2)], max_attempts=1)
    done, failed = store.claim("a", 60, limit=2)
    store.write_records(done.attempt_id, [EvalRecord(0, 0, (1.0, 3.0)), EvalRecord(2000, 1000, (5.0, 9.0))])
    store.finish_attempt(done.attempt_id, "done")
    store.finish_attempt(failed.attempt_id, "failed", error="boom")
    store.close()


def _digest(path: Path) -> str:
    return file_sha256(path)


def _listing(directory: Path) -> set[str]:
    return {p.name for p in directory.iterdir() if not p.name.endswith(("-wal", "-shm"))}


@pytest.fixture(scope="module")
def workdirs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Path]]:
    """A template directory (database and files), copied once per case so cases run side by side."""
    template = tmp_path_factory.mktemp("fuzz-template")
    _filled_database(template / "v.db")
    for name, body in FILES.items():
        (template / name).write_bytes(body if isinstance(body, bytes) else body.encode())
    for name in DIRS:
        (template / name).mkdir()
    root = tmp_path_factory.mktemp("fuzz-cases")
    dirs = []
    for index in range(len(CASES)):
        shutil.copytree(template, root / f"case{index}")
        dirs.append(root / f"case{index}")
    return template, dirs


def _environment() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "VARSTUDY_DB"}
    env.update(PYTHONPATH=str(ROOT), RAY_USAGE_STATS_ENABLED="0", COLUMNS="200")
    return env


@pytest.fixture(scope="module")
def outcomes(workdirs: tuple[Path, list[Path]]) -> list[dict[str, object]]:
    _, dirs = workdirs
    cases = [{"argv": argv, "cwd": str(d)} for (_, argv), d in zip(CASES, dirs, strict=True)]
    done = subprocess.run([sys.executable, str(RUNNER)], input=json.dumps(cases), capture_output=True,
                          text=True, env=_environment(), timeout=600, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    results = json.loads(done.stdout)
    slowest = sorted(zip((r["seconds"] for r in results), (name for name, _ in CASES), strict=True))[-3:]
    print(f"{len(CASES)} cases; slowest: {slowest}")
    return results


def _check(name: str, outcome: dict, directory: Path, template: Path) -> None:
    out, err, code = str(outcome["stdout"]), str(outcome["stderr"]), outcome["code"]
    assert "Traceback" not in out + err, f"{name}: {err}"
    assert code in (1, 2), f"{name}: exit {code}; stderr: {err}; stdout: {out[-500:]}"
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), f"{name}: not one error line: {err!r}"
    assert _digest(directory / "v.db") == _digest(template / "v.db"), f"{name}: the database changed"
    assert _listing(directory) == _listing(template), (
        f"{name}: files appeared: {_listing(directory) - _listing(template)}"
    )


@pytest.mark.parametrize("index", range(len(CASES)), ids=[name for name, _ in CASES])
def test_bad_input_is_one_line_exit_1_or_2_and_changes_nothing(index: int, outcomes: list[dict],
                                                              workdirs: tuple[Path, list[Path]]) -> None:
    template, dirs = workdirs
    _check(CASES[index][0], outcomes[index], dirs[index], template)


@pytest.mark.parametrize(
    "argv", [["submit", "tiny.yaml", "--study", "tiny", "--nope"], ["status", "--db", MISSING]]
)
def test_a_plain_varstudy_process_behaves_as_the_forked_one(
    argv: list[str], tmp_path: Path, workdirs: tuple[Path, list[Path]]
) -> None:
    template, _ = workdirs
    directory = tmp_path / "plain"
    shutil.copytree(template, directory)
    done = subprocess.run(
        [sys.executable, "-m", "varstudy", *argv],
        cwd=directory,
        capture_output=True,
        text=True,
        env=_environment(),
        timeout=300,
        check=False,
    )
    _check(
        " ".join(argv),
        {"code": done.returncode, "stdout": done.stdout, "stderr": done.stderr},
        directory,
        template,
    )
