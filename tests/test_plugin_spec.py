"""A method of another agent in experiments.yaml: its fields checked against the schema the agent
declares, with the same positioned errors as DrQ-v2's; run ids hash the agent's name and config;
records checked against agents/records.py."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.config import RunConfig
from agents.records import EpisodeRecord, EvalRecord, RecordError, TraceRecord, validate
from varstudy.runspec import RunSpec
from varstudy.spec import Overrides, SpecError, expand, parse_spec

BASE = """methods:
  base: {}
  crash: {agent: "tests.plugin_agents:crash", frame: 100}
studies:
  s:
    methods: [crash, base]
    tasks: [walker_walk]
    seeds: 2
    env: {obs: states}
    budget: {frames: 4000}
"""


def ids(text: str) -> dict[str, list[str]]:
    plan = expand(parse_spec(text), "s")
    return {m: [r.run_id for r in plan.runs if r.method == m] for m in ("crash", "base")}


def test_a_plugin_method_expands_with_its_name_and_resolved_config_in_the_run() -> None:
    plan = expand(parse_spec(BASE), "s")
    crash = [r for r in plan.runs if r.method == "crash"]
    assert len(crash) == 2
    stored = crash[0].config.to_dict()
    assert stored["agent_name"] == "tests.plugin_agents:crash" and stored["agent"] == {"frame": 100}
    assert RunConfig.from_dict(stored) == crash[0].config  # the worker rebuilds what the spec built


def test_run_ids_change_with_the_agent_config_and_name_and_drqv2_ids_do_not() -> None:
    first = ids(BASE)
    changed = ids(BASE.replace("frame: 100", "frame: 200"))
    renamed = ids(BASE.replace("plugin_agents:crash", "plugin_agents:hang"))
    assert changed["crash"] != first["crash"] and renamed["crash"] != first["crash"]
    assert changed["base"] == renamed["base"] == first["base"]
    # the default written out is the same run as the default left out
    assert ids(BASE.replace(", frame: 100", ""))["crash"] == ids(BASE)["crash"]


@pytest.mark.parametrize(("old", "new", "message", "line"), [
    ("frame: 100", "frame: 1.5", "methods.crash.frame: expected an integer, found 1.5", 3),
    ("frame: 100", "frmae: 100", "unknown agent field 'frmae' in 'methods.crash'", 3),
    ("plugin_agents:crash", "plugin_agents:nothing", "module tests.plugin_agents has no nothing", 3),
    ("tests.plugin_agents:crash", "no_such_module:train", "cannot import no_such_module", 3),
    ("    budget: {frames: 4000}", "    budget: {frames: 4000}\n    agent: {lrr: 0.001}",
     "unknown agent field 'lrr' in 'studies.s.agent': none of the agents of its methods has it (drqv2 "
     "(AgentConfig), tests.plugin_agents:crash (Knobs)) (experiments.yaml:11:13); did you mean 'lr'?", 11),
    ("    budget: {frames: 4000}", "    budget: {frames: 4000}\n    agent: {frame: 1.5}",
     "studies.s.agent.frame: expected an integer, found 1.5", 11),
    ("    budget: {frames: 4000}", "    budget: {frames: 4000}\n    sweep: {agent.frme: [1, 2]}",
     "unknown sweep key 'agent.frme'", 11),
])
def test_bad_plugin_methods_are_positioned_errors(old: str, new: str, message: str, line: int) -> None:
    with pytest.raises(SpecError) as caught:
        ids(BASE.replace(old, new))
    assert message in str(caught.value)
    assert f"experiments.yaml:{line}:" in str(caught.value)


def test_records_are_checked_and_numpy_scalars_become_python_numbers() -> None:
    record = validate(EpisodeRecord(np.int64(10), 5, 0, np.float32(1.5), 10))  # type: ignore[arg-type]
    assert record == EpisodeRecord(10, 5, 0, 1.5, 10) and type(record.frame) is int
    nan_trace = TraceRecord(0, 0, 0, *([math.nan] * 15))
    assert math.isnan(validate(nan_trace).mean_q)  # NaN: a diagnostic the agent has not
    for bad, text in (
        (EpisodeRecord(-1, 0, 0, 0.0, 1), "EpisodeRecord.frame: expected a non-negative integer"),
        (EpisodeRecord(True, 0, 0, 0.0, 1), "EpisodeRecord.frame"),  # type: ignore[arg-type]
        (EvalRecord(0, 0, ("x",)), "EvalRecord.episode_returns"),  # type: ignore[arg-type]
        (EvalRecord(0, 0, (1.0,), 2.0), "EvalRecord.random_action_prob"),
        ({"frame": 0}, "expected one of EpisodeRecord"),
    ):
        with pytest.raises(RecordError, match=text):
            validate(bad)


def test_the_compute_estimate_of_another_agents_run_counts_physics_and_evaluations_only() -> None:
    """SAC's updates have no cost model: 30,000 frames at 0.5 ms plus 4 evaluations x 5 episodes x
    1,000 frames at 0.5 ms = 25 s, where DrQ-v2's price would add its updates (minutes)."""
    from pathlib import Path

    from varstudy.spec import Overrides, load_spec
    from varstudy.spec.describe import STATES_SECONDS_PER_FRAME, compute_hours

    spec = load_spec(Path(__file__).resolve().parent.parent / "experiments.yaml")
    plan = expand(spec, "sac-vs-drqv2-cpu", Overrides())
    sac = [run for run in plan.runs if run.method == "sb3_sac"]
    drqv2 = [run for run in plan.runs if run.method == "baseline"]
    assert len(sac) == len(drqv2) == 5
    assert STATES_SECONDS_PER_FRAME == 0.0005
    assert all(compute_hours(run) == (0.0, pytest.approx(25 / 3600)) for run in sac)
    assert all(compute_hours(run)[1] > 10 * 25 / 3600 for run in drqv2)


MIXED = """methods:
  base: {}
  crash: {agent: "tests.plugin_agents:crash"}
  sac: {agent: sb3-sac, batch_size: 64}
studies:
  s:
    methods: [crash, base, sac]
    tasks: [walker_walk]
    seeds: 1
    env: {obs: states}
    budget: {frames: 4000}
"""


def by_method(text: str, overrides: Overrides | None = None) -> dict[str, RunSpec]:
    plan = expand(parse_spec(text), "s", overrides)
    return {run.method: run for run in plan.runs}


def test_study_level_agent_values_reach_each_method_whose_agent_has_the_field() -> None:
    plain = by_method(MIXED)
    study = by_method(MIXED + "    agent: {frame: 300, lr: 0.001, batch_size: 128, learning_starts: 500}\n")
    assert study["crash"].config.agent.values() == {"frame": 300}
    assert study["base"].config.agent.lr == 0.001 and study["base"].config.agent.batch_size == 128
    sac = study["sac"].config.agent.values()
    assert sac["learning_starts"] == 500 and sac["batch_size"] == 128  # the study's value wins
    assert all(study[m].run_id != plain[m].run_id for m in plain)
    # a value that reaches only SAC leaves the other methods' runs (and ids) as they were
    only_sac = by_method(MIXED + "    agent: {learning_starts: 500}\n")
    assert {m: r.run_id for m, r in only_sac.items() if m != "sac"} == {
        m: r.run_id for m, r in plain.items() if m != "sac"}
    assert only_sac["sac"].run_id != plain["sac"].run_id


def test_set_agent_reaches_each_agent_with_the_field_and_is_read_with_its_type() -> None:
    plain = by_method(MIXED)
    runs = by_method(MIXED, Overrides(sets=("agent.learning_starts=500", "agent.batch_size=1e2")))
    sac = runs["sac"].config.agent.values()
    assert sac["learning_starts"] == 500 and sac["batch_size"] == 100 and type(sac["batch_size"]) is int
    assert runs["base"].config.agent.batch_size == 100 and runs["crash"].run_id == plain["crash"].run_id
    assert runs["sac"].run_id == by_method(MIXED + "    agent: {learning_starts: 500, batch_size: 100}\n")[
        "sac"].run_id  # the command line and the file give the same run
    # a sweep over another agent's field: one variant per value, DrQ-v2's runs unswept
    swept = expand(parse_spec(MIXED + "    sweep: {agent.learning_starts: [500, 1000]}\n"), "s").runs
    assert sorted(r.variant for r in swept if r.method == "sac") == ["", "learning_starts=500"]
    assert {r.run_id for r in swept if r.method == "base"} == {plain["base"].run_id}


@pytest.mark.parametrize(("sets", "message"), [
    (("agent.learning_start=5",), "--set: unknown key 'agent.learning_start': none of the agents of study "
     "'s' has it (drqv2 (AgentConfig), tests.plugin_agents:crash (Knobs), sb3-sac (SacConfig)) "
     "(--set agent.learning_start=5); did you mean 'agent.learning_starts'?"),
    (("agent.learning_starts=abc",), "agent.learning_starts: expected an integer, found 'abc' (string) (in "
     "study 's') (--set agent.learning_starts=abc)"),
    (("agent.population=10",), "--set: unknown key 'agent.population': none of the agents of study 's'"),
])
def test_set_agent_that_no_agent_of_the_study_has_is_a_positioned_error(
    sets: tuple[str, ...], message: str
) -> None:
    with pytest.raises(SpecError) as caught:
        by_method(MIXED, Overrides(sets=sets))
    assert str(caught.value) == message or str(caught.value).startswith(message), str(caught.value)
    assert caught.value.loc is not None and caught.value.loc.file == f"--set {sets[0]}"


def test_set_agent_of_a_drqv2_study_keeps_its_message_and_reaches_the_source_studies_agents() -> None:
    drqv2_only = parse_spec(BASE.replace("crash, base", "base"))
    with pytest.raises(SpecError) as caught:
        expand(drqv2_only, "s", Overrides(sets=("agent.lrr=1",)))
    assert str(caught.value) == "--set: unknown key 'agent.lrr' (--set agent.lrr=1); did you mean 'agent.lr'?"
    # an evaluate study has no methods of its own: --set agent.X reaches the runs it evaluates
    spec = parse_spec(MIXED + """  evaluated:
    kind: evaluate
    source: {study: s, method: base}
    tasks: [walker_walk]
    seeds: 1
""")
    plan = expand(spec, "evaluated", Overrides(sets=("agent.lr=0.001",)))
    assert [r.config.agent.lr for r in plan.runs if r.config.kind == "train"] == [0.001]
