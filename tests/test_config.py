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
