"""The baseline DrQ-v2 agent: architecture, init, acting, augmentation, update, determinism."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from agents.augment import RandomShift, random_shifts, shift_crop
from agents.drqv2 import Actor, Critic, DrQV2Agent, Encoder
from agents.drqv2_utils import resolve_device, truncated_normal_sample
from agents.records import TraceRecord
from tests.agent_helpers import ACTION_DIM, PIXEL_SHAPE, clone_gen, gen, make_agent, make_batch, tiny_config
from tests.reference_drqv2 import GridSampleShift, PlainDrQV2

TRACE_FIELDS = [f.name for f in dataclasses.fields(TraceRecord) if f.name not in ("frame", "step", "update")]
KERNELS = ["plain", "cpu"]


def chw_columns(weight: torch.Tensor, chw: tuple[int, ...]) -> torch.Tensor:
    """The inverse of `agents.drqv2_utils.hwc_columns`: a trunk weight in drqv2's (C, H, W) column order."""
    c, h, w = chw
    return weight.view(weight.shape[0], h, w, c).permute(0, 3, 1, 2).reshape(weight.shape[0], -1)


def _count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_full_size_parameter_counts_match_the_reference_architecture() -> None:
    """Counted on uninitialised modules: building the 84x84 networks is cheap, initialising is not."""
    a = 6  # walker
    encoder = Encoder((9, 84, 84), 32, pixels=True)
    assert encoder.repr_dim == 32 * 35 * 35
    assert _count(encoder) == (9 * 9 * 32 + 32) + 3 * (32 * 9 * 32 + 32)
    trunk = 39200 * 50 + 50 + 2 * 50
    mlp = lambda i, o: i * 1024 + 1024 + 1024 * 1024 + 1024 + 1024 * o + o  # noqa: E731
    assert _count(Actor(39200, a, 50, 1024, "none", None)) == trunk + mlp(50, a)
    assert _count(Critic(39200, a, 50, 1024, "none")) == trunk + 2 * mlp(50 + a, 1)


def test_agent_networks_have_the_reference_layout() -> None:
    agent = make_agent("pixels", encoder_channels=32)
    assert agent.ssl_head is None and agent.encoder_target is None
    assert _count(agent.critic_target) == _count(agent.critic)
    plain = PlainDrQV2(PIXEL_SHAPE, ACTION_DIM, True, gen(0), feature_dim=8, hidden_dim=32)
    for ours, ref in [(agent.actor, plain.actor), (agent.critic, plain.critic)]:
        assert [p.shape for p in ours.parameters()] == [p.shape for p in ref.parameters()]


def test_encoder_output_size_comes_from_a_dummy_forward() -> None:
    assert Encoder((9, 20, 20), 8, pixels=True).repr_dim == 8 * 3 * 3
    assert Encoder((3, 33, 33), 32, pixels=True).repr_dim == 32 * 10 * 10
    assert Encoder((7,), 16, pixels=False).repr_dim == 16


def test_orthogonal_init_with_relu_gain_for_convs_and_zero_biases() -> None:
    agent = make_agent("pixels")
    for module in agent.encoder.modules():
        if isinstance(module, torch.nn.Conv2d):
            w = module.weight.flatten(1)
            assert torch.allclose(w @ w.T, 2.0 * torch.eye(w.shape[0]), atol=1e-5)
            assert torch.all(module.bias == 0)
    for net in (agent.actor, agent.critic):
        for module in net.modules():
            if isinstance(module, torch.nn.Linear):
                w = module.weight if module.weight.shape[0] <= module.weight.shape[1] else module.weight.T
                assert torch.allclose(w @ w.T, torch.eye(w.shape[0]), atol=1e-5)
                assert torch.all(module.bias == 0)
    for name, p in agent.critic.named_parameters():
        assert torch.equal(p, dict(agent.critic_target.named_parameters())[name])


def test_random_shift_equals_the_reference_grid_sample_and_an_integer_crop() -> None:
    x = torch.randint(0, 256, (6, 9, 20, 20), generator=gen(3), dtype=torch.uint8)
    shift = random_shifts(6, 4, gen(4), torch.device("cpu"))
    ours = shift_crop(x, shift, 4)
    reference = GridSampleShift(4)(x.float(), shift)
    assert torch.allclose(ours.float(), reference, atol=1e-3)
    padded = F.pad(x.float(), (4, 4, 4, 4), mode="replicate")
    for i, (sx, sy) in enumerate(shift.tolist()):
        assert torch.equal(ours[i].float(), padded[i, :, sy:sy + 20, sx:sx + 20])
    assert ours.dtype == torch.uint8 and ours.is_contiguous(memory_format=torch.channels_last)
    assert len({tuple(s) for s in shift.tolist()}) > 1  # independent per sample


def test_random_shift_draws_obs_and_next_obs_independently() -> None:
    x = torch.randint(0, 256, (32, 3, 12, 12), generator=gen(5), dtype=torch.uint8)
    aug, g = RandomShift(4), gen(6)
    assert not torch.equal(aug(x, g), aug(x, g))


def test_act_explores_uniformly_then_adds_scheduled_unclipped_noise() -> None:
    agent = make_agent("states", num_expl_steps=10)
    obs = np.ones(5, np.float32)
    g = gen(7)
    expected = torch.rand((ACTION_DIM,), generator=clone_gen(g)) * 2 - 1
    assert np.array_equal(agent.act(obs, 9, False, g), expected.numpy())
    step, g = 250_000, gen(8)
    noise = torch.randn((1, ACTION_DIM), generator=clone_gen(g))
    with torch.no_grad():
        mean = torch.tanh(agent.actor(agent.encoder(torch.as_tensor(obs)[None])))
    std = agent.config.stddev_schedule(step)
    assert std == pytest.approx(0.55)
    expected = (mean + std * noise).clamp(-1 + 1e-6, 1 - 1e-6)
    assert np.allclose(agent.act(obs, step, False, g), expected[0].numpy(), atol=1e-7)
    assert np.allclose(agent.act(obs, 0, True, gen(0)), mean[0].numpy(), atol=1e-7)  # eval: tanh mean


def test_act_on_pixels_returns_float32_actions_in_range() -> None:
    agent = make_agent("pixels")
    obs = np.random.default_rng(0).integers(0, 256, PIXEL_SHAPE, dtype=np.uint8)
    action = agent.act(obs, 100, False, gen(1))
    assert action.dtype == np.float32 and action.shape == (ACTION_DIM,) and np.all(np.abs(action) < 1)


def test_truncated_normal_clips_noise_and_clamps_with_straight_through_gradient() -> None:
    mu = torch.tensor([[0.0, 0.9]], requires_grad=True)
    noise = torch.tensor([[10.0, 10.0]])
    out = truncated_normal_sample(mu, 1.0, 0.3, noise)
    assert torch.allclose(out, torch.tensor([[0.3, 1 - 1e-6]]))
    out.sum().backward()
    assert torch.equal(mu.grad, torch.ones(1, 2))
    assert torch.allclose(truncated_normal_sample(mu, 0.5, None, torch.tensor([[1.0, -1.0]])),
                          torch.tensor([[0.5, 0.4]]))


def _reference_order(agent: DrQV2Agent, module: torch.nn.Module) -> list[torch.Tensor]:
    """Parameters with trunk columns back in drqv2's (C, H, W) order (ours are (H, W, C) for pixels)."""
    out = []
    for name, p in module.named_parameters():
        if agent.pixels and name == "trunk.linear.weight":
            p = chw_columns(p.detach(), agent.encoder.out_shape)
        out.append(p.detach())
    return out


@pytest.mark.parametrize("kernels", KERNELS)
@pytest.mark.parametrize("mode", ["states", "pixels"])
def test_update_matches_the_plain_reference_layout(mode: str, kernels: str) -> None:
    """Same init and same draws: our update equals drqv2's structure (fused Adam, crop vs grid_sample,
    (H, W, C) flattening), on both kernels (agents/kernels.py)."""
    shape = PIXEL_SHAPE if mode == "pixels" else (5,)
    config = tiny_config(encoder_channels=32)
    agent = DrQV2Agent(config, shape, ACTION_DIM, obs_mode=mode, init_generator=gen(0),
                       device=torch.device("cpu"), kernels=kernels)
    assert agent.kernels == kernels
    plain = PlainDrQV2(shape, ACTION_DIM, mode == "pixels", gen(0), feature_dim=8, hidden_dim=32)
    for ours, ref in [(agent.encoder, plain.encoder), (agent.critic, plain.critic),
                      (agent.actor, plain.actor)]:
        for p, q in zip(_reference_order(agent, ours), ref.parameters(), strict=True):
            assert torch.equal(p, q)
    with torch.no_grad():
        obs = make_batch(mode).obs
        assert torch.allclose(agent.critic.trunk(agent.encoder(obs)),
                              plain.critic.trunk(plain.encoder(obs.float())), atol=1e-5)
    step = 300_000
    for i in range(3):
        batch = make_batch(mode, seed=i)
        m = agent.update(batch, step, gen(10 + i), trace=False)
        r = plain.update(*batch[:5], gen(10 + i), std=config.stddev_schedule(step))  # no adjacent_obs
        assert m["critic_loss"] == pytest.approx(r["critic_loss"], rel=1e-4)
        assert m["actor_loss"] == pytest.approx(r["actor_loss"], rel=1e-4, abs=1e-6)
    for ours, ref in [(agent.actor, plain.actor), (agent.critic_target, plain.critic_target),
                      (agent.encoder, plain.encoder)]:
        for p, q in zip(_reference_order(agent, ours), ref.parameters(), strict=True):
            assert torch.allclose(p, q, atol=1e-5)


def test_critic_loss_is_mse_to_the_clipped_double_q_target() -> None:
    agent = make_agent("states")
    batch, g = make_batch("states"), gen(3)
    step = 1000
    with torch.no_grad():
        feat, next_feat = agent.encoder(batch.obs), agent.encoder(batch.next_obs)
        noise = torch.randn((16, ACTION_DIM), generator=clone_gen(g))
        mu = torch.tanh(agent.actor(next_feat))
        next_action = (mu + (noise * agent.config.stddev_schedule(step)).clamp(-0.3, 0.3)).clamp(
            -1 + 1e-6, 1 - 1e-6
        )
        t1, t2 = agent.critic_target(next_feat, next_action)
        target = batch.reward + batch.discount * torch.min(t1, t2)
        q1, q2 = agent.critic(feat, batch.action)
        expected = ((q1 - target) ** 2).mean() + ((q2 - target) ** 2).mean()
    old_target = [p.clone() for p in agent.critic_target.parameters()]
    m = agent.update(batch, step, g, trace=True)
    assert m["critic_loss"] == pytest.approx(float(expected), rel=1e-6)
    assert m["nonzero_q_target_frac"] == pytest.approx(float((target != 0).float().mean()))
    for old, p, t in zip(old_target, agent.critic.parameters(), agent.critic_target.parameters(),
                         strict=True):
        assert torch.allclose(t, 0.99 * old + 0.01 * p, atol=1e-7)


def test_trace_returns_every_trace_record_metric_and_plain_update_only_losses() -> None:
    agent = make_agent("pixels")
    plain = agent.update(make_batch("pixels"), 100, gen(1), trace=False)
    assert set(plain) == {"critic_loss", "actor_loss"}
    traced = agent.update(make_batch("pixels", seed=1), 100, gen(2), trace=True)
    assert set(TRACE_FIELDS) <= set(traced)
    assert all(isinstance(v, float) for v in traced.values())
    assert math.isnan(traced["ssl_loss"]) and traced["lr"] == 1e-4
    assert traced["actor_grad_norm"] == traced["actor_grad_norm_clipped"] > 0
    assert traced["q_change"] > 0 and 0 < traced["mean_abs_action"] < 1
    assert traced["actor_loss"] == pytest.approx(-traced["mean_q"], rel=1e-6)


def test_fractions_of_nonzero_rewards() -> None:
    reward = torch.zeros(16, 1)
    reward[:4] = 1.0
    m = make_agent().update(make_batch(reward=reward), 100, gen(), trace=True)
    assert m["nonzero_reward_frac"] == 0.25


def test_non_finite_loss_is_reported_not_raised() -> None:
    reward = torch.full((16, 1), math.inf)
    m = make_agent().update(make_batch(reward=reward), 100, gen(), trace=True)
    assert math.isinf(m["critic_loss"]) or math.isnan(m["critic_loss"])


def _same(a: list[dict[str, float]], b: list[dict[str, float]]) -> bool:
    """Metric lists equal, NaN equal to NaN (ssl_loss is NaN when off)."""
    return [{k: repr(v) for k, v in m.items()} for m in a] == [{k: repr(v) for k, v in m.items()} for m in b]


def _params(agent: DrQV2Agent) -> list[torch.Tensor]:
    return [p.detach().clone() for m in (getattr(agent, n) for n in agent.names) for p in m.parameters()]


@pytest.mark.parametrize("kernels", KERNELS)
@pytest.mark.parametrize("mode", ["states", "pixels"])
def test_same_generators_give_identical_updates_and_other_seeds_differ(mode: str, kernels: str) -> None:
    runs = []
    for seed in (1, 1, 2):
        agent, g = make_agent(mode, kernels=kernels), gen(seed)
        metrics = [agent.update(make_batch(mode, seed=i), 500, g, trace=True) for i in range(3)]
        runs.append((metrics, _params(agent)))
    (m1, p1), (m2, p2), (m3, p3) = runs
    assert _same(m1, m2) and all(torch.equal(a, b) for a, b in zip(p1, p2, strict=True))
    assert not _same(m1, m3) and not all(torch.equal(a, b) for a, b in zip(p1, p3, strict=True))
    assert not all(
        torch.equal(a, b)
        for a, b in zip(_params(make_agent(mode, 0)), _params(make_agent(mode, 5)), strict=True)
    )


@pytest.mark.parametrize("kernels", KERNELS)
def test_tracing_does_not_change_training(kernels: str) -> None:
    a, b = (make_agent("pixels", kernels=kernels, normalization="spectral") for _ in range(2))
    for i in range(2):
        ma = a.update(make_batch("pixels", seed=i), 500, gen(i), trace=True)
        mb = b.update(make_batch("pixels", seed=i), 500, gen(i), trace=False)
        assert ma["critic_loss"] == mb["critic_loss"] and ma["actor_loss"] == mb["actor_loss"]
    assert all(torch.equal(x, y) for x, y in zip(_params(a), _params(b), strict=True))


def test_state_dict_round_trip_continues_identically() -> None:
    a = make_agent("states", ssl_steps=5, lr_warmup_steps=3)
    a.update(make_batch(seed=0), 1, gen(0), trace=False)
    b = make_agent("states", init_seed=9, ssl_steps=5, lr_warmup_steps=3)
    b.load_state_dict(a.state_dict())
    assert _same([a.update(make_batch(seed=1), 2, gen(1), trace=True)],
                 [b.update(make_batch(seed=1), 2, gen(1), trace=True)])
    assert all(torch.equal(x, y) for x, y in zip(_params(a), _params(b), strict=True))


def test_encoder_state_is_a_copy() -> None:
    agent = make_agent("pixels")
    state = agent.encoder_state()
    state["net.0.weight"].zero_()
    assert agent.encoder.net[0].weight.abs().sum() > 0


def test_state_dict_loads_with_weights_only(tmp_path) -> None:  # noqa: ANN001
    agent = make_agent("states", ssl_steps=5, normalization="spectral")
    agent.update(make_batch(), 1, gen(), trace=False)
    path = tmp_path / "agent.pt"
    torch.save(agent.state_dict(), path)
    restored = make_agent("states", init_seed=3, ssl_steps=5, normalization="spectral")
    restored.load_state_dict(torch.load(path, weights_only=True))
    assert all(torch.equal(x, y) for x, y in zip(_params(agent), _params(restored), strict=True))
    assert restored.num_updates == 1


def test_resolve_device() -> None:
    assert resolve_device(tiny_config(device="cpu")) == torch.device("cpu")
    expected = "cuda" if torch.cuda.is_available() else "cpu"
    assert resolve_device(tiny_config(device="auto")).type == expected


@pytest.mark.parametrize("kernels", KERNELS)
@pytest.mark.parametrize("mode", ["states", "pixels"])
def test_bf16_update_is_close_to_fp32(mode: str, kernels: str) -> None:
    """bf16 autocast is opt-in; it computes the same update to bf16 precision, and stays fp32 at rest."""
    fp32, bf16 = make_agent(mode, kernels=kernels), make_agent(mode, kernels=kernels, precision="bf16")
    a = fp32.update(make_batch(mode), 1000, gen(), trace=True)
    b = bf16.update(make_batch(mode), 1000, gen(), trace=True)
    for key in ("critic_loss", "mean_q", "mean_abs_action"):
        assert b[key] == pytest.approx(a[key], rel=0.05, abs=1e-3)
    assert all(p.dtype == torch.float32 for n in bf16.names for p in getattr(bf16, n).parameters())
    assert bf16.act(make_batch(mode).obs[0].numpy(), 100, True, gen()).dtype == np.float32
