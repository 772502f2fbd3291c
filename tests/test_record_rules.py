"""Records checked against their run (agents/record_rules.py): every rule broken once by a hand-made
sequence, with the one message it gets; and DrQ-v2's own loop (train, resume, divergence, a budget that
ends between evaluations, the random-action evaluation) passes them all.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import pytest
import torch

from agents import checkpoint
from agents.config import Budget, EnvConfig, RunConfig, SeedStreams
from agents.loop import evaluate_policy, train
from agents.record_rules import DB_INT_MAX, RunRecords
from agents.records import (
    CheckpointRecord,
    Diverged,
    EpisodeRecord,
    EvalRecord,
    RecordError,
    RunSummary,
    TraceRecord,
)
from tests.tiny import LOOP

RUN = RunConfig(agent=LOOP, env=EnvConfig(task="cartpole_balance", obs="states", episode_frames=200),
                budget=Budget(frames=1000, eval_every_frames=500, eval_episodes=2), seeds=SeedStreams(0))


def episode(frame: int, index: int, length: int = 200) -> EpisodeRecord:
    return EpisodeRecord(frame, frame // 2, index, 1.0, length)


def evaluation(frame: int, episodes: int = 2, p: float = 0.0) -> EvalRecord:
    return EvalRecord(frame, frame // 2, (1.0,) * episodes, random_action_prob=p)


def trace(frame: int, update: int) -> TraceRecord:
    return TraceRecord(frame, frame // 2, update, *([0.5] * 15))


def summary(frame: int, outcome: str = "done", wall: float = 1.0, fps: float = 100.0) -> RunSummary:
    return RunSummary(frame, outcome, wall, fps)


GOOD = [evaluation(0), episode(200, 0), trace(300, 0), episode(400, 1), trace(500, 25), evaluation(500),
        CheckpointRecord(600, True, {}), episode(600, 2), episode(800, 3), episode(1000, 4), evaluation(1000),
        CheckpointRecord(1000, False, {}), summary(1000)]


def refused(records: list[Any], run: RunConfig = RUN, resume_frame: int | None = None) -> str:
    """The message of the one record the rules refuse (the records before it must pass)."""
    rules = RunRecords(run, resume_frame)
    *before, last = records
    for record in before:
        rules.check(record)
    with pytest.raises(RecordError) as caught:
        rules.check(last)
    assert rules.message() == f"RecordError: {caught.value}"
    return str(caught.value)


def test_a_run_that_keeps_to_its_budget_and_order_passes() -> None:
    rules = RunRecords(RUN)
    assert [rules.check(record) for record in GOOD] == GOOD
    assert rules.refused is None and rules.message() is None and rules.summary == GOOD[-1]


def case(name: str, records: list[Any], *message: str) -> Any:
    return pytest.param(records, "".join(message), id=name)


FRAMES = "expected a value in 0 .. 1,000 (the run's budget.frames)"
DB_RANGE = "expected a value in 0 .. 2,147,483,647 (the database's integer range)"
BROKEN = [
    # frames and steps: 0 .. budget.frames, and the database's integer range
    case("frame 2**40", [episode(2**40, 0)], f"EpisodeRecord.frame: {FRAMES}, found 1,099,511,627,776"),
    case("eval past budget", [evaluation(1002)], f"EvalRecord.frame: {FRAMES}, found 1,002"),
    case("step past budget", [TraceRecord(400, 2**31, 0, *([0.5] * 15))],
         "TraceRecord.step: expected a value in 0 .. 1,000 (as the frames), found 2,147,483,648"),
    case("diverged past budget", [Diverged(1001, 500, "critic_loss", math.nan)],
         f"Diverged.frame: {FRAMES}, found 1,001"),
    case("checkpoint past budget", [CheckpointRecord(5000, True, {})],
         f"CheckpointRecord.frame: {FRAMES}, found 5,000"),
    case("update index", [trace(400, 2**31)], f"TraceRecord.update: {DB_RANGE}, found 2,147,483,648"),
    case("episode index", [EpisodeRecord(200, 100, 2**31, 1.0, 200)],
         f"EpisodeRecord.episode: {DB_RANGE}, found 2,147,483,648"),
    # evaluations: strictly increasing frames, exactly budget.eval_episodes, the run's random_action_prob
    case("eval frame back", [evaluation(500), evaluation(0)],
         "EvalRecord.frame: expected a frame above the previous evaluation's (500): ",
         "evaluations come in strictly increasing frames, found 0"),
    case("eval twice", [evaluation(0), evaluation(0)],
         "EvalRecord.frame: expected a frame above the previous evaluation's (0): ",
         "evaluations come in strictly increasing frames, found 0"),
    case("eval episodes", [evaluation(0, episodes=3)],
         "EvalRecord.episode_returns: expected exactly 2 returns (the run's budget.eval_episodes), ",
         "found 3"),
    case("eval random actions", [evaluation(0, p=0.5)],
         "EvalRecord.random_action_prob: expected 0.0 (the run's random_action_prob), found 0.5"),
    # episodes: strictly increasing index, each starting where the one before ended or later
    case("episode duplicate", [episode(200, 0), episode(400, 0)],
         "EpisodeRecord.episode: expected an index above the previous episode's (0): ",
         "indices strictly increase, no duplicates, found 0"),
    case("episode frame back", [episode(400, 0), episode(200, 1)],
         "EpisodeRecord.frame: expected at least 600: an episode of 200 frames starts where the ",
         "previous one ended (frame 400) or later, found 200"),
    case("episodes overlap", [episode(200, 0), episode(300, 1)],
         "EpisodeRecord.frame: expected at least 400: an episode of 200 frames starts where the ",
         "previous one ended (frame 200) or later, found 300"),
    case("episode longer than run", [episode(200, 0, length=300)],
         "EpisodeRecord.length: expected at most the episode's end frame (200), found 300"),
    # traces: strictly increasing update index, frames never back
    case("trace update twice", [trace(400, 25), trace(500, 25)],
         "TraceRecord.update: expected an update index above the previous trace's (25): ",
         "indices strictly increase, found 25"),
    case("trace frame back", [trace(500, 25), trace(400, 50)],
         "TraceRecord.frame: expected at least the previous trace's frame (500), found 400"),
    # the summary: the frame the records reached, the outcome they tell, sane timings, and last
    case("summary past budget", [episode(1000, 0, length=1000), summary(1_000_000)],
         f"RunSummary.frame: {FRAMES}, found 1,000,000"),
    case("summary past records", [evaluation(0), episode(200, 0), summary(1000)],
         "RunSummary.frame: expected the last frame the attempt's records reached (200) or less than ",
         "budget.eval_every_frames (500) past it, found 1,000"),
    case("summary short of records", [episode(1000, 0, length=1000), summary(800)],
         "RunSummary.frame: expected the last frame the attempt's records reached (1,000) or less than ",
         "budget.eval_every_frames (500) past it, found 800"),
    case("diverged said done", [episode(200, 0), Diverged(300, 150, "critic_loss", math.inf), summary(300)],
         "RunSummary.outcome: expected 'diverged' (the attempt sent a Diverged record), found 'done'"),
    case("done said diverged", [episode(200, 0), summary(200, "diverged")],
         "RunSummary.outcome: expected 'done' or 'stopped' (the attempt sent no Diverged record), ",
         "found 'diverged'"),
    case("negative wall", [summary(0, wall=-1.0)],
         "RunSummary.wall_seconds: expected a finite number of at least 0, found -1.0"),
    case("infinite speed", [summary(0, fps=math.inf)],
         "RunSummary.frames_per_second: expected a finite number of at least 0, found inf"),
    case("after the summary", [summary(0), episode(200, 0)],
         "EpisodeRecord: expected nothing after the attempt's RunSummary (frame 0), found a EpisodeRecord"),
    # the type checks of agents/records.py come first
    case("type", [EpisodeRecord(-1, 0, 0, 1.0, 0)],
         "EpisodeRecord.frame: expected a non-negative integer, found -1"),
]


@pytest.mark.parametrize(("records", "message"), BROKEN)
def test_each_rule_refuses_with_one_message_naming_the_record_field_value_and_rule(
    records: list, message: str
) -> None:
    assert refused(records) == message


def test_a_resumed_attempt_starts_at_its_checkpoint_frame() -> None:
    rules = RunRecords(RUN, resume_frame=600)
    for record in (evaluation(600), episode(800, 3), trace(800, 75), evaluation(1000), summary(1000)):
        rules.check(record)
    assert refused([episode(400, 2)], resume_frame=600) == (
        "EpisodeRecord.frame: expected a value in the frame this attempt resumed at, 600 .. 1,000 (the run's "
        "budget.frames), found 400")
    # nothing sent after a resume: the summary is at the frame it resumed from
    assert RunRecords(RUN, resume_frame=600).check(summary(600)) == summary(600)
    assert "RunSummary.frame" in refused([summary(0)], resume_frame=600)


def test_after_a_refused_record_every_later_one_is_refused_and_counted() -> None:
    rules = RunRecords(RUN)
    rules.check(evaluation(0))
    with pytest.raises(RecordError, match="found 1,099,511,627,776"):
        rules.check(episode(2**40, 0))
    for record in (episode(200, 0), evaluation(500), summary(500)):  # well formed, all refused now
        with pytest.raises(RecordError, match="found 1,099,511,627,776"):
            rules.check(record)
    assert rules.summary is None and rules.reached == 0  # nothing of them counted
    assert rules.message() == (f"RecordError: EpisodeRecord.frame: {FRAMES}, found 1,099,511,627,776 "
                               "(3 records sent after it were dropped)")
    with pytest.raises(RecordError):
        rules.summary_of(summary(500))


def test_a_returned_summary_is_checked_when_none_was_sent() -> None:
    rules = RunRecords(RUN)
    rules.check(episode(200, 0))
    with pytest.raises(RecordError, match="RunSummary.frame"):
        rules.summary_of(summary(1000))
    sent = RunRecords(RUN)
    sent.check(summary(0))
    assert sent.summary_of(summary(1000)) == summary(0)  # the one it sent is the attempt's


def test_an_evaluate_run_reports_at_its_policy_frame_with_its_random_action_prob() -> None:
    evaluate = dataclasses.replace(RUN, kind="evaluate", random_action_prob=0.3)
    rules = RunRecords(evaluate)
    rules.check(evaluation(200_000, p=0.3))  # the source run's frame: beyond this run's own budget
    rules.check(summary(200_000))
    assert refused([evaluation(5000)], evaluate) == (
        "EvalRecord.random_action_prob: expected 0.3 (the run's random_action_prob), found 0.0")
    assert refused([evaluation(DB_INT_MAX + 1, p=0.3)], evaluate).startswith(
        "EvalRecord.frame: expected a value in 0 .. 2,147,483,647 (the database's integer range)")
    assert refused([evaluation(200_000, p=0.3), summary(200_001)], evaluate) == (
        "RunSummary.frame: expected the last frame the attempt's records reached (200,000), found 200,001")


# --- DrQ-v2's own loop keeps every rule ---

@pytest.fixture(scope="module")
def _one_thread():  # type: ignore[no-untyped-def]
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.mark.usefixtures("_one_thread")
def test_drqv2_records_pass_in_a_run_a_resume_and_a_random_action_evaluation() -> None:
    # 600 frames: the budget ends between evaluations (at 0 and 400)
    config = dataclasses.replace(RUN, budget=Budget(frames=600, eval_every_frames=400, eval_episodes=2))
    rules, checkpoints = RunRecords(config), []

    def keep(record: Any) -> None:
        rules.check(record)
        if isinstance(record, CheckpointRecord):
            checkpoints.append(record)

    done = train(config, keep, trace_every_updates=10, checkpoint_frames=(0,), resumable_every_frames=400)
    assert rules.refused is None and rules.summary == done and done.frame == 600
    resumable = next(c for c in checkpoints if c.resumable)
    resumed = RunRecords(config, resume_frame=resumable.frame)
    again = train(config, resumed.check, trace_every_updates=10, resumable_every_frames=400,
                  resume_from=resumable.payload)
    assert resumed.refused is None and again.frame == 600
    final = checkpoints[-1].payload
    evaluate = dataclasses.replace(config, kind="evaluate", random_action_prob=0.5)
    checked = RunRecords(evaluate)
    evaluate_policy(final, evaluate, checked.check)
    assert checked.refused is None and checked.summary is not None and checked.summary.frame == 600


@pytest.mark.usefixtures("_one_thread")
def test_drqv2_records_of_a_diverging_run_pass() -> None:
    config = dataclasses.replace(RUN, agent=dataclasses.replace(LOOP, lr=1e30))
    rules = RunRecords(config)
    ended = train(config, rules.check, trace_every_updates=5)
    assert rules.refused is None and ended.outcome == "diverged" and rules.diverged


def test_an_evaluate_run_of_a_policy_that_acts_nan_ends_diverged() -> None:
    """A saved policy whose actor is NaN: the evaluate run is diverged (once, never retried), not failed."""
    asset = Path(__file__).with_name("agent_assets") / "v1-states-resume.pt"
    payload = checkpoint.upgrade(checkpoint.load(asset))
    actor = payload["agent"]["nets"]["actor"]
    for name in actor:
        actor[name] = torch.full_like(actor[name], math.nan)
    config = dataclasses.replace(RunConfig.from_dict(payload["config"]), kind="evaluate")
    records: list[Any] = []
    rules = RunRecords(config)

    def keep(record: Any) -> None:
        rules.check(record)
        records.append(record)

    summary = evaluate_policy(payload, config, keep)
    assert [type(r).__name__ for r in records] == ["Diverged", "RunSummary"]
    assert records[0].metric == "eval_action" and math.isnan(records[0].value)
    assert summary.outcome == "diverged" and rules.refused is None
