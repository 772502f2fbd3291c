"""The DrQ-v2 agent (Yarats et al. 2021) with every modification of the paper as one config field.

Behaves as facebookresearch/drqv2's `DrQV2Agent`: augment obs and next obs (random shift), encode
obs with gradient and next obs without, update the critic (and encoder) on the clipped double-Q
target, update the actor on detached features, then soft-update the target critic. The paper's
switches of `AgentConfig` are each read in one function here (grep the field name):

- normalization, output_norm_beta, final_layer_scale, ssl_head_dim: `build_networks`
- critic_target_q: `update_critic`;  actor_q, action_penalty: `update_actor`
- lr_warmup_updates: `_apply_lr`;  grad_clip_norm: `_clip`;  ssl_steps: `ssl_active`
- encoder_init, pretrained_encoder_lr_scale: `load_pretrained_encoder`
- device: `resolve_device`;  precision: `__init__` (resolved, agents/precision.py), used by `_autocast`

The action penalty is lambda * mean over action dimensions (and the batch) of a_pre^2, the
authors' convention (their code averages); the paper writes lambda * ||a_pre||^2.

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
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from agents.augment import RandomShift
from agents.config import AgentConfig, Normalization, ObsMode, QReduce
from agents.nets import (
    Actor,
    Critic,
    Encoder,
    Penultimate,
    SSLHead,
    byol_loss,
    finish_head,
    hwc_columns,
    init_weights,
    parameter_norm,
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


@dataclass
class Networks:
    encoder: Encoder
    actor: Actor
    critic: Critic
    critic_target: Critic
    ssl_head: SSLHead | None  # BYOL parts exist only when ssl_steps is on
    encoder_target: Encoder | None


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
        for trunk in (actor.trunk, critic.trunk):  # the encoder flattens channels-last maps as (H, W, C)
            hwc_columns(trunk[0], encoder.out_shape)  # type: ignore[arg-type]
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


def _reduce(q1: Tensor, q2: Tensor, how: QReduce) -> Tensor:
    return torch.min(q1, q2) if how == QReduce.min else 0.5 * (q1 + q2)


def _grad_norm(params: list[nn.Parameter]) -> Tensor:
    grads = [p.grad for p in params if p.grad is not None]
    if not grads:
        return torch.zeros(())  # no gradient reached this group
    return torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads]))


@contextlib.contextmanager
def _frozen(parameters: list[nn.Parameter]) -> Iterator[None]:
    """Build the graph with these parameters as constants. drqv2 computes the critic's
    gradients of the actor loss and discards them (the critic's next step zeroes them); as
    constants they are not computed, and `Critic.min_q` may take its cheaper backward."""
    params = [p for p in parameters if p.requires_grad]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in params:
            p.requires_grad_(True)


class DrQV2Agent:
    """DrQ-v2 with the paper's switches; the interface of COMMON.md section 1."""

    def __init__(self, config: AgentConfig, obs_shape: tuple[int, ...], action_dim: int, *,
                 obs_mode: ObsMode, init_generator: torch.Generator, device: torch.device) -> None:
        self.config = config
        self.device = torch.device(device)
        self.pixels = ObsMode(obs_mode) == ObsMode.pixels
        self.action_dim = action_dim
        self.precision = training_precision(config.precision, self.device)  # what trains: fp32 or bf16
        self.nets = build_networks(config, tuple(obs_shape), action_dim, self.pixels, init_generator)
        for module in self._modules():
            module.to(self.device)
        if self.pixels:
            for enc in (self.nets.encoder, self.nets.encoder_target):
                if enc is not None:
                    enc.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
        self.aug = RandomShift(pad=4) if self.pixels else None
        self._pixel_buffers: dict[str, Tensor] = {}
        # each network's parameter list, made once: walking the modules cost ~0.3 ms an update
        self.params = {name: list(getattr(self.nets, name).parameters()) for name in self._names()}
        self.opts = {name: self._adam(getattr(self.nets, name)) for name in ("encoder", "actor", "critic")}
        if self.nets.ssl_head is not None:
            self.opts["ssl_head"] = self._adam(self.nets.ssl_head)
        self.num_updates = 0

    def _adam(self, module: nn.Module) -> torch.optim.Adam:
        opt = torch.optim.Adam(module.parameters(), lr=self.config.lr, fused=True)  # one pass, same math
        for group in opt.param_groups:
            group["base_lr"] = self.config.lr  # lr before warm-up; pretrain scales it
        return opt

    def _modules(self) -> Iterator[nn.Module]:
        for name in ("encoder", "actor", "critic", "critic_target", "ssl_head", "encoder_target"):
            module = getattr(self.nets, name)
            if module is not None:
                yield module

    # --- switches read in one place each ---------------------------------------------------

    def _autocast(self) -> contextlib.AbstractContextManager[Any]:
        if self.precision == "bf16":
            return torch.autocast(device_type=self.device.type, dtype=torch.bfloat16)
        return contextlib.nullcontext()

    def _apply_lr(self) -> float:
        """Linear warm-up from 0: update u (0-based) uses base_lr * min(1, (u + 1) / N)."""
        warmup = self.config.lr_warmup_updates
        factor = 1.0 if warmup == 0 else min(1.0, (self.num_updates + 1) / warmup)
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
        for module in self._modules():
            module.train(False)
        with torch.no_grad(), self._autocast():
            obs_t = torch.as_tensor(obs, device=self.device).unsqueeze(0)
            if self.pixels:
                obs_t = obs_t.contiguous(memory_format=torch.channels_last)
            mu = torch.tanh(self.nets.actor(self.nets.encoder(obs_t)).float())
            if not eval_mode:
                std = self.config.stddev_schedule(step)
                mu = truncated_normal_sample(mu, std, None, self._noise(tuple(mu.shape), generator))
        for module in self._modules():
            module.train(True)
        return mu[0].cpu().numpy().astype(np.float32)

    # --- learning --------------------------------------------------------------------------

    def update(self, batch: Any, step: int, generator: torch.Generator, trace: bool) -> dict[str, float]:
        """One DrQ-v2 update; every TraceRecord metric when `trace` (losses always)."""
        obs, action, reward, discount, next_obs = (batch.obs, batch.action, batch.reward, batch.discount,
                                                   batch.next_obs)
        if self.aug is not None:
            obs, next_obs = self.aug(obs, generator), self.aug(next_obs, generator)
        lr = self._apply_lr()
        with self._autocast():
            if self.pixels:
                obs, next_obs = self._float_pixels(obs, "obs"), self._float_pixels(next_obs, "next_obs")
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

    def _float_pixels(self, pixels: Tensor, slot: str) -> Tensor:
        """fp32 on CPU: the augmented uint8 batch as float32 in a buffer kept across updates.

        The encoder would convert it anyway; a fresh 65 MB tensor per call (batch 256) costs
        more in page faults (glibc returns such blocks to the OS on free) than the conversion.
        The previous update's graph, which saved the buffer, is gone by the next update (and
        autograd's version counter would refuse a stale one). Under autocast (bf16) and off CPU:
        unchanged (the encoder converts uint8 to its dtype).
        """
        if pixels.device.type != "cpu" or torch.is_autocast_enabled("cpu"):
            return pixels
        buf = self._pixel_buffers.get(slot)
        if buf is None or buf.shape != pixels.shape:
            buf = torch.empty_like(pixels, dtype=torch.float32, memory_format=torch.channels_last)
            self._pixel_buffers[slot] = buf
        return buf.copy_(pixels)

    def _ssl_loss(self, feature: Tensor, next_obs: Tensor) -> Tensor:
        """BYOL: head(critic.trunk[0](enc(obs))) vs target_critic.trunk[0](enc_target(next_obs))."""
        assert self.nets.ssl_head is not None and self.nets.encoder_target is not None
        with self._autocast():
            online = self.nets.ssl_head(self.nets.critic.trunk[0](feature))
            with torch.no_grad():
                target = self.nets.critic_target.trunk[0](self.nets.encoder_target(next_obs))
        return byol_loss(online.float(), target.float())

    def update_critic(self, feature: Tensor, action: Tensor, reward: Tensor, discount: Tensor,
                      next_feature: Tensor, step: int, generator: torch.Generator, *,
                      ssl: Tensor | None = None, obs: Tensor | None = None) -> dict[str, Tensor]:
        """Critic + encoder step on the TD target; `obs` (augmented) given only when tracing."""
        std = self.config.stddev_schedule(step)
        with torch.no_grad(), self._autocast():
            mu = torch.tanh(self.nets.actor(next_feature).float())
            next_action = truncated_normal_sample(mu, std, self.config.stddev_clip,
                                                  self._noise(tuple(mu.shape), generator))
            tq1, tq2 = self.nets.critic_target(next_feature, next_action)
            target_q = reward + discount * _reduce(tq1.float(), tq2.float(), self.config.critic_target_q)
        with self._autocast():
            q1, q2 = self.nets.critic(feature, action)
        critic_loss = F.mse_loss(q1.float(), target_q) + F.mse_loss(q2.float(), target_q)
        loss = critic_loss if ssl is None else critic_loss + ssl
        for opt in self.opts.values():
            if opt is not self.opts["actor"]:
                opt.zero_grad(set_to_none=True)
        loss.backward()
        trace = obs is not None
        critic_norm, _ = self._clip(self.params["critic"], trace)
        encoder_norm, _ = self._clip(self.params["encoder"], trace)
        if self.nets.ssl_head is not None:
            self._clip(self.params["ssl_head"], False)
        for name, opt in self.opts.items():
            if name != "actor":
                opt.step()
        metrics: dict[str, Tensor] = {"critic_loss": critic_loss.detach()}
        if obs is not None:
            a1, a2 = self._evaluate_critic(obs, action)
            change = 0.5 * ((a1.float() - q1.detach().float()).abs() + (a2.float() - q2.detach().float()).abs())
            metrics.update(
                critic_grad_norm=critic_norm, encoder_grad_norm=encoder_norm, q_change=change.mean(),
                nonzero_q_target_frac=(target_q != 0).float().mean(),
                nonzero_reward_frac=(reward != 0).float().mean(),
                ssl_loss=ssl.detach() if ssl is not None else torch.tensor(math.nan, device=self.device),
            )
        return metrics

    def _evaluate_critic(self, obs: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        """Q of (obs, action) without changing any state (eval mode: no spectral-norm iteration)."""
        self.nets.encoder.train(False)
        self.nets.critic.train(False)
        with torch.no_grad(), self._autocast():
            q1, q2 = self.nets.critic(self.nets.encoder(obs), action)
        self.nets.encoder.train(True)
        self.nets.critic.train(True)
        return q1, q2

    def update_actor(self, feature: Tensor, step: int, generator: torch.Generator,
                     trace: bool) -> dict[str, Tensor]:
        """Actor step on -Q(features, sampled action) (+ the pre-tanh penalty)."""
        std = self.config.stddev_schedule(step)
        with self._autocast():
            pre = self.nets.actor(feature).float()
            mu = torch.tanh(pre)
            action = truncated_normal_sample(mu, std, self.config.stddev_clip,
                                             self._noise(tuple(mu.shape), generator))
            with _frozen(self.params["critic"]):  # the actor's loss gives the critic no gradient
                if self.config.actor_q == QReduce.min:
                    q = self.nets.critic.min_q(feature, action).float()
                else:
                    q1, q2 = self.nets.critic(feature, action)
                    q = _reduce(q1.float(), q2.float(), self.config.actor_q)
        actor_loss = -q.mean()
        if self.config.action_penalty:
            actor_loss = actor_loss + self.config.action_penalty * pre.pow(2).mean()
        params = self.params["actor"]
        self.opts["actor"].zero_grad(set_to_none=True)
        actor_loss.backward(inputs=params)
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

    # --- checkpoints and pretrain ------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """Networks, optimisers and the update count, as copies (later updates do not change it)."""
        nets = {name: getattr(self.nets, name).state_dict() for name in self._names()}
        opts = {name: opt.state_dict() for name, opt in self.opts.items()}
        return copy.deepcopy({"nets": nets, "opts": opts, "num_updates": self.num_updates})

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        for name in self._names():
            getattr(self.nets, name).load_state_dict(state["nets"][name])
        for name, opt in self.opts.items():
            opt.load_state_dict(state["opts"][name])
        self.num_updates = int(state["num_updates"])

    def _names(self) -> list[str]:
        return [n for n in ("encoder", "actor", "critic", "critic_target", "ssl_head", "encoder_target")
                if getattr(self.nets, n) is not None]

    def encoder_state(self) -> dict[str, Tensor]:
        return {k: v.detach().clone() for k, v in self.nets.encoder.state_dict().items()}

    def load_pretrained_encoder(self, encoder_state: Mapping[str, Tensor]) -> None:
        """Pretrain: copy another run's encoder weights exactly; scale the encoder's lr."""
        if self.config.encoder_init != "pretrained":
            raise ValueError("load_pretrained_encoder: agent.encoder_init must be 'pretrained'")
        self.nets.encoder.load_state_dict(dict(encoder_state))
        if self.nets.encoder_target is not None:
            self.nets.encoder_target.load_state_dict(dict(encoder_state))
        for group in self.opts["encoder"].param_groups:
            group["base_lr"] = self.config.lr * self.config.pretrained_encoder_lr_scale
            group["lr"] = group["base_lr"]
