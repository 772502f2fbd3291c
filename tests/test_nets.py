"""The fast CPU paths compute the same function as the plain layers: the encoder's bit for bit,
the actor's min(Q1, Q2) backward to float rounding."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from agents.nets import (
    NO_GRAD_CHUNK,
    ConvReLU,
    Critic,
    Encoder,
    MinOfTwoHeads,
    _fused_conv_relu_ok,
    finish_head,
    init_weights,
)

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


def test_a_gradient_free_encoding_in_chunks_equals_the_whole_batch() -> None:
    """Without a graph the CPU encoder runs NO_GRAD_CHUNK rows at a time: the same numbers, bit for bit."""
    enc = Encoder((9, 20, 20), 8, pixels=True)
    init_weights(enc, torch.Generator().manual_seed(1))
    enc.to(memory_format=CL)  # type: ignore[call-overload]
    n = 2 * NO_GRAD_CHUNK + 5  # two whole chunks and a short one
    obs = torch.randint(0, 256, (n, 9, 20, 20), generator=torch.Generator().manual_seed(3), dtype=torch.uint8)
    x = obs.float().contiguous(memory_format=CL)
    whole = enc(x).detach()  # with grad enabled: one pass over the batch
    with torch.no_grad():
        chunked = enc(x)
    assert chunked.shape == (n, enc.repr_dim) and torch.equal(chunked, whole)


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


def _critic(seed: int = 0, penultimate: str = "none") -> Critic:
    critic = Critic(12, 3, 12, 64, penultimate)  # type: ignore[arg-type]
    init_weights(critic, torch.Generator().manual_seed(seed))
    for head in (critic.Q1, critic.Q2):
        finish_head(head, penultimate, 1.0, torch.Generator().manual_seed(seed))  # type: ignore[arg-type]
    with torch.no_grad():  # non-zero biases, so that some ReLUs are off on either side
        for name, p in critic.named_parameters():
            if name.endswith("bias"):
                p.copy_(torch.randn(p.shape, generator=torch.Generator().manual_seed(len(name))) * 0.3)
    return critic


def _min_q_and_action_grad(critic: Critic, feature: torch.Tensor, action: torch.Tensor,
                           fast: bool) -> tuple[torch.Tensor, torch.Tensor]:
    a = action.clone().requires_grad_()
    q = critic.min_q(feature, a) if fast else torch.min(*critic(feature, a))
    (q.sum() * 0.5 + q.pow(2).sum()).backward()  # a gradient that differs by row
    assert a.grad is not None
    return q.detach(), a.grad


@pytest.mark.parametrize("tied", [False, True])
def test_min_q_backward_through_the_minimum_head_equals_autograd(tied: bool) -> None:
    """Each row's gradient goes through the head that is its minimum; tied heads share it half and half."""
    critic = _critic().requires_grad_(False)
    if tied:
        critic.Q2.load_state_dict(critic.Q1.state_dict())
    g = torch.Generator().manual_seed(1)
    feature, action = torch.randn(40, 12, generator=g), torch.rand(40, 3, generator=g) * 2 - 1
    q1, q2 = critic(feature, action)
    assert tied == bool((q1 == q2).all()) and (tied or 5 < int((q1 < q2).sum()) < 35)
    fast_q, fast_grad = _min_q_and_action_grad(critic, feature, action, fast=True)
    plain_q, plain_grad = _min_q_and_action_grad(critic, feature, action, fast=False)
    assert torch.equal(fast_q, plain_q)
    assert fast_grad.abs().max() > 1e-3
    torch.testing.assert_close(fast_grad, plain_grad, rtol=1e-5, atol=1e-7)


def test_min_q_falls_back_to_autograd_where_the_heads_need_gradients_or_change() -> None:
    feature, action = torch.randn(8, 12), torch.rand(8, 3)
    trained = _critic()
    q = trained.min_q(feature, action)
    assert q.grad_fn is not None and q.grad_fn.name() != "MinOfTwoHeadsBackward"
    q.sum().backward()
    assert trained.Q1[2].weight.grad is not None  # the critic's parameters got their gradient
    for penultimate in ("layer_norm", "spectral", "pnorm"):
        frozen = _critic(penultimate=penultimate).requires_grad_(False)
        q = frozen.min_q(feature, action.clone().requires_grad_())
        assert q.grad_fn is not None and "MinOfTwoHeads" not in q.grad_fn.name()
    frozen = _critic().requires_grad_(False)
    assert frozen.min_q(feature, action.clone().requires_grad_()).grad_fn.name() == "MinOfTwoHeadsBackward"
    with pytest.raises(RuntimeError, match="no gradient to the heads"):
        params = [p.detach().requires_grad_() for p in (trained.Q1[0].weight, trained.Q1[0].bias)]
        rest = [p.detach() for head in (trained.Q1, trained.Q2) for i in (0, 2, 5)
                for p in (head[i].weight, head[i].bias)][2:]
        x = torch.randn(8, 15, requires_grad=True)
        MinOfTwoHeads.apply(x, *params, *rest).sum().backward()
