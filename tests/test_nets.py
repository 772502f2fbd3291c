"""The encoder's fast CPU paths compute the same function as the plain layers, bit for bit."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from agents.nets import ConvReLU, Encoder, _fused_conv_relu_ok, init_weights

CL = torch.channels_last


def _plain_encoder(enc: Encoder, obs: torch.Tensor) -> torch.Tensor:
    """drqv2's encoder on obs/255 - 0.5, flattened (H, W, C)."""
    h = obs.float() / 255.0 - 0.5
    for conv in enc.net[::2]:
        h = F.relu(F.conv2d(h, conv.weight, conv.bias, stride=conv.stride))
    return h.permute(0, 2, 3, 1).reshape(h.shape[0], -1)


@pytest.mark.skipif(not torch.backends.mkldnn.is_available(), reason="oneDNN (mkldnn) not built")
@pytest.mark.parametrize("stride,cin", [(2, 9), (1, 8)])
def test_fused_conv_relu_equals_conv_then_relu_forward_and_backward(stride: int, cin: int) -> None:
    g = torch.Generator().manual_seed(0)
    x = torch.randn(5, cin, 21, 21, generator=g).contiguous(memory_format=CL).requires_grad_(cin == 8)
    w = (torch.randn(8, cin, 3, 3, generator=g) * 0.2).contiguous(memory_format=CL).requires_grad_()
    b = torch.randn(8, generator=g).requires_grad_()
    assert _fused_conv_relu_ok(x)
    ours = ConvReLU.apply(x, w, b, stride)
    plain = F.relu(F.conv2d(x, w, b, stride=stride))
    assert torch.equal(ours, plain) and ours.is_contiguous(memory_format=CL)
    go = torch.randn(plain.shape, generator=g)
    inputs = [x, w, b] if x.requires_grad else [w, b]
    for a, r in zip(torch.autograd.grad(ours, inputs, go), torch.autograd.grad(plain, inputs, go), strict=True):
        assert torch.equal(a, r)


def test_encoder_fast_path_equals_the_plain_encoder_with_gradients() -> None:
    enc = Encoder((9, 20, 20), 8, pixels=True)
    init_weights(enc, torch.Generator().manual_seed(1))
    enc.to(memory_format=CL)  # type: ignore[call-overload]
    obs = torch.randint(0, 256, (4, 9, 20, 20), generator=torch.Generator().manual_seed(2), dtype=torch.uint8)
    obs = obs.contiguous(memory_format=CL)
    ours, plain = enc(obs), _plain_encoder(enc, obs)
    assert torch.allclose(ours, plain, atol=1e-5)
    params = list(enc.parameters())
    for a, r in zip(torch.autograd.grad(ours.sum(), params), torch.autograd.grad(plain.sum(), params), strict=True):
        assert torch.allclose(a, r, rtol=1e-4, atol=1e-5)
    with torch.no_grad():  # NCHW input: the plain path, same function
        assert torch.allclose(enc(obs.contiguous()), ours, atol=1e-5)


def test_fused_chain_with_an_owned_gradient_equals_the_plain_chain() -> None:
    """grad_owned lets the inner layer's backward overwrite the gradient the outer one made."""
    g = torch.Generator().manual_seed(3)
    x = torch.randn(3, 8, 15, 15, generator=g).contiguous(memory_format=CL)
    ws = [(torch.randn(8, 8, 3, 3, generator=g) * 0.3).contiguous(memory_format=CL).requires_grad_() for _ in range(2)]
    bs = [torch.randn(8, generator=g).requires_grad_() for _ in range(2)]
    ours = ConvReLU.apply(ConvReLU.apply(x, ws[0], bs[0], 1, True), ws[1], bs[1], 1, False)
    plain = F.relu(F.conv2d(F.relu(F.conv2d(x, ws[0], bs[0])), ws[1], bs[1]))
    assert torch.equal(ours, plain)
    go = torch.randn(plain.shape, generator=g)
    params = ws + bs
    for a, r in zip(torch.autograd.grad(ours, params, go), torch.autograd.grad(plain, params, go), strict=True):
        assert torch.equal(a, r)
