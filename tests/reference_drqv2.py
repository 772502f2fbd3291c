"""A plain DrQ-v2 update in the reference's layout, the baseline `update_speed.py` measures against.

This follows facebookresearch/drqv2's `drqv2.py` structure on purpose: NCHW tensors, the batch
converted to float before a `grid_sample` random shift, separate Q1/Q2 modules, the actor's
backward also filling critic gradients (discarded later), the optimisers' default settings, and
`.item()` metrics. It is written from the reference's behaviour, not copied. It is a test oracle
(the augmentation-equivalence test) that bench/update_speed.py also measures against, so it lives
with the tests: tests never import bench/. The project's agent is agents/drqv2.py.
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from agents.drqv2_utils import weight_init


class GridSampleShift(nn.Module):
    """drqv2's RandomShiftsAug: replicate pad, then grid_sample at an integer-shifted grid."""

    def __init__(self, pad: int = 4) -> None:
        super().__init__()
        self.pad = pad

    def forward(self, x: Tensor, shift: Tensor) -> Tensor:
        """`shift`: (N, 2) integer shifts in [0, 2*pad], column 0 for x, column 1 for y."""
        n, _, h, w = x.size()
        x = F.pad(x, (self.pad,) * 4, "replicate")
        eps = 1.0 / (h + 2 * self.pad)
        arange = torch.linspace(-1.0 + eps, 1.0 - eps, h + 2 * self.pad, device=x.device, dtype=x.dtype)[:h]
        arange = arange.unsqueeze(0).repeat(h, 1).unsqueeze(2)
        base_grid = torch.cat([arange, arange.transpose(1, 0)], dim=2)
        base_grid = base_grid.unsqueeze(0).repeat(n, 1, 1, 1)
        grid = base_grid + shift.to(device=x.device, dtype=x.dtype).view(n, 1, 1, 2) * (
            2.0 / (h + 2 * self.pad)
        )
        return F.grid_sample(x, grid, padding_mode="zeros", align_corners=False)


class PlainEncoder(nn.Module):
    def __init__(self, obs_shape: tuple[int, ...], pixels: bool, channels: int = 32) -> None:
        super().__init__()
        if pixels:
            self.convnet = nn.Sequential(
                nn.Conv2d(obs_shape[0], channels, 3, stride=2), nn.ReLU(),
                nn.Conv2d(channels, channels, 3, stride=1), nn.ReLU(),
                nn.Conv2d(channels, channels, 3, stride=1), nn.ReLU(),
                nn.Conv2d(channels, channels, 3, stride=1), nn.ReLU())
        else:
            self.convnet = nn.Sequential(nn.Linear(obs_shape[0], channels), nn.ReLU(),
                                         nn.Linear(channels, channels), nn.ReLU())
        self.pixels = pixels
        with torch.no_grad():
            self.repr_dim = self.convnet(torch.zeros(1, *obs_shape)).numel()

    def forward(self, obs: Tensor) -> Tensor:
        if self.pixels:
            obs = obs / 255.0 - 0.5
        h = self.convnet(obs)
        return h.view(h.shape[0], -1)


def _mlp(i: int, hidden: int, o: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(i, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, hidden),
                         nn.ReLU(inplace=True), nn.Linear(hidden, o))


class PlainActor(nn.Module):
    def __init__(self, repr_dim: int, action_dim: int, feature_dim: int, hidden_dim: int) -> None:
        super().__init__()
        self.trunk = nn.Sequential(nn.Linear(repr_dim, feature_dim), nn.LayerNorm(feature_dim), nn.Tanh())
        self.policy = _mlp(feature_dim, hidden_dim, action_dim)

    def forward(self, obs: Tensor) -> Tensor:
        return torch.tanh(self.policy(self.trunk(obs)))


class PlainCritic(nn.Module):
    def __init__(self, repr_dim: int, action_dim: int, feature_dim: int, hidden_dim: int) -> None:
        super().__init__()
        self.trunk = nn.Sequential(nn.Linear(repr_dim, feature_dim), nn.LayerNorm(feature_dim), nn.Tanh())
        self.Q1 = _mlp(feature_dim + action_dim, hidden_dim, 1)
        self.Q2 = _mlp(feature_dim + action_dim, hidden_dim, 1)

    def forward(self, obs: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        h_action = torch.cat([self.trunk(obs), action], dim=-1)
        return self.Q1(h_action), self.Q2(h_action)


def _sample(mu: Tensor, std: float, clip: float, generator: torch.Generator) -> Tensor:
    # CPU draws on CUDA too
    eps = torch.randn(mu.shape, generator=generator, device=generator.device).to(mu.device) * std
    x = mu + eps.clamp(-clip, clip)
    return x - x.detach() + x.clamp(-1 + 1e-6, 1 - 1e-6).detach()


class PlainDrQV2:
    """drqv2's DrQV2Agent.update, structure kept: aug, encode, update_critic, update_actor, soft update."""

    def __init__(self, obs_shape: tuple[int, ...], action_dim: int, pixels: bool, generator: torch.Generator,
                 feature_dim: int = 50, hidden_dim: int = 1024, lr: float = 1e-4) -> None:
        self.encoder = PlainEncoder(obs_shape, pixels)
        self.actor = PlainActor(self.encoder.repr_dim, action_dim, feature_dim, hidden_dim)
        self.critic = PlainCritic(self.encoder.repr_dim, action_dim, feature_dim, hidden_dim)
        for module in (self.encoder, self.actor, self.critic):
            module.apply(lambda m: weight_init(m, generator))
        self.critic_target = copy.deepcopy(self.critic)
        self.encoder_opt = torch.optim.Adam(self.encoder.parameters(), lr=lr)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=lr)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=lr)
        self.aug = GridSampleShift(4) if pixels else None

    def update_critic(self, obs: Tensor, action: Tensor, reward: Tensor, discount: Tensor, next_obs: Tensor,
                      std: float, generator: torch.Generator) -> dict[str, float]:
        with torch.no_grad():
            next_action = _sample(self.actor(next_obs), std, 0.3, generator)
            target_q1, target_q2 = self.critic_target(next_obs, next_action)
            target_q = reward + discount * torch.min(target_q1, target_q2)
        q1, q2 = self.critic(obs, action)
        critic_loss = F.mse_loss(q1, target_q) + F.mse_loss(q2, target_q)
        self.encoder_opt.zero_grad(set_to_none=True)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        self.encoder_opt.step()
        return {"critic_loss": critic_loss.item(), "critic_q1": q1.mean().item()}

    def update_actor(self, obs: Tensor, std: float, generator: torch.Generator) -> dict[str, float]:
        action = _sample(self.actor(obs), std, 0.3, generator)
        q1, q2 = self.critic(obs, action)
        actor_loss = -torch.min(q1, q2).mean()
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()
        return {"actor_loss": actor_loss.item()}

    def update(self, obs: Tensor, action: Tensor, reward: Tensor, discount: Tensor, next_obs: Tensor,
               generator: torch.Generator, std: float = 0.5) -> dict[str, float]:
        if self.aug is not None:
            n = obs.shape[0]
            obs = self.aug(obs.float(), torch.randint(0, 9, (n, 2), generator=generator))
            next_obs = self.aug(next_obs.float(), torch.randint(0, 9, (n, 2), generator=generator))
        obs = self.encoder(obs)
        with torch.no_grad():
            next_obs = self.encoder(next_obs)
        metrics = self.update_critic(obs, action, reward, discount, next_obs, std, generator)
        metrics.update(self.update_actor(obs.detach(), std, generator))
        with torch.no_grad():
            for p, tp in zip(self.critic.parameters(), self.critic_target.parameters(), strict=True):
                tp.data.copy_(0.01 * p.data + 0.99 * tp.data)
        return metrics
