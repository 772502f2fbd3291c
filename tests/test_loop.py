"""The train/eval loop with the real DrQV2Agent on tiny budgets: records, seeds, resume, nz, stop, divergence."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest
import torch

from agents import checkpoint
from agents.config import AgentConfig, Budget, EnvConfig, LinearSchedule, RunConfig, SeedStreams
from agents.loop import evaluate_policy, train
from agents.records import (
    CheckpointRecord,
    Diverged,
    EpisodeRecord,
    EvalRecord,
    RunSummary,
    TraceRecord,
)

TINY_AGENT = dict(num_seed_frames=400, num_expl_steps=200, batch_size=16, hidden_dim=32, feature_dim=16,
                  encoder_channels=8, replay_capacity=10_000, ssl_head_dim=16, device="cpu")


def tiny(task: str = "cartpole_balance", obs: str = "states", frames: int = 800, episode_frames: int = 200,
         seed: int = 0, init_seed: int | None = None, data_seed: int | None = None, image_size: int = 84,
         eval_every: int = 400, eval_episodes: int = 2, **agent: Any) -> RunConfig:
    return RunConfig(
        agent=AgentConfig(**{**TINY_AGENT, **agent}),
        env=EnvConfig(task=task, obs=obs, episode_frames=episode_frames, image_size=image_size),
        budget=Budget(frames=frames, eval_every_frames=eval_every, eval_episodes=eval_episodes),
        seeds=SeedStreams(seed=seed, init_seed=init_seed, data_seed=data_seed),
    )


def run(config: RunConfig, **kwargs: Any) -> tuple[list[Any], RunSummary]:
    records: list[Any] = []
    summary = train(config, records.append, **kwargs)
    return records, summary


def comparable(record: Any) -> Any:
    """Records as plain values; timings dropped, checkpoint payloads reduced to their agent tensors' bytes."""
    if isinstance(record, RunSummary):
        return ("summary", record.frame, record.outcome)
    if isinstance(record, CheckpointRecord):
        return ("checkpoint", record.frame, record.resumable, _tensor_bytes(record.payload["agent"]))
    return record


def _tensor_bytes(value: Any) -> Any:
    if isinstance(value, torch.Tensor):
        return value.numpy().tobytes()
    if isinstance(value, dict):
        return tuple((k, _tensor_bytes(v)) for k, v in sorted(value.items(), key=lambda kv: str(kv[0])))
    if isinstance(value, list):
        return tuple(_tensor_bytes(v) for v in value)
    return value


def test_tiny_states_run_reports_the_expected_records() -> None:
    # 800 frames = 400 agent steps = 4 episodes of 200 frames; evals at frames 0 and 400; updates at
    # even steps from step 200 (frame 400): 100 updates, traced every 25 -> updates 0, 25, 50, 75.
    records, summary = run(tiny(), trace_every_updates=25)
    kinds = [(type(r).__name__, r.frame) for r in records]
    assert [k for k in kinds if k[0] == "EpisodeRecord"] == [("EpisodeRecord", f) for f in (200, 400, 600, 800)]
    assert [k for k in kinds if k[0] == "EvalRecord"] == [("EvalRecord", 0), ("EvalRecord", 400)]
    traces = [r for r in records if isinstance(r, TraceRecord)]
    assert [(t.update, t.step, t.frame) for t in traces] == [(0, 200, 400), (25, 250, 500), (50, 300, 600), (75, 350, 700)]
    assert all(np.isfinite(t.critic_loss) and np.isfinite(t.actor_grad_norm) and 0 <= t.mean_abs_action <= 1 for t in traces)
    assert kinds[:4] == [("EvalRecord", 0), ("EpisodeRecord", 200), ("EpisodeRecord", 400), ("EvalRecord", 400)]
    episodes = [r for r in records if isinstance(r, EpisodeRecord)]
    assert [(e.episode, e.step, e.length) for e in episodes] == [(0, 100, 200), (1, 200, 200), (2, 300, 200), (3, 400, 200)]
    assert all(len(r.episode_returns) == 2 for r in records if isinstance(r, EvalRecord))
    final = [r for r in records if isinstance(r, CheckpointRecord)]
    assert [(c.frame, c.resumable) for c in final] == [(800, False)] and final[0].payload["step"] == 400
    assert records[-1] == summary and summary.outcome == "done" and summary.frame == 800
    assert summary.wall_seconds > 0 and summary.frames_per_second > 0


def test_tiny_pixel_run_reports_the_expected_records() -> None:
    # 300 frames at 100-frame episodes: 3 episodes; evals at 0 and 200; updates from step 50 to 148: 50.
    config = tiny(obs="pixels", frames=300, episode_frames=100, image_size=32, eval_every=200, eval_episodes=1,
                  num_seed_frames=100, num_expl_steps=50, batch_size=8)
    records, summary = run(config, trace_every_updates=10)
    assert [r.frame for r in records if isinstance(r, EpisodeRecord)] == [100, 200, 300]
    assert [r.frame for r in records if isinstance(r, EvalRecord)] == [0, 200]
    assert [r.update for r in records if isinstance(r, TraceRecord)] == [0, 10, 20, 30, 40]
    assert summary.outcome == "done" and summary.frame == 300
    payload = next(r.payload for r in records if isinstance(r, CheckpointRecord))
    assert payload["obs_shape"] == [9, 32, 32]


def test_same_streams_give_identical_records_and_seed_changes_only_the_rest() -> None:
    a, _ = run(tiny(seed=1), trace_every_updates=20, checkpoint_frames=(0,))
    b, _ = run(tiny(seed=1), trace_every_updates=20, checkpoint_frames=(0,))
    assert [comparable(r) for r in a] == [comparable(r) for r in b]
    c, _ = run(tiny(seed=2, init_seed=1, data_seed=1), trace_every_updates=20, checkpoint_frames=(0,))
    # same init_seed and data_seed: initial weights and the seed-frame experience (frames < 400) agree
    assert isinstance(a[0], CheckpointRecord) and a[0].frame == 0
    assert comparable(a[0]) == comparable(c[0])  # the frame-0 checkpoint: same initial weights
    episodes = lambda rs: [r for r in rs if isinstance(r, EpisodeRecord)]  # noqa: E731
    assert episodes(a)[:2] == episodes(c)[:2]
    assert episodes(a)[2:] != episodes(c)[2:]  # after the seed phase everything comes from `seed`
    assert [r for r in a if isinstance(r, EvalRecord)] != [r for r in c if isinstance(r, EvalRecord)]
    d, _ = run(tiny(seed=1, init_seed=5), trace_every_updates=20, checkpoint_frames=(0,))
    assert comparable(a[0]) != comparable(d[0]) and episodes(a)[:2] == episodes(d)[:2]


def test_resume_from_a_checkpoint_continues_bit_for_bit(tmp_path) -> None:
    config = tiny(frames=1200, eval_every=400)
    straight, _ = run(config, trace_every_updates=15, resumable_every_frames=600)
    resumable = [r for r in straight if isinstance(r, CheckpointRecord) and r.resumable]
    assert [r.frame for r in resumable] == [600]  # at an episode boundary; none at the end
    checkpoint.save(tmp_path / "resume.pt", resumable[0].payload)
    payload = checkpoint.load(tmp_path / "resume.pt")  # weights_only=True
    resumed, summary = run(config, trace_every_updates=15, resumable_every_frames=600, resume_from=payload)
    after = straight[straight.index(resumable[0]) + 1:]
    assert [comparable(r) for r in resumed] == [comparable(r) for r in after]
    assert any(isinstance(r, TraceRecord) for r in resumed) and summary.frame == 1200


def test_resume_refuses_a_checkpoint_of_another_config(tmp_path) -> None:
    records, _ = run(tiny(frames=800), resumable_every_frames=400)
    payload = next(r.payload for r in records if isinstance(r, CheckpointRecord) and r.resumable)
    with pytest.raises(ValueError, match="different config"):
        train(tiny(frames=800, seed=9), lambda r: None, resume_from=payload)


def test_nz_blocks_updates_until_the_first_nonzero_reward() -> None:
    waiting, _ = run(tiny(task="cartpole_swingup_sparse", wait_for_nonzero_reward=True), trace_every_updates=1)
    eager, _ = run(tiny(task="cartpole_swingup_sparse"), trace_every_updates=1)
    assert all(r.reward == 0 for r in waiting if isinstance(r, EpisodeRecord))  # random swinging never scores
    assert not [r for r in waiting if isinstance(r, TraceRecord)]
    assert len([r for r in eager if isinstance(r, TraceRecord)]) == 100
    # a dense task pays from the first step, so nz changes nothing there
    dense_nz, _ = run(tiny(wait_for_nonzero_reward=True), trace_every_updates=10)
    dense, _ = run(tiny(), trace_every_updates=10)
    assert [comparable(r) for r in dense_nz] == [comparable(r) for r in dense]


def test_callback_can_stop_the_run() -> None:
    records: list[Any] = []

    def stop_after_second_episode(record: Any) -> bool:
        records.append(record)
        return isinstance(record, EpisodeRecord) and record.episode == 1

    summary = train(tiny(), stop_after_second_episode)
    assert summary.outcome == "stopped" and summary.frame == 400 and records[-1] == summary
    assert not any(isinstance(r, CheckpointRecord) for r in records)
    assert isinstance(records[-2], EpisodeRecord) and records[-2].episode == 1


def test_a_non_finite_loss_ends_the_run_as_diverged() -> None:
    records, summary = run(tiny(lr=1e30))
    diverged = [r for r in records if isinstance(r, Diverged)]
    assert summary.outcome == "diverged" and len(diverged) == 1 and not np.isfinite(diverged[0].value)
    assert diverged[0].metric in ("critic_loss", "actor_loss") and diverged[0].frame >= 400
    assert records[-1] == summary and not any(isinstance(r, CheckpointRecord) for r in records)


def test_evaluate_policy_replaces_actions_with_probability_p(tmp_path) -> None:
    first, _ = run(tiny(frames=400), checkpoint_frames=(0,))
    saved = {r.frame: r.payload for r in first if isinstance(r, CheckpointRecord)}
    checkpoint.save(tmp_path / "final.pt", saved[400])
    final = checkpoint.load(tmp_path / "final.pt")
    outcomes = {}
    for name, payload in (("init", saved[0]), ("final", final)):
        for p in (0.0, 1.0):
            config = dataclasses.replace(tiny(frames=400, seed=3), kind="evaluate", random_action_prob=p)
            records: list[Any] = []
            summary = evaluate_policy(payload, config, records.append)
            (evaluation,) = [r for r in records if isinstance(r, EvalRecord)]
            assert evaluation.random_action_prob == p and len(evaluation.episode_returns) == 2
            assert summary.outcome == "done" and records[-1] == summary
            outcomes[name, p] = evaluation.episode_returns
    assert outcomes["init", 1.0] == outcomes["final", 1.0]  # fully random: the policy does not matter
    assert outcomes["init", 0.0] != outcomes["final", 0.0]


@pytest.mark.slow
def test_a_short_states_run_clearly_beats_a_random_policy() -> None:
    config = tiny(task="cartpole_balance", frames=20_000, episode_frames=None, eval_every=10_000, eval_episodes=3,
                  num_seed_frames=2000, num_expl_steps=1000, batch_size=64, hidden_dim=64, feature_dim=32,
                  encoder_channels=64, lr=1e-3, stddev_schedule=LinearSchedule(1.0, 0.1, 5000))
    records, _ = run(config, trace_every_updates=1000)
    final = next(r.payload for r in records if isinstance(r, CheckpointRecord))
    returns = {}
    for p in (0.0, 1.0):
        evaluations: list[Any] = []
        evaluate_policy(final, dataclasses.replace(config, kind="evaluate", random_action_prob=p), evaluations.append)
        returns[p] = float(np.mean(evaluations[0].episode_returns))
    assert returns[0.0] > 2 * returns[1.0] and returns[0.0] > 500, returns
