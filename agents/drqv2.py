"""DrQ-v2 (Yarats et al. 2021) with every modification of the paper, in the reference's shape.

As facebookresearch/drqv2's drqv2.py: Encoder, Actor, Critic, then the agent, whose update augments
obs and next obs, encodes obs with gradient and next obs without, steps the critic (and encoder) on
the clipped double-Q target and the actor on detached features, then soft-updates the target critic.
Each switch of `AgentConfig` is read where it acts (grep the field). Only the layout differs: named
layers (`trunk.linear`, `Q1.fc2`); the last map flattened in (H, W, C) order, the trunks' first Linear
storing its columns so (`hwc_columns`); the random shift an exact integer crop (agents/augment.py).
`kernels` (a worker setting, agents/kernels.py): `plain` calls these modules, `cpu` calls them with
the critic constant in the actor's objective and a fused pixel encoder checked against
`Encoder.forward`. TraceRecord's metrics come from `diagnostics`, on traced updates only. Randomness
comes only from the generators passed in (`init_generator`; `generator` of `act` and `update`).
"""

from __future__ import annotations

import contextlib
import copy
import math
from collections import OrderedDict
from collections.abc import Mapping
from typing import Any, Literal

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.nn.utils.parametrizations import spectral_norm

from agents.augment import RandomShift
from agents.config import AgentConfig, Normalization, ObsMode, QReduce
from agents.drqv2_utils import (
    SSL_LOSSES,
    L2Normalize,
    grad_norm,
    hwc_columns,
    truncated_normal_sample,
    weight_init,
)
from agents.kernels import CpuEncoder, choose_kernels, constant
from agents.precision import training_precision
from agents.replay import Batch as BatchLike  # what `update` reads: obs, action, reward, discount, next_obs

Penultimate = Literal["none", "pnorm", "layer_norm", "spectral"]
# what each normalization puts at the penultimate place of the (actor, critic) heads
PENULTIMATE: dict[Normalization, tuple[Penultimate, Penultimate]] = {
    Normalization.none: ("none", "none"), Normalization.output_norm: ("none", "none"),
    Normalization.actor_pnorm: ("pnorm", "none"), Normalization.critic_pnorm: ("none", "pnorm"),
    Normalization.both_pnorm: ("pnorm", "pnorm"), Normalization.layer_norm: ("layer_norm", "layer_norm"),
    Normalization.spectral: ("spectral", "spectral"),
}
NETWORK_NAMES = ("encoder", "actor", "critic", "critic_target", "ssl_head", "encoder_target")


class Encoder(nn.Module):
    """Pixels: four 3x3 convs (strides 2, 1, 1, 1) on obs/255 - 0.5; states: a two-layer MLP.
    `repr_dim` comes from a dummy forward pass, so any image size works."""

    def __init__(self, obs_shape: tuple[int, ...], channels: int, pixels: bool) -> None:
        super().__init__()
        self.pixels = pixels
        if pixels:
            self.net = nn.Sequential(
                nn.Conv2d(obs_shape[0], channels, 3, stride=2), nn.ReLU(inplace=True),
                nn.Conv2d(channels, channels, 3, stride=1), nn.ReLU(inplace=True),
                nn.Conv2d(channels, channels, 3, stride=1), nn.ReLU(inplace=True),
                nn.Conv2d(channels, channels, 3, stride=1), nn.ReLU(inplace=True))
        else:
            self.net = nn.Sequential(nn.Linear(obs_shape[0], channels), nn.ReLU(),
                                     nn.Linear(channels, channels), nn.ReLU())
        with torch.no_grad():
            out = self.net(torch.zeros(1, *obs_shape))
        self.out_shape = tuple(out.shape[1:])  # (C, H, W) of the last feature map, or (channels,)
        self.repr_dim = int(out.numel())

    def forward(self, obs: Tensor) -> Tensor:
        if not self.pixels:
            return self.net(obs)
        h = self.net(obs / 255.0 - 0.5)
        return h.permute(0, 2, 3, 1).reshape(h.shape[0], -1)  # (H, W, C) order: see the module docstring


class Trunk(nn.Sequential):
    """drqv2's trunk: linear -> norm (LayerNorm) -> tanh."""

    linear: nn.Linear

    def __init__(self, repr_dim: int, feature_dim: int) -> None:
        super().__init__(OrderedDict(linear=nn.Linear(repr_dim, feature_dim), norm=nn.LayerNorm(feature_dim),
                                     tanh=nn.Tanh()))


class Head(nn.Sequential):
    """drqv2's MLP (fc1-relu1-fc2-relu2-out) with the paper's penultimate place before `out`: identity,
    L2 normalisation or LayerNorm (spectral norm acts on `last_hidden` instead)."""

    fc1: nn.Linear
    out: nn.Linear

    def __init__(self, in_dim: int, hidden_dim: int, out_dim: int, penultimate: Penultimate,
                 hidden_layers: int = 2) -> None:
        layers: OrderedDict[str, nn.Module] = OrderedDict()
        for i in range(1, hidden_layers + 1):
            layers[f"fc{i}"] = nn.Linear(in_dim if i == 1 else hidden_dim, hidden_dim)
            layers[f"relu{i}"] = nn.ReLU(inplace=True)
        layers["penultimate"] = (L2Normalize() if penultimate == "pnorm" else nn.LayerNorm(hidden_dim)
                                 if penultimate == "layer_norm" else nn.Identity())
        layers["out"] = nn.Linear(hidden_dim, out_dim)
        super().__init__(layers)
        self.hidden_layers = hidden_layers

    @property
    def last_hidden(self) -> nn.Linear:
        layer = getattr(self, f"fc{self.hidden_layers}")
        assert isinstance(layer, nn.Linear)
        return layer


class Actor(nn.Module):
    """Trunk, then the policy MLP giving the pre-tanh mean a_pre (the agent applies tanh).
    `output_norm_beta` (Wang et al. 2020): a_pre / G where G = mean_k |a_pre_k| / beta, when G >= 1."""

    def __init__(self, repr_dim: int, action_dim: int, feature_dim: int, hidden_dim: int,
                 penultimate: Penultimate, output_norm_beta: float | None) -> None:
        super().__init__()
        self.trunk = Trunk(repr_dim, feature_dim)
        self.policy = Head(feature_dim, hidden_dim, action_dim, penultimate)
        self.output_norm_beta = output_norm_beta

    def forward(self, feature: Tensor) -> Tensor:
        pre = self.policy(self.trunk(feature))
        if self.output_norm_beta is not None:
            g = pre.abs().mean(dim=-1, keepdim=True) / self.output_norm_beta
            pre = torch.where(g >= 1.0, pre / g, pre)
        return pre


class Critic(nn.Module):
    """Trunk, then two Q heads on (trunk features, action), as drqv2."""

    def __init__(self, repr_dim: int, action_dim: int, feature_dim: int, hidden_dim: int,
                 penultimate: Penultimate) -> None:
        super().__init__()
        self.trunk = Trunk(repr_dim, feature_dim)
        self.Q1 = Head(feature_dim + action_dim, hidden_dim, 1, penultimate)
        self.Q2 = Head(feature_dim + action_dim, hidden_dim, 1, penultimate)

    def forward(self, feature: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        h = self.trunk(feature)
        h_action = torch.cat([h, action.to(h.dtype)], dim=-1)
        return self.Q1(h_action), self.Q2(h_action)


class SSLHead(nn.Sequential):
    """BYOL online head: fc1 (feature -> hidden) - relu - fc2 (hidden -> feature)."""

    def __init__(self, feature_dim: int, hidden_dim: int) -> None:
        super().__init__(OrderedDict(fc1=nn.Linear(feature_dim, hidden_dim), relu=nn.ReLU(),
                                     fc2=nn.Linear(hidden_dim, feature_dim)))


class DrQV2Agent:
    """DrQ-v2 with the paper's switches: `act`, `update`, state dicts, a pretrained encoder."""

    def __init__(self, config: AgentConfig, obs_shape: tuple[int, ...], action_dim: int, *,
                 obs_mode: ObsMode, init_generator: torch.Generator, device: torch.device,
                 kernels: str = "auto") -> None:
        self.config, self.device, self.action_dim = config, torch.device(device), action_dim
        self.pixels = ObsMode(obs_mode) == ObsMode.pixels
        self.precision = training_precision(config.precision, self.device)  # what trains: fp32 or bf16
        g = init_generator
        actor_pen, critic_pen = PENULTIMATE[config.normalization]
        beta = config.output_norm_beta if config.normalization == Normalization.output_norm else None
        with torch.random.fork_rng(devices=[]):  # constructors draw torch's default init: overwritten below
            self.encoder = Encoder(tuple(obs_shape), config.encoder_channels, self.pixels)
            self.actor = Actor(self.encoder.repr_dim, action_dim, config.feature_dim, config.hidden_dim,
                               actor_pen, beta)
            self.critic = Critic(self.encoder.repr_dim, action_dim, config.feature_dim, config.hidden_dim,
                                 critic_pen)
            self.ssl_head = SSLHead(config.feature_dim, config.ssl_head_dim) if self.ssl_on(0) else None
        for module in (self.encoder, self.actor, self.critic):
            module.apply(lambda m: weight_init(m, g))
        if self.pixels:
            for trunk in (self.actor.trunk, self.critic.trunk):
                hwc_columns(trunk.linear, self.encoder.out_shape)
        heads = ((self.actor.policy, actor_pen), (self.critic.Q1, critic_pen), (self.critic.Q2, critic_pen))
        for head, pen in heads:
            head.out.weight.data.mul_(config.final_layer_scale)
            if pen == "spectral":  # torch draws its vectors from the global RNG: a fork seeded from g
                seed = int(torch.randint(0, 2**62, (1,), generator=g))
                with torch.random.fork_rng(devices=[]):
                    torch.manual_seed(seed)
                    spectral_norm(head.last_hidden)
        if self.ssl_head is not None:
            self.ssl_head.apply(lambda m: weight_init(m, g))
        self.encoder_target = (copy.deepcopy(self.encoder).requires_grad_(False) if self.ssl_head is not None
                               else None)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.names = [name for name in NETWORK_NAMES if getattr(self, name) is not None]
        for name in self.names:
            getattr(self, name).to(self.device)
        self.kernels = choose_kernels(kernels, self.device, self.encoder, tuple(obs_shape))  # plain | cpu
        fused = self.kernels == "cpu" and self.pixels
        self.encode = CpuEncoder(self.encoder) if fused else self.encoder
        self.encode_target = (CpuEncoder(self.encoder_target) if fused and self.encoder_target is not None
                              else self.encoder_target)
        self.aug = RandomShift(pad=4) if self.pixels else None
        self.params = {name: list(getattr(self, name).parameters()) for name in self.names}  # made once
        self.opts = {name: torch.optim.Adam(self.params[name], lr=config.lr, fused=True)  # fused: same math
                     for name in ("encoder", "actor", "critic", "ssl_head") if name in self.names}
        for opt in self.opts.values():
            opt.param_groups[0]["base_lr"] = config.lr  # before warm-up; a pretrained encoder scales it
        self.norm_before_clip: dict[str, Tensor] = {}
        self.num_updates = 0

    def ssl_on(self, step: int) -> bool:
        """The self-supervised loss is on for the first `ssl_steps` agent steps ("all": always)."""
        return self.config.ssl_steps == "all" or step < self.config.ssl_steps

    def autocast(self) -> contextlib.AbstractContextManager[Any]:
        bf16 = self.precision == "bf16"
        return torch.autocast(self.device.type, torch.bfloat16) if bf16 else contextlib.nullcontext()

    def train(self, training: bool = True) -> None:
        for name in self.names:
            getattr(self, name).train(training)

    def noise(self, like: Tensor, generator: torch.Generator) -> Tensor:
        return torch.randn(tuple(like.shape), generator=generator, device=generator.device).to(self.device)

    def act(self, obs: np.ndarray, step: int, eval_mode: bool, generator: torch.Generator) -> np.ndarray:
        """An action in [-1, 1]: tanh mean (eval), uniform (exploration), or mean + std noise."""
        if not eval_mode and step < self.config.num_expl_steps:
            uniform = torch.rand((self.action_dim,), generator=generator, device=generator.device)
            return (uniform * 2.0 - 1.0).cpu().numpy().astype(np.float32)
        self.train(False)
        with torch.no_grad(), self.autocast():
            obs_t = torch.as_tensor(obs, device=self.device).unsqueeze(0)
            mu = torch.tanh(self.actor(self.encode(obs_t)).float())
            if not eval_mode:
                std = self.config.stddev_schedule(step)
                mu = truncated_normal_sample(mu, std, None, self.noise(mu, generator))
        self.train(True)
        return mu[0].cpu().numpy().astype(np.float32)

    def update(self, batch: BatchLike, step: int, generator: torch.Generator,
               trace: bool) -> dict[str, float]:
        """One DrQ-v2 update; every TraceRecord metric when `trace` (the losses always)."""
        obs, action, reward, next_obs = batch.obs, batch.action, batch.reward, batch.next_obs
        if self.aug is not None:
            obs, next_obs = self.aug(obs, generator), self.aug(next_obs, generator)
        warmup = self.config.lr_warmup_steps  # linear from 0 over the first N agent steps
        for opt in self.opts.values():
            for group in opt.param_groups:
                group["lr"] = group["base_lr"] * (1.0 if warmup == 0 else min(1.0, step / warmup))
        with self.autocast():
            feature = self.encode(obs)
            with torch.no_grad():
                next_feature = self.encode(next_obs)
        ssl_on = self.ssl_on(step)
        ssl_target = next_obs  # ssl_pair nstep (the authors' code): the n-step next obs, augmented once
        if ssl_on and self.config.ssl_adjacent:  # the paper's "two adjacent frames": obs at t and t+1
            if batch.adjacent_obs is None:
                raise ValueError("ssl_pair adjacent: the batch has no adjacent_obs (the replay samples it "
                                 "with adjacent=True)")
            adjacent = batch.adjacent_obs
            ssl_target = self.aug(adjacent, generator) if self.aug is not None else adjacent
        seen = self.update_critic(feature, action, reward, batch.discount, next_feature, step, generator,
                                  ssl_target if ssl_on else None)
        seen.update(self.update_actor(feature.detach(), step, generator))
        self.soft_update(ssl_on)
        self.num_updates += 1
        metrics = self.diagnostics(seen, obs, action, reward) if trace else {
            k: seen[k] for k in ("critic_loss", "actor_loss")}
        values = torch.stack([v.float().to(self.device) for v in metrics.values()]).tolist()  # one sync
        out = dict(zip(metrics, values, strict=True))
        if trace:
            out["lr"] = self.opts["actor"].param_groups[0]["lr"]
        return out

    def update_critic(self, feature: Tensor, action: Tensor, reward: Tensor, discount: Tensor,
                      next_feature: Tensor, step: int, generator: torch.Generator,
                      ssl_target: Tensor | None = None) -> dict[str, Tensor]:
        """Critic + encoder step on the TD target; with `ssl_target` (an augmented observation: the
        n-step next or the adjacent one, by ssl_pair) the BYOL loss too, -cos or square by ssl_objective."""
        std = self.config.stddev_schedule(step)
        with torch.no_grad(), self.autocast():
            mu = torch.tanh(self.actor(next_feature).float())
            noise = self.noise(mu, generator)
            next_action = truncated_normal_sample(mu, std, self.config.stddev_clip, noise)
            tq1, tq2 = (q.float() for q in self.critic_target(next_feature, next_action))
            clipped = self.config.critic_target_q == QReduce.min
            target_v = torch.min(tq1, tq2) if clipped else 0.5 * (tq1 + tq2)
            target_q = reward + discount * target_v
        with self.autocast():
            q1, q2 = self.critic(feature, action)
        critic_loss = F.mse_loss(q1.float(), target_q) + F.mse_loss(q2.float(), target_q)
        loss, ssl_loss = critic_loss, torch.tensor(math.nan, device=self.device)
        if ssl_target is not None:  # BYOL: head(critic trunk's linear(enc(obs))) vs the targets' on the pair
            assert self.ssl_head is not None and self.encode_target is not None
            with self.autocast():
                online = self.ssl_head(self.critic.trunk.linear(feature))
                with torch.no_grad():
                    target = self.critic_target.trunk.linear(self.encode_target(ssl_target))
            ssl_loss = SSL_LOSSES[self.config.ssl_objective](online.float(), target.float())
            loss = critic_loss + ssl_loss
        learners = [name for name in self.opts if name != "actor"]  # encoder, critic (, ssl_head)
        for name in learners:
            self.opts[name].zero_grad(set_to_none=True)
        loss.backward()
        for name in learners:
            self._clip(name)  # every group clipped before any steps
        for name in learners:
            self.opts[name].step()
        return {"critic_loss": critic_loss.detach(), "ssl_loss": ssl_loss.detach(), "q1": q1.detach(),
                "q2": q2.detach(), "target_q": target_q}

    def update_actor(self, feature: Tensor, step: int, generator: torch.Generator) -> dict[str, Tensor]:
        """Actor step on -Q(features, sampled action) (+ the penalty: lambda times the mean over batch and
        action dimensions of a_pre^2, the authors' code; the paper writes lambda ||a_pre||^2)."""
        std = self.config.stddev_schedule(step)
        with self.autocast():
            pre = self.actor(feature).float()
            mu = torch.tanh(pre)
            action = truncated_normal_sample(mu, std, self.config.stddev_clip, self.noise(mu, generator))
            with constant(self.critic) if self.kernels == "cpu" else contextlib.nullcontext():
                q1, q2 = (q.float() for q in self.critic(feature, action))
        q = torch.min(q1, q2) if self.config.actor_q == QReduce.min else 0.5 * (q1 + q2)
        actor_loss = -q.mean()
        if self.config.action_penalty:
            actor_loss = actor_loss + self.config.action_penalty * pre.pow(2).mean()
        self.opts["actor"].zero_grad(set_to_none=True)
        actor_loss.backward(inputs=self.params["actor"])
        self._clip("actor")
        self.opts["actor"].step()
        return {"actor_loss": actor_loss.detach(), "q": q.detach(), "mu": mu.detach(), "pre": pre.detach()}

    def _clip(self, name: str) -> None:
        """Clip one network's gradient norm (grad clip); the norm before clipping is kept for the trace."""
        if self.config.grad_clip_norm is not None:
            self.norm_before_clip[name] = torch.nn.utils.clip_grad_norm_(self.params[name],
                                                                         self.config.grad_clip_norm)

    def soft_update(self, ssl_on: bool) -> None:
        """target <- target + tau * (online - target): the critic always, the SSL encoder while SSL is on."""
        pairs = [("critic", "critic_target")]
        if ssl_on and self.encoder_target is not None:
            pairs.append(("encoder", "encoder_target"))
        with torch.no_grad():
            for online, target in pairs:
                torch._foreach_lerp_(self.params[target], [p.detach() for p in self.params[online]],
                                     self.config.critic_target_tau)

    def diagnostics(self, seen: Mapping[str, Tensor], obs: Tensor, action: Tensor,
                    reward: Tensor) -> dict[str, Tensor]:
        """TraceRecord's metrics of the update just made (`seen`: what its steps kept), as tensors.
        Gradient norms before clipping (but actor_grad_norm_clipped); q_change: mean |Q_after - Q_before|
        over batch and heads, Q_after from the stepped encoder and critic in eval mode (no spectral-norm
        iteration: tracing changes nothing); mean_q: the actor loss's Q (reduced by actor_q)."""
        def norm(name: str) -> Tensor:
            before = self.norm_before_clip.get(name)
            return before if before is not None else grad_norm(self.params[name], self.device)

        self.train(False)
        with torch.no_grad(), self.autocast():
            a1, a2 = self.critic(self.encode(obs), action)
        self.train(True)
        q_change = 0.5 * ((a1.float() - seen["q1"].float()).abs() + (a2.float() - seen["q2"].float()).abs())
        return {
            **{k: seen[k] for k in ("critic_loss", "actor_loss", "ssl_loss")},
            "actor_grad_norm": norm("actor"),
            "actor_grad_norm_clipped": grad_norm(self.params["actor"], self.device),
            "critic_grad_norm": norm("critic"), "encoder_grad_norm": norm("encoder"),
            "q_change": q_change.mean(),
            "nonzero_q_target_frac": (seen["target_q"] != 0).float().mean(),
            "nonzero_reward_frac": (reward != 0).float().mean(), "mean_q": seen["q"].mean(),
            "mean_abs_action": seen["mu"].abs().mean(), "pre_tanh_norm": seen["pre"].abs().mean(),
            "actor_weight_norm": torch.linalg.vector_norm(
                torch.stack([torch.linalg.vector_norm(p.detach()) for p in self.params["actor"]])),
        }

    def state_dict(self) -> dict[str, Any]:
        """Networks, optimisers and the update count, as copies (later updates do not change it)."""
        nets = {name: getattr(self, name).state_dict() for name in self.names}
        opts = {name: opt.state_dict() for name, opt in self.opts.items()}
        return copy.deepcopy({"nets": nets, "opts": opts, "num_updates": self.num_updates})

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        for name in self.names:
            getattr(self, name).load_state_dict(state["nets"][name])
        for name, opt in self.opts.items():
            opt.load_state_dict(state["opts"][name])
        self.num_updates = int(state["num_updates"])

    def encoder_state(self) -> dict[str, Tensor]:
        return copy.deepcopy(self.encoder.state_dict())

    def load_pretrained_encoder(self, encoder_state: Mapping[str, Tensor]) -> None:
        """Pretrain: copy another run's encoder weights exactly; scale the encoder's lr."""
        if not self.config.pretrained_encoder:
            raise ValueError("load_pretrained_encoder: agent.encoder_init must be 'pretrained'")
        for encoder in (self.encoder, self.encoder_target):
            if encoder is not None:
                encoder.load_state_dict(dict(encoder_state))
        for group in self.opts["encoder"].param_groups:
            group["base_lr"] = group["lr"] = self.config.lr * self.config.pretrained_encoder_lr_scale
