"""How DrQ-v2's update runs: `kernels: auto | plain | cpu`, a worker setting like precision.

`plain` runs agents/drqv2.py's modules as they are, on any device. `cpu` runs the same modules, and
the same computation to rounding, faster on a CPU:

- the actor's objective calls `Critic.forward` itself, with the critic's parameters held constant
  (`constant`: the actor's step discards their gradients anyway) and each constant Linear's input
  gradient computed over the rows that carry one (under min(Q1, Q2) each row's gradient reaches one
  head; the other head's rows are zeros). Whatever `Critic.forward` computes, this computes.
- a pixel encoder runs as `CpuEncoder`: channels-last, obs/255 - 0.5 folded into the first
  convolution (exact up to rounding: no padding), each conv+ReLU one oneDNN primitive in fp32
  (`ConvReLU`), a gradient-free encoding in chunks of `NO_GRAD_CHUNK` rows, and the uint8 batch
  converted into a float32 buffer kept across updates (uint8 goes straight to bf16 under autocast).
  This re-implements `Encoder.forward`, so `choose_kernels` checks it against the module's own
  forward (values and gradients on a probe batch) when the agent is built: an encoder it does not
  compute (an edited forward, other layers) makes `cpu` refuse with a message and `auto` fall back
  to `plain`, with a warning; the attempt records what trained.

`auto` picks `cpu` on a CPU where it applies and `plain` elsewhere. Parameters, state-dict keys and
checkpoints do not depend on the kernels. What each piece gained: bench/README-agent-speed.md.
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Iterator
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.nn.utils import parametrize
from torch.overrides import TorchFunctionMode

from agents.settings import KERNELS

NO_GRAD_CHUNK = 64  # rows per chunk of a gradient-free pixel encoding on CPU
CL = torch.channels_last
_warned: set[str] = set()


class KernelsError(ValueError):
    """`kernels: cpu` asked for an agent the CPU kernels cannot compute faithfully."""


def choose_kernels(requested: str, device: torch.device, encoder: nn.Module,
                   obs_shape: tuple[int, ...]) -> str:
    """The kernels an agent trains with, `plain` or `cpu` (see the module docstring)."""
    if requested not in KERNELS:
        raise KernelsError(f"kernels: expected one of {', '.join(KERNELS)}, found {requested!r}")
    if requested == "plain":
        return "plain"
    why = _why_not_cpu(torch.device(device), encoder, obs_shape)
    if why is None:
        return "cpu"
    if requested == "cpu":
        raise KernelsError(f"kernels: cpu cannot run this agent: {why}; use kernels: plain (or auto)")
    if torch.device(device).type == "cpu" and why not in _warned:  # off CPU plain is the expected choice
        _warned.add(why)
        warnings.warn(f"kernels auto: plain, since {why}", RuntimeWarning, stacklevel=2)
    return "plain"


def _why_not_cpu(device: torch.device, encoder: nn.Module, obs_shape: tuple[int, ...]) -> str | None:
    if device.type != "cpu":
        return f"the cpu kernels run on a CPU, and the agent's device is {device}"
    if not getattr(encoder, "pixels", False):
        return None  # a state encoder runs as it is
    name = f"{type(encoder).__qualname__}.forward"
    if _conv_relu_stack(getattr(encoder, "net", None)) is None:
        return (f"{type(encoder).__qualname__}.net is not the stack of unpadded Conv2d-ReLU pairs "
                "CpuEncoder computes")
    g = torch.Generator().manual_seed(0)
    obs = torch.randint(0, 256, (2, *obs_shape), generator=g, dtype=torch.uint8)
    params = list(encoder.parameters())
    with torch.enable_grad():
        theirs, ours = encoder(obs), CpuEncoder(encoder)(obs)
        if theirs.shape != ours.shape or not _close(ours, theirs):
            return f"{name} computes other values than CpuEncoder (edited?)"
        weights = torch.randn(theirs.shape, generator=g)
        grads = [torch.autograd.grad((out * weights).sum(), params, allow_unused=True)
                 for out in (ours, theirs)]
        for a, b in zip(*grads, strict=True):
            if (a is None) != (b is None) or (a is not None and b is not None and not _close(a, b)):
                return f"{name} has other gradients than CpuEncoder (edited?)"
    return None


def _close(ours: Tensor, theirs: Tensor) -> bool:
    """Equal to float32 rounding of the sums involved, relative to the largest value."""
    return bool((ours.float() - theirs.float()).abs().max() <= 1e-4 * theirs.float().abs().max() + 1e-6)


# --- the critic in the actor's objective -------------------------------------------------------

@contextlib.contextmanager
def constant(module: nn.Module) -> Iterator[None]:
    """Run `module`'s own forward with its parameters as constants (no gradient for them); its
    Linears' input gradients skip the rows that carry none."""
    params = [p for p in module.parameters() if p.requires_grad]
    for p in params:
        p.requires_grad_(False)
    try:
        with _ConstantLinears():
            yield
    finally:
        for p in params:
            p.requires_grad_(True)


class _ConstantLinears(TorchFunctionMode):
    """F.linear with a constant weight and bias on a 2-D fp32 CPU input (outside autocast) becomes
    `ConstantLinear`; every other call runs as it is."""

    def __torch_function__(self, func: Any, types: Any, args: tuple[Any, ...] = (),
                           kwargs: dict[str, Any] | None = None) -> Any:
        kwargs = kwargs or {}
        if func is F.linear and len(args) in (2, 3) and set(kwargs) <= {"bias"}:
            x, weight, bias = (*args, kwargs.get("bias"))[:3]
            if (isinstance(x, Tensor) and isinstance(weight, Tensor) and x.requires_grad and x.dim() == 2
                    and x.device.type == "cpu"
                    and x.dtype == weight.dtype == torch.float32 and not weight.requires_grad
                    and (bias is None or not bias.requires_grad) and not torch.is_autocast_enabled("cpu")):
                return ConstantLinear.apply(x, weight, bias)
        return func(*args, **kwargs)


class ConstantLinear(torch.autograd.Function):
    """F.linear(x, weight, bias) for a constant weight and bias: the gradient for x alone, as x's
    gradient in autograd (grad @ weight), computed over the rows of grad that are not all zeros (the
    others give zeros): the same numbers for those rows, at the cost of those rows."""

    @staticmethod
    def forward(ctx: Any, x: Tensor, weight: Tensor, bias: Tensor | None) -> Tensor:
        ctx.save_for_backward(weight)
        return F.linear(x, weight, bias)

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor, None, None]:
        (weight,) = ctx.saved_tensors
        rows = grad.ne(0).any(dim=1).nonzero()[:, 0]
        if rows.numel() == grad.shape[0]:
            return grad.mm(weight), None, None
        out = grad.new_zeros(grad.shape[0], weight.shape[1])
        if rows.numel():
            out.index_copy_(0, rows, grad.index_select(0, rows).mm(weight))
        return out, None, None


# --- the pixel encoder ---------------------------------------------------------------------------

class CpuEncoder:
    """A pixel `Encoder`'s forward on CPU, faster (see the module docstring): the module's own
    parameters, read at every call; `choose_kernels` checks it against the module's forward."""

    def __init__(self, encoder: nn.Module) -> None:
        convs = _conv_relu_stack(encoder.net)
        assert convs is not None, "choose_kernels checks the encoder first"
        encoder.to(memory_format=CL)  # type: ignore[call-overload]
        self.encoder, self.convs = encoder, convs
        self._pixel_buffer: Tensor | None = None

    def __call__(self, obs: Tensor) -> Tensor:
        obs = obs.contiguous(memory_format=CL)
        if not torch.is_grad_enabled() and obs.shape[0] > NO_GRAD_CHUNK:
            # no graph keeps the maps: chunks whose maps the allocator reuses, the same numbers
            return torch.cat([self._encode(chunk) for chunk in obs.split(NO_GRAD_CHUNK)])
        return self._encode(obs)

    def _encode(self, obs: Tensor) -> Tensor:
        conv1 = self.convs[0]
        assert conv1.bias is not None
        weight = conv1.weight / 255.0  # conv(x/255 - 0.5, W, b) = conv(x, W/255, b - 0.5 * sum W)
        bias = conv1.bias - 0.5 * conv1.weight.sum(dim=(1, 2, 3))
        autocast = torch.is_autocast_enabled("cpu")
        h = obs.to(torch.get_autocast_dtype("cpu")) if autocast else self._float(obs)
        fused = not autocast and _fused_conv_relu_ok(h)
        for i, conv in enumerate(self.convs):
            assert conv.bias is not None
            w, b = (weight, bias) if i == 0 else (conv.weight, conv.bias)
            if fused:  # an inner layer's gradient is its own: its backward may overwrite it
                h = ConvReLU.apply(h, w, b, conv.stride[0], i < len(self.convs) - 1)
            else:
                h = torch.relu_(F.conv2d(h, w, b, stride=conv.stride))
        return h.permute(0, 2, 3, 1).reshape(h.shape[0], -1)

    def _float(self, obs: Tensor) -> Tensor:
        """obs as float32; with a graph, in a buffer kept across updates (a fresh whole-batch tensor
        costs more in page faults than the conversion), reused only once no graph holds it."""
        if not torch.is_grad_enabled() or obs.dtype == torch.float32:
            return obs.to(torch.float32)
        buf = self._pixel_buffer
        if buf is None or buf.shape != obs.shape or buf._use_count() > 1:  # type: ignore[attr-defined]
            buf = self._pixel_buffer = torch.empty_like(obs, dtype=torch.float32, memory_format=CL)
        return buf.copy_(obs)


def _conv_relu_stack(net: Any) -> list[nn.Conv2d] | None:
    """The convolutions of a Sequential of Conv2d(no padding, biased)-ReLU pairs, else None."""
    if not isinstance(net, nn.Sequential) or type(net).forward is not nn.Sequential.forward:
        return None
    layers = list(net)
    convs = layers[::2]
    if not layers or len(layers) % 2 or not all(type(r) is nn.ReLU for r in layers[1::2]):
        return None
    if not all(type(c) is nn.Conv2d and not parametrize.is_parametrized(c) and c.padding == (0, 0)
               and c.bias is not None and c.groups == 1 and c.dilation == (1, 1)
               and c.stride[0] == c.stride[1] for c in convs):
        return None
    return convs  # type: ignore[return-value]


def _fused_conv_relu_ok(x: Tensor) -> bool:
    """The fused oneDNN conv+ReLU applies: fp32 on CPU, channels-last, oneDNN on."""
    return (x.device.type == "cpu" and x.dtype == torch.float32 and torch.backends.mkldnn.is_available()
            and bool(torch.backends.mkldnn.enabled) and x.is_contiguous(memory_format=CL))


class ConvReLU(torch.autograd.Function):
    """relu(conv2d(x, w, b, stride)) (no padding) as one oneDNN primitive with a ReLU post-op.

    The forward writes the activation once instead of a conv pass plus a ReLU pass; the backward is
    autograd's own (threshold_backward, then convolution_backward asking only for the gradients
    needed). Bit for bit F.relu(F.conv2d(...)) on CPU (tests/test_nets.py). CPU fp32 channels-last."""

    @staticmethod
    def forward(ctx: Any, x: Tensor, w: Tensor, b: Tensor, stride: int, grad_owned: bool = False) -> Tensor:
        """`grad_owned`: the gradient reaching this output is used by nobody else (it may be
        overwritten with the ReLU's backward instead of allocating a new map)."""
        y = torch.ops.mkldnn._convolution_pointwise(
            x, w, b, [0, 0], [stride, stride], [1, 1], 1, "relu", [], "")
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
            g, x, w, [w.shape[0]], [ctx.stride] * 2, [0, 0], [1, 1], False, [0, 0], 1, mask)
        return gx if mask[0] else None, gw if mask[1] else None, gb if mask[2] else None, None, None
