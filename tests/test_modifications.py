"""Each paper modification of AgentConfig, checked numerically on tiny hand-built cases."""

from __future__ import annotations

import math
import re
import sys
from pathlib import Path
from typing import Any

import pytest
import torch

from agents.drqv2 import Actor, DrQV2Agent, Head
from agents.drqv2_utils import L2Normalize, byol_loss, byol_square_loss
from tests import agent_helpers
from tests.agent_helpers import ACTION_DIM, clone_gen, gen, make_agent, make_batch

STEP = 1000
KERNELS = ["plain", "cpu"]


@pytest.fixture(autouse=True, params=KERNELS)
def kernels(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """Every test here runs on both kernels (agents/kernels.py): each switch's numbers hold on each."""
    def on_kernels(*args: Any, **kwargs: Any) -> DrQV2Agent:
        agent = agent_helpers.make_agent(*args, kernels=request.param, **kwargs)
        assert agent.kernels == request.param
        return agent

    monkeypatch.setattr(sys.modules[__name__], "make_agent", on_kernels)
    return str(request.param)


def _capture(module: torch.nn.Module) -> list[torch.Tensor]:
    out: list[torch.Tensor] = []
    module.register_forward_hook(lambda _m, _i, o: out.append(o.detach()))
    return out


@pytest.mark.parametrize(("normalization", "actor_on", "critic_on"), [
    ("actor_pnorm", True, False), ("critic_pnorm", False, True), ("both_pnorm", True, True)])
def test_penultimate_normalisation_gives_unit_norm_features_and_keeps_the_trunk(
        normalization: str, actor_on: bool, critic_on: bool) -> None:
    agent, base = make_agent("pixels", normalization=normalization), make_agent("pixels")
    heads = [(agent.actor.policy, actor_on), (agent.critic.Q1, critic_on),
             (agent.critic.Q2, critic_on), (agent.critic_target.Q1, critic_on)]
    for head, on in heads:
        assert isinstance(head.penultimate, L2Normalize) == on
    captured = [_capture(head.penultimate) for head, _ in heads]
    before = _capture(agent.actor.policy.relu2)  # the last hidden ReLU
    trunks = [_capture(agent.actor.trunk), _capture(base.actor.trunk)]
    agent.update(make_batch("pixels"), STEP, gen(), trace=False)
    base.update(make_batch("pixels"), STEP, gen(), trace=False)
    for (_, on), outs in zip(heads, captured, strict=True):
        norms = outs[0].norm(dim=-1)
        assert torch.allclose(norms, torch.ones_like(norms), atol=1e-5) == on
    if actor_on:
        x = before[0]
        assert torch.allclose(captured[0][0], x / x.norm(dim=-1, keepdim=True), atol=1e-6)  # no mean, no gain
    assert torch.equal(trunks[0][0], trunks[1][0])  # same init: the trunk is unchanged


def test_layer_norm_at_the_penultimate_place() -> None:
    agent = make_agent(normalization="layer_norm")
    for head in (agent.actor.policy, agent.critic.Q1, agent.critic.Q2):
        assert isinstance(head.penultimate, torch.nn.LayerNorm)
    out = _capture(agent.actor.policy.penultimate)
    agent.update(make_batch(), STEP, gen(), trace=False)
    assert torch.allclose(out[0].mean(-1), torch.zeros(16), atol=1e-5)


def test_spectral_norm_of_the_penultimate_layer_is_near_one_after_updates() -> None:
    agent = make_agent(normalization="spectral", lr=1e-2)
    for i in range(5):
        agent.update(make_batch(seed=i), STEP, gen(i), trace=False)
    for head in (agent.actor.policy, agent.critic.Q1, agent.critic.Q2):
        head.eval()
        sigma = torch.linalg.matrix_norm(head.fc2.weight.detach(), ord=2)
        assert sigma == pytest.approx(1.0, abs=0.05)
        raw = torch.linalg.matrix_norm(head.fc2.parametrizations.weight.original.detach(), ord=2)
        assert abs(float(raw) - 1.0) > 0.1  # orthogonal init starts at 1; training moved the raw weight
    # the spectral-norm vectors come from the init generator; the global RNG is untouched
    state = torch.random.get_rng_state()
    a, b = make_agent(normalization="spectral"), make_agent(normalization="spectral")
    assert torch.equal(torch.random.get_rng_state(), state)
    assert torch.equal(
        a.critic.Q1.fc2.parametrizations.weight[0]._u, b.critic.Q1.fc2.parametrizations.weight[0]._u
    )


def test_output_norm_divides_the_pre_tanh_mean_by_g_when_g_at_least_one() -> None:
    torch.manual_seed(0)  # module construction only; values below are recomputed by hand
    actor = Actor(4, 3, 4, 8, "none", output_norm_beta=0.5)
    actor.policy.out.weight.data.mul_(20.0)
    x = torch.randn(32, 4)
    normed = actor(x)
    actor.output_norm_beta = None
    raw = actor(x)
    g = raw.abs().mean(-1, keepdim=True) / 0.5
    expected = torch.where(g >= 1, raw / g, raw)
    assert torch.allclose(normed, expected)
    big = (g >= 1).squeeze(-1)
    assert big.any() and (~big).any()
    assert torch.allclose(normed[big].abs().mean(-1), torch.full((int(big.sum()),), 0.5), atol=1e-6)
    agent = make_agent(normalization="output_norm", output_norm_beta=0.7)
    assert agent.actor.output_norm_beta == 0.7 and make_agent().actor.output_norm_beta is None


def _actor_loss(agent: DrQV2Agent, feature: torch.Tensor, g: torch.Generator) -> float:
    return float(agent.update_actor(feature, STEP, g)["actor_loss"])


def test_action_penalty_adds_lambda_times_mean_squared_pre_tanh() -> None:
    lam = 0.25
    agent, base = make_agent(action_penalty=lam), make_agent()
    feature = torch.randn(16, agent.encoder.repr_dim, generator=gen(3))
    with torch.no_grad():
        pre = agent.actor(feature)
    penalty = lam * float(pre.pow(2).mean())  # mean over action dims and batch (the authors' convention)
    assert _actor_loss(agent, feature, gen(4)) == pytest.approx(_actor_loss(base, feature, gen(4)) + penalty,
                                                                rel=1e-6)


def _expected_actor_loss(agent: DrQV2Agent, feature: torch.Tensor, g: torch.Generator, reduce: str) -> float:
    with torch.no_grad():
        mu = torch.tanh(agent.actor(feature))
        noise = torch.randn(mu.shape, generator=clone_gen(g))
        action = (mu + (noise * agent.config.stddev_schedule(STEP)).clamp(-0.3, 0.3)).clamp(
            -1 + 1e-6, 1 - 1e-6
        )
        q1, q2 = agent.critic(feature, action)
    q = torch.min(q1, q2) if reduce == "min" else (q1 + q2) / 2
    return -float(q.mean())


def _expected_critic_loss(agent: DrQV2Agent, batch, g: torch.Generator, reduce: str) -> float:  # noqa: ANN001
    with torch.no_grad():
        feat, nfeat = agent.encoder(batch.obs), agent.encoder(batch.next_obs)
        mu = torch.tanh(agent.actor(nfeat))
        noise = torch.randn(mu.shape, generator=clone_gen(g))
        nact = (mu + (noise * agent.config.stddev_schedule(STEP)).clamp(-0.3, 0.3)).clamp(-1 + 1e-6, 1 - 1e-6)
        t1, t2 = agent.critic_target(nfeat, nact)
        v = torch.min(t1, t2) if reduce == "min" else (t1 + t2) / 2
        target = batch.reward + batch.discount * v
        q1, q2 = agent.critic(feat, batch.action)
    return float(((q1 - target) ** 2).mean() + ((q2 - target) ** 2).mean())


@pytest.mark.parametrize(
    ("target_q", "actor_q"), [("min", "min"), ("avg", "min"), ("min", "avg"), ("avg", "avg")]
)
def test_q_reduction_in_the_critic_target_and_the_actor_loss(target_q: str, actor_q: str) -> None:
    """("avg", "min") is the paper's asymmetrically clipped double Q."""
    agent = make_agent(critic_target_q=target_q, actor_q=actor_q)
    # make the two heads disagree so min and avg differ
    agent.critic.Q2.out.bias.data.fill_(1.0)
    agent.critic_target.Q2.out.bias.data.fill_(1.0)
    batch = make_batch()
    g = gen(5)
    expected = _expected_critic_loss(agent, batch, g, target_q)
    other = _expected_critic_loss(agent, batch, g, "avg" if target_q == "min" else "min")
    assert abs(expected - other) > 1e-3
    assert agent.update(batch, STEP, g, trace=False)["critic_loss"] == pytest.approx(expected, rel=1e-6)
    feature = torch.randn(16, agent.encoder.repr_dim, generator=gen(6))
    g = gen(7)
    expected = _expected_actor_loss(agent, feature, g, actor_q)
    assert (
        abs(expected - _expected_actor_loss(agent, feature, g, "avg" if actor_q == "min" else "min")) > 1e-3
    )
    assert _actor_loss(agent, feature, g) == pytest.approx(expected, rel=1e-6)


def test_lr_warmup_is_linear_from_zero_over_the_first_agent_steps() -> None:
    """lr_warmup_steps counts agent steps (the `step` every update gets), not updates: with an update
    every 2 steps the updates at steps 2, 4, 6, ... of a 8-step warmup use 1/4, 1/2, 3/4, then the full lr.
    Counting updates instead (the old lr_warmup_updates) would give 1/8, 2/8, ..."""
    agent = make_agent(lr=1e-3, lr_warmup_steps=8)
    lrs = [
        agent.update(make_batch(seed=i), step, gen(i), trace=True)["lr"]
        for i, step in enumerate(range(2, 13, 2))
    ]
    assert lrs == pytest.approx([2.5e-4, 5e-4, 7.5e-4, 1e-3, 1e-3, 1e-3])
    for opt in agent.opts.values():
        assert opt.param_groups[0]["lr"] == pytest.approx(1e-3)
    assert make_agent(lr=1e-3).update(make_batch(), STEP, gen(), trace=True)["lr"] == 1e-3


def _norm(module: torch.nn.Module) -> float:
    return float(torch.linalg.vector_norm(torch.stack([p.grad.norm() for p in module.parameters()])))


def test_grad_clip_bounds_each_group_at_the_threshold() -> None:
    clip = 1e-3
    agent = make_agent("pixels", grad_clip_norm=clip)
    m = agent.update(make_batch("pixels"), STEP, gen(), trace=True)
    # gradients stay in .grad until the next update zeroes them
    for module in (agent.actor, agent.critic, agent.encoder):
        assert _norm(module) == pytest.approx(clip, rel=1e-3)
    assert (
        m["actor_grad_norm"] > 10 * clip
        and m["critic_grad_norm"] > 10 * clip
        and m["encoder_grad_norm"] > clip
    )
    assert m["actor_grad_norm_clipped"] == pytest.approx(clip, rel=1e-3)
    loose = make_agent("pixels", grad_clip_norm=1e6).update(make_batch("pixels"), STEP, gen(), trace=True)
    unclipped = make_agent("pixels").update(make_batch("pixels"), STEP, gen(), trace=True)
    assert repr(loose) == repr(unclipped)  # a threshold above the norm changes nothing
    assert m["critic_grad_norm"] == unclipped["critic_grad_norm"]  # norms are traced before clipping


def test_scale_down_multiplies_final_layers_at_init() -> None:
    agent, base = make_agent(final_layer_scale=0.01), make_agent()
    for name in ("actor", "critic", "critic_target"):
        for ours, theirs in zip(
            getattr(agent, name).modules(), getattr(base, name).modules(), strict=True
        ):
            if isinstance(ours, Head):  # policy MLP / Q head
                assert torch.equal(ours.out.weight, 0.01 * theirs.out.weight)
                assert torch.equal(ours.fc1.weight, theirs.fc1.weight)
    assert torch.equal(agent.actor.trunk.linear.weight, base.actor.trunk.linear.weight)


def test_byol_loss_on_a_hand_computed_case() -> None:
    online = torch.tensor([[3.0, 0.0], [0.0, 2.0]])
    target = torch.tensor([[1.0, 1.0], [0.0, -5.0]])
    assert float(byol_loss(online, target)) == pytest.approx(-(1 / math.sqrt(2) - 1) / 2)


def test_ssl_loss_and_moving_average_encoder() -> None:
    agent = make_agent("pixels", ssl_steps=3)
    nets = agent
    assert nets.ssl_head is not None and nets.encoder_target is not None and "ssl_head" in agent.opts
    for p, q in zip(nets.encoder.parameters(), nets.encoder_target.parameters(), strict=True):
        assert torch.equal(p, q)
    batch, g = make_batch("pixels"), gen(2)
    aug_g = clone_gen(g)
    obs, next_obs = agent.aug(batch.obs, aug_g), agent.aug(batch.next_obs, aug_g)
    with torch.no_grad():
        online = nets.ssl_head(nets.critic.trunk.linear(nets.encoder(obs)))
        target = nets.critic_target.trunk.linear(nets.encoder_target(next_obs))
        expected = -torch.nn.functional.cosine_similarity(online, target, dim=-1).mean()
    old_target = [p.clone() for p in nets.encoder_target.parameters()]
    head_before = [p.clone() for p in nets.ssl_head.parameters()]
    m = agent.update(batch, 2, g, trace=True)
    assert m["ssl_loss"] == pytest.approx(float(expected), rel=1e-5)
    for old, p, t in zip(
        old_target, nets.encoder.parameters(), nets.encoder_target.parameters(), strict=True
    ):
        assert torch.allclose(t, 0.99 * old + 0.01 * p, atol=1e-7)
    assert any(not torch.equal(a, b) for a, b in zip(head_before, nets.ssl_head.parameters(), strict=True))
    frozen = [p.clone() for p in nets.encoder_target.parameters()]
    m = agent.update(batch, 3, gen(3), trace=True)  # step 3 >= ssl_steps: off
    assert math.isnan(m["ssl_loss"])
    assert all(torch.equal(a, b) for a, b in zip(frozen, nets.encoder_target.parameters(), strict=True))
    assert not math.isnan(
        make_agent(ssl_steps="all").update(make_batch(), 10**7, gen(), trace=True)["ssl_loss"]
    )


def test_byol_square_loss_is_two_minus_two_cos_on_hand_computed_vectors() -> None:
    """cos((3,4),(4,3)) = 24/25 and |(.6,.8) - (.8,.6)|^2 = .08 = 2 - 2 * .96; cos((1,0),(0,-2)) = 0 and
    |(1,0) - (0,-1)|^2 = 2. The square loss's gradient is twice the cosine loss's."""
    online = torch.tensor([[3.0, 4.0], [1.0, 0.0]], requires_grad=True)
    target = torch.tensor([[4.0, 3.0], [0.0, -2.0]])
    cosine, square = byol_loss(online, target), byol_square_loss(online, target)
    assert float(cosine) == pytest.approx(-(0.96 + 0.0) / 2)
    assert float(square) == pytest.approx((0.08 + 2.0) / 2)
    assert float(square) == pytest.approx(2 + 2 * float(cosine))
    (g_cos,) = torch.autograd.grad(cosine, online)
    (g_square,) = torch.autograd.grad(square, online)
    torch.testing.assert_close(g_square, 2 * g_cos)


@pytest.mark.parametrize("mode", ["states", "pixels"])
@pytest.mark.parametrize(("pair", "objective"), [("nstep", "square"), ("adjacent", "cosine"),
                                                 ("adjacent", "square")])
def test_ssl_pair_and_objective_as_the_papers_text_has_them(mode: str, pair: str, objective: str) -> None:
    """ssl_pair adjacent: the target encodes the batch's adjacent_obs (augmented after obs and next
    obs), not next_obs; ssl_objective square: 2 - 2 cos, where the default is -cos."""
    agent = make_agent(mode, ssl_steps=3, ssl_pair=pair, ssl_objective=objective)
    batch, g = make_batch(mode, adjacent=True), gen(2)
    aug_g = clone_gen(g)
    def aug(x: torch.Tensor) -> torch.Tensor:
        return agent.aug(x, aug_g) if agent.aug is not None else x
    obs, next_obs = aug(batch.obs), aug(batch.next_obs)
    assert batch.adjacent_obs is not None
    paired = aug(batch.adjacent_obs) if pair == "adjacent" else next_obs
    with torch.no_grad():
        online = agent.ssl_head(agent.critic.trunk.linear(agent.encoder(obs)))
        def cos(other: torch.Tensor) -> float:
            target = agent.critic_target.trunk.linear(agent.encoder_target(other))
            return float(torch.nn.functional.cosine_similarity(online, target, dim=-1).mean())
        expected = -cos(paired) if objective == "cosine" else 2 - 2 * cos(paired)
    if pair == "adjacent":  # the adjacent pair is another loss than the n-step one
        assert abs(cos(paired) - cos(next_obs)) > 1e-4
    assert agent.update(batch, 2, g, trace=True)["ssl_loss"] == pytest.approx(expected, rel=1e-5, abs=1e-6)
    assert math.isnan(agent.update(batch, 3, gen(3), trace=True)["ssl_loss"])  # off after ssl_steps


def test_ssl_pair_adjacent_without_the_adjacent_obs_is_refused() -> None:
    batch = make_batch("pixels")
    with pytest.raises(ValueError, match="ssl_pair adjacent: the batch has no adjacent_obs"):
        make_agent("pixels", ssl_steps=3, ssl_pair="adjacent").update(batch, 2, gen(), trace=False)


def test_pretrained_encoder_is_copied_exactly_and_its_lr_scaled() -> None:
    source = make_agent("pixels", init_seed=7)
    source.update(make_batch("pixels"), STEP, gen(), trace=False)
    agent = make_agent(
        "pixels", lr=1e-3, encoder_init="pretrained", pretrained_encoder_lr_scale=0.1, ssl_steps=5
    )
    actor_before = [p.clone() for p in agent.actor.parameters()]
    agent.load_pretrained_encoder(source.encoder_state())
    for name, value in source.encoder_state().items():
        assert torch.equal(agent.encoder.state_dict()[name], value)
        assert torch.equal(agent.encoder_target.state_dict()[name], value)
    assert all(torch.equal(a, b) for a, b in zip(actor_before, agent.actor.parameters(), strict=True))
    assert agent.opts["encoder"].param_groups[0]["lr"] == pytest.approx(1e-4)
    agent.update(make_batch("pixels"), STEP, gen(), trace=False)
    assert agent.opts["encoder"].param_groups[0]["lr"] == pytest.approx(1e-4)
    assert agent.opts["critic"].param_groups[0]["lr"] == pytest.approx(1e-3)
    with pytest.raises(ValueError, match="encoder_init"):
        make_agent("pixels").load_pretrained_encoder(source.encoder_state())


@pytest.mark.parametrize("mode", ["states", "pixels"])
@pytest.mark.parametrize("normalization", ["both_pnorm", "spectral", "output_norm"])
def test_every_switch_at_once_completes(mode: str, normalization: str) -> None:
    agent = make_agent(mode, normalization=normalization, action_penalty=1e-6, lr_warmup_steps=3,
                       final_layer_scale=0.01, grad_clip_norm=1.0, ssl_steps=2, critic_target_q="avg",
                       actor_q="min", encoder_init="pretrained", pretrained_encoder_lr_scale=0.1,
                       precision="bf16" if normalization == "both_pnorm" else "fp32")
    agent.load_pretrained_encoder(make_agent(mode, init_seed=3).encoder_state())
    g, base_lr = gen(0), agent.config.lr
    for step in range(4):
        m = agent.update(make_batch(mode, seed=step), step, g, trace=True)
        assert all(math.isfinite(v) for k, v in m.items() if not (k == "ssl_loss" and step >= 2))
        # together, each switch still does what it does alone: the warmup's lr, SSL on for ssl_steps,
        # every network's gradient clipped, the pretrained encoder's lr scaled
        assert m["lr"] == pytest.approx(base_lr * min(1.0, step / 3))
        assert math.isfinite(m["ssl_loss"]) == (step < 2)
        for module in (agent.actor, agent.critic, agent.encoder):
            assert _norm(module) <= 1.0 * (1 + 1e-4)
        encoder_lr, critic_lr = (agent.opts[n].param_groups[0]["lr"] for n in ("encoder", "critic"))
        assert encoder_lr == pytest.approx(0.1 * critic_lr)
    assert agent.act(make_batch(mode).obs[0].numpy(), 100, False, g).shape == (ACTION_DIM,)


SWITCHES = ["normalization", "output_norm_beta", "action_penalty", "lr_warmup_steps", "final_layer_scale",
            "grad_clip_norm", "ssl_steps", "ssl_head_dim", "ssl_pair", "ssl_objective", "encoder_init",
            "pretrained_encoder_lr_scale", "critic_target_q", "actor_q", "precision", "device"]


def test_each_switch_is_read_in_exactly_one_function() -> None:
    """Every module of agents/ and varstudy/ (not a chosen few): a switch read anywhere else fails this.
    AgentConfig's own methods read a field as `self.FIELD` (its checks, in __post_init__, do not count)."""
    root = Path(__file__).resolve().parent.parent
    functions: list[tuple[str, str]] = []  # (where, body)
    for path in sorted([*root.joinpath("agents").rglob("*.py"), *root.joinpath("varstudy").rglob("*.py")]):
        for body in re.split(r"\n\s*def ", path.read_text())[1:]:
            functions.append((f"{path.relative_to(root)}:{body.split('(')[0]}", body))
    assert len(functions) > 500  # the scan sees the whole tree
    for field in SWITCHES:
        readers = [where for where, body in functions
                   if re.search(rf"\b(?:config|cfg)(?:\.agent)?\.{field}\b", body)
                   or (where.startswith("agents/config.py") and not where.endswith("__post_init__")
                       and re.search(rf"\bself\.{field}\b", body))]
        assert len(readers) == 1, (field, readers)


def test_each_switch_is_read_in_one_function_as_the_agent_runs(monkeypatch: pytest.MonkeyPatch) -> None:
    """What the scan above cannot see (a config under another name, getattr, a property): every read of a
    switch on a live AgentConfig is recorded with the function that made it, while agents with every
    switch on are built, load an encoder, update and act, from states and pixels, on this kernel. Reads
    by AgentConfig's own checks (in its __post_init__) and by dataclasses (replace, eq, repr) are its own."""
    from agents.config import AgentConfig

    readers: dict[str, set[str]] = {field: set() for field in SWITCHES}
    read = object.__getattribute__

    def recorded(config: object, name: str) -> object:
        if name in readers:
            frame = sys._getframe(1)
            code = frame.f_code
            where = f"{Path(code.co_filename).name}:{code.co_qualname}"
            checking = False  # a read by AgentConfig's own checks (in __post_init__ or below it)
            while frame is not None and not checking:
                checking = frame.f_code.co_qualname == "AgentConfig.__post_init__"
                frame = frame.f_back
            if not checking and not where.startswith(("dataclasses.py:", "<string>:")):
                readers[name].add(where)
        return read(config, name)

    monkeypatch.setattr(AgentConfig, "__getattribute__", recorded)
    for mode in ("states", "pixels"):
        for normalization in ("both_pnorm", "spectral", "output_norm"):
            agent = make_agent(mode, normalization=normalization, action_penalty=1e-6, lr_warmup_steps=3,
                               final_layer_scale=0.01, grad_clip_norm=1.0, ssl_steps=2,
                               critic_target_q="avg", actor_q="min", encoder_init="pretrained",
                               pretrained_encoder_lr_scale=0.1, ssl_pair="nstep", ssl_objective="square")
            agent.load_pretrained_encoder(make_agent(mode, init_seed=3).encoder_state())
            g = gen(0)
            for step in range(3):
                agent.update(make_batch(mode, seed=step), step, g, trace=step == 1)
            agent.act(make_batch(mode).obs[0].numpy(), 100, False, g)
    unread = [field for field, where in readers.items() if not where]
    assert unread == ["device"]  # the agent is handed its device here; agents/loop.py reads the switch
    assert {field: sorted(where) for field, where in readers.items() if len(where) > 1} == {}
