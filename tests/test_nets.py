"""agents/fast.py computes the plain networks' functions: the fused encoder bit for bit where the
kernels allow (else to rounding), the actor's min(Q1, Q2) backward to float rounding; and the named
layers of agents/nets.py let a head grow a layer without breaking anything."""

from __future__ import annotations

import copy

import pytest
import torch
import torch.nn.functional as F

import agents.drqv2
from agents.config import QReduce
from agents.fast import (
    NO_GRAD_CHUNK,
    ConvReLU,
    FastCritic,
    FastEncoder,
    MinOfTwoHeads,
    _fused_conv_relu_ok,
    accelerate,
)
from agents.nets import Critic, Encoder, Head, finish_head, init_weights
from tests.agent_helpers import gen, make_agent, make_batch

CL = torch.channels_last


def _encoders(seed: int = 1) -> tuple[Encoder, Encoder]:
    """(plain, fast): the same weights, the plain module and an accelerated copy."""
    plain = Encoder((9, 20, 20), 8, pixels=True)
    init_weights(plain, torch.Generator().manual_seed(seed))
    fast = copy.deepcopy(plain)
    fast.to(memory_format=CL)  # type: ignore[call-overload]
    fast.__class__ = FastEncoder
    return plain, fast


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
    for a, r in zip(
        torch.autograd.grad(ours, inputs, go), torch.autograd.grad(plain, inputs, go), strict=True
    ):
        assert torch.equal(a, r)


def test_encoder_fast_path_equals_the_plain_encoder_with_gradients() -> None:
    plain, fast = _encoders()
    obs = torch.randint(0, 256, (4, 9, 20, 20), generator=torch.Generator().manual_seed(2), dtype=torch.uint8)
    ours, reference = fast(obs.contiguous(memory_format=CL)), plain(obs)
    assert torch.allclose(ours, reference, atol=1e-5)
    for a, r in zip(torch.autograd.grad(ours.sum(), list(fast.parameters())),
                    torch.autograd.grad(reference.sum(), list(plain.parameters())), strict=True):
        assert torch.allclose(a, r, rtol=1e-4, atol=1e-5)
    with torch.no_grad():  # NCHW input: made channels-last, the same numbers
        assert torch.equal(fast(obs), ours.detach())
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):  # bf16: no fused kernel, same function
        assert torch.allclose(fast(obs).float(), plain(obs).float(), atol=0.05)


def test_the_kept_float_buffer_is_not_overwritten_while_a_graph_holds_it() -> None:
    """Two encodings with gradients before one backward: the second gets a fresh buffer."""
    plain, fast = _encoders()
    g = torch.Generator().manual_seed(4)
    obs = [torch.randint(0, 256, (3, 9, 20, 20), generator=g, dtype=torch.uint8) for _ in range(2)]
    loss = fast(obs[0]).pow(2).sum() + fast(obs[1]).sum()
    grads = torch.autograd.grad(loss, list(fast.parameters()))  # no "modified by an inplace operation"
    expected = torch.autograd.grad(plain(obs[0]).pow(2).sum() + plain(obs[1]).sum(), list(plain.parameters()))
    for a, r in zip(grads, expected, strict=True):
        assert torch.allclose(a, r, rtol=1e-4, atol=1e-4)


def test_a_gradient_free_encoding_in_chunks_equals_the_whole_batch() -> None:
    """Without a graph the CPU encoder runs NO_GRAD_CHUNK rows at a time: the same numbers, bit for bit."""
    _, enc = _encoders()
    n = 2 * NO_GRAD_CHUNK + 5  # two whole chunks and a short one
    obs = torch.randint(0, 256, (n, 9, 20, 20), generator=torch.Generator().manual_seed(3), dtype=torch.uint8)
    whole = enc(obs).detach()  # with grad enabled: one pass over the batch
    with torch.no_grad():
        chunked = enc(obs)
    assert chunked.shape == (n, enc.repr_dim) and torch.equal(chunked, whole)


def test_fused_chain_with_an_owned_gradient_equals_the_plain_chain() -> None:
    """grad_owned lets the inner layer's backward overwrite the gradient the outer one made."""
    g = torch.Generator().manual_seed(3)
    x = torch.randn(3, 8, 15, 15, generator=g).contiguous(memory_format=CL)
    ws = [
        (torch.randn(8, 8, 3, 3, generator=g) * 0.3).contiguous(memory_format=CL).requires_grad_()
        for _ in range(2)
    ]
    bs = [torch.randn(8, generator=g).requires_grad_() for _ in range(2)]
    ours = ConvReLU.apply(ConvReLU.apply(x, ws[0], bs[0], 1, True), ws[1], bs[1], 1, False)
    plain = F.relu(F.conv2d(F.relu(F.conv2d(x, ws[0], bs[0])), ws[1], bs[1]))
    assert torch.equal(ours, plain)
    go = torch.randn(plain.shape, generator=g)
    params = ws + bs
    for a, r in zip(
        torch.autograd.grad(ours, params, go), torch.autograd.grad(plain, params, go), strict=True
    ):
        assert torch.equal(a, r)


def _critic(seed: int = 0, penultimate: str = "none") -> Critic:
    """A plain critic with non-zero biases; `FastCritic` when accelerated (same module, same weights)."""
    critic = Critic(12, 3, 12, 64, penultimate)  # type: ignore[arg-type]
    init_weights(critic, torch.Generator().manual_seed(seed))
    for head in (critic.Q1, critic.Q2):
        finish_head(head, penultimate, 1.0, torch.Generator().manual_seed(seed))  # type: ignore[arg-type]
    with torch.no_grad():  # non-zero biases, so that some ReLUs are off on either side
        for name, p in critic.named_parameters():
            if name.endswith("bias"):
                p.copy_(torch.randn(p.shape, generator=torch.Generator().manual_seed(len(name))) * 0.3)
    return critic


def _fast(critic: Critic) -> Critic:
    fast = copy.deepcopy(critic)
    fast.__class__ = FastCritic
    return fast


def _min_q_and_action_grad(critic: Critic, feature: torch.Tensor,
                           action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    a = action.clone().requires_grad_()
    q = critic.value_for_actor(feature, a, QReduce.min)
    (q.sum() * 0.5 + q.pow(2).sum()).backward()  # a gradient that differs by row
    assert a.grad is not None
    return q.detach(), a.grad


@pytest.mark.parametrize("tied", [False, True])
def test_min_q_backward_through_the_minimum_head_equals_autograd(tied: bool) -> None:
    """Each row's gradient goes through the head that is its minimum; tied heads share it half and half."""
    critic = _critic()
    if tied:
        critic.Q2.load_state_dict(critic.Q1.state_dict())
    g = torch.Generator().manual_seed(1)
    feature, action = torch.randn(40, 12, generator=g), torch.rand(40, 3, generator=g) * 2 - 1
    q1, q2 = critic(feature, action)
    assert tied == bool((q1 == q2).all()) and (tied or 5 < int((q1 < q2).sum()) < 35)
    fast = _fast(critic)
    fast_q, fast_grad = _min_q_and_action_grad(fast, feature, action)
    assert all(p.grad is None and p.requires_grad for p in fast.parameters())  # constants, and thawed after
    plain_q, plain_grad = _min_q_and_action_grad(critic, feature, action)
    assert torch.equal(fast_q, plain_q)
    assert fast_grad.abs().max() > 1e-3
    torch.testing.assert_close(fast_grad, plain_grad, rtol=1e-5, atol=1e-7)


def test_min_q_falls_back_to_autograd_where_the_heads_are_not_plain_or_autocast_is_on() -> None:
    feature, action = torch.randn(8, 12), torch.rand(8, 3)

    def grad_fn(critic: Critic, autocast: bool = False) -> str:
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
            q = _fast(critic).value_for_actor(feature, action.clone().requires_grad_(), QReduce.min)
        assert q.grad_fn is not None
        return q.grad_fn.name()

    assert grad_fn(_critic()) == "MinOfTwoHeadsBackward"
    for penultimate in ("layer_norm", "spectral", "pnorm"):
        assert "MinOfTwoHeads" not in grad_fn(_critic(penultimate=penultimate))
    assert "MinOfTwoHeads" not in grad_fn(_critic(), autocast=True)
    trained = _critic()
    with pytest.raises(RuntimeError, match="no gradient to the heads"):
        params = [p.detach() for head in (trained.Q1, trained.Q2) for layer in (head.fc1, head.fc2, head.out)
                  for p in (layer.weight, layer.bias)]
        params[0].requires_grad_()
        MinOfTwoHeads.apply(torch.randn(8, 15, requires_grad=True), 3, *params).sum().backward()


class DeeperCritic(Critic):
    """drqv2's critic with a third hidden layer in each head: what a researcher adding a layer writes."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        feature_dim, hidden_dim = self.trunk.linear.out_features, self.Q1.fc1.out_features
        action_dim = self.Q1.fc1.in_features - feature_dim
        penultimate = {"Identity": "none", "L2Normalize": "pnorm", "LayerNorm": "layer_norm"}[
            type(self.Q1.penultimate).__name__]
        self.Q1, self.Q2 = (Head(feature_dim + action_dim, hidden_dim, 1, penultimate, hidden_layers=3)  # type: ignore[arg-type]
                            for _ in range(2))


@pytest.mark.parametrize("normalization", ["none", "spectral", "critic_pnorm"])
def test_a_critic_head_with_one_more_layer_trains_checkpoints_and_accelerates(
        monkeypatch: pytest.MonkeyPatch, normalization: str) -> None:
    """Nothing outside agents/nets.py counts layers: init, spectral norm, the fast path, SSL, state dicts."""
    monkeypatch.setattr(agents.drqv2, "Critic", DeeperCritic)
    agents_ = {
        fast: make_agent("pixels", fast=fast, normalization=normalization, ssl_steps=5)
        for fast in (False, True)
    }
    for agent in agents_.values():
        head = agent.nets.critic_target.Q2
        assert isinstance(agent.nets.critic, DeeperCritic) and [n for n, _ in head.named_children()] == [
            "fc1", "relu1", "fc2", "relu2", "fc3", "relu3", "penultimate", "out"]
        assert (normalization == "spectral") == hasattr(head.fc3, "parametrizations")  # the last hidden layer
        assert not hasattr(head.fc2, "parametrizations")
    assert isinstance(agents_[True].nets.critic, FastCritic) and isinstance(
        agents_[True].nets.critic, DeeperCritic
    )
    metrics = {fast: [agent.update(make_batch("pixels", seed=i), 2, gen(i), trace=True) for i in range(2)]
               for fast, agent in agents_.items()}
    for plain, fast in zip(metrics[False], metrics[True], strict=True):
        for key in ("critic_loss", "actor_loss", "mean_q", "q_change", "ssl_loss", "actor_grad_norm"):
            assert fast[key] == pytest.approx(plain[key], rel=1e-4, abs=1e-6), key
    q = agents_[True].nets.critic.value_for_actor(torch.randn(4, agents_[True].nets.encoder.repr_dim),
                                                 torch.rand(4, 2).requires_grad_(), QReduce.min)
    assert (q.grad_fn.name() == "MinOfTwoHeadsBackward") == (normalization == "none")  # 4 Linears a head
    restored = make_agent("pixels", fast=True, init_seed=5, normalization=normalization, ssl_steps=5)
    restored.load_state_dict(agents_[True].state_dict())
    assert all(torch.equal(a, b) for a, b in zip(agents_[True].nets.critic.parameters(),
                                                  restored.nets.critic.parameters(), strict=True))
    assert "Q1.fc3.bias" in agents_[True].state_dict()["nets"]["critic"]


def test_accelerate_keeps_parameters_and_keys_and_leaves_other_devices_alone() -> None:
    plain, fast = make_agent("pixels", ssl_steps=5), make_agent("pixels", ssl_steps=5, fast=True)
    assert type(plain.nets.encoder) is Encoder and type(plain.nets.critic) is Critic
    assert type(fast.nets.encoder) is FastEncoder and type(fast.nets.encoder_target) is FastEncoder
    assert type(fast.nets.critic) is FastCritic and type(fast.nets.critic_target) is Critic
    for name in plain.nets.names():
        ours, theirs = plain.state_dict()["nets"][name], fast.state_dict()["nets"][name]
        assert ours.keys() == theirs.keys() and all(torch.equal(ours[k], theirs[k]) for k in ours)
    states = make_agent("states")
    assert accelerate(states.nets, torch.device("cpu")).encoder is states.nets.encoder
    assert type(states.nets.encoder) is Encoder and type(states.nets.critic) is FastCritic
    other = make_agent("pixels")
    accelerate(other.nets, torch.device("meta"))  # not a CPU: nothing changes
    assert type(other.nets.encoder) is Encoder and type(other.nets.critic) is Critic
