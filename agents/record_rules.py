"""Records checked against their run, not only by type: what one attempt's records may say.

agents/records.py's `validate` checks that a record is well formed; `RunRecords` checks that it is
possible for this run: frames and steps within the frames the attempt covers (from 0, or from the
frame a resumed attempt starts at, to `budget.frames`) and within the database's INTEGER columns;
evaluations in strictly increasing frames with exactly `budget.eval_episodes` episodes at the run's
`random_action_prob`; episodes in strictly increasing index, each starting no earlier than the one
before ended; traces in strictly increasing update index; one `RunSummary`, last, whose frame is the
last frame the records reached (less than one evaluation interval further: the budget may end
between evaluations) and whose outcome matches them. The worker (varstudy/worker.py) checks every
agent's records with it, DrQ-v2's included, before anything is sent on.

The first record that breaks a rule is a RecordError whose message names the record, the field,
the value and the rule; every record after it is refused with the same error (and counted), so
nothing the agent sends after a lie reaches a batch, a progress bar or a throughput.

An evaluate run (the random-action sensitivity) reports one evaluation at the frame of the policy
it evaluates, which is the source run's budget and not its own: only the database's range bounds
its frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from agents.config import RunConfig
from agents.records import (
    CheckpointRecord,
    Diverged,
    EpisodeRecord,
    EvalRecord,
    Record,
    RecordError,
    RunSummary,
    TraceRecord,
    validate,
)

DB_INT_MAX = 2**31 - 1  # the records' integer columns: PostgreSQL INTEGER (SQLite's are wider)
_DB_RANGE = f"0 .. {DB_INT_MAX:,} (the database's integer range)"


@dataclass(frozen=True, slots=True)
class Bounds:
    """The frames one attempt's records may lie in, and how to say so."""

    low: int  # 0, or the frame a resumed attempt starts from
    high: int  # budget.frames (evaluate runs: the database's range)
    why: str  # the rule in words, for messages

    @classmethod
    def of(cls, run: RunConfig, resume_frame: int | None) -> Bounds:
        low = max(0, int(resume_frame or 0))
        if run.kind == "evaluate":
            why = f"{low:,} .. {DB_INT_MAX:,} (the database's integer range)" if low else _DB_RANGE
            return cls(low, DB_INT_MAX, why)
        high = min(run.budget.frames, DB_INT_MAX)
        start = f"the frame this attempt resumed at, {low:,}" if low else "0"
        return cls(low, high, f"{start} .. {high:,} (the run's budget.frames)")


def refusal(record: Any, name: str, expected: str, found: Any) -> RecordError:
    """The one message of a refused record: the record, the field, the rule and the value."""
    shown = f"{found:,}" if isinstance(found, int) and not isinstance(found, bool) else repr(found)
    return RecordError(f"{type(record).__name__}.{name}: expected {expected}, found {shown}")


class RunRecords:
    """The records of one attempt of `run`, checked in the order they are sent (see the module doc)."""

    def __init__(self, run: RunConfig, resume_frame: int | None = None) -> None:
        self.run = run
        self.bounds = Bounds.of(run, resume_frame)
        self.refused: RecordError | None = None
        self.dropped = 0  # records sent after the refused one
        self.summary: RunSummary | None = None
        self.reached = self.bounds.low  # the furthest frame an episode, evaluation, trace or Diverged reached
        self.diverged = False
        self._last: dict[type, Any] = {}  # the last record of each type that passed

    def check(self, record: Any) -> Record:
        """The record, well formed and possible for this run; RecordError otherwise (and for ever after)."""
        if self.refused is not None:
            self.dropped += 1
            raise self.refused
        try:
            checked = validate(record)
            self._check(checked)
        except RecordError as error:
            self.refused = error
            raise
        if not isinstance(checked, (CheckpointRecord, RunSummary)):
            self.reached = max(self.reached, checked.frame)
            self._last[type(checked)] = checked
        self.diverged = self.diverged or isinstance(checked, Diverged)
        if isinstance(checked, RunSummary):
            self.summary = checked
        return checked

    def summary_of(self, returned: RunSummary) -> RunSummary:
        """The attempt's summary: the one it sent, else the one its run returned, checked now."""
        return self.summary if self.summary is not None else self.check(returned)  # type: ignore[return-value]

    def message(self) -> str | None:
        """The refusal as the attempt's error, one line (None if nothing was refused)."""
        if self.refused is None:
            return None
        after = f" ({self.dropped:,} records sent after it were dropped)" if self.dropped else ""
        return f"RecordError: {self.refused}{after}"

    # --- the rules ---
    def _check(self, record: Record) -> None:
        if self.summary is not None:
            raise RecordError(f"{type(record).__name__}: expected nothing after the attempt's RunSummary "
                              f"(frame {self.summary.frame:,}), found a {type(record).__name__}")
        bounds = self.bounds
        _within(record, "frame", record.frame, bounds.low, bounds.high, bounds.why)
        step = getattr(record, "step", None)
        if step is not None:  # agent steps: never more than the frames
            _within(record, "step", step, 0, bounds.high, f"0 .. {bounds.high:,} (as the frames)")
        if isinstance(record, EpisodeRecord):
            self._episode(record)
        elif isinstance(record, EvalRecord):
            self._evaluation(record)
        elif isinstance(record, TraceRecord):
            self._trace(record)
        elif isinstance(record, RunSummary):
            self._summary(record)

    def _episode(self, record: EpisodeRecord) -> None:
        previous: EpisodeRecord | None = self._last.get(EpisodeRecord)
        _within(record, "episode", record.episode, 0, DB_INT_MAX, _DB_RANGE)
        if record.length > record.frame:
            raise refusal(record, "length", f"at most the episode's end frame ({record.frame:,})",
                          record.length)
        if previous is None:
            return
        if record.episode <= previous.episode:
            raise refusal(record, "episode", f"an index above the previous episode's ({previous.episode:,}): "
                          "indices strictly increase, no duplicates", record.episode)
        if record.frame - record.length < previous.frame:
            raise refusal(record, "frame", f"at least {previous.frame + record.length:,}: an episode of "
                          f"{record.length:,} frames starts where the previous one ended (frame "
                          f"{previous.frame:,}) or later", record.frame)

    def _evaluation(self, record: EvalRecord) -> None:
        wanted = self.run.budget.eval_episodes
        if len(record.episode_returns) != wanted:
            raise refusal(record, "episode_returns", f"exactly {wanted:,} returns (the run's "
                          "budget.eval_episodes)", len(record.episode_returns))
        if record.random_action_prob != self.run.random_action_prob:
            raise refusal(record, "random_action_prob", f"{self.run.random_action_prob!r} (the run's "
                          "random_action_prob)", record.random_action_prob)
        previous: EvalRecord | None = self._last.get(EvalRecord)
        if previous is not None and record.frame <= previous.frame:
            raise refusal(record, "frame", f"a frame above the previous evaluation's ({previous.frame:,}): "
                          "evaluations come in strictly increasing frames", record.frame)

    def _trace(self, record: TraceRecord) -> None:
        _within(record, "update", record.update, 0, DB_INT_MAX, _DB_RANGE)
        previous: TraceRecord | None = self._last.get(TraceRecord)
        if previous is None:
            return
        if record.update <= previous.update:
            raise refusal(record, "update", f"an update index above the previous trace's "
                          f"({previous.update:,}): indices strictly increase", record.update)
        if record.frame < previous.frame:
            raise refusal(record, "frame", f"at least the previous trace's frame ({previous.frame:,})",
                          record.frame)

    def _summary(self, record: RunSummary) -> None:
        slack = 0 if self.run.kind == "evaluate" else max(self.run.budget.eval_every_frames,
                                                          self.run.env.action_repeat) - 1
        if not self.reached <= record.frame <= self.reached + slack:
            beyond = f" or less than budget.eval_every_frames ({slack + 1:,}) past it" if slack else ""
            raise refusal(record, "frame", f"the last frame the attempt's records reached "
                          f"({self.reached:,}){beyond}", record.frame)
        if (record.outcome == "diverged") != self.diverged:
            expected = "'diverged' (the attempt sent a Diverged record)" if self.diverged else (
                "'done' or 'stopped' (the attempt sent no Diverged record)")
            raise refusal(record, "outcome", expected, record.outcome)
        for name in ("wall_seconds", "frames_per_second"):
            value = getattr(record, name)
            if not (math.isfinite(value) and value >= 0):
                raise refusal(record, name, "a finite number of at least 0", value)


def _within(record: Record, name: str, value: int, low: int, high: int, why: str) -> None:
    if not low <= value <= high:
        raise refusal(record, name, f"a value in {why}", value)
