"""Checkpoint payloads: the encoder stored once, named layers, and version-1 files (tests/agent_assets,
made by the agent before named layers) still loading, resuming, evaluating and seeding a pretrain run.

Where this machine and torch match the ones the assets were made on, today's CPU kernels must also
reproduce them bit for bit: the guard that moving the speed work into agents/kernels.py changed no number.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import pytest
import torch

from agents import checkpoint
from agents.config import RunConfig
from agents.loop import build_agent, evaluate_policy, train
from agents.records import CheckpointRecord
from tests.agent_assets.make_v1_checkpoints import SMALL, UPDATE_CASES, platform_key
from tests.agent_helpers import make_agent, make_batch
from tests.test_loop import BASELINE, comparable, run, tiny

ASSETS = Path(__file__).resolve().parent / "agent_assets"


@pytest.fixture(autouse=True)
def _one_thread():
    """The assets were made on one thread (GEMM results may depend on the thread count); restored after."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _old(name: str) -> dict[str, Any]:
    payload = checkpoint.load(ASSETS / name)
    assert payload["version"] == 1 and "encoder" in payload
    return payload


def _same_platform() -> bool:
    return checkpoint.load(ASSETS / "v1-updates.pt")["platform"] == platform_key()


def _tensors(value: Any, prefix: str = "") -> dict[str, torch.Tensor]:
    if isinstance(value, torch.Tensor):
        return {prefix: value}
    if isinstance(value, dict):
        return {k: t for key, v in value.items() for k, t in _tensors(v, f"{prefix}/{key}").items()}
    if isinstance(value, list):
        return {k: t for i, v in enumerate(value) for k, t in _tensors(v, f"{prefix}/{i}").items()}
    return {}


def test_a_payload_stores_the_encoder_once_under_named_layers() -> None:
    records, _ = run(tiny(frames=600, ssl_steps="all", **SMALL))  # 100 updates before the final checkpoint
    payload = next(r.payload for r in records if isinstance(r, CheckpointRecord))
    assert payload["version"] == checkpoint.VERSION == 2 and "encoder" not in payload
    encoder = payload["agent"]["nets"]["encoder"]
    trained = [t for t in encoder.values() if t.abs().sum() > 0]
    copies = {
        path
        for path, t in _tensors(payload).items()
        if any(t.shape == e.shape and torch.equal(t, e) for e in trained)
    }
    assert len(trained) == 4 and copies == {
        f"/agent/nets/encoder/net.{i}.{p}" for i in (0, 2) for p in ("weight", "bias")
    }
    assert checkpoint.encoder_state(payload) is encoder
    critic = payload["agent"]["nets"]["critic"]
    assert {"trunk.linear.weight", "trunk.norm.bias", "Q1.fc1.weight", "Q2.fc2.bias", "Q2.out.weight"} <= set(
        critic
    )
    assert not any(k.split(".")[1].isdigit() for k in critic)


def test_unknown_versions_and_payloads_without_an_encoder_are_refused_clearly() -> None:
    with pytest.raises(ValueError, match="version 3 is not one this code reads"):
        checkpoint.agent_state({"version": 3, "agent": {}})
    with pytest.raises(ValueError, match="holds no encoder state"):
        checkpoint.encoder_state({"version": 2, "agent": {"nets": {}}})


def test_version_1_agent_states_load_into_todays_agent_with_every_tensor_under_its_new_name() -> None:
    old = _old("v1-pixels-ssl-spectral.pt")
    config = RunConfig.from_dict(old["config"])
    agent = build_agent(
        config, tuple(old["obs_shape"]), old["action_dim"], torch.Generator(), torch.device("cpu")
    )
    agent.load_state_dict(checkpoint.agent_state(old))  # strict: every key known, none missing
    new = agent.state_dict()
    for name, state in old["agent"]["nets"].items():
        assert sorted(t.sum().item() for t in state.values()) == sorted(
            t.sum().item() for t in new["nets"][name].values()
        )
    assert torch.equal(new["nets"]["critic"]["Q1.fc2.parametrizations.weight.original"],
                       old["agent"]["nets"]["critic"]["Q1.2.parametrizations.weight.original"])
    assert torch.equal(
        new["nets"]["ssl_head"]["fc2.weight"], old["agent"]["nets"]["ssl_head"]["net.2.weight"]
    )
    assert torch.equal(
        new["opts"]["critic"]["state"][0]["exp_avg"], old["agent"]["opts"]["critic"]["state"][0]["exp_avg"]
    )
    encoder = checkpoint.encoder_state(old)
    assert encoder.keys() == old["encoder"].keys() and all(
        torch.equal(encoder[k], old["encoder"][k]) for k in encoder
    )


def test_a_version_1_pixel_checkpoint_evaluates_and_seeds_a_pretrain_run() -> None:
    old = _old("v1-pixels-ssl-spectral.pt")
    config = RunConfig.from_dict(old["config"])
    records: list[Any] = []
    evaluate_policy(old, dataclasses.replace(config, kind="evaluate", random_action_prob=0.5), records.append)
    assert [type(r).__name__ for r in records] == ["EvalRecord", "RunSummary"]
    pretrain = dataclasses.replace(config, agent=dataclasses.replace(config.agent, encoder_init="pretrained"),
                                   budget=dataclasses.replace(config.budget, frames=100))
    records = []
    train(pretrain, records.append, checkpoint_frames=(0,), pretrained_encoder=checkpoint.encoder_state(old))
    start = checkpoint.encoder_state(next(r.payload for r in records if isinstance(r, CheckpointRecord)))
    assert start.keys() == old["encoder"].keys() and all(
        torch.equal(start[k], v) for k, v in old["encoder"].items()
    )


def test_a_version_1_resumable_checkpoint_resumes(tmp_path) -> None:  # noqa: ANN001
    old = _old("v1-states-resume.pt")
    config = RunConfig.from_dict(old["config"])
    resumed, summary = run(config, **BASELINE, resume_from=old)
    assert summary.outcome == "done" and summary.frame == 800
    assert [type(r).__name__ for r in resumed][:2] == ["EvalRecord", "TraceRecord"]
    # the same checkpoint re-saved as version 2 (read anew: resuming writes into the payload's replay arrays)
    checkpoint.save(tmp_path / "v2.pt", checkpoint.upgrade(_old("v1-states-resume.pt")))
    again, _ = run(config, **BASELINE, resume_from=checkpoint.load(tmp_path / "v2.pt"))
    assert [comparable(r) for r in again] == [comparable(r) for r in resumed]
    if not _same_platform():
        pytest.skip("bit-for-bit equality with the version-1 run needs the machine and torch it was made on")
    straight, _ = run(config, **BASELINE)  # today's code from frame 0: the same checkpoint at frame 600
    ours = next(r for r in straight if isinstance(r, CheckpointRecord) and r.resumable)
    a, b = _tensors(ours.payload), _tensors(checkpoint.upgrade(_old("v1-states-resume.pt")))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert [comparable(r) for r in straight[straight.index(ours) + 1:]] == [comparable(r) for r in resumed]


@pytest.mark.parametrize("case", [c[0] for c in UPDATE_CASES])
def test_the_cpu_kernels_reproduce_the_agent_before_them_and_both_kernels_are_close(case: str) -> None:
    """Three updates of each case: the networks of the cpu kernels equal version 1's bit for bit (same
    platform), both kernels' to rounding (bf16: to bf16 rounding)."""
    _, mode, n, overrides = next(c for c in UPDATE_CASES if c[0] == case)
    saved = checkpoint.upgrade(
        {"version": 1, "agent": {"nets": checkpoint.load(ASSETS / "v1-updates.pt")["states"][case]}}
    )
    old = saved["agent"]["nets"]
    for kernels in ("cpu", "plain"):
        agent = make_agent(mode, kernels=kernels, **SMALL, **overrides)
        assert agent.kernels == kernels
        g = torch.Generator().manual_seed(11)
        for i in range(3):
            agent.update(make_batch(mode, n=n, seed=i), 1000 + i, g, trace=i == 1)
        nets = agent.state_dict()["nets"]
        assert nets.keys() == old.keys() and all(nets[k].keys() == old[k].keys() for k in old)
        tol = 2e-3 if overrides.get("precision") == "bf16" else 1e-5
        for name in old:
            for key, value in old[name].items():
                if kernels == "cpu" and _same_platform():
                    assert torch.equal(nets[name][key], value), (name, key)
                else:
                    torch.testing.assert_close(nets[name][key], value, rtol=tol, atol=tol)
