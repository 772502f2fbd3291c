"""The pieces of DrQ-v2 that are not its networks or its update, as the reference's utils.py holds them:
its weight init and truncated-normal sample, the BYOL losses, the penultimate L2 normalisation, the
(H, W, C) column order of the trunks, the device and a gradient norm. agents/drqv2.py reads top to
bottom without them."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from agents.config import AgentConfig


def weight_init(module: nn.Module, generator: torch.Generator) -> None:
    """drqv2's `utils.weight_init`: orthogonal weights (conv gain sqrt 2), zero biases."""
    if isinstance(module, nn.Linear | nn.Conv2d):
        gain = nn.init.calculate_gain("relu") if isinstance(module, nn.Conv2d) else 1.0
        nn.init.orthogonal_(module.weight.data, gain, generator=generator)
        if module.bias is not None:
            module.bias.data.fill_(0.0)


def hwc_columns(linear: nn.Linear, chw: tuple[int, ...]) -> None:
    """Reorder a Linear's input columns from (C, H, W) to (H, W, C) flattening, in place."""
    weight = linear.weight.data.view(linear.weight.shape[0], *chw)
    linear.weight.data = weight.permute(0, 2, 3, 1).reshape(weight.shape[0], -1).contiguous()


class L2Normalize(nn.Module):
    """Penultimate normalisation: features divided by their L2 norm (no mean subtraction, no gain)."""

    def forward(self, x: Tensor) -> Tensor:
        return x / x.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def byol_loss(online: Tensor, target: Tensor) -> Tensor:
    """Negative cosine similarity of L2-normalised vectors, averaged over the batch (the authors' code)."""
    return -(F.normalize(online, dim=-1) * F.normalize(target, dim=-1)).sum(-1).mean()


def byol_square_loss(online: Tensor, target: Tensor) -> Tensor:
    """BYOL's loss (Grill et al. 2020, the paper's text): the squared distance of the L2-normalised
    vectors, ||p/|p| - z/|z|||^2 = 2 - 2 cos, averaged over the batch. Its gradient is twice -cos's."""
    return (F.normalize(online, dim=-1) - F.normalize(target, dim=-1)).pow(2).sum(-1).mean()


SSL_LOSSES = {"cosine": byol_loss, "square": byol_square_loss}  # by AgentConfig.ssl_objective


def truncated_normal_sample(mu: Tensor, std: float, clip: float | None, noise: Tensor) -> Tensor:
    """drqv2's `TruncatedNormal.sample`: mu + clip(std * noise), clamped to [-1+1e-6, 1-1e-6] with a
    straight-through gradient to mu. `noise` is a standard normal draw shaped like mu."""
    eps = noise * std
    if clip is not None:
        eps = eps.clamp(-clip, clip)
    x = mu + eps
    return x - x.detach() + x.clamp(-1.0 + 1e-6, 1.0 - 1e-6).detach()


def resolve_device(config: AgentConfig) -> torch.device:
    """`device: auto` means CUDA when present."""
    auto = "cuda" if torch.cuda.is_available() else "cpu"
    return torch.device(auto if config.device == "auto" else config.device)


def grad_norm(params: list[nn.Parameter], device: torch.device) -> Tensor:
    grads = [torch.linalg.vector_norm(p.grad) for p in params if p.grad is not None]
    return torch.linalg.vector_norm(torch.stack(grads)) if grads else torch.zeros((), device=device)
