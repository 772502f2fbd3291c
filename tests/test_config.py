import pytest

from agents.config import AgentConfig, ConfigError, LinearSchedule, Normalization, RunConfig, build
from varstudy.runspec import RunSpec


def test_defaults_are_drqv2_medium() -> None:
    config = AgentConfig()
    assert (config.lr, config.critic_target_tau, config.batch_size, config.nstep) == (1e-4, 0.01, 256, 3)
    assert config.stddev_schedule == LinearSchedule(1.0, 0.1, 500_000)
    assert config.stddev_schedule(250_000) == pytest.approx(0.55)


def test_round_trip_through_plain_dict() -> None:
    config = RunConfig(agent=AgentConfig(normalization=Normalization.both_pnorm, ssl_steps="all"))
    assert RunConfig.from_dict(config.to_dict()) == config
    assert eval(repr(config.agent.stddev_schedule)) == config.agent.stddev_schedule


def test_bad_values_name_the_field() -> None:
    with pytest.raises(ConfigError, match="lr: expected a positive number, found -1"):
        AgentConfig(lr=-1)
    with pytest.raises(ConfigError, match="normalization: expected one of none, actor_pnorm"):
        AgentConfig(normalization="pnorm")
    with pytest.raises(ConfigError, match="agent.hiden_dim: unknown field"):
        build(AgentConfig, {"hiden_dim": 3}, "agent")


def test_equal_configs_hash_equal_and_changes_change_the_hash() -> None:
    a = RunSpec(RunConfig(agent=build(AgentConfig, {"lr": 0.0001})), "baseline")
    b = RunSpec(RunConfig(agent=AgentConfig(lr=1e-4)), "another label")
    c = RunSpec(RunConfig(agent=AgentConfig(lr=3e-4)), "baseline")
    assert a.run_id == b.run_id != c.run_id
    assert a.run_id.startswith("r1-")


def _hash_before_the_rename(config: RunConfig) -> str:
    """The id the canonical form gave while the field was `lr_warmup_updates` (computed here by hand)."""
    import hashlib
    import json

    from agents.identity import first_fields
    from varstudy.runspec import _normalise

    body = _normalise(RunSpec(config, "any").config.to_dict())  # seed streams resolved, as hashed
    body["agent"] = {k: v for k, v in body["agent"].items() if k in first_fields(AgentConfig)}  # r1's fields
    body["agent"]["lr_warmup_updates"] = body["agent"].pop("lr_warmup_steps")
    text = json.dumps(
        {"config": body, "depends_on": []}, sort_keys=True, separators=(",", ":"), allow_nan=False
    )
    return "r1-" + hashlib.sha256(text.encode()).hexdigest()[:20]


def test_runs_without_lr_warmup_keep_their_ids_and_warmup_runs_get_new_ones() -> None:
    plain = RunConfig(agent=AgentConfig(lr=3e-4, ssl_steps=10_000))
    assert RunSpec(plain, "combined").run_id == _hash_before_the_rename(plain)
    warm = RunConfig(agent=AgentConfig(lr_warmup_steps=10_000))
    assert RunSpec(warm, "lr_warmup").run_id != _hash_before_the_rename(warm)  # its learning rates changed


def test_the_old_warmup_name_is_refused_with_the_new_unit_but_stored_zero_still_loads() -> None:
    with pytest.raises(
        ConfigError,
        match=r"agent.lr_warmup_updates: renamed to agent.lr_warmup_steps, now counted "
        r"in agent steps",
    ):
        build(AgentConfig, {"lr_warmup_updates": 10_000}, "agent")
    stored = RunConfig().to_dict()
    stored["agent"]["lr_warmup_updates"] = stored["agent"].pop("lr_warmup_steps")  # a row queued before
    assert RunConfig.from_dict(stored) == RunConfig()
    stored["agent"]["lr_warmup_updates"] = 5000
    with pytest.raises(ConfigError, match="renamed to agent.lr_warmup_steps"):
        RunConfig.from_dict(stored)
