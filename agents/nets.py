"""DrQ-v2's networks (Encoder, Actor, Critic) and their initialisation, with the paper's switches.

The layout is facebookresearch/drqv2's `drqv2.py`: an encoder of four 3x3 convolutions (or a small
MLP in `states` mode), and actor and critic that each start with a trunk Linear -> LayerNorm ->
Tanh. The only additions are where the paper changes the networks: something at the penultimate
place of each MLP head (after the last hidden ReLU, before the final Linear), output normalisation
of the actor, and scaled-down final layers. Which of these a network gets is decided once, in
`agents.drqv2.build_networks`; the modules here only take plain arguments.

All initialisation draws from an explicit `torch.Generator`, never from the global RNG.
"""

from __future__ import annotations

from typing import Any, Literal, cast

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.nn.utils import parametrize
from torch.nn.utils.parametrizations import spectral_norm

Penultimate = Literal["none", "pnorm", "layer_norm", "spectral"]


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
    Two exact rewrites make the pixel path faster on CPU without changing the function:
    - obs/255 - 0.5 is folded into the first convolution (conv(x/255 - 0.5, W, b) =
      conv(x, W/255, b - 0.5 * sum W); the convolutions have no padding), saving two passes;
    - the feature map is flattened in (H, W, C) order, a free view of a channels-last tensor,
      and the trunks' first Linear stores its columns in that order (`hwc_columns`), so
      trunk(features) equals drqv2's trunk on its (C, H, W) flattening.
    The ReLUs are in place (a convolution's backward needs its input, not its output), and on CPU
    in fp32 each conv+ReLU is one oneDNN primitive (`ConvReLU`): no second feature map per layer
    is allocated and written (each is 40-55 MB at batch 256), no separate ReLU pass.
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
        if obs.device.type == "cpu" and not torch.is_grad_enabled() and obs.shape[0] > NO_GRAD_CHUNK:
            # no graph keeps the maps: encode in chunks whose maps glibc reuses from the heap, not
            # 40-55 MB maps it maps anew (and the kernel zero-fills) per layer: at batch 256 the
            # next-obs encoding takes 88 instead of 141 ms, with the same numbers (tests/test_nets.py)
            return torch.cat([self._encode_pixels(chunk) for chunk in obs.split(NO_GRAD_CHUNK)])
        return self._encode_pixels(obs)

    def _encode_pixels(self, obs: Tensor) -> Tensor:
        conv1 = self.net[0]
        assert isinstance(conv1, nn.Conv2d) and conv1.bias is not None
        weight = conv1.weight / 255.0
        bias = conv1.bias - 0.5 * conv1.weight.sum(dim=(1, 2, 3))
        # uint8 -> the autocast dtype directly (0..255 is exact in bf16), else float32
        autocast = torch.is_autocast_enabled(obs.device.type)
        dtype = torch.get_autocast_dtype(obs.device.type) if autocast else None
        x = obs.to(dtype or torch.float32)
        if not autocast and _fused_conv_relu_ok(x):
            h = x
            convs = list(self.net[::2])
            for i, conv in enumerate(convs):
                assert isinstance(conv, nn.Conv2d) and conv.bias is not None
                w, b = (weight, bias) if i == 0 else (conv.weight, conv.bias)
                # an inner layer's output feeds only the next ConvReLU, whose backward makes a
                # fresh input gradient: this layer's backward may overwrite it (no allocation)
                h = ConvReLU.apply(h, w, b, conv.stride[0], i < len(convs) - 1)
        else:
            h = self.net[1:](F.conv2d(x, weight, bias, stride=conv1.stride))
        return h.permute(0, 2, 3, 1).reshape(h.shape[0], -1)


NO_GRAD_CHUNK = 64  # rows per chunk of a gradient-free pixel encoding on CPU (Encoder.forward)


def _fused_conv_relu_ok(x: Tensor) -> bool:
    """The fused oneDNN conv+ReLU applies: fp32 on CPU, channels-last, oneDNN on."""
    return (x.device.type == "cpu" and x.dtype == torch.float32 and torch.backends.mkldnn.is_available()
            and bool(torch.backends.mkldnn.enabled) and x.is_contiguous(memory_format=torch.channels_last))


class ConvReLU(torch.autograd.Function):
    """relu(conv2d(x, w, b, stride)) (no padding) as one oneDNN primitive with a ReLU post-op.

    The forward writes the activation once instead of a conv pass plus a ReLU pass over the map;
    the backward is autograd's own (threshold_backward, then convolution_backward asking only for
    the gradients needed: none for the encoder's input). Bit for bit F.relu(F.conv2d(...)) on CPU
    (tests/test_nets.py). CPU fp32 channels-last only; `Encoder.forward` falls back otherwise.
    """

    @staticmethod
    def forward(ctx: Any, x: Tensor, w: Tensor, b: Tensor, stride: int, grad_owned: bool = False) -> Tensor:
        """`grad_owned`: the gradient reaching this output is used by nobody else (it may be
        overwritten with the ReLU's backward instead of allocating a new map)."""
        y = torch.ops.mkldnn._convolution_pointwise(x, w, b, [0, 0], [stride, stride], [1, 1], 1, "relu", [], "")
        ctx.save_for_backward(x, w, y)
        ctx.stride, ctx.grad_owned = stride, grad_owned
        return y

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor | None, Tensor | None, Tensor | None, None, None]:
        x, w, y = ctx.saved_tensors
        if ctx.grad_owned:
            g = torch.ops.aten.threshold_backward.grad_input(grad, y, 0, grad_input=grad)
        else:
            g = torch.ops.aten.threshold_backward(grad, y, 0)
        mask = [bool(ctx.needs_input_grad[i]) for i in range(3)]
        gx, gw, gb = torch.ops.aten.convolution_backward(g, x, w, [w.shape[0]], [ctx.stride] * 2, [0, 0], [1, 1],
                                                         False, [0, 0], 1, mask)
        return gx if mask[0] else None, gw if mask[1] else None, gb if mask[2] else None, None, None


def hwc_columns(linear: nn.Linear, chw: tuple[int, ...]) -> None:
    """Reorder a Linear's input columns from (C, H, W) to (H, W, C) flattening, in place."""
    c, h, w = chw
    out = linear.weight.shape[0]
    linear.weight.data = linear.weight.data.view(out, c, h, w).permute(0, 2, 3, 1).reshape(out, -1).contiguous()


def chw_columns(weight: Tensor, chw: tuple[int, ...]) -> Tensor:
    """The inverse of `hwc_columns`: a trunk weight in drqv2's (C, H, W) column order."""
    c, h, w = chw
    return weight.view(weight.shape[0], h, w, c).permute(0, 3, 1, 2).reshape(weight.shape[0], -1)


def _trunk(repr_dim: int, feature_dim: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(repr_dim, feature_dim), nn.LayerNorm(feature_dim), nn.Tanh())


def _head(in_dim: int, hidden_dim: int, out_dim: int, penultimate: Penultimate) -> nn.Sequential:
    """Linear-ReLU-Linear-ReLU-[penultimate]-Linear, drqv2's policy MLP and Q head."""
    place: nn.Module = nn.Identity()
    if penultimate == "pnorm":
        place = L2Normalize()
    elif penultimate == "layer_norm":
        place = nn.LayerNorm(hidden_dim)
    return nn.Sequential(
        nn.Linear(in_dim, hidden_dim), nn.ReLU(inplace=True),
        nn.Linear(hidden_dim, hidden_dim), nn.ReLU(inplace=True),
        place,
        nn.Linear(hidden_dim, out_dim),
    )


def finish_head(head: nn.Sequential, penultimate: Penultimate, final_layer_scale: float,
                generator: torch.Generator) -> None:
    """After orthogonal init: scale the final layer and add spectral norm to the penultimate layer.

    torch's spectral_norm draws its power-iteration vectors from the global RNG; we run it on a
    forked global RNG seeded from `generator`, so the global state is untouched and the result is
    a function of `generator` alone.
    """
    final, penultimate_layer = head[-1], head[2]
    assert isinstance(final, nn.Linear) and isinstance(penultimate_layer, nn.Linear)
    final.weight.data.mul_(final_layer_scale)
    if penultimate == "spectral":
        seed = int(torch.randint(0, 2**62, (1,), generator=generator))
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            spectral_norm(penultimate_layer)


class Actor(nn.Module):
    """Trunk, then the policy MLP giving the pre-tanh mean a_pre (tanh is applied by the agent).

    `output_norm_beta` (Wang et al. 2020): a_pre / G where G = mean_k |a_pre_k| / beta, when G >= 1.
    """

    def __init__(self, repr_dim: int, action_dim: int, feature_dim: int, hidden_dim: int,
                 penultimate: Penultimate, output_norm_beta: float | None) -> None:
        super().__init__()
        self.trunk = _trunk(repr_dim, feature_dim)
        self.policy = _head(feature_dim, hidden_dim, action_dim, penultimate)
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
        self.trunk = _trunk(repr_dim, feature_dim)
        self.Q1 = _head(feature_dim + action_dim, hidden_dim, 1, penultimate)
        self.Q2 = _head(feature_dim + action_dim, hidden_dim, 1, penultimate)

    def forward(self, feature: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        h_action = self._h_action(feature, action)
        return self.Q1(h_action), self.Q2(h_action)

    def min_q(self, feature: Tensor, action: Tensor) -> Tensor:
        """min(Q1, Q2), the actor's objective; its gradient reaches the inputs only.

        Where it applies (`_min_q_fast_ok`: plain heads, frozen, fp32 on CPU) the backward runs each
        sample through the head that is the minimum (`MinOfTwoHeads`), not both: one of the
        update's sixteen 1024x1024 GEMMs fewer, with the same gradient. Elsewhere autograd's.
        """
        h_action = self._h_action(feature, action)
        params = self._plain_head_params()
        if params and _min_q_fast_ok(h_action, params):
            return MinOfTwoHeads.apply(h_action, *params)
        return torch.min(self.Q1(h_action), self.Q2(h_action))

    def _plain_head_params(self) -> list[Tensor]:
        """Both heads' (weight, bias) of their three Linears if the heads are plain
        (Linear-ReLU-Linear-ReLU-Identity-Linear, no spectral norm), else []. Found once, at the
        first call (spectral norm is added after construction, by `finish_head`)."""
        if not hasattr(self, "_plain_params"):
            heads = (self.Q1, self.Q2)
            plain = all(isinstance(head[4], nn.Identity)
                        and not any(parametrize.is_parametrized(m) for m in head.modules()) for head in heads)
            linears = [cast(nn.Linear, head[i]) for head in heads for i in (0, 2, 5)]
            self._plain_params = [p for layer in linears for p in (layer.weight, layer.bias)] if plain else []
        return self._plain_params

    def _h_action(self, feature: Tensor, action: Tensor) -> Tensor:
        h = self.trunk(feature)
        return torch.cat([h, action.to(h.dtype)], dim=-1)


def _min_q_fast_ok(h_action: Tensor, head_params: list[Tensor]) -> bool:
    """MinOfTwoHeads applies: no head parameter needing a gradient, a 2-D fp32 input on CPU outside
    autocast. Not on CUDA: there its row selection (nonzero) syncs the host, for a GEMM that costs
    microseconds."""
    return (h_action.device.type == "cpu" and h_action.dim() == 2 and h_action.dtype == torch.float32
            and not torch.is_autocast_enabled(h_action.device.type)
            and not any(p.requires_grad for p in head_params))


def _plain_head_forward(x: Tensor, w1: Tensor, b1: Tensor, w2: Tensor, b2: Tensor, w3: Tensor,
                        b3: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """(h1, h2, q) of Linear-ReLU-Linear-ReLU-Linear, by the same calls as nn.Linear (addmm)."""
    h1 = torch.addmm(b1, x, w1.t()).relu_()
    h2 = torch.addmm(b2, h1, w2.t()).relu_()
    return h1, h2, torch.addmm(b3, h2, w3.t())


class MinOfTwoHeads(torch.autograd.Function):
    """min(Q1(x), Q2(x)) for constant heads, with the gradient for x alone.

    The forward is the heads' own. Autograd's backward would push each head's gradient through
    all rows, half of them zeros: a row's gradient reaches only the head that is its minimum
    (torch.minimum's rule: both with half the gradient on a tie). Here each head's backward runs
    on its own rows, so the two 1024x1024 input-gradient GEMMs cost one together.
    """

    @staticmethod
    def forward(ctx: Any, x: Tensor, *params: Tensor) -> Tensor:
        a, b = _plain_head_forward(x, *params[:6]), _plain_head_forward(x, *params[6:])
        ctx.save_for_backward(*params, a[0], a[1], a[2], b[0], b[1], b[2])
        return torch.minimum(a[2], b[2])

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor | None, ...]:
        saved = ctx.saved_tensors
        params, (h1a, h2a, qa, h1b, h2b, qb) = saved[:12], saved[12:]
        if any(ctx.needs_input_grad[1:]):
            raise RuntimeError("MinOfTwoHeads gives no gradient to the heads' parameters")
        # torch.minimum's backward: the smaller side gets the gradient, a tie half to each
        shared = torch.where(qa == qb, grad / 2, grad)
        gx = torch.zeros(grad.shape[0], params[0].shape[1], dtype=grad.dtype, device=grad.device)
        for (w1, _, w2, _, w3, _), h1, h2, rows in ((params[:6], h1a, h2a, qa <= qb),
                                                    (params[6:], h1b, h2b, qb <= qa)):
            idx = rows[:, 0].nonzero()[:, 0]
            if idx.numel() == 0:
                continue
            g = torch.ops.aten.threshold_backward(shared[idx].mm(w3), h2[idx], 0)
            g = torch.ops.aten.threshold_backward(g.mm(w2), h1[idx], 0)
            gx.index_add_(0, idx, g.mm(w1))
        return (gx, *([None] * 12))


class SSLHead(nn.Module):
    """BYOL online head: Linear(feature, 512) - ReLU - Linear(512, feature)."""

    def __init__(self, feature_dim: int, hidden_dim: int) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(feature_dim, hidden_dim), nn.ReLU(), nn.Linear(hidden_dim, feature_dim))

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x)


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
    return torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(p.detach()) for p in module.parameters()]))
