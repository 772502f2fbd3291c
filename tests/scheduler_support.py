"""Shared pieces of the scheduler tests: tiny run specs, DB row counts, `varstudy submit` as a real
process, and a database of each backend (the local Ray is tests/conftest.py's `local_ray`)."""

from __future__ import annotations

import dataclasses
import math
import os
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import IO

import pytest
from sqlalchemy import text

from agents.config import Budget, EnvConfig, ObsMode, RunConfig, SeedStreams
from tests.pg import UNREACHABLE, drop_pg_database, pg_database
from tests.tiny import SMOKE
from varstudy.runspec import RunSpec


def tiny_spec(seed: int, method: str = "baseline", task: str = "walker_walk", frames: int = 2000,
              **agent: object) -> RunSpec:
    """The smoke study's tiny states-mode run (one episode of seed frames, evals every episode)."""
    config = RunConfig(agent=dataclasses.replace(SMOKE, **agent),  # type: ignore[arg-type]
                       env=EnvConfig(task=task, obs=ObsMode.states),
                       budget=Budget(frames=frames, eval_every_frames=1000, eval_episodes=1),
                       seeds=SeedStreams(seed))
    return RunSpec(config, method)


def rows(store: object, sql: str, **params: object) -> list[tuple]:
    """Read rows straight from the database (tests check what is stored, not what is logged)."""
    with store.engine.connect() as connection:  # type: ignore[attr-defined]
        return [tuple(r) for r in connection.execute(text(sql), params)]


def count(store: object, table: str, where: str = "1=1", **params: object) -> int:
    return rows(store, f"SELECT count(*) FROM {table} WHERE {where}", **params)[0][0]


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


ROOT = Path(__file__).resolve().parent.parent
SPEC = ROOT / "experiments.yaml"


def varstudy_process(*args: str, output: IO[bytes] | int = subprocess.PIPE) -> subprocess.Popen:
    """`python -m varstudy ARGS` as a process of its own (a test ends it by its pid)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    # `python -m varstudy` with Ctrl-C restored: a suite started as a background job (`cmd &` in a
    # script) hands its children SIGINT ignored, and Python then never raises KeyboardInterrupt
    main = ("import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
            f"sys.argv = {['varstudy', *args]!r}; runpy.run_module('varstudy', run_name='__main__')")
    return subprocess.Popen([sys.executable, "-c", main], cwd=ROOT, env=env, stdout=output,
                            stderr=subprocess.STDOUT)


def submit_args(url: str, artifacts: Path, address: str, *extra: str, study: str = "smoke",
                spec: Path = SPEC, quiet: bool = True) -> list[str]:
    """`varstudy submit` of a study onto the test's database, artifacts and Ray (one CPU a run)."""
    return ["submit", str(spec), "--study", study, "--db", url, "--artifacts", str(artifacts),
            "--address", address, "--cpus-per-run", "1", *(["--quiet"] if quiet else []), *extra]


def submit_process(url: str, artifacts: Path, address: str, *extra: str, study: str = "smoke",
                   output: IO[bytes] | int = subprocess.PIPE, quiet: bool = True) -> subprocess.Popen:
    return varstudy_process(*submit_args(url, artifacts, address, *extra, study=study, quiet=quiet),
                            output=output)


def wait_for(predicate, timeout: float, what: str) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def table_ready(store: object) -> bool:
    try:
        return count(store, "runs") > 0
    except Exception:  # noqa: BLE001 - the subprocess has not created the schema yet
        return False


def expected_counts(plan_run, trace_every: int) -> dict[str, int]:  # type: ignore[no-untyped-def]
    """Rows one run leaves, from its budget: episodes, evaluation episodes, traces."""
    config = plan_run.config
    repeat, agent, budget = config.env.action_repeat, config.agent, config.budget
    steps, seed_steps = budget.frames // repeat, agent.num_seed_frames // repeat
    updates = sum(1 for step in range(seed_steps, steps) if step % agent.update_every_steps == 0)
    evals = len(range(0, steps + 1, budget.eval_every_frames // repeat)) * budget.eval_episodes
    return {"episodes": budget.frames // 1000, "eval_episodes": evals,
            "traces": math.ceil(updates / trace_every)}


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)])
def backend_url(request, tmp_path):  # type: ignore[no-untyped-def]
    """A SQLite file, and a PostgreSQL database of its own (skipped if the server is down)."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'v.db'}"
        return
    made = pg_database()
    if made is None:
        pytest.skip(UNREACHABLE)
    yield made[0]
    drop_pg_database(*made)
