"""Ray's start-up as the user sees it (issue 23): a node that does not start, a cluster that does not
answer, Ctrl-C and SIGTERM while Ray starts, a study with nothing to train, and Ray's own lines kept
off the terminal. Every test runs the real `varstudy` in a process of its own on a real Ray; Ray's
temporary folder is the test's own (RAY_TMPDIR), so its sessions can be counted."""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import psutil
import pytest

from tests.scheduler_support import ROOT, free_port, rows
from varstudy.store import Store

SPEC = """
methods:
  quick: {{agent: "tests.startup_agents:quick"}}
  dies_once: {{agent: "tests.startup_agents:dies_once", marker: "{marker}"}}
studies:
  quick:
    methods: [quick]
    tasks: [walker_walk]
    seeds: 2
    env: {{obs: states}}
    budget: {{frames: 1000, eval_every_frames: 1000, eval_episodes: 1}}
  with_a_death:
    methods: [quick, dies_once]
    tasks: [walker_walk]
    seeds: 1
    env: {{obs: states}}
    budget: {{frames: 1000, eval_every_frames: 1000, eval_episodes: 1}}
"""
RAY_LINE = re.compile(r"INFO|WARNING|ERROR|raylet|worker\.py|Traceback|Ray instance|token|OOM", re.I)


class World:
    """A folder with the spec, a database, artifacts and Ray's temporary folder, all the test's own."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.db = f"sqlite:///{folder / 'v.db'}"
        self.artifacts = folder / "artifacts"
        self.ray_tmp = folder / "r"  # short: Ray's socket paths live under it
        self.ray_tmp.mkdir()
        (folder / "spec.yaml").write_text(SPEC.format(marker=folder / "died"))

    def start(self, *args: str, env: dict[str, str] | None = None) -> subprocess.Popen[str]:
        """`varstudy ARGS --db ... --artifacts ...` with Ctrl-C restored (a suite run as a background
        job hands its children SIGINT ignored)."""
        argv = ["varstudy", *args, "--db", self.db, "--artifacts", str(self.artifacts)]
        main = ("import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
                f"sys.argv = {argv!r}; runpy.run_module('varstudy', run_name='__main__')")
        return subprocess.Popen(
            [sys.executable, "-c", main], cwd=self.folder, text=True, stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            env={**os.environ, "PYTHONPATH": str(ROOT), "RAY_TMPDIR": str(self.ray_tmp), **(env or {})})

    def submit(self, study: str, *extra: str, env: dict[str, str] | None = None) -> subprocess.Popen[str]:
        return self.start("submit", "spec.yaml", "--study", study, "--quiet", *extra, env=env)

    def sessions(self) -> list[str]:
        return sorted(p.name for p in (self.ray_tmp / "ray").glob("session_2*"))

    def statuses(self) -> dict[str, int]:
        store = Store.open(self.db, create=False)
        try:
            return dict(rows(store, "SELECT status, count(*) FROM runs GROUP BY status"))
        finally:
            store.close()

    def attempts(self) -> int:
        store = Store.open(self.db, create=False)
        try:
            return int(rows(store, "SELECT count(*) FROM attempts")[0][0])
        finally:
            store.close()


@pytest.fixture
def world() -> Iterator[World]:
    folder = Path(tempfile.mkdtemp(prefix="vsr-", dir="/tmp"))  # pytest's tmp_path: too long a socket path
    try:
        yield World(folder)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def descendant(process: subprocess.Popen[str], name: str, seconds: float) -> psutil.Process:
    """The first process named `name` under `process`, as soon as it appears."""
    parent = psutil.Process(process.pid)
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        try:
            found = [child for child in parent.children(recursive=True) if child.name() == name]
        except psutil.Error:
            found = []
        if found:
            return found[0]
        if process.poll() is not None:
            raise AssertionError(f"exited ({process.returncode}) before a {name} started: {process.stderr}")
        time.sleep(0.01)
    raise AssertionError(f"no {name} under {process.pid} after {seconds} s")


def finish(process: subprocess.Popen[str], timeout: float = 300) -> tuple[str, str]:
    try:
        return process.communicate(timeout=timeout)
    finally:
        process.kill()


def assert_no_process_left(processes: list[psutil.Process]) -> None:
    deadline = time.monotonic() + 20
    alive: list[psutil.Process] = processes
    while alive and time.monotonic() < deadline:
        alive = [p for p in alive if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]
        time.sleep(0.2)
    assert not alive, [(p.pid, p.name()) for p in alive]


def error_line(stderr: str) -> str:
    """The one `error:` line, and no traceback."""
    assert "Traceback" not in stderr, stderr
    [line] = [line for line in stderr.splitlines() if line.startswith("error:")]
    return line


def test_a_local_node_that_does_not_start_in_time_is_one_line_and_the_runs_stay_queued(world: World) -> None:
    """The raylet is stopped (SIGSTOP) as soon as it exists: it never registers, as on a machine too
    loaded to run it; `--ray-start-timeout 5` is how long varstudy lets Ray wait for it."""
    process = world.submit("quick", "--ray-start-timeout", "5")
    raylet = descendant(process, "raylet", 240)
    raylet.send_signal(signal.SIGSTOP)
    ray_processes = psutil.Process(process.pid).children(recursive=True)
    stdout, stderr = finish(process)
    assert process.returncode == 1, (stdout, stderr)
    line = error_line(stderr)
    assert re.fullmatch(
        r"error: Ray's local node did not start: waited \d+ s \(limit 5 s\): its raylet had not registered "
        r"with its GCS; Ray's log: \S+\.log; give it longer with --ray-start-timeout SECONDS "
        r"\(or VARSTUDY_RAY_START_TIMEOUT=SECONDS\)", line), line
    waited = int(re.findall(r"waited (\d+) s", line)[0])
    assert 5 <= waited < 60, line  # Ray's own wait (30 s a look) was not what ended it
    assert stderr.splitlines() == ["study quick: 2 runs queued, 0 already in the database", line]
    assert stdout == ""
    assert world.statuses() == {"queued": 2} and world.attempts() == 0
    assert_no_process_left(ray_processes)  # the stopped raylet too: its processes share the CLI's fate


def test_an_impossible_start_timeout_from_the_environment_fails_resume_in_one_line(world: World) -> None:
    queued = world.submit("quick", "--ray-start-timeout", "0.001")
    stdout, stderr = finish(queued)
    assert queued.returncode == 1 and "limit 0.001 s" in error_line(stderr), stderr
    resumed = world.start("resume", "quick", "--quiet", env={"VARSTUDY_RAY_START_TIMEOUT": "0.001"})
    stdout, stderr = finish(resumed)
    assert resumed.returncode == 1, stderr
    line = error_line(stderr)
    assert line.startswith("error: Ray's local node did not start: waited "), line
    assert "(limit 0.001 s)" in line, line
    assert stderr.splitlines() == [line] and stdout == ""
    assert world.statuses() == {"queued": 2} and world.attempts() == 0


@pytest.mark.parametrize("command", ["submit", "resume"])
def test_a_cluster_address_where_nothing_listens_is_one_line(world: World, command: str) -> None:
    address = f"127.0.0.1:{free_port()}"
    if command == "resume":
        finish(world.submit("quick", "--ray-start-timeout", "0.001"))  # queued, never started
    sessions = world.sessions()
    started = time.monotonic()
    process = (world.submit("quick", "--address", address) if command == "submit"
               else world.start("resume", "quick", "--quiet", "--address", address))
    stdout, stderr = finish(process)
    assert process.returncode == 1, stderr
    line = error_line(stderr)
    assert line.startswith(f"error: could not join the Ray cluster at {address}: nothing listens there"), line
    assert "ray start --head" in line
    assert time.monotonic() - started < 60  # not Ray's minutes of connect retries
    assert world.statuses() == {"queued": 2} and world.attempts() == 0
    assert world.sessions() == sessions  # no local Ray was started instead


def test_a_cluster_that_does_not_answer_in_time_is_one_line(world: World) -> None:
    """A port that accepts nothing and refuses nothing: a listening socket whose backlog is full."""
    import socket

    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen(0)
        fillers: list[socket.socket] = []
        for _ in range(8):  # until the kernel drops connections instead of queueing them
            try:
                fillers.append(socket.create_connection(server.getsockname(), timeout=0.5))
            except OSError:
                break
        else:
            pytest.skip("this kernel queues every connection: no port here stays silent")
        address = f"127.0.0.1:{server.getsockname()[1]}"
        process = world.submit("quick", "--address", address, "--ray-start-timeout", "2")
        stdout, stderr = finish(process)
        for filler in fillers:
            filler.close()
    assert process.returncode == 1, stderr
    line = error_line(stderr)
    assert line.startswith(f"error: could not join the Ray cluster at {address}: waited "), line
    assert "(limit 2 s)" in line and "--ray-start-timeout SECONDS" in line, line
    assert world.statuses() == {"queued": 2}


@pytest.mark.parametrize(("command", "signum"), [("submit", signal.SIGINT), ("submit", signal.SIGTERM),
                                                 ("resume", signal.SIGINT), ("resume", signal.SIGTERM)],
                         ids=["submit-SIGINT", "submit-SIGTERM", "resume-SIGINT", "resume-SIGTERM"])
def test_a_signal_while_ray_starts_exits_130_with_one_line(world: World, command: str,
                                                           signum: signal.Signals) -> None:
    """The signal lands inside ray.init (its GCS is up, its raylet starting): exit 130, one line, no
    traceback, the runs queued, nothing of Ray's left running."""
    if command == "resume":
        finish(world.submit("quick", "--ray-start-timeout", "0.001"))
    process = world.submit("quick") if command == "submit" else world.start("resume", "quick", "--quiet")
    descendant(process, "gcs_server", 240)
    ray_processes = psutil.Process(process.pid).children(recursive=True)
    process.send_signal(signum)
    stdout, stderr = finish(process, 120)
    assert process.returncode == 130, (stdout, stderr)
    assert "Traceback" not in stderr and stdout == "", stderr
    lines = stderr.splitlines()
    if command == "submit":
        assert lines[0] == "study quick: 2 runs queued, 0 already in the database", lines
        lines = lines[1:]
    assert lines == ["study quick: 2 queued (interrupted: runs in flight are queued again)"], stderr
    assert world.statuses() == {"queued": 2} and world.attempts() == 0
    assert_no_process_left(ray_processes)


def test_ray_stays_off_the_terminal_and_a_study_with_nothing_to_train_starts_no_ray(world: World) -> None:
    """A worker killed under its run (as the OOM killer or varstudy's own stop would) makes Ray publish
    "A worker died ..." to the driver: it goes to the Ray log under the artifacts, not the terminal."""
    first = world.submit("with_a_death")
    stdout, stderr = finish(first, 600)
    assert first.returncode == 0, (stdout, stderr)
    assert stdout == ""
    assert stderr.splitlines() == ["study with_a_death: 2 runs queued, 0 already in the database",
                                   "study with_a_death: 2 done"], stderr
    assert not RAY_LINE.search(stdout + stderr)
    [log] = (world.artifacts / "logs").glob("with_a_death-ray-*.log")
    assert "A worker died or was killed" in log.read_text()  # Ray said it, to the log
    assert len(world.sessions()) == 1  # the check below can fail: a start leaves a session folder
    assert world.attempts() == 3  # the death cost one attempt, retried at once

    again = world.submit("with_a_death")
    assert_no_ray_starts(again, lambda: world.sessions() != [world.sessions()[0]])
    stdout, stderr = finish(again)
    assert again.returncode == 0, stderr
    assert stderr.splitlines() == ["study with_a_death: 0 runs queued, 2 already in the database",
                                   "study with_a_death: 2 done"], stderr
    assert len(world.sessions()) == 1 and world.attempts() == 3
    assert len(list((world.artifacts / "logs").glob("with_a_death-ray-*.log"))) == 1


def assert_no_ray_starts(process: subprocess.Popen[str], new_session: Callable[[], bool]) -> None:
    """Until `process` ends: no gcs_server or raylet under it, no new Ray session folder."""
    parent = psutil.Process(process.pid)
    while process.poll() is None:
        try:
            names = {child.name() for child in parent.children(recursive=True)}
        except psutil.Error:
            break
        assert not names & {"gcs_server", "raylet"}, names
        assert not new_session()
        time.sleep(0.02)
    assert not new_session()


@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf"])
def test_a_start_timeout_that_is_no_positive_number_is_refused_before_anything_is_queued(
        world: World, value: str) -> None:
    from typer.testing import CliRunner

    from varstudy.cli import app

    result = CliRunner().invoke(app, ["submit", str(world.folder / "spec.yaml"), "--study", "quick", "--db",
                                      world.db, "--ray-start-timeout", value])
    assert result.exit_code == 2, result.output
    expected = f"error: --ray-start-timeout {float(value):g}: expected a positive number of seconds"
    assert result.stderr.strip() == expected, result.stderr
    assert not (world.folder / "v.db").exists()


def test_a_detached_scheduler_keeps_the_start_timeout(tmp_path: Path) -> None:
    from varstudy.cli.submit import _execution_args

    args = _execution_args(None, 1.0, 0.0, None, tmp_path, 45.0, None, ray_start_timeout=90.0)
    assert args[args.index("--ray-start-timeout") + 1] == "90.0"
