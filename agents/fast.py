"""The CPU speed work, behind one call: `accelerate(nets, device)`, the same functions computed faster.

`agents.drqv2.DrQV2Agent(..., fast=True)` applies it to the networks it built (the training loop,
`agents.loop`, asks for it; a plain `DrQV2Agent` is the reference path on every device). On CPU:

- pixel encoders (`FastEncoder`): channels-last weights and input; obs/255 - 0.5 folded into the
  first convolution (conv(x/255 - 0.5, W, b) = conv(x, W/255, b - 0.5 * sum W); no padding, so
  exact up to rounding); in fp32 each conv+ReLU one oneDNN primitive (`ConvReLU`); a gradient-free
  encoding in chunks of `NO_GRAD_CHUNK` rows; the uint8 batch converted into a float32 buffer
  kept across updates. uint8 goes straight to the autocast dtype under bf16 (0..255 is exact).
- the online critic (`FastCritic`): its parameters are constants while the actor's objective is
  built (the actor's step discards their gradients anyway), and min(Q1, Q2) then runs each
  sample's backward through the head that is its minimum only (`MinOfTwoHeads`, plain heads).

Off CPU it changes nothing. Parameters, state-dict keys and checkpoints are the plain networks'
own: the modules keep their parameters and get a subclass whose forward is faster (as torch's
`parametrize` does). What each piece gained, and what was tried and dropped: bench/README-agent-speed.md.
Equality with the plain path: tests/test_nets.py (bit for bit where the kernels allow, else to
rounding), and tests/test_checkpoint_layout.py (bit for bit with the agent before this module).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any, TypeVar

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.nn.utils import parametrize

from agents.config import QReduce
from agents.nets import Critic, Encoder, Head, Networks

NO_GRAD_CHUNK = 64  # rows per chunk of a gradient-free pixel encoding on CPU
CL = torch.channels_last
M = TypeVar("M", bound=nn.Module)


def accelerate(nets: Networks, device: torch.device) -> Networks:
    """The CPU fast path on `nets`, in place (and returned): the same functions, the same parameters."""
    if torch.device(device).type != "cpu":
        return nets
    for name in ("encoder", "encoder_target"):
        encoder = getattr(nets, name)
        if encoder is not None and encoder.pixels:
            encoder.to(memory_format=CL)  # type: ignore[call-overload]
            _become(encoder, FastEncoder)
    _become(nets.critic, FastCritic)
    return nets


def _become(module: nn.Module, fast: type[M]) -> None:
    """Give `module` the subclass of its class with `fast`'s methods first in line."""
    module.__class__ = _fast_class(type(module), fast)


_FAST_CLASSES: dict[tuple[type, type], type] = {}


def _fast_class(cls: type, fast: type) -> type:
    if cls in fast.__bases__ or issubclass(cls, fast):
        return fast if cls in fast.__bases__ else cls
    return _FAST_CLASSES.setdefault((cls, fast), type(f"Fast{cls.__name__}", (fast, cls), {}))


# --- the encoder ---------------------------------------------------------------------------------

class FastEncoder(Encoder):
    """`Encoder.forward` on CPU, faster: see the module docstring. Falls back to it for a stack
    other than Conv2d-ReLU pairs without padding."""

    _pixel_buffer: Tensor | None = None

    def forward(self, obs: Tensor) -> Tensor:
        convs = _conv_relu_stack(self.net)
        if not self.pixels or convs is None or obs.device.type != "cpu":
            return super().forward(obs)
        obs = obs.contiguous(memory_format=CL)
        if not torch.is_grad_enabled() and obs.shape[0] > NO_GRAD_CHUNK:
            # no graph keeps the maps: chunks whose maps the allocator reuses, not whole-batch maps
            # mapped anew per layer; the same numbers
            return torch.cat([self._encode(convs, chunk) for chunk in obs.split(NO_GRAD_CHUNK)])
        return self._encode(convs, obs)

    def _encode(self, convs: list[nn.Conv2d], obs: Tensor) -> Tensor:
        conv1 = convs[0]
        assert conv1.bias is not None
        weight = conv1.weight / 255.0
        bias = conv1.bias - 0.5 * conv1.weight.sum(dim=(1, 2, 3))
        autocast = torch.is_autocast_enabled("cpu")
        x = obs.to(torch.get_autocast_dtype("cpu")) if autocast else self._float(obs)
        fused = not autocast and _fused_conv_relu_ok(x)
        h = x
        for i, conv in enumerate(convs):
            assert conv.bias is not None
            w, b = (weight, bias) if i == 0 else (conv.weight, conv.bias)
            if fused:
                # an inner layer's output feeds only the next ConvReLU, whose backward makes a fresh
                # input gradient: this layer's backward may overwrite it (no allocation)
                h = ConvReLU.apply(h, w, b, conv.stride[0], i < len(convs) - 1)
            else:
                h = torch.relu_(F.conv2d(h, w, b, stride=conv.stride))
        return h.permute(0, 2, 3, 1).reshape(h.shape[0], -1)

    def _float(self, obs: Tensor) -> Tensor:
        """obs as float32; with a graph, in a buffer kept across updates (a fresh whole-batch tensor
        costs more in page faults than the conversion). Reused only once no graph holds it."""
        if not torch.is_grad_enabled() or obs.dtype == torch.float32:
            return obs.to(torch.float32)
        buf = self._pixel_buffer
        if buf is None or buf.shape != obs.shape or buf._use_count() > 1:  # type: ignore[attr-defined]
            buf = self._pixel_buffer = torch.empty_like(obs, dtype=torch.float32, memory_format=CL)
        return buf.copy_(obs)


def _conv_relu_stack(net: nn.Sequential) -> list[nn.Conv2d] | None:
    """The convolutions of a Conv2d(no padding, biased)-ReLU stack, else None."""
    layers = list(net)
    convs = layers[::2]
    if len(layers) % 2 or not all(isinstance(r, nn.ReLU) for r in layers[1::2]):
        return None
    if not all(isinstance(c, nn.Conv2d) and c.padding == (0, 0) and c.bias is not None and c.groups == 1
               and c.dilation == (1, 1) and c.stride[0] == c.stride[1] for c in convs):
        return None
    return convs  # type: ignore[return-value]


def _fused_conv_relu_ok(x: Tensor) -> bool:
    """The fused oneDNN conv+ReLU applies: fp32 on CPU, channels-last, oneDNN on."""
    return (x.device.type == "cpu" and x.dtype == torch.float32 and torch.backends.mkldnn.is_available()
            and bool(torch.backends.mkldnn.enabled) and x.is_contiguous(memory_format=CL))


class ConvReLU(torch.autograd.Function):
    """relu(conv2d(x, w, b, stride)) (no padding) as one oneDNN primitive with a ReLU post-op.

    The forward writes the activation once instead of a conv pass plus a ReLU pass over the map;
    the backward is autograd's own (threshold_backward, then convolution_backward asking only for
    the gradients needed: none for the encoder's input). Bit for bit F.relu(F.conv2d(...)) on CPU
    (tests/test_nets.py). CPU fp32 channels-last only; `FastEncoder` checks.
    """

    @staticmethod
    def forward(ctx: Any, x: Tensor, w: Tensor, b: Tensor, stride: int, grad_owned: bool = False) -> Tensor:
        """`grad_owned`: the gradient reaching this output is used by nobody else (it may be
        overwritten with the ReLU's backward instead of allocating a new map)."""
        y = torch.ops.mkldnn._convolution_pointwise(
            x, w, b, [0, 0], [stride, stride], [1, 1], 1, "relu", [], ""
        )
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
        gx, gw, gb = torch.ops.aten.convolution_backward(
            g, x, w, [w.shape[0]], [ctx.stride] * 2, [0, 0], [1, 1], False, [0, 0], 1, mask
        )
        return gx if mask[0] else None, gw if mask[1] else None, gb if mask[2] else None, None, None


# --- the critic in the actor's objective ---------------------------------------------------------

class FastCritic(Critic):
    """`Critic.value_for_actor` with the critic's parameters as constants, and min(Q1, Q2) by
    `MinOfTwoHeads` where it applies (plain heads, fp32 on CPU)."""

    def value_for_actor(self, feature: Tensor, action: Tensor, how: QReduce) -> Tensor:
        with _frozen(self):
            if how == QReduce.min:
                h_action = self.h_action(feature, action)
                q1_layers, q2_layers = _plain_linears(self.Q1), _plain_linears(self.Q2)
                if q1_layers is not None and q2_layers is not None and _min_q_fast_ok(h_action):
                    params = [p for layer in q1_layers + q2_layers for p in (layer.weight, layer.bias)]
                    return MinOfTwoHeads.apply(h_action, len(q1_layers), *params)
                return torch.min(self.Q1(h_action), self.Q2(h_action)).float()
            return super().value_for_actor(feature, action, how)


@contextlib.contextmanager
def _frozen(module: nn.Module) -> Iterator[None]:
    """Build the graph with `module`'s parameters as constants (their gradients are not computed)."""
    params = [p for p in module.parameters() if p.requires_grad]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in params:
            p.requires_grad_(True)


def _plain_linears(head: Head) -> list[nn.Linear] | None:
    """A head's Linears if it is Linear-ReLU-...-Linear-ReLU-Identity-Linear without spectral norm."""
    if type(head).forward is not Head.forward:
        return None
    layers = list(head)
    linears = layers[:-2:2] + layers[-1:]
    plain = (len(layers) >= 4 and all(isinstance(m, nn.Linear) and m.bias is not None for m in linears)
             and all(type(m) is nn.ReLU for m in layers[1:-2:2]) and type(layers[-2]) is nn.Identity
             and not any(parametrize.is_parametrized(m) for m in linears))
    return linears if plain else None  # type: ignore[return-value]


def _min_q_fast_ok(h_action: Tensor) -> bool:
    """MinOfTwoHeads applies: a 2-D fp32 input on CPU outside autocast. Not on CUDA: there its row
    selection (nonzero) syncs the host, for a GEMM that costs microseconds."""
    return (h_action.device.type == "cpu" and h_action.dim() == 2 and h_action.dtype == torch.float32
            and not torch.is_autocast_enabled("cpu"))


def _plain_head_forward(x: Tensor, params: tuple[Tensor, ...]) -> tuple[list[Tensor], Tensor]:
    """(hidden activations, q) of Linear-ReLU-...-Linear, by the same calls as nn.Linear (addmm)."""
    hidden, h = [], x
    for w, b in zip(params[:-2:2], params[1:-2:2], strict=True):
        h = torch.addmm(b, h, w.t()).relu_()
        hidden.append(h)
    return hidden, torch.addmm(params[-1], h, params[-2].t())


class MinOfTwoHeads(torch.autograd.Function):
    """min(Q1(x), Q2(x)) for constant heads of `n` Linears each, with the gradient for x alone.

    The forward is the heads' own. Autograd's backward would push each head's gradient through
    all rows, half of them zeros: a row's gradient reaches only the head that is its minimum
    (torch.minimum's rule: both with half the gradient on a tie). Here each head's backward runs
    on its own rows, so the two input-gradient GEMMs of each layer cost one together.
    """

    @staticmethod
    def forward(ctx: Any, x: Tensor, n: int, *params: Tensor) -> Tensor:
        a, b = params[:2 * n], params[2 * n:]
        (ha, qa), (hb, qb) = _plain_head_forward(x, a), _plain_head_forward(x, b)
        ctx.n = n
        ctx.save_for_backward(*params, *ha, qa, *hb, qb)
        return torch.minimum(qa, qb)

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor | None, ...]:
        n, saved = ctx.n, ctx.saved_tensors
        if any(ctx.needs_input_grad[2:]):
            raise RuntimeError("MinOfTwoHeads gives no gradient to the heads' parameters")
        params, acts = saved[:4 * n], saved[4 * n:]
        ha, qa, hb, qb = acts[:n - 1], acts[n - 1], acts[n:2 * n - 1], acts[2 * n - 1]
        # torch.minimum's backward: the smaller side gets the gradient, a tie half to each
        shared = torch.where(qa == qb, grad / 2, grad)
        gx = torch.zeros(grad.shape[0], params[0].shape[1], dtype=grad.dtype, device=grad.device)
        for head, hidden, rows in ((params[:2 * n], ha, qa <= qb), (params[2 * n:], hb, qb <= qa)):
            idx = rows[:, 0].nonzero()[:, 0]
            if idx.numel() == 0:
                continue
            weights = head[::2]
            g = shared[idx].mm(weights[-1])
            for w, h in zip(reversed(weights[:-1]), reversed(hidden), strict=True):
                g = torch.ops.aten.threshold_backward(g, h[idx], 0).mm(w)
            gx.index_add_(0, idx, g)
        return (gx, None, *([None] * 4 * n))
