"""In-process replay: whole episodes, each frame stored once, stacks rebuilt when sampling.

drqv2 stores the stacked observation (9x84x84) at every time step and samples through racing
loader workers. Here an episode keeps its T+1 single frames (3x84x84 uint8) and T actions,
rewards and discounts; a sample rebuilds the stack of frames t-2..t (clamped at the episode's
first frame, as drqv2's frame stack repeats the reset frame). Sampling follows drqv2's
`replay_buffer.py`: only completed episodes, an episode uniformly, then a start index uniformly;
n-step reward = sum_i gamma^i r_{t+i} and discount = prod_i gamma * d_{t+i}, in float32 and in the
reference's order of operations; with `adjacent` (ssl_pair: adjacent) a sample also carries the stack
at t+1, the paper's "adjacent frame" for the SSL loss, from the same draws. Oldest episodes are dropped
when the stored transitions exceed the capacity, as the reference's buffer does.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch


class Batch(NamedTuple):
    """A minibatch on the agent's device: what `ReplayBuffer.sample` gives and `DrQV2Agent.update` takes."""

    obs: torch.Tensor  # uint8 (B, C*stack, H, W) or float32 (B, D)
    action: torch.Tensor  # float32 (B, A)
    reward: torch.Tensor  # float32 (B, 1): sum_{i<n} gamma^i r_{t+i}
    discount: torch.Tensor  # float32 (B, 1): gamma^n (times env discounts)
    next_obs: torch.Tensor
    adjacent_obs: torch.Tensor | None = None  # the next step's obs (t+1), sampled only for ssl_pair: adjacent


class _Episode(NamedTuple):
    frames: np.ndarray  # (T+1, *frame_shape)
    action: np.ndarray  # (T, A) float32
    reward: np.ndarray  # (T,) float32
    discount: np.ndarray  # (T,) float32


class ReplayBuffer:
    """Episodes of single frames; `sample` returns a `Batch` of n-step transitions."""

    def __init__(self, capacity: int, nstep: int, discount: float, frame_stack: int, *,
                 adjacent: bool = False) -> None:
        """`adjacent`: each sample also carries the next step's stacked observation (`adjacent_obs`)."""
        self.capacity, self.nstep, self.gamma, self.frame_stack = capacity, nstep, discount, frame_stack
        self.adjacent = adjacent
        self._episodes: list[_Episode] = []
        self._size = 0  # transitions in completed episodes
        self._current: dict[str, list[np.ndarray]] = _empty_current()

    # --- writing, one time step at a time (as the loop sees them) ---
    def add_first(self, frame: np.ndarray) -> None:
        self._current = _empty_current()
        self._current["frames"].append(frame)

    def add(self, action: np.ndarray, reward: float, discount: float, frame: np.ndarray, last: bool) -> None:
        cur = self._current
        cur["action"].append(np.asarray(action, dtype=np.float32))
        cur["reward"].append(np.array(reward, np.float32))
        cur["discount"].append(np.array(discount, np.float32))
        cur["frames"].append(frame)
        if last:
            self._store(_Episode(np.stack(cur["frames"]), np.stack(cur["action"]),
                                 np.array(cur["reward"], np.float32), np.array(cur["discount"], np.float32)))
            self._current = _empty_current()

    def _store(self, episode: _Episode) -> None:
        length = len(episode.reward)
        while self._episodes and self._size + length > self.capacity:
            self._size -= len(self._episodes.pop(0).reward)
        self._episodes.append(episode)
        self._size += length

    def __len__(self) -> int:
        return self._size

    @property
    def num_episodes(self) -> int:
        return len(self._episodes)

    def can_sample(self) -> bool:
        return any(len(e.reward) >= self.nstep for e in self._episodes)

    # --- sampling ---
    def sample(self, batch_size: int, rng: np.random.Generator, device: torch.device) -> Batch:
        """drqv2's `_sample`, vectorised: episode uniform, then idx in [1, T - n + 1]."""
        if not self.can_sample():
            raise RuntimeError("replay: no completed episode to sample from yet")
        episodes = [e for e in self._episodes if len(e.reward) >= self.nstep]
        which = rng.integers(0, len(episodes), size=batch_size)
        obs, next_obs, adjacent, action, rewards, discounts = [], [], [], [], [], []
        for e_index in which:
            ep = episodes[e_index]
            idx = int(rng.integers(0, len(ep.reward) - self.nstep + 1)) + 1  # +1: the reset time step
            obs.append(self._stack(ep.frames, idx - 1))
            next_obs.append(self._stack(ep.frames, idx + self.nstep - 1))
            if self.adjacent:  # no draw: the same indices as without it
                adjacent.append(self._stack(ep.frames, idx))
            action.append(ep.action[idx - 1])
            rewards.append(ep.reward[idx - 1:idx - 1 + self.nstep])
            discounts.append(ep.discount[idx - 1:idx - 1 + self.nstep])
        reward, discount = self._nstep(np.stack(rewards), np.stack(discounts))

        def put(x: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(x)).to(device)

        return Batch(put(np.stack(obs)), put(np.stack(action)), put(reward), put(discount),
                     put(np.stack(next_obs)), put(np.stack(adjacent)) if self.adjacent else None)

    def _nstep(self, rewards: np.ndarray, discounts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """drqv2's loop over i < n, on (B, n) float32 arrays: the same elementwise float32 operations."""
        reward = np.zeros((len(rewards), 1), np.float32)
        discount = np.ones((len(rewards), 1), np.float32)
        for i in range(self.nstep):
            reward += discount * rewards[:, i:i + 1]
            discount *= discounts[:, i:i + 1] * self.gamma
        return reward, discount

    def _stack(self, frames: np.ndarray, t: int) -> np.ndarray:
        if self.frame_stack == 1:
            return frames[t]
        index = np.maximum(np.arange(t - self.frame_stack + 1, t + 1), 0)
        return frames[index].reshape(-1, *frames.shape[2:])

    # --- size and export (resumable checkpoints) ---
    def nbytes(self) -> int:
        return sum(sum(a.nbytes for a in e) for e in self._episodes)

    def export(self) -> dict[str, Any]:
        """Completed episodes as tensors (torch.load(weights_only=True) safe).

        The loop exports at episode ends.
        """
        if len(self._current["frames"]) > 1:
            raise RuntimeError("replay: export only at an episode boundary")
        eps = self._episodes
        cat = (
            (lambda name: torch.from_numpy(np.concatenate([getattr(e, name) for e in eps]))) if eps else None
        )
        return {
            "lengths": torch.tensor([len(e.reward) for e in eps], dtype=torch.int64),
            **({name: cat(name) for name in _Episode._fields} if cat else {}),
        }

    def load(self, data: dict[str, Any]) -> None:
        self._episodes, self._size = [], 0
        self._current = _empty_current()
        lengths = [int(n) for n in data["lengths"]]
        f = a = 0
        for n in lengths:
            self._store(
                _Episode(
                    data["frames"][f : f + n + 1].numpy().copy(),
                    data["action"][a : a + n].numpy().copy(),
                    data["reward"][a : a + n].numpy().copy(),
                    data["discount"][a : a + n].numpy().copy(),
                )
            )
            f, a = f + n + 1, a + n


def _empty_current() -> dict[str, list[np.ndarray]]:
    return {"frames": [], "action": [], "reward": [], "discount": []}
