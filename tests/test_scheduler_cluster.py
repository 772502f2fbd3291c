"""`varstudy submit --address` on a real two-node Ray cluster started on loopback by the test.

Head on 127.0.0.2 and a second node on 127.0.0.3, one CPU each, so the two runs of `smoke --seeds 1`
at one CPU per run must land on different nodes; the attempt rows say where each ran. The nodes run
with `ray start --block` in their own temp dirs, and only their processes are stopped at the end
(`ray stop` would stop every Ray instance on the machine, other users' included).
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.scheduler_support import count, free_port, rows
from varstudy.store import Store

pytestmark = [pytest.mark.cluster, pytest.mark.xdist_group("cluster")]  # one two-node cluster
ROOT = Path(__file__).resolve().parent.parent
RAY = str(Path(sys.executable).with_name("ray"))


def _start_node(temp_dir: str, *args: str) -> subprocess.Popen:
    """`ray start --block` with its output in `temp_dir`.log (shown if it exits early)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "RAY_USAGE_STATS_ENABLED": "0"}
    with open(f"{temp_dir}.log", "wb") as log:
        return subprocess.Popen([RAY, "start", "--block", "--num-cpus=1", "--disable-usage-stats",
                                 f"--temp-dir={temp_dir}", f"--ray-client-server-port={free_port()}",
                                 f"--dashboard-agent-listen-port={free_port()}", *args],
                                env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)


def _log_tail(temp_dir: str, lines: int = 15) -> str:
    try:
        return "\n".join(Path(f"{temp_dir}.log").read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return "(no log)"


def _wait_for_nodes(address: str, expected: int, nodes: list[subprocess.Popen], temp_dirs: list[str],
                    timeout: float) -> str | None:
    """None once `expected` nodes are alive; else why not (a node's exit with its log, or the time-out)."""
    deadline = time.monotonic() + timeout
    while not _nodes_alive(address, expected):
        for node, temp_dir in zip(nodes, temp_dirs, strict=False):
            if node.poll() is not None:
                return f"`ray start` for {temp_dir} exited with {node.returncode}:\n{_log_tail(temp_dir)}"
        if time.monotonic() > deadline:
            return f"{expected} node(s) not alive after {timeout:.0f} s"
        time.sleep(1)
    return None


def _stop(nodes: list[subprocess.Popen], temp_dirs: list[str]) -> None:
    for node in nodes:
        if node.poll() is None:
            node.send_signal(signal.SIGTERM)
    for node in nodes:
        try:
            node.wait(timeout=30)
        except subprocess.TimeoutExpired:
            node.kill()
    for pid in _pids_mentioning(temp_dirs):  # leftovers of our nodes only, by pid
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    for temp_dir in temp_dirs:
        shutil.rmtree(temp_dir, ignore_errors=True)


def _pids_mentioning(words: list[str]) -> list[int]:
    pids = []
    for entry in Path("/proc").iterdir():
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except (OSError, ValueError):
            continue
        if entry.name.isdigit() and any(word in cmdline for word in words):
            pids.append(int(entry.name))
    return pids


def _nodes_alive(address: str, expected: int) -> bool:
    out = subprocess.run(
        [
            sys.executable,
            "-c",
            "import ray, sys; ray.init(address=sys.argv[1], "
            "_node_ip_address='127.0.0.2'); print(sum(n['Alive'] for n in ray.nodes()))",
            address,
        ],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    return out.returncode == 0 and out.stdout.strip().endswith(str(expected))


@pytest.fixture(scope="module")
def cluster() -> Iterator[str]:
    """Head, then (once the head answers) the second node. A start that fails (a port another
    process took between choosing and binding it) is tried again from scratch, twice at most."""
    failures = []
    for _ in range(3):
        port = free_port()
        address = f"127.0.0.2:{port}"
        temp_dirs = [f"/tmp/rvs_{uuid.uuid4().hex[:8]}" for _ in range(2)]
        nodes = [_start_node(temp_dirs[0], "--head", "--node-ip-address=127.0.0.2", f"--port={port}",
                             "--include-dashboard=false")]
        try:
            failure = _wait_for_nodes(address, 1, nodes, temp_dirs, timeout=120)
            if failure is None:
                nodes.append(_start_node(temp_dirs[1], f"--address={address}", "--node-ip-address=127.0.0.3"))
                failure = _wait_for_nodes(address, 2, nodes, temp_dirs, timeout=180)
            if failure is None:
                yield address
                return
            failures.append(failure)
        finally:
            _stop(nodes, temp_dirs)
            for temp_dir in temp_dirs:
                Path(f"{temp_dir}.log").unlink(missing_ok=True)
    pytest.fail("the two-node cluster did not come up in three tries:\n" + "\n\n".join(failures))


def test_runs_are_placed_on_both_nodes(cluster: str, tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'v.db'}"
    result = subprocess.run(
        [sys.executable, "-m", "varstudy", "submit", str(ROOT / "experiments.yaml"), "--study", "smoke",
         "--seeds", "1", "--address", cluster, "--cpus-per-run", "1", "--db", url,
         "--artifacts", str(tmp_path / "artifacts"), "--quiet"],
        cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stdout + result.stderr
    store = Store.open(url)
    assert rows(store, "SELECT DISTINCT status FROM runs") == [("done",)] and count(store, "runs") == 2
    hosts = {
        host.rsplit("@", 1)[1] for (host,) in rows(store, "SELECT host FROM attempts WHERE outcome = 'done'")
    }
    assert hosts == {"127.0.0.2", "127.0.0.3"}
    # two runs of 2,000 frames: 2 episodes each, and an evaluation episode at frames 0, 1,000 and 2,000
    assert count(store, "episodes") == 4 and count(store, "eval_episodes") == 6
    store.close()


CANCEL_SPEC = """
methods:
  spawner: {{agent: "tests.stop_agents:spawner", pid_dir: "{pid_dir}"}}
studies:
  stopping:
    methods: [spawner]
    tasks: [walker_walk]
    seeds: [0, 1]
    env: {{obs: states}}
    budget: {{frames: 1000000, eval_every_frames: 1000000, eval_episodes: 1}}
"""


def test_cancel_stops_runs_on_both_nodes(cluster: str, tmp_path: Path) -> None:
    """`varstudy cancel` from another process reaches each node's worker through the cluster's stop
    board: both agents see True, both attempts end stopped, the children they started are gone."""
    (tmp_path / "pids").mkdir()
    spec = tmp_path / "experiments.yaml"
    spec.write_text(CANCEL_SPEC.format(pid_dir=tmp_path / "pids"))
    url, env = f"sqlite:///{tmp_path / 'v.db'}", {**os.environ, "PYTHONPATH": str(ROOT)}
    submit = subprocess.Popen(
        [sys.executable, "-m", "varstudy", "submit", str(spec), "--study", "stopping", "--address", cluster,
         "--cpus-per-run", "1", "--db", url, "--artifacts", str(tmp_path / "artifacts"), "--quiet"],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 300
        while len(list((tmp_path / "pids").iterdir())) < 2:  # both agents started (and their children)
            assert time.monotonic() < deadline and submit.poll() is None, "two runs never started"
            time.sleep(0.5)
        cancel = subprocess.run([sys.executable, "-m", "varstudy", "cancel", "stopping", "--db", url],
                                cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
        output = submit.communicate(timeout=180)[0].decode()
    finally:
        submit.kill()
    assert cancel.stdout.strip() == "study stopping: 2 running runs asked to stop, 0 queued runs cancelled"
    assert submit.returncode == 0, output
    store = Store.open(url)
    assert rows(store, "SELECT DISTINCT status, lease_owner FROM runs") == [("cancelled", None)]
    ended = rows(store, "SELECT outcome, error, host FROM attempts")
    assert {(outcome, error) for outcome, error, _ in ended} == {("stopped", (
        "stopped: the run was cancelled (varstudy cancel); the agent stopped when emit returned True"))}
    assert {host.rsplit("@", 1)[1] for *_, host in ended} == {"127.0.0.2", "127.0.0.3"}
    for pid_file in (tmp_path / "pids").iterdir():
        assert not Path(f"/proc/{pid_file.read_text()}").exists(), "a spawned child outlived its attempt"
    store.close()
