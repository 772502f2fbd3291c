"""Executing a queued study from the command line: Ray up, progress on, scheduler loop, Ray down.

`submit` queues a plan and then calls `execute_study`; `resume NAME` calls it alone, reading the
study's worker settings back (`save_settings` at submit time, under the artifacts root); `--detach`
runs `varstudy resume` as a background process in its own session with its log under the artifacts
root, so closing the terminal does not stop it and `varstudy status` follows it from the database.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from varstudy.scheduler.dispatch import Scheduler, SchedulerOptions, SchedulerResult
from varstudy.scheduler.interrupt import stop_at_safe_points
from varstudy.scheduler.progress import PlannedRun, ProgressSink, run_frames
from varstudy.scheduler.ray_setup import RayTarget, connect, disconnect
from varstudy.scheduler.status import status_counts

SETTING_KEYS = ("trace_every_updates", "checkpoint_frames", "resumable_every_frames", "stall_seconds")


@dataclass(frozen=True, slots=True)
class StudyOutcome:
    """What `submit`/`resume` report at the end, and their exit code."""

    result: SchedulerResult
    counts: dict[str, int]  # runs of the study by status, at the end

    @property
    def exit_code(self) -> int:
        if self.result.interrupted:
            return 130
        unfinished = sum(n for status, n in self.counts.items() if status in ("queued", "running"))
        return 1 if self.counts.get("failed", 0) or unfinished else 0


def settings_path(artifacts: str | Path, study: str) -> Path:
    return Path(artifacts) / "studies" / f"{study}.json"


def plan_settings(plan: Any) -> dict[str, Any]:
    """A StudyPlan's worker settings: how often to trace, where to checkpoint."""
    return {key: getattr(plan, key) for key in SETTING_KEYS}


def save_settings(artifacts: str | Path, study: str, plan: Any) -> Path:
    """Keep the plan's worker settings (not part of run ids, so not in the store) for `resume`."""
    path = settings_path(artifacts, study)
    path.parent.mkdir(parents=True, exist_ok=True)
    values = plan_settings(plan)
    values["checkpoint_frames"] = list(values["checkpoint_frames"])
    path.write_text(json.dumps({**values, "overrides": list(getattr(plan, "overrides", ()))}, indent=1))
    return path


def load_settings(artifacts: str | Path, study: str) -> dict[str, Any]:
    """The settings `submit` saved for the study, else the spec's defaults for them."""
    from varstudy.spec.expand import RUN_DEFAULTS

    path = settings_path(artifacts, study)
    values = json.loads(path.read_text()) if path.exists() else dict(RUN_DEFAULTS)
    return {"trace_every_updates": int(values["trace_every_updates"]),
            "checkpoint_frames": tuple(int(f) for f in values["checkpoint_frames"]),
            "resumable_every_frames": values["resumable_every_frames"],
            "stall_seconds": int(values.get("stall_seconds", RUN_DEFAULTS["stall_seconds"]))}


def planned_runs(store: Any, study: str) -> list[PlannedRun]:
    """The study's runs as the progress bars count them (train runs count their frame budget)."""
    from agents.config import RunConfig

    frame = store.load_runs(study)
    return [PlannedRun(row.run_id, row.method, run_frames(RunConfig.from_dict(json.loads(row.config))), row.status)
            for row in frame.itertuples(index=False)]


def execute_study(store: Any, study: str, options: SchedulerOptions, target: RayTarget,
                  progress: ProgressSink) -> StudyOutcome:
    """Run the study's queued runs on Ray until none is queued or running; Ctrl-C or `kill PID`
    requeues runs in flight (at the loop's next safe point: interrupt.py)."""
    connected = False
    try:
        with stop_at_safe_points() as stop:
            connected = connect(target)
            stop.install()  # after ray.init, which installs a SIGTERM handler of its own
            stop.check()
            scheduler = Scheduler(store, options, progress=progress, stop=stop)
            progress.begin(planned_runs(store, study))
            try:
                result = scheduler.run(study)
            finally:
                progress.end()
    except KeyboardInterrupt:  # before the loop had runs: nothing to release
        result = SchedulerResult({}, interrupted=True)
    finally:
        disconnect(connected)
    return StudyOutcome(result, status_counts(store, study))


def with_settings(options: SchedulerOptions, settings: dict[str, Any]) -> SchedulerOptions:
    return replace(options, **{key: settings[key] for key in SETTING_KEYS})


def detach(arguments: list[str], artifacts: str | Path, study: str) -> tuple[int, Path]:
    """Start `varstudy resume STUDY ARGS...` in the background (own session); returns (pid, log path)."""
    log = Path(artifacts) / "logs" / f"{study}-{time.strftime('%Y%m%d-%H%M%S')}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "ab") as out:
        process = subprocess.Popen([sys.executable, "-m", "varstudy", "resume", study, *arguments],
                                   stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                   start_new_session=True, close_fds=True)
    return process.pid, log
