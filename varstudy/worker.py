"""Runs one attempt of one run inside a Ray task and streams what it produces back to the scheduler.

Data flow: the scheduler sends a `Job` (the run's resolved config plus where its inputs lie); the
worker runs the run's agent (agents.plugin.run, DrQ-v2's included) in a thread, batches
the loop's records (every `flush_records` records or `flush_seconds` seconds), writes checkpoints
under the artifacts root, and yields `Started`, `RecordBatch`, `CheckpointSaved` and one final
`Finished` message. The worker never touches the database: the scheduler is its only writer.

A checkpoint message always follows the records before it, so when the store learns of a
checkpoint it already holds every record up to that frame (a resumed attempt keeps those).

An agent that sends no record for `job.settings.stall_seconds` (hung; before its first record, for that plus
STARTUP_GRACE_SECONDS: never calling back) ends the attempt
`failed` with STALL_ERROR and the stack its thread was at; the thread is interrupted, and if it does
not stop, its Ray worker process exits after that last message. The scheduler retries it as any
failed attempt.

A run that must stop (cancelled, or its scheduler stopped by Ctrl-C or SIGTERM) is told so by the
scheduler's stop board (varstudy/scheduler/stops.py), which this worker asks once per attempt; a
stall sets the same stop first. From then on the agent's `emit` returns True (varstudy/stopping.py):
the agent sees it at its next record and ends, and the attempt ends `stopped` with the reason. An
agent still running `job.settings.stop_grace_seconds` after the stop was asked for is interrupted
as a hung one is; the records it sent after True are dropped and counted in the attempt's error.
Processes the agent started end with its attempt, whichever way it ends.

Every record is checked against the run before it goes on (agents/record_rules.py: frames within the
budget, evaluations and episodes in order, ...): the first one refused fails the attempt with its one-line
message, and nothing the agent sends after it is batched, so no progress or throughput comes of it.

An artifacts folder that refuses a write (full, read-only, not ours) ends the attempt `lost` with
an error that starts with ARTIFACTS_ERROR and names the path and the reason: it is the machine's
fault, not the run's, and the scheduler stops claiming until someone frees the space.
"""

from __future__ import annotations

import ctypes
import functools
import importlib.metadata
import json
import os
import platform
import queue
import shutil
import socket
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agents.config import RunConfig
from agents.record_rules import RunRecords
from agents.records import CheckpointRecord, Diverged, Record, RecordError, RunSummary
from agents.settings import RunSettings
from varstudy.allocator import keep_freed_memory
from varstudy.stopping import ChildProcesses, StopFlag, watch
from varstudy.vocabulary import Outcome

RunFunction = Callable[["Job", Callable[[Record], "bool | None"]], RunSummary]
LIBRARIES = ("torch", "numpy", "mujoco", "dm-control", "ray", "varstudy")
ARTIFACTS_ERROR = "artifacts folder refused a write"
STALL_ERROR = "the agent sent no record for"
# added to the stall time before an attempt's first record (a fresh process's imports)
STARTUP_GRACE_SECONDS = 120.0
STALL_GRACE_SECONDS = 5.0  # an interrupted hung thread gets this long to stop before its process is ended
STALL_REASON = "the agent stalled (run.stall_seconds)"
_WAKE = object()  # put in the outbox when a stop is asked for, so the loop starts the grace at once
FULL_BELOW_BYTES = 16 << 20  # a failed checkpoint write with less free space than this: the disk is full


class AttemptStopped(BaseException):
    """Raised in an agent's thread that did not stop in time (BaseException: `except Exception` in
    the agent does not swallow it)."""


class ArtifactsUnwritable(OSError):
    """A write under the artifacts root failed; the message says which file and why, in one line."""

    @classmethod
    def of(cls, job: Job, path: Path, error: OSError) -> ArtifactsUnwritable:
        reason = error.strerror or str(error)
        return cls(f"{ARTIFACTS_ERROR}: cannot write {path}: {reason} (artifacts root {job.artifacts}: "
                   "free space or fix its permissions, then `varstudy resume` the study)")


@dataclass(frozen=True, slots=True)
class Job:
    """Everything a worker needs for one attempt; plain values only (it crosses Ray)."""

    run_id: str
    attempt_id: int
    attempt_number: int
    config: Mapping[str, Any]  # RunConfig.to_dict()
    artifacts: str  # artifacts root (a shared path on a cluster)
    dependency_paths: tuple[str, ...] = ()  # checkpoint files of `depends_on`, in order
    resume_path: str | None = None  # latest resumable checkpoint of an earlier attempt
    resume_frame: int | None = None
    settings: RunSettings = RunSettings()  # trace interval, checkpoint frames, resumable interval
    flush_records: int = 200
    flush_seconds: float = 2.0
    torch_threads: int = 1  # the run's whole CPUs: runs sharing a machine do not oversubscribe it
    hold_started_seconds: float = 0.0  # send `Started` with the first output if that comes this soon
    keep_freed_memory: bool = True  # glibc keeps freed blocks for the next update (varstudy.allocator)
    owner: str = ""  # the scheduler that claimed it: with attempt_id, its key on the stop board
    agent_folders: str = ""  # where the scheduler looks for `module:function` agents (agents.plugin)

    @property
    def attempt_dir(self) -> Path:
        return Path(self.artifacts) / self.run_id / f"attempt-{self.attempt_number}"


@dataclass(frozen=True, slots=True)
class Started:
    """Where the attempt runs (recorded in the attempt row, even if the process later dies)."""

    env: Mapping[str, Any]


@dataclass(frozen=True, slots=True)
class RecordBatch:
    records: Sequence[Record]


@dataclass(frozen=True, slots=True)
class CheckpointSaved:
    frame: int
    path: str
    resumable: bool


@dataclass(frozen=True, slots=True)
class Finished:
    """The attempt ended: outcome done|diverged|stopped|failed; `env` adds wall time and frames/s."""

    outcome: Outcome
    env: Mapping[str, Any] = field(default_factory=dict)
    error: str | None = None


Message = Started | RecordBatch | CheckpointSaved | Finished


def stream_attempt(job: Job, run: RunFunction | None = None, board: Any = None, *,
                   stop_wait: Callable[[], str | None] | None = None) -> Iterator[list[Message]]:
    """The body of the Ray task: run `run(job, on_record)` in a thread and yield its output in batches.

    Each item is a list of messages, so a batch and the checkpoint or outcome behind it cross Ray as one
    object: `Started` alone first, then `[RecordBatch]`, `[RecordBatch, CheckpointSaved]`, ...,
    and finally `[RecordBatch, Finished]`. With `job.hold_started_seconds`, `Started` waits that long
    for company: a run that ends by then crosses Ray as one item, `[Started, RecordBatch, Finished]`
    (each item costs the scheduler a round of Ray's streaming protocol). `board`: the scheduler's
    stop board (an actor handle); `stop_wait`, without Ray: a call that blocks until a stop's reason.
    """
    started = time.time()
    env = {**attempt_environment(), "keep_freed_memory": job.keep_freed_memory,
           "torch_threads": job.torch_threads}
    try:
        _write_worker_file(job, env)
    except ArtifactsUnwritable as error:
        yield [Started(env), Finished(Outcome.lost, {"wall_seconds": time.time() - started}, str(error))]
        return
    held: list[Message] = [Started(env)]
    if job.hold_started_seconds <= 0:
        yield held
        held = []
    hold_until = time.monotonic() + job.hold_started_seconds
    outbox: queue.Queue = queue.Queue()
    stop, children = StopFlag(), ChildProcesses()
    if board is not None or stop_wait is not None:
        watch(stop_wait or _board_wait(board, stop_key(job.owner, job.attempt_id)), stop,
              wake=lambda: outbox.put(_WAKE))
    grace = job.settings.stop_grace_seconds
    thread = threading.Thread(target=_run_in_thread, args=(run or execute, job, outbox, stop), daemon=True)
    thread.start()
    buffer: list[Record] = []
    deadline = time.monotonic() + job.flush_seconds
    last_heard = time.monotonic() + STARTUP_GRACE_SECONDS  # imports and env building before a first record
    while True:
        item = _next_item(outbox, min(deadline, hold_until if held else deadline, stop.deadline(grace)))
        if item is _WAKE:
            item = None
        elif item is not None:
            last_heard = time.monotonic()
        if item is None:
            item = _quiet_end(job, thread, stop, last_heard)
        if item is not None and not isinstance(item, (CheckpointSaved, Finished)):
            buffer.append(item)
            if len(buffer) < job.flush_records:
                continue
        # a full batch, a quiet spell, or a checkpoint/end that must follow its records
        out: list[Message] = [*held, RecordBatch(tuple(buffer))] if buffer else [*held]
        buffer, held = [], []
        deadline = time.monotonic() + job.flush_seconds
        if isinstance(item, Finished):
            forced = bool(item.env.get("stalled") or item.env.get("ignored_stop"))
            if forced:
                _interrupt(thread)
            children.end()
            item = _stopped(item, stop, grace)
            env = {**env, **item.env, "device": _device(), "wall_seconds": time.time() - started}
            yield [*out, Finished(item.outcome, env, item.error)]
            if forced:
                _end_process_if_stuck(thread, children)
            return
        if isinstance(item, CheckpointSaved):
            out.append(item)
        if out:
            yield out


def _end_process_if_stuck(thread: threading.Thread, children: ChildProcesses) -> None:
    """An interrupted thread still running (blocked in C) ends with its process, in a Ray worker: a
    thread cannot be killed, a process can, and Ray starts another for the next run."""
    if thread.is_alive() and _in_ray_worker():
        time.sleep(1.0)  # the last message on its way to the scheduler
        children.end()
        os._exit(1)


def _quiet_end(job: Job, thread: threading.Thread, stop: StopFlag, last_heard: float) -> Finished | None:
    """The end of an attempt whose agent went quiet: hung past `stall_seconds` (failed, the stop asked for
    first), or still running `stop_grace_seconds` after a stop was asked for; else None."""
    stall = job.settings.stall_seconds
    if stall is not None and time.monotonic() - last_heard > stall:
        stop.request(STALL_REASON)
        return Finished(Outcome.failed, {"stalled": True}, _stall_error(job, thread))
    if stop.past(job.settings.stop_grace_seconds):
        return Finished(Outcome.stopped, {"ignored_stop": True})
    return None


def stop_key(owner: str, attempt_id: int) -> str:
    """An attempt's key on the stop board (varstudy/scheduler/stops.py), which every scheduler shares."""
    return f"{owner}/{attempt_id}"


def _board_wait(board: Any, key: str) -> Callable[[], str | None]:
    """Ask the scheduler's stop board once, now; the returned call blocks until it answers."""
    import ray

    reference = board.wait.remote(key)
    return lambda: ray.get(reference)


def _stopped(item: Finished, stop: StopFlag, grace: float) -> Finished:
    """The attempt's end once a stop was asked for: `stopped`, with the reason, whether the agent heeded
    it, and the records it sent after emit returned True. A stall stays failed, a lost attempt lost,
    and an attempt that completed before the agent heard of the stop keeps its outcome."""
    if stop.reason is None or stop.reason == STALL_REASON or item.outcome == Outcome.lost:
        return item
    if not stop.told and item.outcome in (Outcome.done, Outcome.diverged):
        return item
    parts = [f"stopped: {stop.reason}"]
    if item.env.get("ignored_stop") and stop.told:
        parts.append(f"the agent went on after emit returned True and was stopped after the {grace:g} s "
                     "grace (run.stop_grace_seconds)")
    elif item.env.get("ignored_stop"):
        parts.append(f"the agent sent no record in the {grace:g} s grace (run.stop_grace_seconds) and was "
                     "stopped")
    elif stop.told:
        parts.append("the agent stopped when emit returned True")
    if stop.dropped:
        parts.append(f"{stop.dropped} record{'s' if stop.dropped != 1 else ''} sent after emit returned True "
                     f"{'were' if stop.dropped != 1 else 'was'} dropped")
    error = "; ".join(parts)
    if item.outcome == Outcome.failed and item.error:  # it raised on its way out
        error += f"\nthe agent then raised:\n{item.error}"
    return Finished(Outcome.stopped, item.env, error)


def _stall_error(job: Job, thread: threading.Thread) -> str:
    """The hung attempt's error: how long it was silent and where its thread was (its traceback)."""
    frame = sys._current_frames().get(thread.ident or -1)
    where = "".join(traceback.format_stack(frame)) if frame is not None else "  (the thread had ended)\n"
    return (f"{STALL_ERROR} {job.settings.stall_seconds:g} s (run.stall_seconds): stopped as hung.\n"
            f"Traceback of the agent's thread when it was stopped (most recent call last):\n{where}")


def _interrupt(thread: threading.Thread) -> None:
    """Interrupt a hung or heedless run's thread (a Python-level loop stops) and give it
    STALL_GRACE_SECONDS; one that does not stop (blocked in C) ends with its process, in a Ray worker."""
    if thread.ident is not None and thread.is_alive():
        ctypes.pythonapi.PyThreadState_SetAsyncExc(
            ctypes.c_ulong(thread.ident), ctypes.py_object(AttemptStopped)
        )
    thread.join(STALL_GRACE_SECONDS)


def _in_ray_worker() -> bool:
    ray = sys.modules.get("ray")
    try:
        return (
            ray is not None
            and ray.is_initialized()
            and ray.get_runtime_context().worker.mode == ray.WORKER_MODE
        )
    except Exception:  # noqa: BLE001 - no Ray context: not a Ray worker
        return False


def _write_worker_file(job: Job, env: Mapping[str, Any]) -> None:
    """<attempt dir>/worker.json: which host and process run this attempt (for operators and fault tests)."""
    info = {key: env.get(key) for key in ("host", "pid", "node_ip", "node_id")}
    path = job.attempt_dir / "worker.json"
    try:
        job.attempt_dir.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({**info, "started": time.time()}))
    except OSError as error:
        raise ArtifactsUnwritable.of(job, path, error) from error


def _next_item(outbox: queue.Queue, deadline: float) -> Any:
    try:
        return outbox.get(timeout=max(0.0, deadline - time.monotonic()))
    except queue.Empty:
        return None


def _run_in_thread(run: RunFunction, job: Job, outbox: queue.Queue, stop: StopFlag) -> None:
    try:
        records = RunRecords(RunConfig.from_dict(job.config), job.resume_frame)  # agents/record_rules.py
    except Exception:  # noqa: BLE001 - a config the run could not read either
        outbox.put(Finished(Outcome.failed, error=traceback.format_exc()))
        return

    diverged: list[Diverged] = []

    def on_record(record: Record) -> bool:
        if stop.refuses(record):  # sent after emit returned True: dropped, counted in the attempt's error
            return True
        record = records.check(record)  # a refused record (and every one after it) goes no further
        if isinstance(record, Diverged):
            diverged.append(record)
        if isinstance(record, CheckpointRecord):
            outbox.put(save_checkpoint(job, record))
        elif not isinstance(record, RunSummary):
            outbox.put(record)
        return stop.answer()

    try:
        summary = records.summary_of(run(job, on_record))
    except ArtifactsUnwritable as error:  # the machine's fault, not the run's
        outbox.put(Finished(Outcome.lost, error=str(error)))  # one line: the file, the reason, the fix
        return
    except BaseException as error:  # noqa: BLE001 - any failure of the run is reported, with its traceback
        outbox.put(Finished(Outcome.failed, error=records.message() or _failure(error)))
        return
    if records.refused is not None:  # the agent swallowed the refusal and went on: it fails all the same
        outbox.put(Finished(Outcome.failed, error=records.message()))
        return
    outbox.put(
        Finished(
            Outcome(summary.outcome),  # the agent's summary says done or diverged
            {
                "frames": summary.frame,
                "frames_per_second": summary.frames_per_second,
                "run_seconds": summary.wall_seconds,
                "precision": summary.precision,
                "kernels": summary.kernels,
            },
            _diverged_error(diverged[0]) if summary.outcome == "diverged" and diverged else None,
        )
    )


def _diverged_error(record: Diverged) -> str:
    """A diverged run's error (runs.error, `varstudy runs`): where it diverged and on what."""
    return f"diverged at frame {record.frame} (step {record.step}): {record.metric} = {record.value}"


def _failure(error: BaseException) -> str:
    """A failed run's error: a refused record's one line (the record, the field, the value, the rule),
    anything else's traceback."""
    return f"RecordError: {error}" if isinstance(error, RecordError) else traceback.format_exc()


def save_checkpoint(job: Job, record: CheckpointRecord) -> CheckpointSaved:
    """Write a checkpoint at <root>/<run_id>/attempt-<n>/frame-<F>[.resume].pt."""
    from agents import checkpoint

    suffix = ".resume.pt" if record.resumable else ".pt"
    path = job.attempt_dir / f"frame-{record.frame}{suffix}"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        checkpoint.save(path, record.payload)
    except (OSError, RuntimeError) as error:
        reason = _write_failure(path.parent, error)
        _remove_quietly(path.with_name(path.name + ".tmp"))  # agents.checkpoint's temp file, half written
        if reason is None:
            raise
        raise ArtifactsUnwritable.of(job, path, OSError(0, reason)) from error
    return CheckpointSaved(record.frame, str(path), record.resumable)


def _write_failure(folder: Path, error: BaseException) -> str | None:
    """Why a checkpoint could not be written, if the file system refused: torch.save reports a full disk
    as a RuntimeError ("unexpected pos"), so the folder is asked; None if the file system is fine."""
    if isinstance(error, OSError):
        return error.strerror or str(error)
    if not os.access(folder, os.W_OK):  # a read-only file system says so here, even to root
        return "Read-only file system or permission denied"
    try:
        free = shutil.disk_usage(folder).free
    except OSError as usage_error:
        return usage_error.strerror or str(usage_error)
    return f"No space left on device ({free:,} bytes free)" if free < FULL_BELOW_BYTES else None


def _remove_quietly(path: Path) -> None:
    try:
        path.unlink(missing_ok=True)
    except OSError:
        pass


def execute(job: Job, on_record: Callable[[Record], bool | None]) -> RunSummary:
    """The real run: the run's agent (DrQ-v2 or another, agents/plugin.py) through the one seam, given
    the study's settings, its dependencies' checkpoints and an earlier attempt's resumable checkpoint."""
    import torch

    from agents import checkpoint, plugin
    from agents.envs import set_render_threads

    plugin.add_agent_folders(job.agent_folders)
    torch.set_num_threads(job.torch_threads)
    set_render_threads(job.torch_threads)
    if job.keep_freed_memory:
        keep_freed_memory()
    return plugin.run(
        RunConfig.from_dict(job.config),
        on_record,
        run_id=job.run_id,
        settings=job.settings,
        resume=checkpoint.load(job.resume_path) if job.resume_path else None,
        dependencies=job.dependency_paths,
        torch_threads=job.torch_threads,
    )


def attempt_environment() -> dict[str, Any]:
    """Where and with what this attempt runs: host, Ray node, device, library and code versions."""
    env: dict[str, Any] = {
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "python": platform.python_version(),
        "code_version": code_version(),
        "versions": dict(library_versions()),
    }
    env.update(_ray_node())
    return env


@functools.cache
def library_versions() -> dict[str, str]:
    versions = {}
    for name in LIBRARIES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


@functools.cache
def code_version() -> str:
    """$VARSTUDY_CODE_VERSION (images: set at build), else `git describe` of the checkout, else the package
    version (once per process)."""
    if os.environ.get("VARSTUDY_CODE_VERSION", "unknown") != "unknown":
        return os.environ["VARSTUDY_CODE_VERSION"]
    root = Path(__file__).resolve().parent.parent
    try:
        out = subprocess.run(["git", "-C", str(root), "describe", "--always", "--dirty", "--tags"],
                             capture_output=True, text=True, timeout=5, check=True)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        from varstudy import __version__

        return f"varstudy {__version__}"


def _ray_node() -> dict[str, Any]:
    try:
        import ray

        if not ray.is_initialized():
            return {}
        context = ray.get_runtime_context()
        return {"node_id": context.get_node_id(), "node_ip": ray.util.get_node_ip_address()}
    except Exception:  # noqa: BLE001 - outside Ray (tests, bench) there is no node
        return {}


def _device() -> str:
    """The accelerator torch saw (asked after the run, so a no-op run need not import torch)."""
    torch = sys.modules.get("torch")
    if torch is not None and torch.cuda.is_available():
        return f"cuda:{torch.cuda.get_device_name(0)}"
    return "cpu"
