"""The scheduler loop: claim runs from the store, run each attempt as a Ray task, write what comes back.

Data flow: store.claim (under a lease) -> a Ray streaming-generator task per attempt
(`varstudy.worker.stream_attempt`) -> record batches, checkpoints and the outcome come back as the
generator's items -> this process writes each batch in one store transaction (it is the only writer)
-> store.finish_attempts applies the run's status transition, with the attempt's last batch, for
every attempt that ended in one loop round, in one transaction. A run that ends within
`hold_started_seconds` crosses Ray as one item (`[Started, RecordBatch, Finished]`), so a short
run costs one Ray round, one claim share and one finish share (bench/scheduler.py).

Faults: a worker that raises ends its run `failed` with the traceback (retried up to max_attempts);
a diverged run ends `diverged` (the store does not retry it); a worker process or node that dies,
or an artifacts folder that refuses a checkpoint, is `lost` (retried up to max_losses), and the next
attempt resumes from the latest resumable checkpoint (records up to it are carried over, later ones
dropped); after an artifacts failure no new run is claimed: the runs in flight finish and the
scheduler stops, so `resume` carries on once space is freed. If this process dies, its leases
expire and any later scheduler's claim takes the runs over without spending a retry. A database
that refuses for a while (StoreUnavailable: locked, unreachable) is waited for with backoff
(outage.py): workers keep training, their messages wait in memory in order, nothing is abandoned.
Only a refusal of the write itself (the attempt is not ours any more) abandons an attempt. Ctrl-C
and SIGTERM (a StopRequest, looked at between rounds) release the runs in flight back to the queue.

Stopping: every `stop_check_seconds` while runs are in flight, the scheduler asks the store which of
the runs it holds were cancelled (`varstudy cancel`, from any process) and tells their workers through
its stop board (stops.py); each agent then sees True from `emit`, its attempt ends `stopped` and the
run stays `cancelled`. Ctrl-C and SIGTERM tell every worker the same way after releasing the runs,
wait up to the study's `run.stop_grace_seconds` (and the worker's own interruption) for them to end,
and only then stop what is left by force: a second Ctrl-C does that at once.
"""

from __future__ import annotations

import json
import os
import socket
import time
import uuid
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agents.plugin import agent_folders
from agents.records import EpisodeRecord, EvalRecord
from agents.settings import RunSettings
from varstudy.scheduler import stops
from varstudy.scheduler.heartbeat import lease_heartbeat
from varstudy.scheduler.interrupt import StopRequest
from varstudy.scheduler.outage import Backoff
from varstudy.scheduler.progress import NullProgress, ProgressSink, RunView
from varstudy.scheduler.status import status_counts
from varstudy.store.errors import AttemptEnded, StoreError, StoreUnavailable
from varstudy.store.protocol import SchedulerStore
from varstudy.store.queue import Ending
from varstudy.vocabulary import Outcome, RunStatus
from varstudy.worker import (
    ARTIFACTS_ERROR,
    STALL_GRACE_SECONDS,
    CheckpointSaved,
    Finished,
    Job,
    RecordBatch,
    RunFunction,
    Started,
    stop_key,
    stream_attempt,
)

STORE_REFUSED = "the database refused a write of this attempt"  # the error of an attempt failed so


@dataclass(frozen=True, slots=True)
class SchedulerOptions:
    """How runs are executed.

    The first five fields and `keep_freed_memory` have flags of `varstudy submit`.
    """

    artifacts: str = "artifacts"  # checkpoints root (a path every Ray node sees, on a cluster)
    # a run's lease; renewed every third of it, so a dead scheduler's runs free up
    lease_seconds: float = 45.0
    cpus_per_run: float = 1.0  # Ray resources per run; fractions share a CPU or a GPU between runs
    gpus_per_run: float = 0.0
    max_parallel: int | None = None  # None: as many as the Ray cluster's resources fit
    settings: RunSettings = RunSettings()  # how workers record the runs: the study's, from the store
    flush_records: int = 200  # a worker sends a batch every N records or every `flush_seconds`
    flush_seconds: float = 2.0
    poll_seconds: float = 0.25  # longest wait for a worker message before the loop looks at the queue again
    claim_wait_seconds: float = 0.5  # after the queue ran short, wait this long before claiming again
    hold_started_seconds: float = 1.0  # a run that ends this soon crosses Ray as one item (worker.Job)
    # training workers keep freed memory (varstudy.allocator; `bench/agent.py --only allocator` measures it)
    keep_freed_memory: bool = True
    stop_check_seconds: float = 1.0  # while runs are in flight, ask the store this often which were cancelled

    def __post_init__(self) -> None:
        for name in ("lease_seconds", "cpus_per_run", "poll_seconds", "flush_seconds", "stop_check_seconds"):
            if not getattr(self, name) > 0 and not (name == "cpus_per_run" and self.gpus_per_run > 0):
                raise ValueError(f"{name}: expected a positive number, found {getattr(self, name)!r}")
        if self.gpus_per_run < 0:
            raise ValueError(f"gpus_per_run: expected a non-negative number, found {self.gpus_per_run!r}")
        if self.max_parallel is not None and self.max_parallel < 1:
            raise ValueError(f"max_parallel: expected a positive integer, found {self.max_parallel!r}")


@dataclass(slots=True)
class InFlight:
    """One attempt being executed."""

    claim: Any  # store Claim
    env: dict[str, Any] = field(default_factory=dict)
    frame: int = 0
    last_return: float | None = None
    resumables: list[str] = field(default_factory=list)  # resumable checkpoint files, oldest first
    backlog: list[Any] = field(default_factory=list)  # messages received, not yet written (store refused)
    ending: tuple[Finished, tuple[Any, ...]] | None = None  # the attempt ended: written after its backlog
    cancelled: bool = False  # its run was cancelled and its worker told to stop
    # the store refused what the attempt sent (its failure's error): its worker was told to stop, and what
    # it sends until its end is dropped
    refused: str | None = None


@dataclass(frozen=True, slots=True)
class SchedulerResult:
    outcomes: Mapping[str, int]  # attempts this scheduler finished, by outcome
    interrupted: bool = False
    blocked: int = 0  # queued runs that can never start (a dependency did not finish)
    artifacts_error: str | None = None  # claiming stopped: the artifacts folder refused a write


def new_owner() -> str:
    """A lease owner id: unique per scheduler process, readable in `varstudy runs`."""
    return f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:6]}"


class Scheduler:
    """Executes queued runs on Ray until `study` has nothing queued or running (or the queue is empty)."""

    def __init__(self, store: SchedulerStore, options: SchedulerOptions = SchedulerOptions(), *,
                 progress: ProgressSink | None = None, run: RunFunction | None = None,
                 owner: str | None = None, stop: StopRequest | None = None) -> None:
        import ray

        self.store = store
        self.options = options
        self.progress = progress or NullProgress()
        self.owner = owner or new_owner()
        self._run = run
        self._task = ray.remote(num_returns="streaming", max_retries=0)(stream_attempt).options(
            num_cpus=options.cpus_per_run, num_gpus=options.gpus_per_run)
        self._inflight: dict[Any, InFlight] = {}
        self._outcomes: Counter[str] = Counter()
        self._slots = options.max_parallel or self._cluster_slots()
        self._next_claim = 0.0  # no claim before this (monotonic seconds) after the queue ran short
        self._unlaunched: list[Any] = []  # claims won whose launch the store refused: launched later
        self._backoff = Backoff()
        self._artifacts_error: str | None = None
        self._stop = stop or StopRequest()
        self._board: Any = None  # the stop board (stops.py), while `run` runs
        self._next_stop_check = 0.0

    def run(self, study: str | None = None) -> SchedulerResult:
        heartbeat = lease_heartbeat(self.store, self.owner, self.options.lease_seconds)
        heartbeat.start()
        self._board = stops.board()
        try:
            self._wait_for(self._board)  # up before the first attempt, so any stop reaches it at once
            blocked = self._loop(study)
        except KeyboardInterrupt:
            heartbeat.stop()
            self._release_all()
            return SchedulerResult(dict(self._outcomes), interrupted=True)
        finally:
            heartbeat.stop()
        return SchedulerResult(dict(self._outcomes), blocked=blocked, artifacts_error=self._artifacts_error)

    def _loop(self, study: str | None) -> int:
        while True:
            self._stop.check()  # Ctrl-C and SIGTERM land here, between rounds (interrupt.py)
            self._fill()
            self._stop_cancelled()
            if self._inflight or self._unlaunched:
                self._drain()
                continue
            counts = self._store_call(status_counts, self.store, study)
            if self._artifacts_error is not None and counts is not None:
                return 0  # no new claims: the runs in flight are finished, the rest wait for `resume`
            if counts is not None and counts.get("running", 0) == 0:
                # nothing claimable now and nobody else runs anything: done or blocked
                return counts.get("queued", 0)
            self.progress.tick()
            time.sleep(min(self.options.poll_seconds * 4, self.options.lease_seconds / 3))

    # --- the store, when it refuses for a while ---

    def _store_call(self, function: Any, *args: Any, **kwargs: Any) -> Any:
        """`function(*args)` unless the store is in an outage's wait; None when refused (or waiting)."""
        if not self._backoff.ready():
            return None
        try:
            result = function(*args, **kwargs)
        except StoreUnavailable as error:
            self._refused(error)
            return None
        self._answered()
        return result

    def _refused(self, error: StoreUnavailable) -> None:
        retry_in = self._backoff.refused(error)
        self.progress.store_unavailable(str(error), retry_in)

    def _answered(self) -> None:
        if self._backoff.answered():
            self.progress.store_available()

    # --- claiming and launching ---

    def _fill(self) -> None:
        """Claim runs for every free slot in one call; after a claim that found the queue short, wait
        `claim_wait_seconds` before asking again while runs are in flight (no busy polling at the end)."""
        while self._unlaunched and self._backoff.ready():
            if not self._try_launch(self._unlaunched[0]):
                return
            self._unlaunched.pop(0)
        free = self._slots - len(self._inflight) - len(self._unlaunched)
        now = time.monotonic()
        if free <= 0 or (self._inflight and now < self._next_claim) or self._artifacts_error is not None:
            return
        claims = self._store_call(self.store.claim, self.owner, self.options.lease_seconds, limit=free)
        if claims is None:
            return
        if len(claims) < free:
            self._next_claim = now + self.options.claim_wait_seconds
        for index, claim in enumerate(claims):
            if not self._try_launch(claim):  # the store refused: this and the rest are launched later
                self._unlaunched.extend(claims[index:])
                return

    def _try_launch(self, claim: Any) -> bool:
        """Launch a claimed run; False if the store refused for now (nothing of the launch was written)."""
        return self._store_call(self._launch, claim) is not None

    def _launch(self, claim: Any) -> bool:
        paths = []
        for dep in claim.depends_on:
            path = self.store.checkpoint_path(dep.run_id, dep.checkpoint)
            if path is None:
                error = f"dependency {dep.run_id} has no checkpoint {dep.checkpoint!r}"
                self.store.finish_attempt(claim.attempt_id, Outcome.failed, error=error)
                self._outcomes[Outcome.failed] += 1
                self.progress.finished(claim.run_id, Outcome.failed, error)
                return True
            paths.append(path)
        resume_path, resume_frame = self._resume_point(claim)
        job = Job(
            run_id=claim.run_id, attempt_id=claim.attempt_id, attempt_number=claim.attempt_number,
            config=_job_config(claim), artifacts=str(Path(self.options.artifacts).resolve()),
            dependency_paths=tuple(paths), resume_path=resume_path, resume_frame=resume_frame,
            settings=self.options.settings,
            flush_records=self.options.flush_records, flush_seconds=self.options.flush_seconds,
            torch_threads=max(1, int(self.options.cpus_per_run)),
            hold_started_seconds=self.options.hold_started_seconds,
            keep_freed_memory=self.options.keep_freed_memory, owner=self.owner, agent_folders=agent_folders(),
        )
        generator = self._task.remote(job, self._run, self._board)  # type: ignore[call-arg]  # ray's stubs miss .options()
        self._inflight[generator] = InFlight(claim, frame=resume_frame or 0,
                                             resumables=[resume_path] if resume_path else [])
        self.progress.started(RunView.of(claim, resume_frame or 0))
        return True

    def _resume_point(self, claim: Any) -> tuple[str | None, int | None]:
        """Carry an earlier attempt's records up to its latest resumable checkpoint into this attempt."""
        if claim.attempt_number == 1:
            return None, None  # no earlier attempt, no checkpoint: skip the query
        latest = self.store.latest_resumable_checkpoint(claim.run_id)
        if latest is None:
            return None, None
        attempt_id, frame, path = latest
        if attempt_id == claim.attempt_id or not Path(path).exists():
            return None, None  # the file is gone (another machine's disk, cleaned up): start over
        self.store.carry_over(attempt_id, claim.attempt_id, frame)
        return path, frame

    # --- receiving ---

    def _drain(self) -> None:
        """Take every message that is ready, then write what waits: each attempt's messages in order, and
        the attempts that ended in one transaction. While the store refuses, messages wait in memory."""
        import ray

        generators = [generator for generator, flight in self._inflight.items() if flight.ending is None]
        if generators:
            ready, rest = ray.wait(generators, num_returns=1, timeout=self.options.poll_seconds)
            if ready and rest:
                more, _ = ray.wait(rest, num_returns=len(rest), timeout=0)
                ready += more
            for generator in ready:
                self._receive(generator)
            ended = [self._key(self._inflight[g]) for g in ready
                      if g in self._inflight and self._inflight[g].ending is not None]
            stops.forget(self._board, ended)  # their workers' waits on the board return
        else:  # every attempt ended, and waits for the store
            time.sleep(min(self.options.poll_seconds, max(0.0, self._backoff.retry_at - time.monotonic())))
        # only when there is something to write: a call that writes nothing would count as the database
        # answering, and end an outage's wait (and its backoff) while the database is still down
        if any(flight.backlog or flight.ending is not None for flight in self._inflight.values()):
            self._store_call(self._write_waiting)
        self.progress.tick()

    def _receive(self, generator: Any) -> None:
        """Queue the generator's next item; an attempt's end keeps the records of its last batch with it."""
        flight = self._inflight[generator]
        messages = _next_messages(generator)
        finished = messages.pop() if messages and isinstance(messages[-1], Finished) else None
        if flight.refused is not None:  # failing already: nothing more of it is written
            _remove_files([m.path for m in messages if isinstance(m, CheckpointSaved)])
            if finished is not None:  # a stop it heeded, or its process's end, says nothing more
                if finished.outcome in (Outcome.stopped, Outcome.lost):
                    finished = Finished(finished.outcome)
                flight.ending = _refused_ending(flight.refused, finished), ()
            return
        last: list[Any] = []
        while finished is not None and messages and isinstance(messages[-1], RecordBatch):
            last[:0] = messages.pop().records  # the last batch is written with the finish
        flight.backlog.extend(messages)
        for message in messages:
            if isinstance(message, RecordBatch):
                self._note_progress(flight, message.records)
        if finished is not None:
            if last:
                self._note_progress(flight, last)
            flight.ending = finished, tuple(last)

    def _write_waiting(self) -> bool:
        """Write every attempt's waiting messages, then finish the attempts that ended; a StoreUnavailable
        stops at the message it refused (written again later, in order)."""
        for generator, flight in list(self._inflight.items()):
            while flight.backlog:
                try:
                    self._handle(flight, flight.backlog[0])
                except StoreUnavailable:
                    raise
                except AttemptEnded as error:  # not ours any more (lease taken over, run ended)
                    self._abandon(generator, flight, error)
                    break
                except StoreError as error:  # the database refused what this attempt sent: it alone fails
                    self._fail_refused(generator, flight, error)
                    break
                flight.backlog.pop(0)
        endings = [(generator, *flight.ending) for generator, flight in self._inflight.items()
                   if flight.ending is not None and not flight.backlog]
        if endings:
            self._finish_all(endings)
        return True

    def _abandon(self, generator: Any, flight: InFlight, error: StoreError) -> None:
        """Stop an attempt the store refuses: whoever holds the run now finishes it. Its worker is told to
        stop (it ends by itself, within the stop grace) and what it sends is no longer read."""
        if flight.ending is None:
            stops.stop(self._board, [self._key(flight)], stops.ABANDONED)
        self._inflight.pop(generator, None)
        self._outcomes["abandoned"] += 1
        self.progress.finished(flight.claim.run_id, Outcome.stopped, f"abandoned: {error}")

    def _fail_refused(self, generator: Any, flight: InFlight, error: StoreError) -> None:
        """The database refused a write of this attempt (a value out of a column's range, a constraint, a
        value the driver will not take): the attempt ends `failed` with the reason, retried as failures
        are; what it wrote stays invisible, and the other runs go on.

        A worker still running is told to stop through the board and its attempt ends with the worker's
        last message (dropped, as all it sends now). Never `ray.cancel(force=True)`: Ray reuses a worker
        process once its task returned, and a force-cancel that arrives after that kills the process,
        with the next run's attempt in it (seen: that attempt ended `lost`, WorkerCrashedError)."""
        flight.backlog.clear()
        refused = f"{STORE_REFUSED} ({error})"
        if flight.ending is not None:  # the worker had ended: the attempt ends now, with its own error kept
            flight.ending = _refused_ending(refused, flight.ending[0]), ()
        elif flight.refused is None:
            flight.refused = refused
            stops.stop(self._board, [self._key(flight)], stops.REFUSED)

    def _handle(self, flight: InFlight, message: Any) -> None:
        claim = flight.claim
        if isinstance(message, Started):
            flight.env.update(message.env)
        elif isinstance(message, RecordBatch):
            self.store.write_records(claim.attempt_id, message.records)
            self._note_progress(flight, message.records)
        elif isinstance(message, CheckpointSaved):
            self.store.add_checkpoint(claim.attempt_id, message.frame, message.path, message.resumable)
            if message.resumable:
                flight.resumables.append(message.path)
                _remove_files(flight.resumables[:-1])  # the store now points at the newest one
                del flight.resumables[:-1]

    def _note_progress(self, flight: InFlight, records: Any) -> None:
        for record in records:
            if isinstance(record, (EpisodeRecord, EvalRecord)):
                flight.frame = max(flight.frame, record.frame)
            if isinstance(record, EvalRecord) and record.episode_returns:
                flight.last_return = sum(record.episode_returns) / len(record.episode_returns)
        self.progress.advanced(flight.claim.run_id, flight.frame, flight.last_return)

    def _finish_all(self, endings: list[tuple[Any, Finished, tuple[Any, ...]]]) -> None:
        """One store transaction for every attempt that ended in this round, each with its last batch."""
        flights = [self._inflight[generator] for generator, _, _ in endings]
        refusals = self.store.finish_attempts([
            Ending(flight.claim.attempt_id, message.outcome, message.error,
                   attempt_row({**flight.env, **message.env}), records)
            for flight, (_, message, records) in zip(flights, endings, strict=True)])
        for flight, (generator, message, _), refusal in zip(flights, endings, refusals, strict=True):
            if isinstance(refusal, AttemptEnded):
                self._abandon(generator, flight, refusal)
                continue
            if refusal is not None:  # what the attempt sent was refused: it fails with the reason
                if (message.error or "").startswith(STORE_REFUSED):
                    raise refusal  # even its bare failure: the database refuses this scheduler's writes
                self._fail_refused(generator, flight, refusal)
                continue
            self._inflight.pop(generator)
            if message.outcome == Outcome.done:
                _remove_files(flight.resumables)  # a done run is never resumed
            error = message.error or ""
            if message.outcome == Outcome.lost and error.startswith(ARTIFACTS_ERROR):
                self._artifacts_error = error.splitlines()[0]  # claim no more: each would fail alike
            self._outcomes[message.outcome] += 1
            self.progress.finished(flight.claim.run_id, _shown(flight, message.outcome), message.error)

    # --- stopping ---

    def _key(self, flight: InFlight) -> str:
        return stop_key(self.owner, flight.claim.attempt_id)

    def _wait_for(self, board: Any) -> None:
        """Wait until the stop board answers (its process starts like a worker's), Ctrl-C looked at."""
        import ray

        ready = board.__ray_ready__.remote()
        while not ray.wait([ready], timeout=self.options.poll_seconds)[0]:
            self._stop.check()

    def _stop_cancelled(self) -> None:
        """Every `stop_check_seconds` while runs are in flight: tell the workers of the runs `varstudy
        cancel` cancelled (the store says which of ours) to stop."""
        now = time.monotonic()
        if not self._inflight or now < self._next_stop_check:
            return
        self._next_stop_check = now + self.options.stop_check_seconds
        cancelled = set(self._store_call(self.store.held_cancelled, self.owner) or ())
        flights = [f for f in self._inflight.values() if f.claim.run_id in cancelled and not f.cancelled]
        for flight in flights:
            flight.cancelled = True
        stops.stop(self._board, [self._key(flight) for flight in flights], stops.CANCELLED)

    def _release_all(self) -> None:
        """Ctrl-C: the runs in flight go back to the queue; their workers are told to stop, given the
        stop grace to end, and stopped by force after it (or at a second Ctrl-C)."""
        import ray

        try:
            self.store.release(self.owner)
        except StoreError as error:  # locked or unreachable: the leases expire and `resume` takes the runs
            self.progress.store_unavailable(
                f"{error}; runs in flight are reclaimed when their leases expire", 0
            )
        flights = list(self._inflight.items())
        stops.stop(self._board, [self._key(flight) for _, flight in flights], stops.INTERRUPTED)
        running = [generator for generator, flight in flights if flight.ending is None]
        try:
            grace = self.options.settings.stop_grace_seconds + STALL_GRACE_SECONDS + 2.0
            running = _wait_until_ended(running, grace)
        finally:
            for generator in running:  # only those still running: a returned task's process runs another
                ray.cancel(generator, force=True)
            for _, flight in flights:
                self.progress.finished(flight.claim.run_id, Outcome.stopped, None)
            self._inflight.clear()

    def _cluster_slots(self) -> int:
        import ray

        resources = ray.cluster_resources()
        slots = []
        if self.options.cpus_per_run > 0:
            slots.append(int(resources.get("CPU", 1) // self.options.cpus_per_run))
        if self.options.gpus_per_run > 0:
            slots.append(int(resources.get("GPU", 0) // self.options.gpus_per_run))
        return max(1, min(slots))


def _next_messages(generator: Any) -> list[Any]:
    """The worker's next item; when its stream or its process ended without one, a `Finished` saying so."""
    import ray

    try:
        return list(ray.get(next(generator)))
    except StopIteration:
        return [Finished(Outcome.lost, error="the worker ended without an outcome")]
    except ray.exceptions.TaskCancelledError:
        return [Finished(Outcome.stopped, error="cancelled")]
    except ray.exceptions.RayTaskError as error:  # the task body itself raised (not the run)
        return [Finished(Outcome.failed, error=str(error))]
    except ray.exceptions.RayError as error:  # worker process, node or object lost
        return [Finished(Outcome.lost, error=f"{type(error).__name__}: {error}")]


def _refused_ending(refused: str, finished: Finished) -> Finished:
    """A refused attempt's end: failed with the refusal, and the error the attempt itself ended with."""
    own = f"; the attempt's own error was:\n{finished.error.replace(chr(0), '?')}" if finished.error else ""
    return Finished(Outcome.failed, error=f"{refused}{own}")


def _shown(flight: InFlight, outcome: str) -> str:
    """What the display says of an ended attempt: a cancelled run's stop is its cancellation."""
    return RunStatus.cancelled if flight.cancelled and outcome == Outcome.stopped else outcome


def _wait_until_ended(generators: list[Any], seconds: float) -> list[Any]:
    """Read (and drop) the attempts' messages until each has sent its end, or `seconds` have passed;
    the generators that have not ended."""
    import ray

    deadline, pending = time.monotonic() + seconds, list(generators)
    while pending and time.monotonic() < deadline:
        ready: list[Any]
        ready, pending = ray.wait(pending, num_returns=len(pending), timeout=0.25)
        for generator in ready:
            try:
                messages = ray.get(next(generator))
            except (StopIteration, ray.exceptions.RayError):
                continue  # ended (or its process did)
            if not any(isinstance(message, Finished) for message in messages):
                pending.append(generator)
    return pending


def attempt_row(env: Mapping[str, Any]) -> dict[str, Any]:
    """The worker's environment report in the attempts row's terms; host names the Ray node's IP too
    (two nodes of one machine differ only there)."""
    host = env.get("host")
    if host and env.get("node_ip"):
        host = f"{host}@{env['node_ip']}"
    row = {"host": host, "device": env.get("device"), "library_versions": env.get("versions"),
           "code_version": env.get("code_version"), "frames_per_second": env.get("frames_per_second"),
           "wall_seconds": env.get("wall_seconds"), "frames_done": env.get("frames"),
           "precision": env.get("precision"), "torch_threads": env.get("torch_threads"),
           "kernels": env.get("kernels")}
    return {key: value for key, value in row.items() if value is not None}


def _job_config(claim: Any) -> dict[str, Any]:
    """The run's config as the worker takes it (to_dict() form): the stored JSON is that form already,
    and parsing it costs less than building the config and dumping it again."""
    text = getattr(claim, "config_json", "")
    return json.loads(text) if text else claim.config.to_dict()


def _remove_files(paths: list[str]) -> None:
    for path in paths:
        try:
            os.remove(path)
        except OSError:
            pass
