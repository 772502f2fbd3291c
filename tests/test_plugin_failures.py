"""An agent that raises, hangs (in Python or in C) or emits a malformed record: a failed attempt, retried,
with the agent's traceback on the attempt and in `varstudy runs --failed`; nothing of it is kept.

One study of four methods, one per failure, through `varstudy submit` as its own process on a SQLite
file and the module's local Ray, with `run.stall_seconds: 3`.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

from tests.scheduler_support import ROOT, rows
from varstudy.store import Store

SPEC = """
methods:
  crash: {agent: "tests.plugin_agents:crash"}
  hang: {agent: "tests.plugin_agents:hang"}
  hang_in_c: {agent: "tests.plugin_agents:hang_in_c"}
  malformed: {agent: "tests.plugin_agents:malformed", frame: 200}
studies:
  failing:
    methods: [crash, hang, hang_in_c, malformed]
    tasks: [walker_walk]
    seeds: 1
    env: {obs: states}
    budget: {frames: 1000, eval_every_frames: 1000, eval_episodes: 1}
    run: {stall_seconds: 3}
"""


def varstudy(cwd: Path, *argv: str, timeout: float = 600) -> subprocess.CompletedProcess:
    code = (
        "import sys, runpy; sys.argv = ['varstudy', *sys.argv[1:]]; "
        "runpy.run_module('varstudy', run_name='__main__')"
    )
    return subprocess.run(
        [sys.executable, "-c", code, *argv],
        cwd=cwd,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_agents_that_raise_hang_or_emit_malformed_records_fail_their_attempts(local_ray, tmp_path) -> None:  # type: ignore[no-untyped-def]
    (tmp_path / "experiments.yaml").write_text(SPEC)
    url, artifacts = f"sqlite:///{tmp_path / 'f.db'}", tmp_path / "art"
    started = time.monotonic()
    done = varstudy(tmp_path, "submit", "experiments.yaml", "--study", "failing", "--db", url, "--artifacts",
                    str(artifacts), "--address", local_ray, "--cpus-per-run", "1", "--quiet")
    elapsed = time.monotonic() - started
    assert done.returncode == 1, done.stdout + done.stderr  # failed runs: exit 1
    store = Store.open(url, create=False)
    runs = dict((r[0], r[1:]) for r in rows(store, "SELECT method, status, attempts, failures, losses, "
                                                   "visible_attempt_id, run_id FROM runs"))
    assert {m: r[:5] for m, r in runs.items()} == {m: ("failed", 3, 3, 0, None) for m in runs}
    assert set(runs) == {"crash", "hang", "hang_in_c", "malformed"}
    errors = {m: [e for (e,) in rows(store, "SELECT error FROM attempts WHERE run_id = :r ORDER BY number",
                                     r=runs[m][5])] for m in runs}
    assert all(len(e) == 3 for e in errors.values())
    for error in errors["crash"]:
        assert "RuntimeError: agent exploded after frame 100" in error and "plugin_agents.py" in error
        assert "in crash" in error  # the agent's own frame is in the traceback
    for method, where in (("hang", "time.sleep(0.05)"), ("hang_in_c", "threading.Event().wait()")):
        for error in errors[method]:
            assert error.startswith("the agent sent no record for 3 s (run.stall_seconds): stopped as hung.")
            assert where in error and f"in {method}" in error, error
    for error in errors["malformed"]:
        assert (
            "RecordError: EvalRecord.episode_returns: expected a non-empty tuple of numbers, found ()"
            in error
        )
    # the malformed record was never stored, not even under its failed attempt
    assert rows(store, "SELECT count(*) FROM eval_episodes")[0][0] == 0
    # three attempts of each hang waited 3 s each (the runs share 2 CPUs): seconds, not the 1800 s default
    assert elapsed < 240
    # a thread blocked in C is not interrupted: its process was ended by the scheduler's forced cancel
    for worker_file in (artifacts / runs["hang_in_c"][5]).glob("attempt-*/worker.json"):
        pid = json.loads(worker_file.read_text())["pid"]
        deadline = time.monotonic() + 20
        while _alive(pid) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not _alive(pid), f"the hung worker process {pid} still runs"
    shown = varstudy(tmp_path, "runs", "--failed", "--study", "failing", "--db", url, timeout=120)
    assert shown.returncode == 0, shown.stderr
    assert shown.stdout.startswith("4 failed runs")
    for text in (
        "RuntimeError: agent exploded after frame 100",
        "stopped as hung",
        "threading.Event().wait()",
        "EvalRecord.episode_returns: expected a non-empty tuple",
    ):
        assert text in shown.stdout, text


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return Path(f"/proc/{pid}").exists() and "zombie" not in Path(f"/proc/{pid}/status").read_text().lower()
