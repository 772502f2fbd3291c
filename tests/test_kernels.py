"""agents/kernels.py computes the modules the reader sees: the fused encoder bit for bit where the
kernels allow (else to rounding) and refused when the encoder is not the one it computes; the actor's
objective through `Critic.forward` itself, whatever it says; a head with one more layer on both."""

from __future__ import annotations

import copy
import math
import warnings
from collections.abc import Iterator

import pytest
import torch
import torch.nn.functional as F

import agents.drqv2
from agents import kernels
from agents.drqv2 import Critic, Encoder, Head
from agents.drqv2_utils import weight_init
from agents.kernels import (
    NO_GRAD_CHUNK,
    ConvReLU,
    CpuEncoder,
    KernelsError,
    _fused_conv_relu_ok,
    choose_kernels,
    constant,
)
from tests.agent_helpers import PIXEL_SHAPE, gen, make_agent, make_batch

CL = torch.channels_last
KERNELS = ["plain", "cpu"]


@pytest.fixture(autouse=True)
def _one_thread() -> Iterator[None]:
    """Tiny networks run fastest on one thread (and the machine's cores are shared); restored after."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _encoders(seed: int = 1) -> tuple[Encoder, CpuEncoder]:
    """(plain, fused): the plain module and the CPU kernel over a copy with the same weights."""
    plain, g = Encoder((9, 20, 20), 8, pixels=True), torch.Generator().manual_seed(seed)
    plain.apply(lambda m: weight_init(m, g))
    return plain, CpuEncoder(copy.deepcopy(plain))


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
    grads = [torch.autograd.grad(out, inputs, go) for out in (ours, plain)]
    for a, r in zip(*grads, strict=True):
        assert torch.equal(a, r)


def test_the_cpu_encoder_equals_the_plain_encoder_with_gradients() -> None:
    plain, fused = _encoders()
    obs = torch.randint(0, 256, (4, 9, 20, 20), generator=torch.Generator().manual_seed(2), dtype=torch.uint8)
    ours, reference = fused(obs.contiguous(memory_format=CL)), plain(obs)
    assert torch.allclose(ours, reference, atol=1e-5)
    for a, r in zip(torch.autograd.grad(ours.sum(), list(fused.encoder.parameters())),
                    torch.autograd.grad(reference.sum(), list(plain.parameters())), strict=True):
        assert torch.allclose(a, r, rtol=1e-4, atol=1e-5)
    with torch.no_grad():  # NCHW input: made channels-last, the same numbers
        assert torch.equal(fused(obs), ours.detach())
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):  # bf16: no fused kernel, same function
        assert torch.allclose(fused(obs).float(), plain(obs).float(), atol=0.05)


def test_the_kept_float_buffer_is_not_overwritten_while_a_graph_holds_it() -> None:
    """Two encodings with gradients before one backward: the second gets a fresh buffer."""
    plain, fused = _encoders()
    g = torch.Generator().manual_seed(4)
    obs = [torch.randint(0, 256, (3, 9, 20, 20), generator=g, dtype=torch.uint8) for _ in range(2)]
    loss = fused(obs[0]).pow(2).sum() + fused(obs[1]).sum()
    grads = torch.autograd.grad(loss, list(fused.encoder.parameters()))  # no "modified by an inplace op"
    expected = torch.autograd.grad(plain(obs[0]).pow(2).sum() + plain(obs[1]).sum(), list(plain.parameters()))
    for a, r in zip(grads, expected, strict=True):
        assert torch.allclose(a, r, rtol=1e-4, atol=1e-4)


def test_a_gradient_free_encoding_in_chunks_equals_the_whole_batch() -> None:
    """Without a graph the CPU encoder runs NO_GRAD_CHUNK rows at a time: the same numbers, bit for bit."""
    _, fused = _encoders()
    n = 2 * NO_GRAD_CHUNK + 5  # two whole chunks and a short one
    obs = torch.randint(0, 256, (n, 9, 20, 20), generator=torch.Generator().manual_seed(3), dtype=torch.uint8)
    whole = fused(obs).detach()  # with grad enabled: one pass over the batch
    with torch.no_grad():
        chunked = fused(obs)
    assert chunked.shape == (n, fused.encoder.repr_dim) and torch.equal(chunked, whole)


def test_fused_chain_with_an_owned_gradient_equals_the_plain_chain() -> None:
    """grad_owned lets the inner layer's backward overwrite the gradient the outer one made."""
    g = torch.Generator().manual_seed(3)
    x = torch.randn(3, 8, 15, 15, generator=g).contiguous(memory_format=CL)
    ws = [(torch.randn(8, 8, 3, 3, generator=g) * 0.3).contiguous(memory_format=CL).requires_grad_()
          for _ in range(2)]
    bs = [torch.randn(8, generator=g).requires_grad_() for _ in range(2)]
    ours = ConvReLU.apply(ConvReLU.apply(x, ws[0], bs[0], 1, True), ws[1], bs[1], 1, False)
    plain = F.relu(F.conv2d(F.relu(F.conv2d(x, ws[0], bs[0])), ws[1], bs[1]))
    assert torch.equal(ours, plain)
    go = torch.randn(plain.shape, generator=g)
    grads = [torch.autograd.grad(out, ws + bs, go) for out in (ours, plain)]
    for a, r in zip(*grads, strict=True):
        assert torch.equal(a, r)


def _critic(seed: int = 0) -> Critic:
    """A critic with non-zero biases, so that some ReLUs are off on either side."""
    critic, g = Critic(12, 3, 12, 64, "none"), torch.Generator().manual_seed(seed)
    critic.apply(lambda m: weight_init(m, g))
    with torch.no_grad():
        for name, p in critic.named_parameters():
            if name.endswith("bias"):
                p.copy_(torch.randn(p.shape, generator=torch.Generator().manual_seed(len(name))) * 0.3)
    return critic


def _min_q_and_action_grad(critic: Critic, feature: torch.Tensor, action: torch.Tensor,
                           cpu: bool) -> tuple[torch.Tensor, torch.Tensor]:
    a = action.clone().requires_grad_()
    with constant(critic) if cpu else torch.enable_grad():
        q1, q2 = critic(feature, a)
    q = torch.min(q1, q2)
    (q.sum() * 0.5 + q.pow(2).sum()).backward()  # a gradient that differs by row
    assert a.grad is not None
    return q.detach(), a.grad


@pytest.mark.parametrize("tied", [False, True])
def test_the_constant_critic_gives_the_actions_gradient_of_autograd(tied: bool) -> None:
    """Each row's gradient goes through the head that is its minimum (the other's rows are skipped);
    tied heads share it half and half; the critic's parameters get none and are trainable after."""
    critic = _critic()
    if tied:
        critic.Q2.load_state_dict(critic.Q1.state_dict())
    g = torch.Generator().manual_seed(1)
    feature, action = torch.randn(40, 12, generator=g), torch.rand(40, 3, generator=g) * 2 - 1
    q1, q2 = critic(feature, action)
    assert tied == bool((q1 == q2).all()) and (tied or 5 < int((q1 < q2).sum()) < 35)
    cpu_q, cpu_grad = _min_q_and_action_grad(critic, feature, action, cpu=True)
    assert all(p.grad is None and p.requires_grad for p in critic.parameters())
    plain_q, plain_grad = _min_q_and_action_grad(critic, feature, action, cpu=False)
    assert torch.equal(cpu_q, plain_q) and cpu_grad.abs().max() > 1e-3
    torch.testing.assert_close(cpu_grad, plain_grad, rtol=1e-5, atol=1e-7)


def test_the_constant_critic_skips_zero_rows_only_where_it_applies() -> None:
    critic, feature, action = _critic(), torch.randn(8, 12), torch.rand(8, 3)

    def grad_fns(autocast: bool = False) -> set[str]:
        a = action.clone().requires_grad_()
        with constant(critic), torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
            q1, _ = critic(feature, a)
        names, stack = set(), [q1.grad_fn]
        while stack:
            fn = stack.pop()
            if fn is not None:
                names.add(fn.name())
                stack.extend(f for f, _ in fn.next_functions)
        return names

    assert "ConstantLinearBackward" in grad_fns()
    assert "ConstantLinearBackward" not in grad_fns(autocast=True)  # bf16: autograd's own linear
    trainable = torch.randn(8, 15, requires_grad=True)
    with constant(critic):  # a Linear whose weight trains is not a constant one
        out = F.linear(trainable, torch.randn(4, 15, requires_grad=True))
    assert out.grad_fn is not None and "ConstantLinear" not in out.grad_fn.name()


class ScaledCritic(Critic):
    """A researcher's edit of Critic.forward: Q times 2."""

    def forward(self, feature: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        q1, q2 = super().forward(feature, action)
        return 2.0 * q1, 2.0 * q2


@pytest.mark.parametrize("mode", ["states", "pixels"])
@pytest.mark.parametrize("actor_q", ["min", "avg"])
def test_an_edit_of_critic_forward_changes_the_actor_loss_identically_on_both_kernels(
        monkeypatch: pytest.MonkeyPatch, mode: str, actor_q: str) -> None:
    """The trap of agents/fast.py: its actor Q never called Critic.forward. Both kernels now do."""
    def agent(edited: bool, kernels_: str) -> agents.drqv2.DrQV2Agent:
        with monkeypatch.context() as patch:
            if edited:
                patch.setattr(agents.drqv2, "Critic", ScaledCritic)
            made = make_agent(mode, kernels=kernels_, actor_q=actor_q)
        assert made.kernels == kernels_ and isinstance(made.critic, ScaledCritic) == edited
        return made

    feature = torch.randn(16, agent(False, "plain").encoder.repr_dim, generator=gen(3))
    actor_loss = {(edited, k): float(agent(edited, k).update_actor(feature, 1000, gen(4))["actor_loss"])
                  for edited in (False, True) for k in KERNELS}
    for k in KERNELS:  # the same weights: the edited critic's Q is twice the plain one
        assert actor_loss[True, k] == pytest.approx(2 * actor_loss[False, k], rel=1e-6)
    assert actor_loss[True, "cpu"] == pytest.approx(actor_loss[True, "plain"], rel=1e-6)
    edited = {k: agent(True, k) for k in KERNELS}
    updates = {k: [a.update(make_batch(mode, seed=i), 1000, gen(i), trace=True)["actor_loss"]
                   for i in range(2)] for k, a in edited.items()}
    assert updates["cpu"] == pytest.approx(updates["plain"], rel=1e-5, abs=1e-7)


class ShiftedEncoder(Encoder):
    """A researcher's edit of Encoder.forward: obs/127.5 - 1 instead of obs/255 - 0.5."""

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return super().forward(obs * 2.0 - 127.5)


def test_an_encoder_the_cpu_kernels_do_not_compute_is_refused_on_cpu_and_plain_on_auto(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(agents.drqv2, "Encoder", ShiftedEncoder)
    with pytest.raises(KernelsError, match=r"kernels: cpu cannot run this agent: ShiftedEncoder.forward "
                                           r"computes other values than CpuEncoder.*use kernels: plain"):
        make_agent("pixels", kernels="cpu")
    kernels._warned.clear()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        agent = make_agent("pixels", kernels="auto")
    assert agent.kernels == "plain" and agent.encode is agent.encoder
    assert [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)] == [
        "kernels auto: plain, since ShiftedEncoder.forward computes other values than CpuEncoder (edited?)"]
    plain = make_agent("pixels", kernels="plain")
    assert agent.update(make_batch("pixels"), 1000, gen(), trace=False) == plain.update(
        make_batch("pixels"), 1000, gen(), trace=False)
    states = make_agent("states", kernels="cpu")  # a state encoder runs as it is: nothing to refuse
    assert states.kernels == "cpu" and states.encode is states.encoder


def test_a_gradient_only_edit_and_other_layers_are_refused_too() -> None:
    class HalfGradient(Encoder):
        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            out = super().forward(obs)
            return 0.5 * out + (0.5 * out).detach()  # same values, half the gradient

    encoder, g = HalfGradient(PIXEL_SHAPE, 8, pixels=True), gen(0)
    encoder.apply(lambda m: weight_init(m, g))
    with pytest.raises(KernelsError, match="HalfGradient.forward has other gradients than CpuEncoder"):
        choose_kernels("cpu", torch.device("cpu"), encoder, PIXEL_SHAPE)
    padded = Encoder(PIXEL_SHAPE, 8, pixels=True)
    padded.net[2].padding = (1, 1)
    with pytest.raises(KernelsError, match="Encoder.net is not the stack of unpadded Conv2d-ReLU pairs"):
        choose_kernels("cpu", torch.device("cpu"), padded, PIXEL_SHAPE)
    with pytest.raises(KernelsError, match="the agent's device is meta"):
        choose_kernels("cpu", torch.device("meta"), padded, PIXEL_SHAPE)
    assert choose_kernels("auto", torch.device("meta"), padded, PIXEL_SHAPE) == "plain"
    with pytest.raises(KernelsError, match="kernels: expected one of auto, plain, cpu, found 'fast'"):
        choose_kernels("fast", torch.device("cpu"), padded, PIXEL_SHAPE)


# each switch of the paper away from its default (and all at once): the two kernels train alike
SWITCH_CASES: dict[str, dict[str, object]] = {
    **{n: {"normalization": n}
       for n in ("actor_pnorm", "critic_pnorm", "both_pnorm", "layer_norm", "spectral")},
    "output_norm": {"normalization": "output_norm", "output_norm_beta": 0.05},
    "action_penalty": {"action_penalty": 0.1}, "lr_warmup": {"lr_warmup_steps": 3000},
    "scale_down": {"final_layer_scale": 0.01}, "grad_clip": {"grad_clip_norm": 1e-3},
    "ssl": {"ssl_steps": "all", "ssl_head_dim": 16}, "avg_critic": {"critic_target_q": "avg"},
    "ssl_square": {"ssl_steps": "all", "ssl_head_dim": 16, "ssl_objective": "square"},
    "ssl_adjacent": {"ssl_steps": "all", "ssl_head_dim": 16, "ssl_pair": "adjacent"},
    "avg_actor": {"actor_q": "avg"}, "asymmetric": {"critic_target_q": "avg", "actor_q": "min"},
    "bf16": {"precision": "bf16"},
    "all": {"normalization": "both_pnorm", "action_penalty": 1e-2, "lr_warmup_steps": 3000,
            "final_layer_scale": 0.01, "grad_clip_norm": 1.0, "ssl_steps": "all", "critic_target_q": "avg",
            "ssl_pair": "adjacent", "ssl_objective": "square"},
}


@pytest.mark.filterwarnings("ignore:precision bf16 on a:RuntimeWarning")
@pytest.mark.parametrize("case", list(SWITCH_CASES))
def test_every_switch_trains_equal_to_rounding_on_both_kernels(case: str) -> None:
    """Two traced updates (every TraceRecord metric, then the networks) of each switch on `plain`
    and `cpu`: equal to float32 rounding (bf16: the losses and actions to bf16 rounding).
    Pixels: both kernels' pieces act (the fused encoder, the constant critic); tests/test_modifications.py
    checks each switch's numbers by hand on each kernel, states and pixels."""
    mode = "pixels"
    overrides = SWITCH_CASES[case]
    agents = {k: make_agent(mode, kernels=k, **overrides) for k in KERNELS}
    assert [a.kernels for a in agents.values()] == KERNELS
    bf16 = overrides.get("precision") == "bf16"
    rel, abs_ = (5e-2, 2e-3) if bf16 else (1e-4, 1e-6)
    for i in range(2):
        batch = make_batch(mode, seed=i, adjacent=overrides.get("ssl_pair") == "adjacent")
        plain, cpu = (a.update(batch, 1000 + i, gen(i), trace=True) for a in agents.values())
        assert plain.keys() == cpu.keys()
        # bf16: the values the bf16-vs-fp32 test compares (a gradient of tiny Q values is not bf16-stable)
        for key in ("critic_loss", "mean_q", "mean_abs_action", "pre_tanh_norm") if bf16 else plain:
            assert cpu[key] == pytest.approx(plain[key], rel=rel, abs=abs_, nan_ok=True), (case, i, key)
    nets = [a.state_dict()["nets"] for a in agents.values()]
    for name in nets[0]:
        for key, value in nets[0][name].items():
            torch.testing.assert_close(nets[1][name][key], value, rtol=rel, atol=abs_)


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
def test_a_critic_head_with_one_more_layer_trains_and_checkpoints_on_both_kernels(
        monkeypatch: pytest.MonkeyPatch, normalization: str) -> None:
    """Nothing outside agents/drqv2.py counts layers: init, spectral norm, the kernels, SSL, state dicts."""
    monkeypatch.setattr(agents.drqv2, "Critic", DeeperCritic)
    agents_ = {k: make_agent("pixels", kernels=k, normalization=normalization, ssl_steps=5) for k in KERNELS}
    for agent in agents_.values():
        head = agent.critic_target.Q2
        assert isinstance(agent.critic, DeeperCritic) and [n for n, _ in head.named_children()] == [
            "fc1", "relu1", "fc2", "relu2", "fc3", "relu3", "penultimate", "out"]
        assert (normalization == "spectral") == hasattr(head.fc3, "parametrizations")  # the last hidden layer
        assert not hasattr(head.fc2, "parametrizations")
    metrics = {k: [agent.update(make_batch("pixels", seed=i), 2, gen(i), trace=True) for i in range(2)]
               for k, agent in agents_.items()}
    for plain, cpu in zip(metrics["plain"], metrics["cpu"], strict=True):
        for key in ("critic_loss", "actor_loss", "mean_q", "q_change", "ssl_loss", "actor_grad_norm"):
            assert cpu[key] == pytest.approx(plain[key], rel=1e-4, abs=1e-6), key
    restored = make_agent("pixels", kernels="plain", init_seed=5, normalization=normalization, ssl_steps=5)
    restored.load_state_dict(agents_["cpu"].state_dict())
    assert all(torch.equal(a, b) for a, b in zip(agents_["cpu"].critic.parameters(),
                                                  restored.critic.parameters(), strict=True))
    assert "Q1.fc3.bias" in agents_["cpu"].state_dict()["nets"]["critic"]


def test_the_kernels_keep_parameters_and_state_dict_keys_and_swap_no_class() -> None:
    plain, cpu = (make_agent("pixels", ssl_steps=5, kernels=k) for k in KERNELS)
    assert plain.kernels == "plain" and cpu.kernels == "cpu"
    for name in plain.names:
        assert type(getattr(plain, name)) is type(getattr(cpu, name))
        ours, theirs = plain.state_dict()["nets"][name], cpu.state_dict()["nets"][name]
        assert ours.keys() == theirs.keys() and all(torch.equal(ours[k], theirs[k]) for k in ours)
    assert isinstance(cpu.encode, CpuEncoder) and cpu.encode.encoder is cpu.encoder
    assert isinstance(cpu.encode_target, CpuEncoder) and cpu.encode_target.encoder is cpu.encoder_target
    assert plain.encode is plain.encoder and plain.encode_target is plain.encoder_target
    assert not math.isnan(cpu.update(make_batch("pixels"), 2, gen(), trace=True)["ssl_loss"])
