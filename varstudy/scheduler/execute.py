"""Executing a queued study from the command line: Ray up, progress on, scheduler loop, Ray down.

`submit` queues a plan (with its RunSettings, kept with the study in the store) and then calls
`execute_study`; `resume NAME` calls it alone, with the settings read back from the store; `--detach`
runs `varstudy resume` as a background process in its own session with its log under the artifacts
root, so closing the terminal does not stop it and `varstudy status` follows it from the database.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from agents.settings import RunSettings
from varstudy.scheduler.dispatch import Scheduler, SchedulerOptions, SchedulerResult
from varstudy.scheduler.interrupt import stop_at_safe_points
from varstudy.scheduler.progress import PlannedRun, ProgressSink, run_frames
from varstudy.scheduler.ray_setup import RayStartError, RayTarget, connect, disconnect, load_ray
from varstudy.scheduler.status import status_counts
from varstudy.vocabulary import UNFINISHED

if TYPE_CHECKING:
    from varstudy.store.protocol import SchedulerStore


@dataclass(frozen=True, slots=True)
class StudyOutcome:
    """What `submit`/`resume` report at the end, and their exit code."""

    result: SchedulerResult
    counts: dict[str, int]  # runs of the study by status, at the end

    @property
    def exit_code(self) -> int:
        if self.result.interrupted:
            return 130
        unfinished = sum(n for status, n in self.counts.items() if status in UNFINISHED)
        return 1 if self.counts.get("failed", 0) or unfinished else 0


def legacy_settings_path(artifacts: str | Path, study: str) -> Path:
    """Where varstudy before migration 0007 kept a study's settings (under the artifacts root)."""
    return Path(artifacts) / "studies" / f"{study}.json"


def study_settings(store: SchedulerStore, study: str,
                   artifacts: str | Path) -> tuple[RunSettings, str | None]:
    """The settings stored with the study, and None; for a study submitted before 0007 (none stored),
    the old file under `artifacts` or else the defaults, with a line that says which."""
    stored = store.study_settings(study)
    if stored is not None:
        return stored, None
    legacy = legacy_settings_path(artifacts, study)
    if legacy.exists():
        values = json.loads(legacy.read_text())
        values.pop("overrides", None)
        return RunSettings.from_dict(
            values
        ), f"run settings of {study!r} read from {legacy} (submitted before they were stored)"
    return RunSettings(), (
        f"no run settings stored for {study!r} (submitted before they were) and no {legacy}: "
        "the defaults are used (trace every 100 updates, no checkpoints)"
    )


def planned_runs(store: SchedulerStore, study: str) -> list[PlannedRun]:
    """The study's runs as the progress bars count them (train runs count their frame budget)."""
    from agents.config import RunConfig

    frame = store.load_runs(study)
    return [
        PlannedRun(
            row.run_id, row.method, run_frames(RunConfig.from_dict(json.loads(row.config))), row.status
        )
        for row in frame.itertuples(index=False)
    ]


def ray_log_path(artifacts: str | Path, study: str) -> Path:
    """Where Ray's own lines of one scheduler go (ray_setup.py keeps them off the terminal)."""
    return Path(artifacts) / "logs" / f"{study}-ray-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}.log"


def execute_study(store: SchedulerStore, study: str, options: SchedulerOptions, target: RayTarget,
                  progress: ProgressSink) -> StudyOutcome:
    """Run the study's queued runs on Ray until none is queued or running; Ctrl-C or `kill PID`
    requeues runs in flight (at the loop's next safe point: interrupt.py), and during Ray's start
    ends it at once. A study with nothing queued or running starts no Ray."""
    counts = status_counts(store, study)
    if not any(counts.get(status, 0) for status in UNFINISHED):
        progress.begin(planned_runs(store, study))
        progress.end()
        return StudyOutcome(SchedulerResult({}), counts)
    connected = False
    try:
        with stop_at_safe_points() as stop:
            load_ray(target)  # an import is ours to finish: a signal waits for it
            try:
                with stop.at_once():  # ray.init holds no runs: a signal ends it where it lands
                    connected = connect(target, ray_log_path(options.artifacts, study))
            except RayStartError:
                if stop.requested:  # the signal reached Ray's code, which made it another error
                    raise KeyboardInterrupt from None
                raise
            stop.install()  # again: what Ray's start-up or its threads may have changed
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


def detach(arguments: list[str], artifacts: str | Path, study: str) -> tuple[int, Path]:
    """Start `varstudy resume STUDY ARGS...` in the background (own session); returns (pid, log path)."""
    log = Path(artifacts) / "logs" / f"{study}-{time.strftime('%Y%m%d-%H%M%S')}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "ab") as out:
        process = subprocess.Popen([sys.executable, "-m", "varstudy", "resume", study, *arguments],
                                   stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                   start_new_session=True, close_fds=True)
    return process.pid, log
