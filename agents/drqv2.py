"""The DrQ-v2 agent (Yarats et al. 2021) with every modification of the paper as one config field.

Behaves as facebookresearch/drqv2's `DrQV2Agent`: augment obs and next obs (random shift), encode
obs with gradient and next obs without, update the critic (and encoder) on the clipped double-Q
target, update the actor on detached features, then soft-update the target critic. The paper's
switches of `AgentConfig` are each read in one function here (grep the field name):

- normalization, output_norm_beta, final_layer_scale, ssl_head_dim: `build_networks`
- critic_target_q: `update_critic`;  actor_q, action_penalty: `update_actor`
- lr_warmup_steps: `_apply_lr`;  grad_clip_norm: `_clip`;  ssl_steps: `ssl_active`
- encoder_init, pretrained_encoder_lr_scale: `load_pretrained_encoder`
- device: `resolve_device`;  precision: `__init__` (resolved, agents/precision.py), used by `_autocast`

The action penalty is lambda * mean over action dimensions (and the batch) of a_pre^2, the
authors' convention (their code averages); the paper writes lambda * ||a_pre||^2.

`fast=True` runs the same networks through agents/fast.py's CPU kernels (what the training loop
uses); without it every device runs the plain modules of agents/nets.py.

Trace metrics (update(trace=True)) follow agents.records.TraceRecord. q_change is the mean over the
batch and both heads of |Q_after - Q_before| on the same augmented obs and replayed action, Q_after
from the encoder and critic after their step; mean_q is the mean of the actor loss's Q (reduced
by actor_q) at the actor's sampled actions; gradient norms are before clipping, except
actor_grad_norm_clipped.

Randomness comes only from the generators passed in: `init_generator` at construction, the
`generator` argument of `act` and `update` for noise and augmentation.
"""

from __future__ import annotations

import contextlib
import copy
import math
from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from agents.augment import RandomShift
from agents.config import AgentConfig, Normalization, ObsMode
from agents.fast import accelerate
from agents.nets import (
    Actor,
    Critic,
    Encoder,
    Networks,
    Penultimate,
    SSLHead,
    byol_loss,
    finish_head,
    hwc_columns,
    init_weights,
    parameter_norm,
    reduce_q,
    truncated_normal_sample,
)
from agents.precision import training_precision


class BatchLike(NamedTuple):
    """The fields of `agents.replay.Batch` the agent reads (any NamedTuple with them works)."""

    obs: Tensor
    action: Tensor
    reward: Tensor
    discount: Tensor
    next_obs: Tensor


def resolve_device(config: AgentConfig) -> torch.device:
    """`device: auto` means CUDA when present."""
    if config.device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(config.device)


def _penultimate_choice(normalization: Normalization) -> tuple[Penultimate, Penultimate]:
    """(actor, critic) penultimate modification for a normalization value."""
    choices: dict[Normalization, tuple[Penultimate, Penultimate]] = {
        Normalization.none: ("none", "none"),
        Normalization.output_norm: ("none", "none"),
        Normalization.actor_pnorm: ("pnorm", "none"),
        Normalization.critic_pnorm: ("none", "pnorm"),
        Normalization.both_pnorm: ("pnorm", "pnorm"),
        Normalization.layer_norm: ("layer_norm", "layer_norm"),
        Normalization.spectral: ("spectral", "spectral"),
    }
    return choices[normalization]


def build_networks(config: AgentConfig, obs_shape: tuple[int, ...], action_dim: int, pixels: bool,
                   generator: torch.Generator) -> Networks:
    """Every network, initialised from `generator` in a fixed order (encoder, actor, critic, SSL).

    Module constructors draw torch's default init from the global RNG before we overwrite it;
    they run on a forked global RNG so that building an agent leaves the global state untouched.
    """
    actor_pen, critic_pen = _penultimate_choice(config.normalization)
    beta = config.output_norm_beta if config.normalization == Normalization.output_norm else None
    with torch.random.fork_rng(devices=[]):
        encoder = Encoder(obs_shape, config.encoder_channels, pixels)
        actor = Actor(encoder.repr_dim, action_dim, config.feature_dim, config.hidden_dim, actor_pen, beta)
        critic = Critic(encoder.repr_dim, action_dim, config.feature_dim, config.hidden_dim, critic_pen)
        ssl_head = SSLHead(config.feature_dim, config.ssl_head_dim) if ssl_active(config, step=0) else None
    for module in (encoder, actor, critic):
        init_weights(module, generator)
    if pixels:
        for trunk in (actor.trunk, critic.trunk):  # the encoder flattens (H, W, C): see agents/nets.py
            hwc_columns(trunk.linear, encoder.out_shape)
    finish_head(actor.policy, actor_pen, config.final_layer_scale, generator)
    for head in (critic.Q1, critic.Q2):
        finish_head(head, critic_pen, config.final_layer_scale, generator)
    encoder_target = None
    if ssl_head is not None:
        init_weights(ssl_head, generator)
        encoder_target = copy.deepcopy(encoder).requires_grad_(False)
    critic_target = copy.deepcopy(critic).requires_grad_(False)
    return Networks(encoder, actor, critic, critic_target, ssl_head, encoder_target)


def ssl_active(config: AgentConfig, step: int) -> bool:
    """The self-supervised loss is on for the first `ssl_steps` agent steps ("all": always)."""
    return config.ssl_steps == "all" or step < config.ssl_steps


def _grad_norm(params: list[nn.Parameter]) -> Tensor:
    grads = [p.grad for p in params if p.grad is not None]
    if not grads:
        return torch.zeros(())  # no gradient reached this group
    return torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads]))


class DrQV2Agent:
    """DrQ-v2 with the paper's switches; the interface of COMMON.md section 1."""

    def __init__(self, config: AgentConfig, obs_shape: tuple[int, ...], action_dim: int, *,
                 obs_mode: ObsMode, init_generator: torch.Generator, device: torch.device,
                 fast: bool = False) -> None:
        self.config = config
        self.device = torch.device(device)
        self.pixels = ObsMode(obs_mode) == ObsMode.pixels
        self.action_dim = action_dim
        self.precision = training_precision(config.precision, self.device)  # what trains: fp32 or bf16
        self.nets = build_networks(config, tuple(obs_shape), action_dim, self.pixels, init_generator)
        for module in self.nets.modules():
            module.to(self.device)
        if fast:
            accelerate(self.nets, self.device)
        self.aug = RandomShift(pad=4) if self.pixels else None
        # each network's parameter list, made once (cheaper than walking the modules every update)
        self.params = {name: list(getattr(self.nets, name).parameters()) for name in self.nets.names()}
        self.opts = {name: self._adam(getattr(self.nets, name)) for name in ("encoder", "actor", "critic")}
        if self.nets.ssl_head is not None:
            self.opts["ssl_head"] = self._adam(self.nets.ssl_head)
        self.num_updates = 0

    def _adam(self, module: nn.Module) -> torch.optim.Adam:
        opt = torch.optim.Adam(module.parameters(), lr=self.config.lr, fused=True)  # one pass, same math
        for group in opt.param_groups:
            group["base_lr"] = self.config.lr  # lr before warm-up; pretrain scales it
        return opt

    # --- switches read in one place each ---------------------------------------------------

    def _autocast(self) -> contextlib.AbstractContextManager[Any]:
        if self.precision == "bf16":
            return torch.autocast(device_type=self.device.type, dtype=torch.bfloat16)
        return contextlib.nullcontext()

    def _apply_lr(self, step: int) -> float:
        """Linear warm-up from 0 over the first N agent steps (the unit of ssl_steps and of drqv2's
        schedules): the update at agent step s uses base_lr * min(1, s / N)."""
        warmup = self.config.lr_warmup_steps
        factor = 1.0 if warmup == 0 else min(1.0, step / warmup)
        for opt in self.opts.values():
            for group in opt.param_groups:
                group["lr"] = group["base_lr"] * factor
        return self.opts["actor"].param_groups[0]["lr"]

    def _clip(self, params: list[nn.Parameter], trace: bool) -> tuple[Tensor, Tensor]:
        """Clip one parameter group's gradient norm; (norm before, norm after) when traced."""
        max_norm = self.config.grad_clip_norm
        nan = torch.tensor(math.nan, device=self.device)
        if max_norm is None:
            norm = _grad_norm(params) if trace else nan
            return norm, norm
        before = torch.nn.utils.clip_grad_norm_(params, max_norm)
        return before, (_grad_norm(params) if trace else nan)

    # --- acting ----------------------------------------------------------------------------

    def _noise(self, shape: tuple[int, ...], generator: torch.Generator) -> Tensor:
        return torch.randn(shape, generator=generator, device=generator.device).to(self.device)

    def act(self, obs: np.ndarray, step: int, eval_mode: bool, generator: torch.Generator) -> np.ndarray:
        """An action in [-1, 1]: tanh mean (eval), uniform (exploration), or mean + std noise."""
        if not eval_mode and step < self.config.num_expl_steps:
            uniform = torch.rand((self.action_dim,), generator=generator, device=generator.device)
            return (uniform * 2.0 - 1.0).cpu().numpy().astype(np.float32)
        self._train_mode(False)
        with torch.no_grad(), self._autocast():
            obs_t = torch.as_tensor(obs, device=self.device).unsqueeze(0)
            mu = torch.tanh(self.nets.actor(self.nets.encoder(obs_t)).float())
            if not eval_mode:
                std = self.config.stddev_schedule(step)
                mu = truncated_normal_sample(mu, std, None, self._noise(tuple(mu.shape), generator))
        self._train_mode(True)
        return mu[0].cpu().numpy().astype(np.float32)

    def _train_mode(self, on: bool) -> None:
        for module in self.nets.modules():
            module.train(on)

    # --- learning --------------------------------------------------------------------------

    def update(self, batch: Any, step: int, generator: torch.Generator, trace: bool) -> dict[str, float]:
        """One DrQ-v2 update; every TraceRecord metric when `trace` (losses always)."""
        obs, action, reward, discount, next_obs = (batch.obs, batch.action, batch.reward, batch.discount,
                                                   batch.next_obs)
        if self.aug is not None:
            obs, next_obs = self.aug(obs, generator), self.aug(next_obs, generator)
        lr = self._apply_lr(step)
        with self._autocast():
            feature = self.nets.encoder(obs)
            with torch.no_grad():
                next_feature = self.nets.encoder(next_obs)
        ssl = self._ssl_loss(feature, next_obs) if ssl_active(self.config, step) else None
        metrics = self.update_critic(feature, action, reward, discount, next_feature, step, generator,
                                     ssl=ssl, obs=obs if trace else None)
        metrics.update(self.update_actor(feature.detach(), step, generator, trace))
        self._soft_updates(ssl is not None)
        self.num_updates += 1
        if not trace:
            metrics = {k: metrics[k] for k in ("critic_loss", "actor_loss")}
        keys = list(metrics)
        values = torch.stack([metrics[k].float().to(self.device) for k in keys]).tolist()  # one sync
        out = dict(zip(keys, values, strict=True))
        if trace:
            out["lr"] = lr
        return out

    def _ssl_loss(self, feature: Tensor, next_obs: Tensor) -> Tensor:
        """BYOL: head(critic trunk's linear(enc(obs))) vs the target critic's (enc_target(next_obs))."""
        assert self.nets.ssl_head is not None and self.nets.encoder_target is not None
        with self._autocast():
            online = self.nets.ssl_head(self.nets.critic.trunk.linear(feature))
            with torch.no_grad():
                target = self.nets.critic_target.trunk.linear(self.nets.encoder_target(next_obs))
        return byol_loss(online.float(), target.float())

    def update_critic(self, feature: Tensor, action: Tensor, reward: Tensor, discount: Tensor,
                      next_feature: Tensor, step: int, generator: torch.Generator, *,
                      ssl: Tensor | None = None, obs: Tensor | None = None) -> dict[str, Tensor]:
        """Critic + encoder (+ SSL head) step on the TD target; `obs` (augmented) given only when tracing."""
        std = self.config.stddev_schedule(step)
        with torch.no_grad(), self._autocast():
            mu = torch.tanh(self.nets.actor(next_feature).float())
            next_action = truncated_normal_sample(mu, std, self.config.stddev_clip,
                                                  self._noise(tuple(mu.shape), generator))
            tq1, tq2 = self.nets.critic_target(next_feature, next_action)
            target_q = reward + discount * reduce_q(tq1.float(), tq2.float(), self.config.critic_target_q)
        with self._autocast():
            q1, q2 = self.nets.critic(feature, action)
        critic_loss = F.mse_loss(q1.float(), target_q) + F.mse_loss(q2.float(), target_q)
        loss = critic_loss if ssl is None else critic_loss + ssl
        learners = [name for name in self.opts if name != "actor"]  # encoder, critic (, ssl_head)
        for name in learners:
            self.opts[name].zero_grad(set_to_none=True)
        loss.backward()
        norms = {name: self._clip(self.params[name], trace=obs is not None)[0] for name in learners}
        for name in learners:
            self.opts[name].step()
        metrics: dict[str, Tensor] = {"critic_loss": critic_loss.detach()}
        if obs is not None:
            metrics.update(
                critic_grad_norm=norms["critic"], encoder_grad_norm=norms["encoder"],
                q_change=self._q_change(obs, action, q1.detach(), q2.detach()),
                nonzero_q_target_frac=(target_q != 0).float().mean(),
                nonzero_reward_frac=(reward != 0).float().mean(),
                ssl_loss=ssl.detach() if ssl is not None else torch.tensor(math.nan, device=self.device),
            )
        return metrics

    def _q_change(self, obs: Tensor, action: Tensor, q1: Tensor, q2: Tensor) -> Tensor:
        """Mean |Q_after - Q_before| over both heads, Q_after in eval mode (no spectral-norm
        iteration), so that tracing changes nothing."""
        self._train_mode(False)
        with torch.no_grad(), self._autocast():
            a1, a2 = self.nets.critic(self.nets.encoder(obs), action)
        self._train_mode(True)
        return (0.5 * ((a1.float() - q1.float()).abs() + (a2.float() - q2.float()).abs())).mean()

    def update_actor(self, feature: Tensor, step: int, generator: torch.Generator,
                     trace: bool) -> dict[str, Tensor]:
        """Actor step on -Q(features, sampled action) (+ the pre-tanh penalty)."""
        std = self.config.stddev_schedule(step)
        with self._autocast():
            pre = self.nets.actor(feature).float()
            mu = torch.tanh(pre)
            action = truncated_normal_sample(mu, std, self.config.stddev_clip,
                                             self._noise(tuple(mu.shape), generator))
            q = self.nets.critic.value_for_actor(feature, action, self.config.actor_q)
        actor_loss = -q.mean()
        if self.config.action_penalty:
            actor_loss = actor_loss + self.config.action_penalty * pre.pow(2).mean()
        params = self.params["actor"]
        self.opts["actor"].zero_grad(set_to_none=True)
        actor_loss.backward(inputs=params)  # the actor's loss trains the actor only
        before, after = self._clip(params, trace)
        self.opts["actor"].step()
        metrics: dict[str, Tensor] = {"actor_loss": actor_loss.detach()}
        if trace:
            metrics.update(
                actor_grad_norm=before, actor_grad_norm_clipped=after, mean_q=q.detach().mean(),
                mean_abs_action=mu.detach().abs().mean(), pre_tanh_norm=pre.detach().abs().mean(),
                actor_weight_norm=parameter_norm(self.nets.actor),
            )
        return metrics

    def _soft_updates(self, ssl_on: bool) -> None:
        """target <- tau * online + (1 - tau) * target (critic always; SSL encoder while SSL is on)."""
        tau = self.config.critic_target_tau
        pairs = [("critic", "critic_target")]
        if ssl_on and self.nets.encoder_target is not None:
            pairs.append(("encoder", "encoder_target"))
        with torch.no_grad():
            for online, target in pairs:
                # target + tau * (online - target): one pass over the weights, not a scale and an add
                torch._foreach_lerp_(self.params[target], [p.detach() for p in self.params[online]], tau)

    # --- checkpoints and pretrain (the payload around these: agents/checkpoint.py) -----------

    def state_dict(self) -> dict[str, Any]:
        """Networks, optimisers and the update count, as copies (later updates do not change it)."""
        nets = {name: getattr(self.nets, name).state_dict() for name in self.nets.names()}
        opts = {name: opt.state_dict() for name, opt in self.opts.items()}
        return copy.deepcopy({"nets": nets, "opts": opts, "num_updates": self.num_updates})

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        for name in self.nets.names():
            getattr(self.nets, name).load_state_dict(state["nets"][name])
        for name, opt in self.opts.items():
            opt.load_state_dict(state["opts"][name])
        self.num_updates = int(state["num_updates"])

    def encoder_state(self) -> dict[str, Tensor]:
        return {k: v.detach().clone() for k, v in self.nets.encoder.state_dict().items()}

    def load_pretrained_encoder(self, encoder_state: Mapping[str, Tensor]) -> None:
        """Pretrain: copy another run's encoder weights exactly; scale the encoder's lr."""
        if not self.config.pretrained_encoder:
            raise ValueError("load_pretrained_encoder: agent.encoder_init must be 'pretrained'")
        self.nets.encoder.load_state_dict(dict(encoder_state))
        if self.nets.encoder_target is not None:
            self.nets.encoder_target.load_state_dict(dict(encoder_state))
        for group in self.opts["encoder"].param_groups:
            group["base_lr"] = self.config.lr * self.config.pretrained_encoder_lr_scale
            group["lr"] = group["base_lr"]
