"""DrQ-v2's random shift augmentation, as an exact integer crop.

drqv2 pads each image by 4 pixels (replicate) and samples it with `grid_sample` at a grid moved by
an integer number of pixels, independently per sample; bilinear sampling at exact pixel centres
is an integer crop of the padded image. We do that crop directly: replicate padding is index
clamping, and the crop is one gather, on uint8 (exact, 4x less memory than float), that writes the
result channels-last (NCHW shape, NHWC memory), the layout the convolutions prefer on CPU.
`tests/test_drqv2.py` checks equality with the grid_sample implementation of the reference.
"""

from __future__ import annotations

import torch
from torch import Tensor


def random_shifts(n: int, pad: int, generator: torch.Generator, device: torch.device) -> Tensor:
    """(n, 2) integer shifts in [0, 2*pad]: column 0 moves x (width), column 1 moves y (height),
    the order of drqv2's grid coordinates. Drawn on the generator's device, then moved."""
    shift = torch.randint(0, 2 * pad + 1, (n, 2), generator=generator, device=generator.device)
    return shift.to(device)


def shift_crop(x: Tensor, shift: Tensor, pad: int) -> Tensor:
    """Crop of the replicate-padded `x` (N, C, H, W) at offsets `shift` (N, 2) = (x, y).

    out[n, c, i, j] = x[n, c, clamp(i + sy - pad), clamp(j + sx - pad)].
    """
    n, c, h, w = x.shape
    rows = (torch.arange(h, device=x.device) + shift[:, 1:2] - pad).clamp_(0, h - 1)  # (N, H)
    cols = (torch.arange(w, device=x.device) + shift[:, 0:1] - pad).clamp_(0, w - 1)  # (N, W)
    flat = (rows[:, :, None] * w + cols[:, None, :]).reshape(n, h * w, 1)  # (N, H*W, 1)
    # gather whole pixels (all C values) from a (N, H*W, C) view of x: the output is written
    # channels-last directly, one pass (no separate NCHW -> NHWC copy); the view is free for an
    # NCHW input (strided reads) and for a channels-last one (contiguous reads)
    src = x.permute(0, 2, 3, 1).reshape(n, h * w, c)
    out = torch.gather(src, 1, flat.expand(n, h * w, c))
    return out.view(n, h, w, c).permute(0, 3, 1, 2)


class RandomShift:
    """Random shift with replicate pad `pad` (4 in DrQ-v2), one independent shift per sample."""

    def __init__(self, pad: int = 4) -> None:
        self.pad = pad

    def __call__(self, x: Tensor, generator: torch.Generator) -> Tensor:
        if x.shape[-1] != x.shape[-2]:
            raise ValueError(f"random shift expects square images, found {tuple(x.shape)}")
        return shift_crop(x, random_shifts(x.shape[0], self.pad, generator, x.device), self.pad)
