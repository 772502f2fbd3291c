"""The Stable-Baselines3 agents (agents/sb3.py) on walker walk from states, at a tiny budget.

Through the worker as the scheduler runs it; the same seed streams give the same numbers and another
seed other numbers; a run resumed from a resumable checkpoint (written and read back as the worker
does) continues exactly as the uninterrupted run; the three agents are installed entry points.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import math
from pathlib import Path
from typing import Any

import pytest
import torch

pytest.importorskip("stable_baselines3")

from agents import checkpoint, plugin  # noqa: E402
from agents.config import Budget, EnvConfig, ObsMode, RunConfig, SeedStreams  # noqa: E402
from agents.records import CheckpointRecord, EpisodeRecord, EvalRecord, RunSummary, TraceRecord  # noqa: E402
from agents.settings import RunSettings
from varstudy.worker import CheckpointSaved, Finished, Job, RecordBatch, stream_attempt  # noqa: E402

TINY = {"learning_starts": 100, "batch_size": 32, "hidden_dim": 32, "buffer_size": 2000}
FRAMES, EPISODE, EVERY = 800, 200, 400


def config(seed: int = 3, name: str = "agents.sb3:sac", **params: Any) -> RunConfig:
    agent = plugin.resolve(name).values({**TINY, **params} if name.endswith(("sac", "td3")) else params)
    return RunConfig(agent_name=name, agent=agent, env=EnvConfig(obs=ObsMode.states, episode_frames=EPISODE),
                     budget=Budget(frames=FRAMES, eval_every_frames=EVERY, eval_episodes=1),
                     seeds=SeedStreams(seed))


def train(run_config: RunConfig, resume: dict | None = None, trace_every: int = 50) -> list[Any]:
    records: list[Any] = []
    plugin.run(run_config, records.append, resume=resume,
               settings=RunSettings(trace_every_updates=trace_every, resumable_every_frames=EVERY))
    return records


def comparable(records: list[Any]) -> list[Any]:
    """Records without wall times and checkpoint payloads (those hold tensors)."""
    out: list[Any] = []
    for record in records:
        if isinstance(record, CheckpointRecord):
            out.append(("checkpoint", record.frame, record.resumable))
        elif not isinstance(record, RunSummary):
            out.append(tuple("nan" if isinstance(v, float) and math.isnan(v) else v
                             for v in dataclasses.astuple(record)))
    return out


pytestmark = pytest.mark.xdist_group("sb3")  # the module's reference SAC run, trained once


@pytest.fixture(scope="module")
def sac_run() -> list[Any]:
    return train(config())


def test_a_tiny_sac_run_through_the_worker(tmp_path: Path) -> None:
    job = Job("r1-sb3test", 1, 1, config().to_dict(), str(tmp_path),
              settings=RunSettings(trace_every_updates=50, resumable_every_frames=EVERY), flush_seconds=60.0)
    messages = [m for batch in stream_attempt(job) for m in batch]
    finished = messages[-1]
    assert isinstance(finished, Finished) and finished.outcome == "done", finished
    assert finished.env["frames"] == FRAMES
    records = [r for m in messages if isinstance(m, RecordBatch) for r in m.records]
    evals = [r for r in records if isinstance(r, EvalRecord)]
    assert [(e.frame, len(e.episode_returns)) for e in evals] == [(0, 1), (400, 1), (800, 1)]  # DrQ-v2
    episodes = [r for r in records if isinstance(r, EpisodeRecord)]
    assert [(e.episode, e.frame, e.length) for e in episodes] == [
        (i, EPISODE * (i + 1), EPISODE) for i in range(4)
    ]
    traces = [r for r in records if isinstance(r, TraceRecord)]
    # 800 frames = 400 agent steps, an update after each step past learning_starts (100): 300 updates, traced
    # every 50 when the next step is recorded, so the 300th (after the last step) is not
    assert [t.update for t in traces] == [49, 99, 149, 199, 249]
    for t in traces:
        assert 0 < t.mean_abs_action <= 1 and t.actor_grad_norm > 0 and t.critic_grad_norm > 0
        assert math.isfinite(t.mean_q) and math.isfinite(t.critic_loss) and math.isnan(t.encoder_grad_norm)
    saved = [m for m in messages if isinstance(m, CheckpointSaved)]
    assert [(s.frame, s.resumable) for s in saved] == [(400, True)]
    replay = checkpoint.load(saved[0].path)["replay"]  # as a resume reads it back from disk
    steps = 400 // config().env.action_repeat  # the agent steps taken by frame 400
    assert (replay["pos"], replay["full"]) == (steps, False)
    observations, following = replay["observations"][:, 0], replay["next_observations"][:, 0]
    assert observations.shape == (TINY["buffer_size"], 24)  # walker walk's state vector
    assert bool((observations[:steps].abs().sum(dim=1) > 0).all()), "a stored step's observation is blank"
    assert not observations[steps:].any()  # nothing stored past the steps taken
    per_episode = EPISODE // config().env.action_repeat
    for start in range(0, steps, per_episode):  # each transition's next observation is the next one's own
        end = start + per_episode - 1
        assert torch.equal(following[start:end], observations[start + 1:end + 1])


def test_same_seed_same_numbers_other_seed_other_numbers(sac_run: list[Any]) -> None:
    assert comparable(train(config())) == comparable(sac_run)
    other = comparable(train(config(seed=4)))
    assert other != comparable(sac_run)
    assert [r for r in other if r[0] == "checkpoint"] == [
        r for r in comparable(sac_run) if r[0] == "checkpoint"
    ]


def test_a_resumed_run_continues_as_the_uninterrupted_one(sac_run: list[Any], tmp_path: Path) -> None:
    (saved,) = [r for r in sac_run if isinstance(r, CheckpointRecord) and r.resumable]
    path = tmp_path / "frame-400.resume.pt"
    checkpoint.save(path, saved.payload)  # written and read back as the worker does (weights_only)
    resumed = comparable(train(config(), resume=checkpoint.load(path)))
    after = comparable(sac_run)[comparable(sac_run).index(("checkpoint", 400, True)) + 1:]
    assert resumed == after
    assert resumed[0][0] > 400  # nothing at or before the checkpoint is emitted again


@pytest.mark.parametrize("name", ["agents.sb3:td3", "agents.sb3:ppo"])
def test_td3_and_ppo_train_and_evaluate(name: str) -> None:
    params = (
        {"n_steps": 100, "batch_size": 50, "n_epochs": 2, "hidden_dim": 32} if name.endswith("ppo") else {}
    )
    records = train(config(name=name, **params), trace_every=2 if name.endswith("ppo") else 50)
    assert [r.frame for r in records if isinstance(r, EvalRecord)] == [0, 400, 800]
    assert len([r for r in records if isinstance(r, EpisodeRecord)]) == 4
    assert any(isinstance(r, TraceRecord) and 0 < r.mean_abs_action <= 1 for r in records)


def test_the_sb3_agents_are_entry_points_in_pyproject() -> None:
    text = (Path(__file__).resolve().parent.parent / "pyproject.toml").read_text()
    for name, target in (
        ("sb3-sac", "agents.sb3:sac"),
        ("sb3-td3", "agents.sb3:td3"),
        ("sb3-ppo", "agents.sb3:ppo"),
    ):
        assert f'{name} = "{target}"' in text
    installed = {ep.name for ep in importlib.metadata.entry_points(group=plugin.GROUP)}
    if "sb3-sac" in installed:  # an install made after the entry points were declared
        assert plugin.resolve("sb3-sac").train is plugin.resolve("agents.sb3:sac").train


def test_ppo_ends_at_the_budget_when_its_rollouts_do_not_divide_it(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """n_steps 300 against a budget of 400 agent steps: SB3 would roll out 600 (frame 1,200, past the
    budget, a run the record rules fail); the rollout ends at frame 800. SB3 makes no /tmp/SB3-* folder."""
    import tempfile

    from agents.record_rules import RunRecords

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    run_config = config(name="agents.sb3:ppo", n_steps=300, batch_size=50, n_epochs=1, hidden_dim=32)
    records = train(run_config, trace_every=2)
    assert max(r.frame for r in records if isinstance(r, (EpisodeRecord, EvalRecord))) == FRAMES
    assert [r.frame for r in records if isinstance(r, EvalRecord)] == [0, 400, 800]
    rules = RunRecords(run_config, None)
    for record in records:
        rules.check(record)  # every record within the run's budget and in order: none raises
    assert list(tmp_path.glob("SB3-*")) == []
