"""DrQ-v2's networks (Encoder, Actor, Critic) and their initialisation, with the paper's switches.

The layout is facebookresearch/drqv2's `drqv2.py`: an encoder of four 3x3 convolutions (or a small
MLP in `states` mode), and actor and critic that each start with a trunk Linear -> LayerNorm ->
Tanh. The only additions are where the paper changes the networks: something at the penultimate
place of each MLP head (after the last hidden ReLU, before the final Linear), output normalisation
of the actor, and scaled-down final layers. Which of these a network gets is decided once, in
`agents.drqv2.build_networks`; the modules here only take plain arguments.

Layers have names (`trunk.linear`, `Q1.fc2`, `policy.out`), so code outside this module never
counts positions. One layout difference from drqv2: the encoder flattens its last feature map in
(H, W, C) order, not (C, H, W), and the trunks' first Linear stores its columns in that order
(`hwc_columns`, applied once at initialisation to drqv2's weights). The function and the initial
weights are drqv2's; it is one layout for every path (a channels-last map flattens for free, see
agents/fast.py), so a checkpoint is the same whichever path trained it.

All initialisation draws from an explicit `torch.Generator`, never from the global RNG.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.nn.utils.parametrizations import spectral_norm

from agents.config import QReduce

Penultimate = Literal["none", "pnorm", "layer_norm", "spectral"]
NETWORK_NAMES = ("encoder", "actor", "critic", "critic_target", "ssl_head", "encoder_target")


def weight_init(module: nn.Module, generator: torch.Generator) -> None:
    """drqv2's `utils.weight_init`: orthogonal weights (conv gain sqrt 2), zero biases."""
    if isinstance(module, nn.Linear):
        nn.init.orthogonal_(module.weight.data, generator=generator)
        if module.bias is not None:
            module.bias.data.fill_(0.0)
    elif isinstance(module, nn.Conv2d):
        nn.init.orthogonal_(module.weight.data, nn.init.calculate_gain("relu"), generator=generator)
        if module.bias is not None:
            module.bias.data.fill_(0.0)


def init_weights(root: nn.Module, generator: torch.Generator) -> None:
    """Initialise every Linear/Conv2d of `root` in `Module.apply` order (children first)."""
    root.apply(lambda module: weight_init(module, generator))


class L2Normalize(nn.Module):
    """Penultimate normalisation: features divided by their L2 norm (no mean subtraction, no gain)."""

    def forward(self, x: Tensor) -> Tensor:
        return x / x.norm(dim=-1, keepdim=True).clamp_min(1e-12)


class Encoder(nn.Module):
    """Pixels: four 3x3 convs (32 ch, strides 2,1,1,1) on obs/255 - 0.5; states: a two-layer MLP.

    `repr_dim` comes from a dummy forward pass, so any image size works (drqv2 hard-codes 32x35x35).
    """

    def __init__(self, obs_shape: tuple[int, ...], channels: int, pixels: bool) -> None:
        super().__init__()
        self.pixels = pixels
        if pixels:
            if len(obs_shape) != 3:
                raise ValueError(f"pixel obs_shape must be (C, H, W), found {obs_shape}")
            self.net = nn.Sequential(
                nn.Conv2d(obs_shape[0], channels, 3, stride=2), nn.ReLU(inplace=True),
                nn.Conv2d(channels, channels, 3, stride=1), nn.ReLU(inplace=True),
                nn.Conv2d(channels, channels, 3, stride=1), nn.ReLU(inplace=True),
                nn.Conv2d(channels, channels, 3, stride=1), nn.ReLU(inplace=True),
            )
        else:
            if len(obs_shape) != 1:
                raise ValueError(f"state obs_shape must be (D,), found {obs_shape}")
            self.net = nn.Sequential(
                nn.Linear(obs_shape[0], channels), nn.ReLU(), nn.Linear(channels, channels), nn.ReLU()
            )
        with torch.no_grad():
            out = self.net(torch.zeros(1, *obs_shape))
        self.out_shape = tuple(out.shape[1:])  # (C, H, W) of the last feature map, or (channels,)
        self.repr_dim = int(out.numel())

    def forward(self, obs: Tensor) -> Tensor:
        if not self.pixels:
            return self.net(obs)
        h = self.net(obs / 255.0 - 0.5)
        return h.permute(0, 2, 3, 1).reshape(h.shape[0], -1)  # (H, W, C) order: see the module docstring


def hwc_columns(linear: nn.Linear, chw: tuple[int, ...]) -> None:
    """Reorder a Linear's input columns from (C, H, W) to (H, W, C) flattening, in place."""
    c, h, w = chw
    out = linear.weight.shape[0]
    linear.weight.data = (
        linear.weight.data.view(out, c, h, w).permute(0, 2, 3, 1).reshape(out, -1).contiguous()
    )


def chw_columns(weight: Tensor, chw: tuple[int, ...]) -> Tensor:
    """The inverse of `hwc_columns`: a trunk weight in drqv2's (C, H, W) column order."""
    c, h, w = chw
    return weight.view(weight.shape[0], h, w, c).permute(0, 3, 1, 2).reshape(weight.shape[0], -1)


class Trunk(nn.Sequential):
    """drqv2's trunk: linear -> norm (LayerNorm) -> tanh."""

    linear: nn.Linear
    norm: nn.LayerNorm

    def __init__(self, repr_dim: int, feature_dim: int) -> None:
        super().__init__(OrderedDict(linear=nn.Linear(repr_dim, feature_dim), norm=nn.LayerNorm(feature_dim),
                                     tanh=nn.Tanh()))


class Head(nn.Sequential):
    """fc1-relu1-fc2-relu2-penultimate-out: drqv2's policy MLP and Q head, with the paper's
    penultimate place (identity, L2 normalisation or LayerNorm) before the final Linear `out`.
    `hidden_layers` Linear-ReLU pairs (drqv2: 2); `last_hidden` is the Linear spectral norm acts on."""

    fc1: nn.Linear
    fc2: nn.Linear
    penultimate: nn.Module
    out: nn.Linear

    def __init__(self, in_dim: int, hidden_dim: int, out_dim: int, penultimate: Penultimate,
                 hidden_layers: int = 2) -> None:
        layers: OrderedDict[str, nn.Module] = OrderedDict()
        for i in range(1, hidden_layers + 1):
            layers[f"fc{i}"] = nn.Linear(in_dim if i == 1 else hidden_dim, hidden_dim)
            layers[f"relu{i}"] = nn.ReLU(inplace=True)
        layers["penultimate"] = _penultimate_place(penultimate, hidden_dim)
        layers["out"] = nn.Linear(hidden_dim, out_dim)
        super().__init__(layers)
        self.hidden_layers = hidden_layers

    @property
    def last_hidden(self) -> nn.Linear:
        layer = getattr(self, f"fc{self.hidden_layers}")
        assert isinstance(layer, nn.Linear)
        return layer


def _penultimate_place(penultimate: Penultimate, hidden_dim: int) -> nn.Module:
    if penultimate == "pnorm":
        return L2Normalize()
    if penultimate == "layer_norm":
        return nn.LayerNorm(hidden_dim)
    return nn.Identity()  # none, and spectral (which acts on `last_hidden`)


def finish_head(head: Head, penultimate: Penultimate, final_layer_scale: float,
                generator: torch.Generator) -> None:
    """After orthogonal init: scale the final layer and add spectral norm to the penultimate layer.

    torch's spectral_norm draws its power-iteration vectors from the global RNG; we run it on a
    forked global RNG seeded from `generator`, so the global state is untouched and the result is
    a function of `generator` alone.
    """
    head.out.weight.data.mul_(final_layer_scale)
    if penultimate == "spectral":
        seed = int(torch.randint(0, 2**62, (1,), generator=generator))
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            spectral_norm(head.last_hidden)


class Actor(nn.Module):
    """Trunk, then the policy MLP giving the pre-tanh mean a_pre (tanh is applied by the agent).

    `output_norm_beta` (Wang et al. 2020): a_pre / G where G = mean_k |a_pre_k| / beta, when G >= 1.
    """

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


def reduce_q(q1: Tensor, q2: Tensor, how: QReduce) -> Tensor:
    """Clipped double Q (min) or the paper's average of the two heads."""
    return torch.min(q1, q2) if how == QReduce.min else 0.5 * (q1 + q2)


class Critic(nn.Module):
    """Trunk, then two Q heads on (trunk features, action), as drqv2."""

    def __init__(self, repr_dim: int, action_dim: int, feature_dim: int, hidden_dim: int,
                 penultimate: Penultimate) -> None:
        super().__init__()
        self.trunk = Trunk(repr_dim, feature_dim)
        self.Q1 = Head(feature_dim + action_dim, hidden_dim, 1, penultimate)
        self.Q2 = Head(feature_dim + action_dim, hidden_dim, 1, penultimate)

    def forward(self, feature: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        h_action = self.h_action(feature, action)
        return self.Q1(h_action), self.Q2(h_action)

    def h_action(self, feature: Tensor, action: Tensor) -> Tensor:
        """The heads' input: trunk features and the action."""
        h = self.trunk(feature)
        return torch.cat([h, action.to(h.dtype)], dim=-1)

    def value_for_actor(self, feature: Tensor, action: Tensor, how: QReduce) -> Tensor:
        """The actor's objective: the two heads reduced, in fp32. The actor's loss trains the actor
        only, so an implementation may treat the critic's parameters as constants here (agents/fast.py)."""
        q1, q2 = self(feature, action)
        return reduce_q(q1.float(), q2.float(), how)


class SSLHead(nn.Sequential):
    """BYOL online head: fc1 (feature -> 512) - relu - fc2 (512 -> feature)."""

    def __init__(self, feature_dim: int, hidden_dim: int) -> None:
        super().__init__(OrderedDict(fc1=nn.Linear(feature_dim, hidden_dim), relu=nn.ReLU(),
                                     fc2=nn.Linear(hidden_dim, feature_dim)))


@dataclass
class Networks:
    encoder: Encoder
    actor: Actor
    critic: Critic
    critic_target: Critic
    ssl_head: SSLHead | None  # BYOL parts exist only when ssl_steps is on
    encoder_target: Encoder | None

    def names(self) -> list[str]:
        """The networks that exist, in `NETWORK_NAMES` order."""
        return [name for name in NETWORK_NAMES if getattr(self, name) is not None]

    def modules(self) -> Iterator[nn.Module]:
        for name in self.names():
            yield getattr(self, name)


def byol_loss(online: Tensor, target: Tensor) -> Tensor:
    """Negative cosine similarity of L2-normalised vectors, averaged over the batch."""
    return -(F.normalize(online, dim=-1) * F.normalize(target, dim=-1)).sum(-1).mean()


def truncated_normal_sample(mu: Tensor, std: float, clip: float | None, noise: Tensor) -> Tensor:
    """drqv2's `TruncatedNormal.sample`: mu + clip(std * noise), clamped to [-1+1e-6, 1-1e-6]
    with a straight-through gradient to mu. `noise` is a standard normal draw shaped like mu."""
    eps = noise * std
    if clip is not None:
        eps = eps.clamp(-clip, clip)
    x = mu + eps
    clamped = x.clamp(-1.0 + 1e-6, 1.0 - 1e-6)
    return x - x.detach() + clamped.detach()


def parameter_norm(module: nn.Module) -> Tensor:
    """L2 norm of all parameters of `module` together."""
    return torch.linalg.vector_norm(
        torch.stack([torch.linalg.vector_norm(p.detach()) for p in module.parameters()])
    )
