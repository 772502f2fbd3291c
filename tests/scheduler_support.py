"""Shared pieces of the scheduler tests: a local Ray per module, tiny run specs, DB row counts."""

from __future__ import annotations

import socket
from collections.abc import Iterator

import pytest
from sqlalchemy import text

from agents.config import AgentConfig, Budget, EnvConfig, ObsMode, RunConfig, SeedStreams
from varstudy.runspec import RunSpec

TINY_AGENT = dict(hidden_dim=32, feature_dim=16, encoder_channels=16, ssl_head_dim=32, batch_size=32,
                  replay_capacity=2_000, num_seed_frames=1_000, num_expl_steps=500)


def tiny_spec(seed: int, method: str = "baseline", task: str = "walker_walk", frames: int = 2000,
              **agent: object) -> RunSpec:
    """The smoke study's tiny states-mode run (one episode of seed frames, evals every episode)."""
    config = RunConfig(agent=AgentConfig(**{**TINY_AGENT, **agent}),  # type: ignore[arg-type]
                       env=EnvConfig(task=task, obs=ObsMode.states),
                       budget=Budget(frames=frames, eval_every_frames=1000, eval_episodes=1),
                       seeds=SeedStreams(seed))
    return RunSpec(config, method)


@pytest.fixture(scope="module")
def local_ray() -> Iterator[str]:
    """One local Ray instance for the module (ray.init costs seconds); yields its GCS address."""
    import ray

    from varstudy.scheduler.ray_setup import RayTarget, connect

    connect(RayTarget(num_cpus=2))
    yield ray.get_runtime_context().gcs_address
    ray.shutdown()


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
