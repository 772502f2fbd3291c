"""One agent contract: DrQ-v2 is an agent like any other, named by its entry point, and the worker runs
every agent through agents.plugin.run, handing it the study's RunSettings and its dependencies.

A run's config holds the agent's name and that agent's config; a DrQ-v2 run's stored form is what it
always was (no `agent_name`), so its id and the rows of old databases are unchanged
(tests/test_run_identity.py holds the ids).
"""

from __future__ import annotations

import importlib.metadata
from typing import Any

import pytest

from agents import plugin
from agents.config import (
    AgentConfig,
    AgentValues,
    Budget,
    ConfigError,
    EnvConfig,
    ObsMode,
    RunConfig,
    SeedStreams,
)
from agents.drqv2_agent import train as drqv2_train
from agents.records import EpisodeRecord, EvalRecord
from agents.settings import RunSettings
from tests.plugin_agents import Knobs
from varstudy.runspec import RunSpec
from varstudy.worker import Finished, Job, stream_attempt

SEEN: list[plugin.AgentContext] = []  # the contexts `probe` was given (no Ray: the same process)


@plugin.agent(config=Knobs)
def probe(context: plugin.AgentContext, emit: plugin.Emit) -> None:
    SEEN.append(context)
    emit(EvalRecord(0, 0, (1.0,)))
    emit(EpisodeRecord(context.config.frame, context.config.frame // 2, 0, 1.0, context.config.frame))


def test_drqv2_is_an_entry_point_of_the_group_and_resolves_as_every_agent_does() -> None:
    names = {ep.name: ep.value for ep in importlib.metadata.entry_points(group=plugin.GROUP)}
    assert names["drqv2"] == "agents.drqv2_agent:train"
    assert {"sb3-sac", "sb3-td3", "sb3-ppo"} <= set(names)
    spec = plugin.resolve("drqv2")
    assert spec.train is drqv2_train and spec.config is AgentConfig
    run = RunConfig(agent=AgentConfig(lr=3e-4))
    assert spec.config_of(run) is run.agent  # DrQ-v2's context carries the run's own AgentConfig


def test_a_drqv2_run_stores_what_it_always_stored_and_reads_back_equal() -> None:
    run = RunConfig(agent_name="drqv2", agent=AgentConfig(lr=3e-4), seeds=SeedStreams(2))
    assert run == RunConfig(agent=AgentConfig(lr=3e-4), seeds=SeedStreams(2))
    stored = run.to_dict()
    assert list(stored) == ["agent", "env", "budget", "seeds", "kind", "random_action_prob"]
    assert RunConfig.from_dict(stored) == run
    assert RunConfig(agent={"lr": 3e-4}, seeds=SeedStreams(2)) == run  # plain values build its AgentConfig


def test_another_agents_run_holds_its_name_and_values_however_its_config_is_given() -> None:
    spec = plugin.resolve("tests.plugin_agents:crash")
    from_spec = RunConfig(agent_name=spec.name, agent=spec.values({"frame": 300}))
    assert from_spec.agent == AgentValues((("frame", 300),))
    for given in (Knobs(frame=300), {"frame": 300}):
        assert RunConfig(agent_name=spec.name, agent=given) == from_spec
    stored = from_spec.to_dict()
    assert stored["agent_name"] == spec.name and stored["agent"] == {"frame": 300}
    assert RunConfig.from_dict(stored) == from_spec
    assert spec.config_of(from_spec) == Knobs(frame=300)
    assert RunSpec(from_spec, "m").run_id != RunSpec(RunConfig(agent_name=spec.name, agent={}), "m").run_id


def test_an_agent_config_is_drqv2s_only_and_other_agents_only_train() -> None:
    with pytest.raises(ConfigError, match="an AgentConfig is drqv2's config"):
        RunConfig(agent_name="tests.plugin_agents:crash")
    with pytest.raises(ConfigError, match="only trains"):
        RunConfig(agent_name="tests.plugin_agents:crash", agent={}, kind="evaluate")


def test_the_worker_hands_every_agent_its_settings_dependencies_and_config(tmp_path) -> None:  # type: ignore[no-untyped-def]
    SEEN.clear()
    settings = RunSettings(trace_every_updates=7, checkpoint_frames=(100,), resumable_every_frames=50)
    config = RunConfig(agent_name=f"{__name__}:probe", agent={"frame": 200},
                       env=EnvConfig(obs=ObsMode.states), budget=Budget(frames=200, eval_episodes=1),
                       seeds=SeedStreams(4))
    job = Job("r1-probe", 1, 1, config.to_dict(), str(tmp_path), dependency_paths=("a.pt", "b.pt"),
              settings=settings, flush_seconds=0.05)
    messages: list[Any] = [m for item in stream_attempt(job) for m in item]
    finished = messages[-1]
    assert isinstance(finished, Finished) and finished.outcome == "done", finished
    (context,) = SEEN
    assert context.settings == settings and context.config == Knobs(frame=200)
    assert (context.trace_every_updates, context.checkpoint_frames, context.resumable_every_frames) == (
        7, (100,), 50)
    assert context.dependencies == ("a.pt", "b.pt") and context.run == config and context.run_id == "r1-probe"
