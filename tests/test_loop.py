"""The train/eval loop with the real DrQV2Agent on tiny budgets: records, seeds, resume, nz, stop,
divergence.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import numpy as np
import pytest
import torch

from agents import checkpoint
from agents.config import Budget, ConfigError, EnvConfig, LinearSchedule, RunConfig, SeedStreams
from agents.loop import evaluate_policy, train
from agents.records import (
    CheckpointRecord,
    Diverged,
    EpisodeRecord,
    EvalRecord,
    RunSummary,
    TraceRecord,
)
from tests.tiny import LOOP


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """Tiny networks run fastest on one thread (and the machine's cores are shared); restored after."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def tiny(task: str = "cartpole_balance", obs: str = "states", frames: int = 800, episode_frames: int = 200,
         seed: int = 0, init_seed: int | None = None, data_seed: int | None = None, image_size: int = 84,
         eval_every: int = 400, eval_episodes: int = 2, **agent: Any) -> RunConfig:
    return RunConfig(
        agent=dataclasses.replace(LOOP, **agent),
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
    if isinstance(record, TraceRecord):  # NaN (ssl_loss when off) != NaN: compare the bits
        return ("trace", *(np.float64(v).tobytes() for v in dataclasses.astuple(record)))
    return record


def _tensor_bytes(value: Any) -> Any:
    if isinstance(value, torch.Tensor):
        return value.numpy().tobytes()
    if isinstance(value, dict):
        return tuple((k, _tensor_bytes(v)) for k, v in sorted(value.items(), key=lambda kv: str(kv[0])))
    if isinstance(value, list):
        return tuple(_tensor_bytes(v) for v in value)
    return value


BASELINE = dict(trace_every_updates=25, checkpoint_frames=(0,), resumable_every_frames=600)


@functools.cache
def baseline_run(config: RunConfig) -> tuple[tuple[Any, ...], RunSummary]:
    """Runs shared by several tests (the machine is small): tiny(eval_every=600) with BASELINE's kwargs."""
    records, summary = run(config, **BASELINE)
    return tuple(records), summary


def test_tiny_states_run_reports_the_expected_records() -> None:
    # 800 frames = 400 agent steps = 4 episodes of 200 frames; evals at frames 0 and 600 (800 is no
    # evaluation frame: none at the end); updates at
    # even steps from step 200 (frame 400): 100 updates, traced every 25 -> updates 0, 25, 50, 75;
    # a resumable checkpoint at the episode boundary of frame 600, the final one at 800.
    records, summary = baseline_run(tiny(eval_every=600))
    kinds = [(type(r).__name__, r.frame) for r in records]
    assert kinds == [
        ("CheckpointRecord", 0), ("EvalRecord", 0), ("EpisodeRecord", 200), ("EpisodeRecord", 400),
        ("TraceRecord", 400), ("TraceRecord", 500), ("EpisodeRecord", 600), ("CheckpointRecord", 600),
        ("EvalRecord", 600), ("TraceRecord", 600), ("TraceRecord", 700), ("EpisodeRecord", 800),
        ("CheckpointRecord", 800), ("RunSummary", 800),
    ]
    traces = [r for r in records if isinstance(r, TraceRecord)]
    assert [(t.update, t.step) for t in traces] == [(0, 200), (25, 250), (50, 300), (75, 350)]
    assert all(
        np.isfinite(t.critic_loss) and t.actor_grad_norm > 0 and 0 <= t.mean_abs_action <= 1 for t in traces
    )
    episodes = [r for r in records if isinstance(r, EpisodeRecord)]
    assert [(e.episode, e.step, e.length) for e in episodes] == [
        (0, 100, 200),
        (1, 200, 200),
        (2, 300, 200),
        (3, 400, 200),
    ]
    assert all(len(r.episode_returns) == 2 for r in records if isinstance(r, EvalRecord))
    checkpoints = [r for r in records if isinstance(r, CheckpointRecord)]
    assert [(c.frame, c.resumable, c.payload["step"]) for c in checkpoints] == [
        (0, False, 0),
        (600, True, 300),
        (800, False, 400),
    ]
    assert records[-1] == summary and summary.outcome == "done" and summary.frame == 800
    assert summary.wall_seconds > 0 and summary.frames_per_second > 0


def test_tiny_pixel_run_reports_the_expected_records() -> None:
    # 200 frames at 100-frame episodes: 2 episodes; evals at 0 and at the budget's end; updates at even
    # steps 50..98: 25.
    config = tiny(
        obs="pixels",
        frames=200,
        episode_frames=100,
        image_size=32,
        eval_every=200,
        eval_episodes=1,
        num_seed_frames=100,
        num_expl_steps=50,
        batch_size=8,
    )
    config = dataclasses.replace(config, env=dataclasses.replace(config.env, fast_render=True))
    records, summary = run(config, trace_every_updates=10)
    assert [r.frame for r in records if isinstance(r, EpisodeRecord)] == [100, 200]
    assert [r.frame for r in records if isinstance(r, EvalRecord)] == [0, 200]
    assert [r.update for r in records if isinstance(r, TraceRecord)] == [0, 10, 20]
    assert summary.outcome == "done" and summary.frame == 200
    payload = next(r.payload for r in records if isinstance(r, CheckpointRecord))
    assert payload["obs_shape"] == [9, 32, 32]


def test_same_streams_give_identical_records_and_seed_changes_only_the_rest() -> None:
    a, _ = baseline_run(tiny(eval_every=600))
    b, _ = run(tiny(eval_every=600), **BASELINE)
    assert [comparable(r) for r in a] == [comparable(r) for r in b]
    c, _ = run(tiny(eval_every=600, seed=1, init_seed=0, data_seed=0), **BASELINE)
    # same init_seed and data_seed: initial weights and the seed-frame experience (frames < 400) agree
    assert isinstance(a[0], CheckpointRecord) and a[0].frame == 0
    assert comparable(a[0]) == comparable(c[0])  # the frame-0 checkpoint: same initial weights
    episodes = lambda rs: [r for r in rs if isinstance(r, EpisodeRecord)]  # noqa: E731
    assert episodes(a)[:2] == episodes(c)[:2]
    assert episodes(a)[2:] != episodes(c)[2:]  # after the seed phase everything comes from `seed`
    assert [r for r in a if isinstance(r, EvalRecord)] != [r for r in c if isinstance(r, EvalRecord)]
    d, _ = run(tiny(eval_every=600, frames=400, init_seed=5), **BASELINE)
    assert comparable(a[0]) != comparable(d[0]) and episodes(a)[:2] == episodes(d)[:2]


def test_resume_from_a_checkpoint_continues_bit_for_bit(tmp_path) -> None:
    config = tiny(eval_every=600)
    straight, _ = baseline_run(config)
    (resumable,) = [r for r in straight if isinstance(r, CheckpointRecord) and r.resumable]
    checkpoint.save(tmp_path / "resume.pt", resumable.payload)
    payload = checkpoint.load(tmp_path / "resume.pt")  # weights_only=True
    resumed, summary = run(config, **BASELINE, resume_from=payload)
    after = straight[straight.index(resumable) + 1:]
    assert [comparable(r) for r in resumed] == [comparable(r) for r in after]
    assert [type(r).__name__ for r in resumed][:2] == ["EvalRecord", "TraceRecord"] and summary.frame == 800


def test_resume_refuses_a_checkpoint_of_another_config(tmp_path) -> None:
    records, _ = baseline_run(tiny(eval_every=600))
    payload = next(r.payload for r in records if isinstance(r, CheckpointRecord) and r.resumable)
    with pytest.raises(ValueError, match="different config"):
        train(tiny(eval_every=600, seed=9), lambda r: None, resume_from=payload)


def test_nz_blocks_updates_until_the_first_nonzero_reward() -> None:
    waiting, _ = run(tiny(task="cartpole_swingup_sparse", frames=600, wait_for_nonzero_reward=True),
                     trace_every_updates=1)
    eager, _ = run(tiny(task="cartpole_swingup_sparse", frames=600), trace_every_updates=1)
    assert all(r.reward == 0 for r in waiting if isinstance(r, EpisodeRecord))  # random swinging never scores
    assert not [r for r in waiting if isinstance(r, TraceRecord)]
    assert len([r for r in eager if isinstance(r, TraceRecord)]) == 50  # even steps 200..298
    # a dense task pays from the first step, so nz changes nothing there
    dense_nz, _ = run(tiny(eval_every=600, wait_for_nonzero_reward=True), **BASELINE)
    dense, _ = baseline_run(tiny(eval_every=600))
    assert [comparable(r) for r in dense_nz] == [comparable(r) for r in dense]


def test_pretrained_encoder_is_copied_into_the_new_run() -> None:
    source, _ = baseline_run(tiny(eval_every=600))
    encoder = next(checkpoint.encoder_state(r.payload) for r in source if isinstance(r, CheckpointRecord)
                   and r.frame == 800)
    config = tiny(frames=400, seed=4, encoder_init="pretrained")
    records, _ = run(config, checkpoint_frames=(0,), pretrained_encoder=encoder)
    start = next(checkpoint.encoder_state(r.payload) for r in records if isinstance(r, CheckpointRecord)
                 and r.frame == 0)
    assert start.keys() == encoder.keys() and all(torch.equal(start[k], encoder[k]) for k in encoder)
    with pytest.raises(ConfigError, match="encoder_init"):
        train(tiny(frames=400), lambda r: None, pretrained_encoder=encoder)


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
    first, _ = baseline_run(tiny(eval_every=600))
    saved = {r.frame: r.payload for r in first if isinstance(r, CheckpointRecord)}
    checkpoint.save(tmp_path / "final.pt", saved[800])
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
    config = tiny(
        task="cartpole_balance",
        frames=20_000,
        episode_frames=None,
        eval_every=10_000,
        eval_episodes=3,
        num_seed_frames=2000,
        num_expl_steps=1000,
        batch_size=64,
        hidden_dim=64,
        feature_dim=32,
        encoder_channels=64,
        lr=1e-3,
        stddev_schedule=LinearSchedule(1.0, 0.1, 5000),
    )
    records, _ = run(config, trace_every_updates=1000)
    final = next(r.payload for r in records if isinstance(r, CheckpointRecord))
    returns = {}
    for p in (0.0, 1.0):
        evaluations: list[Any] = []
        evaluate_policy(
            final, dataclasses.replace(config, kind="evaluate", random_action_prob=p), evaluations.append
        )
        returns[p] = float(np.mean(evaluations[0].episode_returns))
    assert returns[0.0] > 1.8 * returns[1.0] and returns[0.0] > 500, returns  # seen: 727 vs 318


def test_seed_streams_are_distinct_and_generator_states_survive_a_checkpoint_file(tmp_path) -> None:
    from agents.seeding import env_seeds, make_generators

    seeds = SeedStreams(seed=3)  # init_seed and data_seed default to 3 too: the generators still differ
    gens = make_generators(seeds, torch.device("cpu"))
    draws = [torch.rand(4, generator=g) for g in (gens.init, gens.data, gens.run)]
    assert not torch.equal(draws[0], draws[1]) and not torch.equal(draws[1], draws[2])
    streams = env_seeds(seeds)
    assert len({streams.train_seed_phase, streams.train, streams.eval}) == 3
    checkpoint.save(tmp_path / "g.pt", {"generators": gens.state()})
    expected = [torch.rand(3, generator=gens.run), gens.sample.integers(0, 10**9, 5)]
    restored = make_generators(SeedStreams(seed=99), torch.device("cpu"))
    restored.load_state(checkpoint.load(tmp_path / "g.pt")["generators"])
    assert torch.equal(torch.rand(3, generator=restored.run), expected[0])
    assert np.array_equal(restored.sample.integers(0, 10**9, 5), expected[1])


def test_ssl_and_lr_warmup_count_the_same_agent_steps() -> None:
    """"The first 10,000 steps" means one thing for both: with ssl_steps = lr_warmup_steps = N, the SSL
    loss is on exactly at the traced updates whose agent step is below N, and there the lr is
    lr * step / N (full from N on). Updates start at step 200 (400 seed frames) and come every 2 steps,
    so counting updates for either would move the switch to step 200 + 2N (and the lr would start near 0)."""
    n = 300
    records, _ = run(tiny(ssl_steps=n, lr_warmup_steps=n, lr=1e-3), trace_every_updates=10)
    traces = [r for r in records if isinstance(r, TraceRecord)]
    assert traces and traces[0].step == 200 and any(t.step >= n for t in traces)
    for t in traces:
        assert np.isfinite(t.ssl_loss) == (t.step < n), t
        assert t.lr == pytest.approx(1e-3 * min(1.0, t.step / n)), t
