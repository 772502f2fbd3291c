"""Replay: n-step returns as drqv2 computes them, stacks rebuilt from single frames, memory, export."""

import dataclasses

import numpy as np
import pytest
import torch

from agents import checkpoint
from agents.config import Budget, EnvConfig, RunConfig, SeedStreams
from agents.loop import train
from agents.records import TraceRecord
from agents.replay import ReplayBuffer
from tests.tiny import LOOP

GAMMA = 0.99


def _fill(
    buffer: ReplayBuffer, length: int, frame_shape: tuple[int, ...], start: int = 0, action_dim: int = 2
) -> None:
    """An episode whose frame t is filled with (start + t) % 256 and reward r_t = (start + t + 1) / 10."""
    buffer.add_first(np.full(frame_shape, start % 256, np.uint8))
    for t in range(length):
        action = np.full(action_dim, (start + t) / 1000.0, np.float32)
        frame = np.full(frame_shape, (start + t + 1) % 256, np.uint8)
        buffer.add(action, (start + t + 1) / 10.0, 1.0, frame, last=t == length - 1)


def _drqv2_sample(episode: dict[str, np.ndarray], idx: int, nstep: int) -> tuple[np.ndarray, ...]:
    """drqv2 replay_buffer.py `_sample`, for a given idx, on the reference's layout (stacked obs per step)."""
    obs = episode["observation"][idx - 1]
    action = episode["action"][idx]
    next_obs = episode["observation"][idx + nstep - 1]
    reward = np.zeros_like(episode["reward"][idx])
    discount = np.ones_like(episode["discount"][idx])
    for i in range(nstep):
        step_reward = episode["reward"][idx + i]
        reward += discount * step_reward
        discount *= episode["discount"][idx + i] * GAMMA
    return obs, action, reward, discount, next_obs


def _reference_episode(length: int, frame_shape: tuple[int, ...], stack: int) -> dict[str, np.ndarray]:
    """The same episode as drqv2 stores it: T+1 time steps, the first with a zero action and reward."""
    frames = [np.full(frame_shape, t % 256, np.uint8) for t in range(length + 1)]
    stacked = [
        np.concatenate([frames[max(t - k, 0)] for k in reversed(range(stack))]) for t in range(length + 1)
    ]
    actions = [np.zeros(2, np.float32)] + [np.full(2, t / 1000.0, np.float32) for t in range(length)]
    rewards = [np.zeros(1, np.float32)] + [np.full(1, (t + 1) / 10.0, np.float32) for t in range(length)]
    return {"observation": np.stack(stacked), "action": np.stack(actions), "reward": np.stack(rewards),
            "discount": np.ones((length + 1, 1), np.float32)}


def test_nstep_transitions_equal_drqv2s_sample_exactly() -> None:
    buffer = ReplayBuffer(capacity=1000, nstep=3, discount=GAMMA, frame_stack=3)
    _fill(buffer, 12, (3, 4, 4))
    reference = _reference_episode(12, (3, 4, 4), 3)
    batch = buffer.sample(400, np.random.default_rng(0), torch.device("cpu"))
    seen = set()
    for b in range(400):
        idx = int(batch.action[b, 0].item() * 1000 + 0.5) + 1  # action t -> drqv2 idx t + 1
        seen.add(idx)
        obs, action, reward, discount, next_obs = _drqv2_sample(reference, idx, 3)
        assert np.array_equal(batch.obs[b].numpy(), obs) and np.array_equal(
            batch.next_obs[b].numpy(), next_obs
        )
        assert np.array_equal(batch.action[b].numpy(), action)
        assert batch.reward[b].numpy().tobytes() == reward.tobytes()  # bit for bit, float32
        assert batch.discount[b].numpy().tobytes() == discount.tobytes()
    assert seen == set(range(1, 12 - 3 + 2))  # drqv2's idx range: 1 .. T - n + 1


def test_adjacent_obs_is_the_next_steps_stack_from_the_same_draws() -> None:
    """ssl_pair adjacent: each sample carries the stacked obs of step t+1 beside obs (t) and the n-step
    next obs (t+n); every other tensor is what the same rng gives without it. Off: no adjacent_obs."""
    plain = ReplayBuffer(capacity=1000, nstep=3, discount=GAMMA, frame_stack=3)
    adjacent = ReplayBuffer(capacity=1000, nstep=3, discount=GAMMA, frame_stack=3, adjacent=True)
    for buffer in (plain, adjacent):
        _fill(buffer, 12, (3, 4, 4))
    reference = _reference_episode(12, (3, 4, 4), 3)
    a = plain.sample(200, np.random.default_rng(4), torch.device("cpu"))
    b = adjacent.sample(200, np.random.default_rng(4), torch.device("cpu"))
    assert a.adjacent_obs is None and b.adjacent_obs is not None
    for name in ("obs", "action", "reward", "discount", "next_obs"):
        assert torch.equal(getattr(a, name), getattr(b, name)), name
    seen = set()
    for i in range(200):
        idx = int(b.action[i, 0].item() * 1000 + 0.5) + 1
        seen.add(idx)
        assert np.array_equal(b.adjacent_obs[i].numpy(), reference["observation"][idx])  # t + 1
        assert np.array_equal(b.obs[i].numpy(), reference["observation"][idx - 1])  # t
        # frame stack: the adjacent stack is obs's shifted by one frame (t-1, t, t+1 against t-2, t-1, t)
        assert np.array_equal(b.adjacent_obs[i, :6].numpy(), b.obs[i, 3:].numpy())
    assert seen == set(range(1, 11))
    assert b.adjacent_obs.dtype == torch.uint8 and b.adjacent_obs.shape == b.obs.shape


def test_nstep_reward_against_a_hand_computed_value() -> None:
    buffer = ReplayBuffer(capacity=100, nstep=3, discount=0.5, frame_stack=1)
    buffer.add_first(np.zeros(1, np.float32))
    for t, r in enumerate([1.0, 2.0, 4.0]):
        buffer.add(np.zeros(1, np.float32), r, 1.0, np.full(1, t + 1, np.float32), last=t == 2)
    batch = buffer.sample(5, np.random.default_rng(1), torch.device("cpu"))
    assert torch.equal(batch.reward, torch.full((5, 1), 1.0 + 0.5 * 2.0 + 0.25 * 4.0))  # = 3
    assert torch.equal(batch.discount, torch.full((5, 1), 0.125))
    assert torch.equal(batch.obs, torch.zeros(5, 1)) and torch.equal(batch.next_obs, torch.full((5, 1), 3.0))


def test_first_stack_repeats_the_reset_frame() -> None:
    buffer = ReplayBuffer(capacity=100, nstep=1, discount=GAMMA, frame_stack=3)
    _fill(buffer, 1, (1, 2, 2), start=7)
    batch = buffer.sample(1, np.random.default_rng(0), torch.device("cpu"))
    assert batch.obs.shape == (1, 3, 2, 2) and torch.all(batch.obs == 7)
    assert batch.next_obs[0, :, 0, 0].tolist() == [7, 7, 8]


def test_only_completed_episodes_are_sampled_and_oldest_are_evicted() -> None:
    buffer = ReplayBuffer(capacity=25, nstep=3, discount=GAMMA, frame_stack=1)
    buffer.add_first(np.zeros(1, np.uint8))
    buffer.add(np.zeros(2, np.float32), 1.0, 1.0, np.zeros(1, np.uint8), last=False)
    assert not buffer.can_sample() and len(buffer) == 0
    with pytest.raises(RuntimeError, match="no completed episode"):
        buffer.sample(1, np.random.default_rng(0), torch.device("cpu"))
    for start in (0, 100, 200):
        _fill(buffer, 10, (1,), start=start)
    assert len(buffer) == 20 and buffer.num_episodes == 2  # the first 10-step episode was dropped (30 > 25)
    batch = buffer.sample(200, np.random.default_rng(0), torch.device("cpu"))
    assert batch.obs.min() >= 100


def test_sampling_draws_only_from_the_passed_generator() -> None:
    buffer = ReplayBuffer(capacity=1000, nstep=3, discount=GAMMA, frame_stack=3)
    for start in (0, 50):
        _fill(buffer, 40, (3, 2, 2), start=start)
    np.random.seed(0)
    a = buffer.sample(32, np.random.default_rng(5), torch.device("cpu"))
    np.random.seed(1)
    b = buffer.sample(32, np.random.default_rng(5), torch.device("cpu"))
    c = buffer.sample(32, np.random.default_rng(6), torch.device("cpu"))
    assert a.adjacent_obs is None and b.adjacent_obs is None  # only ssl_pair adjacent samples it
    assert all(torch.equal(x, y) for x, y in zip(a[:5], b[:5], strict=True))
    assert not torch.equal(a.action, c.action)


def test_export_and_load_round_trip_through_a_checkpoint_file(tmp_path) -> None:
    buffer = ReplayBuffer(capacity=1000, nstep=3, discount=GAMMA, frame_stack=3, adjacent=True)
    for start in (0, 30, 60):
        _fill(buffer, 20, (3, 4, 4), start=start)
    checkpoint.save(tmp_path / "replay.pt", {"replay": buffer.export()})
    restored = ReplayBuffer(capacity=1000, nstep=3, discount=GAMMA, frame_stack=3, adjacent=True)
    restored.load(checkpoint.load(tmp_path / "replay.pt")["replay"])
    assert len(restored) == len(buffer) == 60 and restored.nbytes() == buffer.nbytes()
    a = buffer.sample(64, np.random.default_rng(3), torch.device("cpu"))
    b = restored.sample(64, np.random.default_rng(3), torch.device("cpu"))
    assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))  # adjacent_obs too


def test_a_pixel_time_step_costs_a_third_of_the_references() -> None:
    """drqv2 keeps 9x84x84 uint8 + action + reward + discount per stored time step: 63.5 KB for walker."""
    buffer = ReplayBuffer(capacity=10_000, nstep=3, discount=GAMMA, frame_stack=3)
    _fill(buffer, 500, (3, 84, 84), action_dim=6)
    reference_per_step = 9 * 84 * 84 + 4 * 6 + 4 + 4
    assert reference_per_step == 63_536
    per_time_step = buffer.nbytes() / 501  # 500 transitions, 501 stored frames (as drqv2 stores 501 steps)
    per_transition = buffer.nbytes() / 500
    assert per_time_step <= 21_200  # the issue target (a third of 63.5 KB); the frame alone is 21_168
    assert per_transition < 21_250


def test_the_loop_asks_for_adjacent_obs_only_when_ssl_pair_says_so() -> None:
    """A real tiny training run per pairing (states, 600 frames): with ssl_pair adjacent the loop's replay
    samples adjacent_obs (the agent refuses a batch without it) and the SSL loss is another number."""
    losses = {}
    for pair in ("nstep", "adjacent"):
        config = RunConfig(agent=dataclasses.replace(LOOP, ssl_steps="all", ssl_pair=pair),
                           env=EnvConfig(task="cartpole_balance", obs="states", episode_frames=200),
                           budget=Budget(frames=600, eval_every_frames=600, eval_episodes=1),
                           seeds=SeedStreams(seed=0))
        records: list = []
        assert train(config, records.append, trace_every_updates=5).outcome == "done"
        losses[pair] = [r.ssl_loss for r in records if isinstance(r, TraceRecord)]
        assert losses[pair] and all(np.isfinite(losses[pair]))
    assert losses["adjacent"] != losses["nstep"]
