"""The last edges of the CLI (issue 23): a malformed PostgreSQL URL, an unknown role, and a WAL
database read by a user who may write neither its folder nor the file."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest
from typer.testing import CliRunner

from tests.store_support import fill
from varstudy.cli import app

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


def assert_one_line(result, code: int, *words: str) -> None:  # type: ignore[no-untyped-def]
    assert result.exit_code == code, (result.exit_code, result.output)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.output
    assert "Traceback" not in result.output
    for word in words:
        assert word in result.stderr, result.stderr


@pytest.mark.parametrize("url", ["postgresql://postgres@127.0.0.1:abc/x", "postgresql://postgres@127.0.0.1:/x",
                                 "postgresql+psycopg://postgres@127.0.0.1:99999/x"])
@pytest.mark.parametrize("command", [["status", "s"], ["sql", "SELECT 1"], ["runs", "--study", "s"],
                                     ["db", "current"], ["db", "upgrade"]])
def test_a_malformed_postgresql_url_is_one_message_and_exit_2(url: str, command: list[str]) -> None:
    result = runner.invoke(app, [*command, "--db", url])
    assert_one_line(result, 2, f"malformed database URL {url!r}", "port")


@pytest.mark.postgres
@pytest.mark.parametrize("command", [["status", "s"], ["sql", "SELECT 1"], ["db", "current"]])
def test_an_unknown_postgresql_role_is_told_about_roles(command: list[str]) -> None:
    role = "vs_nobody_at_all"
    result = runner.invoke(app, [*command, "--db", f"postgresql://{role}@127.0.0.1:5432/test"])
    if "cannot connect" in result.stderr and "does not exist" not in result.stderr:
        pytest.skip("PostgreSQL at 127.0.0.1:5432 is unreachable")
    assert_one_line(result, 2, f'role "{role}" does not exist', f"CREATE ROLE {role} LOGIN")
    assert "createdb" not in result.stderr


AS_ANOTHER_USER = """
import os, sys
from typer.testing import CliRunner
from varstudy.cli import app

runner = CliRunner()
warm, target = sys.argv[1], sys.argv[2]
commands = [["status", "s"], ["sql", "SELECT count(*) AS n FROM runs", "-f", "csv"]]
for command in commands:  # as root, on a copy: every module either command imports is loaded now
    assert runner.invoke(app, [*command, "--db", warm]).exit_code == 0
os.setgid(65534)
os.setuid(65534)  # nobody: may write neither the folder nor the file (Python itself lies under /root)
for command in commands:
    result = runner.invoke(app, [*command, "--db", target])
    print(result.exit_code, repr(result.stdout), repr(result.stderr), flush=True)
"""


@pytest.fixture
def world_readable_folder() -> Iterator[Path]:
    """A folder in /tmp that `nobody` may enter and read but not write (pytest's tmp_path is 0700)."""
    folder = Path(tempfile.mkdtemp(prefix="vs-ro-", dir="/tmp"))
    try:
        yield folder
    finally:
        subprocess.run(["rm", "-rf", str(folder)], check=True)


@pytest.mark.skipif(os.geteuid() != 0, reason="reading as another user needs root to become one")
def test_a_wal_database_a_reader_may_not_write_is_read_by_status_and_sql(world_readable_folder: Path) -> None:
    shared = world_readable_folder / "shared"
    shared.mkdir()
    target = shared / "v.db"
    fill(f"sqlite:///{target}")
    fill(f"sqlite:///{world_readable_folder / 'warm.db'}")
    assert sorted(os.listdir(shared)) == ["v.db"]  # the writer closed: no -wal, no -shm
    world_readable_folder.chmod(0o755)
    shared.chmod(0o755)
    target.chmod(0o644)  # as a file another user writes: readable, not writable
    done = subprocess.run(
        [sys.executable, "-c", AS_ANOTHER_USER, f"sqlite:///{world_readable_folder / 'warm.db'}",
         f"sqlite:///{target}"], cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)},
        capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    status, sql = done.stdout.splitlines()
    assert status.startswith("0 ") and "study s" in status and "frames 2,000/16,000" in status, status
    assert sql == "0 'n\\n2\\n' ''", sql
    assert sorted(os.listdir(shared)) == ["v.db"]  # nothing created beside it
