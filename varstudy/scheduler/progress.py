"""What an attached `varstudy submit` shows while it runs: a rich live display, JSON lines, or nothing.

The scheduler reports events (a run started, advanced to a frame, finished); a sink turns them into
output. `RichProgress` draws overall and per-method bars (runs and frames, with an ETA), the runs in
flight with their latest evaluation return, and failures as they happen; where stderr is no terminal
(a CI log, `nohup`), `LineProgress` prints the same counts as a plain line every 30 s, since a live
display there shows nothing until the end. `JsonProgress` writes one
JSON object per event for scripts and CI logs; `NullProgress` (`--quiet`) prints nothing. While the
database refuses (locked, unreachable), both say so: "database locked, retrying in 4s".
"""

from __future__ import annotations

import json
import sys
import time
from collections import Counter
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from typing import Any, TextIO

from rich.console import Console, Group
from rich.live import Live
from rich.progress import BarColumn, MofNCompleteColumn, Progress, ProgressColumn, Task, TaskID, TextColumn
from rich.table import Table
from rich.text import Text

from varstudy.scheduler.outage import describe
from varstudy.vocabulary import SETTLED  # a run the bars count as finished


@dataclass(frozen=True, slots=True)
class RunView:
    """A run as the display shows it."""

    run_id: str
    method: str
    task: str
    seed: int
    frames: int  # the run's budget
    attempt: int = 1
    start_frame: int = 0  # a resumed attempt starts at its checkpoint

    @classmethod
    def of(cls, claim: Any, start_frame: int = 0) -> RunView:
        config = claim.config
        return cls(claim.run_id, claim.method, config.env.task, config.seeds.seed, run_frames(config),
                   claim.attempt_number, start_frame)


@dataclass(frozen=True, slots=True)
class PlannedRun:
    """A run of the study when the display starts: what the bars count towards."""

    run_id: str
    method: str
    frames: int
    status: str


def run_frames(config: Any) -> int:
    """Frames a run is counted for: its training budget (an evaluate run trains none)."""
    return config.budget.frames if config.kind == "train" else 0


class ProgressSink:
    """What the scheduler reports; every event is a no-op here, so this is also `--quiet`."""

    def begin(self, runs: Iterable[PlannedRun]) -> None: ...

    def started(self, run: RunView) -> None: ...

    def advanced(self, run_id: str, frame: int, last_return: float | None) -> None: ...

    def finished(self, run_id: str, outcome: str, error: str | None) -> None: ...

    def store_unavailable(self, error: str, retry_in: float) -> None:
        """The database refused a call; the next try is in `retry_in` seconds (the runs are kept)."""

    def store_available(self) -> None:
        """The database answers again after an outage."""

    def tick(self) -> None: ...

    def end(self) -> None: ...


NullProgress = ProgressSink


class JsonProgress(ProgressSink):
    """`--json`: one JSON object per line and event; progress at most once per `interval` per run."""

    def __init__(self, stream: TextIO | None = None, interval: float = 5.0) -> None:
        self._stream = stream or sys.stdout
        self._interval = interval
        self._last: dict[str, tuple[float, Any]] = {}  # run -> (time, (frame, return)) last written

    def _emit(self, event: str, **fields: Any) -> None:
        self._stream.write(json.dumps({"event": event, "time": round(time.time(), 3), **fields}) + "\n")
        self._stream.flush()

    def begin(self, runs: Iterable[PlannedRun]) -> None:
        runs = list(runs)
        self._emit("begin", runs=len(runs), done=sum(r.status == "done" for r in runs),
                   frames=sum(r.frames for r in runs))

    def started(self, run: RunView) -> None:
        self._emit("started", **asdict(run))

    def advanced(self, run_id: str, frame: int, last_return: float | None) -> None:
        now = time.monotonic()
        last_time, last_seen = self._last.get(run_id, (-1e9, None))
        if now - last_time >= self._interval and last_seen != (frame, last_return):
            self._last[run_id] = (now, (frame, last_return))
            self._emit("progress", run_id=run_id, frame=frame, last_return=last_return)

    def finished(self, run_id: str, outcome: str, error: str | None) -> None:
        self._last.pop(run_id, None)
        self._emit("finished", run_id=run_id, outcome=outcome, error=error)

    def store_unavailable(self, error: str, retry_in: float) -> None:
        self._emit(
            "store_unavailable", message=describe(error, retry_in), retry_in=round(retry_in, 1), error=error
        )

    def store_available(self) -> None:
        self._emit("store_available")


class _EtaColumn(ProgressColumn):
    """The time left of a bar's scope (the study or a method), from the frames trained since `begin`:
    rich's own estimate would count runs finished before and a resumed run's start frame as speed."""

    def __init__(self, sink: RichProgress) -> None:
        super().__init__()
        self.sink = sink

    def render(self, task: Task) -> Text:
        return Text(self.sink.eta(task.id), style="progress.remaining")


class RichProgress(ProgressSink):
    """The live display of an attached scheduler."""

    def __init__(self, console: Console | None = None, refresh_per_second: float = 4.0) -> None:
        self.console = console or Console(stderr=True)
        self.bars = Progress(TextColumn("{task.description:<24}"), BarColumn(), MofNCompleteColumn(),
                             TextColumn("{task.fields[unit]}"), _EtaColumn(self), console=self.console)
        self._tasks: dict[tuple[str, str], TaskID] = {}  # (method or "all", "runs"|"frames") -> bar
        self._scope: dict[TaskID, str] = {}  # bar -> its method or "all"
        self._start: float | None = None  # monotonic time at begin
        self._planned: dict[str, PlannedRun] = {}
        self._flying: dict[str, tuple[RunView, int, float | None]] = {}
        self._settled: dict[str, str] = {}  # run_id -> the status it settled with
        self._trained: Counter[str] = Counter()  # frames trained by this scheduler's attempts, per scope
        self._lost = 0  # attempts lost (their runs go back to the queue)
        self.failures: list[str] = []
        self._outage: tuple[str, float] | None = None  # (error, monotonic time of the next try)
        self._live = Live(console=self.console, refresh_per_second=refresh_per_second, transient=False,
                          get_renderable=self._render)

    def begin(self, runs: Iterable[PlannedRun]) -> None:
        self._start = time.monotonic()
        self._planned = {run.run_id: run for run in runs}
        methods = sorted({run.method for run in self._planned.values()})
        for scope in ["all", *methods]:
            members = [r for r in self._planned.values() if scope in ("all", r.method)]
            label = "study" if scope == "all" else scope
            self._tasks[scope, "runs"] = self.bars.add_task(label, total=len(members), unit="runs")
            self._tasks[scope, "frames"] = self.bars.add_task(
                "frames" if scope == "all" else f"{scope} frames", total=sum(r.frames for r in members),
                unit="frames")
            self._scope[self._tasks[scope, "runs"]] = self._scope[self._tasks[scope, "frames"]] = scope
        for run in self._planned.values():
            if run.status in SETTLED:
                self._settle(run.run_id, +1, run.status)
        self._show()

    def _show(self) -> None:
        self._live.start()

    def started(self, run: RunView) -> None:
        if run.run_id in self._settled:  # a retried run is not settled any more
            self._settle(run.run_id, -1)
        self._flying[run.run_id] = (run, run.start_frame, None)
        self._add_frames(run.run_id, run.start_frame)

    def advanced(self, run_id: str, frame: int, last_return: float | None) -> None:
        if run_id in self._flying:
            view, before, _ = self._flying[run_id]
            self._flying[run_id] = (view, frame, last_return)
            self._add_frames(run_id, frame - before)
            for scope in ("all", view.method):
                self._trained[scope] += frame - before

    def finished(self, run_id: str, outcome: str, error: str | None) -> None:
        _, frame, _ = self._flying.pop(run_id, (None, 0, None))
        self._add_frames(run_id, -frame)  # the live count goes; a settled run counts its whole budget
        if outcome in SETTLED:
            self._settle(run_id, +1, outcome)
        self._lost += outcome == "lost"
        if outcome not in ("done", "stopped"):
            last_line = (error or "").strip().splitlines()[-1:] or [""]
            self.failures.append(f"[red]{outcome}[/] {run_id} {last_line[0][:120]}")
            self.console.print(self.failures[-1])

    def _settle(self, run_id: str, sign: int, status: str = "done") -> None:
        """Count a finished run (sign +1, with its status) or un-count it when it starts again (-1)."""
        planned = self._planned.get(run_id)
        if planned is None:
            return
        for scope in ("all", planned.method):
            self.bars.advance(self._tasks[scope, "runs"], sign)
        self._add_frames(run_id, sign * planned.frames)
        if sign > 0:
            self._settled[run_id] = status
        else:
            self._settled.pop(run_id, None)

    def _add_frames(self, run_id: str, frames: int) -> None:
        planned = self._planned.get(run_id)
        if planned is not None and frames:
            for scope in ("all", planned.method):
                self.bars.advance(self._tasks[scope, "frames"], frames)

    def eta(self, bar: TaskID) -> str:
        """The time left of the bar's scope: its frames left at the speed it trained at since `begin`
        (empty once none are left)."""
        scope = self._scope.get(bar, "all")
        frames = next(task for task in self.bars.tasks if task.id == self._tasks[scope, "frames"])
        left = (frames.total or 0) - frames.completed
        if left <= 0:
            return ""
        elapsed = time.monotonic() - self._start if self._start is not None else 0.0
        trained = self._trained[scope]
        return _duration(left * elapsed / trained) if trained > 0 and elapsed > 0 else "unknown"

    def store_unavailable(self, error: str, retry_in: float) -> None:
        self._outage = error, time.monotonic() + retry_in
        self.console.print(f"[yellow]{describe(error, retry_in)}[/]")

    def store_available(self) -> None:
        self._outage = None
        self.console.print("[green]database answers again[/]")

    def tick(self) -> None:
        self._live.refresh()

    def end(self) -> None:
        self._live.stop()

    def _render(self) -> Group:
        table = Table(title=f"{len(self._flying)} runs in flight", title_justify="left", expand=False)
        for column in ("run", "method", "task", "seed", "attempt", "frames", "last eval return"):
            table.add_column(column)
        for view, frame, last_return in list(self._flying.values())[:20]:
            shown = "" if last_return is None else f"{last_return:.1f}"
            table.add_row(view.run_id[:11], view.method, view.task, str(view.seed), str(view.attempt),
                          f"{frame}/{view.frames}", shown)
        if self._outage is None:
            return Group(self.bars, table)
        error, retry_at = self._outage
        return Group(self.bars, f"[yellow]{describe(error, retry_at - time.monotonic())}[/]", table)


class LineProgress(RichProgress):
    """The display when stderr is no terminal (a CI log, `nohup`): the same counts as plain lines, one
    every `interval` seconds and one at the end; failures and database outages at once."""

    def __init__(self, console: Console | None = None, interval: float = 30.0) -> None:
        super().__init__(console or Console(stderr=True, soft_wrap=True, highlight=False))
        self.interval = interval
        self._next_line = 0.0

    def _show(self) -> None:
        self.line()

    def tick(self) -> None:
        if time.monotonic() >= self._next_line:
            self.line()

    def end(self) -> None:
        self.line()

    def line(self) -> None:
        """`HH:MM:SS runs 3/10 done (1 cancelled), 2 in flight, frames 45,000/100,000, ETA 12 min`: done
        counts every finished run, the parenthesis says which did not end done."""
        self._next_line = time.monotonic() + self.interval
        runs, frames = (self.bars.tasks[self._tasks["all", kind]] for kind in ("runs", "frames"))
        others = Counter(status for status in self._settled.values() if status != "done")
        said = [f"{n} {status}" for status, n in sorted(others.items())]
        said += [f"{self._lost} attempts lost"] if self._lost else []
        aside = f" ({', '.join(said)})" if said else ""
        time_left = self.eta(self._tasks["all", "frames"])  # empty once no frames are left
        eta = f", ETA {time_left}" if time_left else ""
        self.console.print(
            f"{time.strftime('%H:%M:%S')} runs {int(runs.completed)}/{int(runs.total or 0)} done"
            f"{aside}, {len(self._flying)} in flight, frames {int(frames.completed):,}/"
            f"{int(frames.total or 0):,}{eta}",
            markup=False,
        )


def _duration(seconds: float) -> str:
    minutes = seconds / 60
    return (
        f"{seconds:.0f} s"
        if seconds < 90
        else f"{minutes:.0f} min"
        if minutes < 90
        else f"{minutes / 60:.1f} h"
    )


def make_progress(mode: str, *, terminal: bool | None = None) -> ProgressSink:
    """`rich` (default: a live display on a terminal, plain periodic lines elsewhere), `json` (--json)
    or `quiet` (--quiet)."""
    if mode == "json":
        return JsonProgress()
    if mode == "quiet":
        return NullProgress()
    if terminal is None:
        terminal = sys.stderr.isatty()
    return RichProgress() if terminal else LineProgress()
