"""Starting or joining Ray for a study: local on loopback by default, a cluster by `--address`.

Loopback (127.0.0.2) is the product's default for a local run: nothing listens on a public
interface and the machine's other Ray users (a second engineer, CI) do not collide with ours.
`address` joins a cluster started with `ray start --head` (e.g. docker/compose.yaml); then the
cluster's resources decide parallelism and `num_cpus` is ignored.

Ray's start-up speaks for itself on the terminal (its INFO lines, a C++ line about an authentication
token, a traceback when its node does not come up) and, once connected, prints the errors its raylet
publishes ("A worker died ... OOM killer", also for a worker varstudy ended on purpose). Here all of
it goes to a log file (under the artifacts root: `execute.py` names it), and a start that fails is
one RayStartError line that says what failed, how long it waited and how to give it longer.
"""

from __future__ import annotations

import logging
import math
import os
import socket
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path
from typing import Any

LOCAL_NODE_IP = "127.0.0.2"
DEFAULT_START_TIMEOUT_S = 30.0  # Ray's own waits for its GCS and its raylet
START_TIMEOUT_VARIABLE = "VARSTUDY_RAY_START_TIMEOUT"
# Ray's knobs for how long it waits at start: for its GCS server (the port file, then connecting to
# it), and in each look for its raylet among the GCS's nodes (C++, read when ray is first imported).
# Ray's Python loop around those looks waits a constant 30 s of its own: _start_deadline bounds it.
WAIT_VARIABLES = ("RAY_gcs_server_port_wait_time_s", "RAY_raylet_start_wait_time_s")
# What a worker process starts with (the runtime_env below; a value of the caller's wins), read when
# the libraries load, not by a task: software EGL for dm-control; and for libgomp, when torch loads,
# torch's OpenMP threads spin 30,000 rounds after a parallel region, not libgomp's 300,000, before
# they sleep, so between two ops the render threads (agents.envs.set_render_threads) get the cores. A
# pixel evaluation episode took ~20% less on 2 cores, the pixel and states updates the same
# (bench/README-agent-speed.md).
WORKER_PROCESS_ENVIRONMENT = {"MUJOCO_GL": "egl", "GOMP_SPINCOUNT": "30000"}


@dataclass(frozen=True, slots=True)
class RayTarget:
    """Where runs execute."""

    address: str | None = None  # None: start a local instance; "auto" or "HOST:PORT": join a cluster
    num_cpus: int | None = None  # local only: CPUs Ray may use (default: all of the machine's)
    num_gpus: int | None = None  # local only
    start_timeout_s: float = DEFAULT_START_TIMEOUT_S  # how long Ray may take to start or to be joined


class RayStartError(RuntimeError):
    """Ray did not start (or the cluster could not be joined): one line, nothing was claimed."""


class _NodeTimedOut(Exception):
    """Raised through Ray's start-up loop (which retries on RuntimeError only) at our deadline."""


def set_worker_environment() -> None:
    """Environment every Ray worker inherits: no usage stats, software EGL unless told otherwise."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    os.environ.setdefault("MUJOCO_GL", WORKER_PROCESS_ENVIRONMENT["MUJOCO_GL"])


def worker_process_environment() -> dict[str, str]:
    """WORKER_PROCESS_ENVIRONMENT, each variable as this process has it where it has one."""
    return {name: os.environ.get(name, value) for name, value in WORKER_PROCESS_ENVIRONMENT.items()}


def connect(target: RayTarget, log_file: Path | None = None) -> bool:
    """Connect this process to Ray; False when it already was (a caller's Ray is left alone at the end).

    Ray's own output goes to `log_file` (nowhere when None) from here until `disconnect`; a start that
    fails or takes longer than `target.start_timeout_s` raises RayStartError."""
    load_ray(target)
    import ray

    set_worker_environment()
    if ray.is_initialized():
        return False
    runtime_env = {"env_vars": {"RAY_USAGE_STATS_ENABLED": "0",
                                **worker_process_environment()}}
    common: dict[str, Any] = {"log_to_driver": False, "configure_logging": False, "runtime_env": runtime_env}
    _route_ray_output(log_file)
    started = time.monotonic()
    try:
        with _descriptors_to(log_file), _ray_waits(target.start_timeout_s), \
                _start_deadline(target.start_timeout_s), _signal_handlers_kept():
            if target.address is None:
                ray.init(_node_ip_address=LOCAL_NODE_IP, include_dashboard=False, num_cpus=target.num_cpus,
                         num_gpus=target.num_gpus, **common)
            else:
                _answers(target.address, target.start_timeout_s)
                host = target.address.rsplit(":", 1)[0]
                # a loopback cluster (tests, one machine): this driver's node is the head's loopback address
                node_ip = host if host.startswith("127.") else None
                ray.init(address=target.address, _node_ip_address=node_ip, **common)
    except Exception as error:  # noqa: BLE001 - whatever Ray raised, the start failed: one line
        _abandon_start()
        raise start_error(target, error, time.monotonic() - started, log_file) from None
    except BaseException:  # Ctrl-C, SIGTERM (interrupt.py): the caller says it
        _abandon_start()
        raise
    return True


def _answers(address: str, timeout_s: float) -> None:
    """OSError unless something accepts a TCP connection at HOST:PORT within `timeout_s` (Ray's own
    connect retries would take minutes to say the same); "auto" and ray:// are left to Ray."""
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit() or "://" in address:
        return
    with socket.create_connection((host, int(port)), timeout=timeout_s):
        pass


def _abandon_start() -> None:
    """Undo a start that failed or was interrupted: what Ray did start stops (its processes share
    this one's fate anyway), and its output goes back where it went."""
    try:
        import ray

        if ray.is_initialized():
            ray.shutdown()
    except Exception:  # noqa: BLE001 - best effort: the start failed, the caller says so and ends
        pass
    finally:
        _restore_ray_output()


def load_ray(target: RayTarget) -> None:
    """Import Ray (with its start-up waits set first: its C++ core reads one at import) and the parts
    of it `connect` adjusts; before a signal may interrupt `connect` where it lands, since an import
    cut short leaves a half module behind."""
    with _ray_waits(target.start_timeout_s):
        import ray._private.services
        import ray._private.utils
        import ray._private.worker  # noqa: F401


def start_error(target: RayTarget, error: BaseException, waited_s: float,
                log_file: Path | None) -> RayStartError:
    """The one line for a start that failed: what, after how long, where Ray's own words are, and how
    to give it longer."""
    first = next((line.strip() for line in str(error).splitlines() if line.strip()), type(error).__name__)
    what = ("Ray's local node did not start" if target.address is None
            else f"could not join the Ray cluster at {target.address}")
    logged = f"; Ray's log: {log_file}" if log_file is not None else ""
    if isinstance(error, ConnectionRefusedError):
        return RayStartError(f"{what}: nothing listens there ({first}); is its head up (ray start --head) "
                             f"and the address right?{logged}")
    return RayStartError(
        f"{what}: waited {waited_s:.0f} s (limit {target.start_timeout_s:g} s): {first}{logged}; give it "
        f"longer with --ray-start-timeout SECONDS (or {START_TIMEOUT_VARIABLE}=SECONDS)"
    )


@contextmanager
def _ray_waits(seconds: float) -> Iterator[None]:
    """Ray's own start-up waits set to `seconds` (whole seconds, as Ray reads them), then as they were
    (what Ray's C++ core read at its import, it keeps)."""
    previous = {name: os.environ.get(name) for name in WAIT_VARIABLES}
    os.environ.update({name: str(max(1, math.ceil(seconds))) for name in WAIT_VARIABLES})
    try:
        yield
    finally:
        for name, value in previous.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


@contextmanager
def _start_deadline(seconds: float) -> Iterator[None]:
    """Ray's loop around its looks for the raylet (ray/_private/node.py: 30 s, a constant) ends at
    the deadline instead: the look is repeated here until it, then _NodeTimedOut, which that loop
    (it retries on RuntimeError only) lets through."""
    from ray._private import services

    deadline = time.monotonic() + seconds
    lookup = getattr(services, "get_node", None)
    if lookup is None:  # a Ray whose internals moved: its own waits (set by _ray_waits) only
        yield
        return

    def get_node(*args: Any, **kwargs: Any) -> Any:
        while True:
            if time.monotonic() > deadline:  # the time is spent (the GCS may have taken it all)
                raise _NodeTimedOut("its raylet had not registered with its GCS")
            try:
                return lookup(*args, **kwargs)
            except RuntimeError:  # not registered yet (each look waits up to RAY_raylet_start_wait_time_s)
                time.sleep(0.2)

    services.get_node = get_node
    try:
        yield
    finally:
        services.get_node = lookup


@contextmanager
def _signal_handlers_kept() -> Iterator[None]:
    """ray.init sets a SIGTERM handler of its own (sys.exit(15), silently, from wherever it lands):
    while it runs the caller's handler stays (interrupt.py turns SIGTERM into a stop, exit 130)."""
    from ray._private import utils

    install = getattr(utils, "set_sigterm_handler", None)
    if install is None:  # a Ray whose internals moved: stop.install() after the start still applies
        yield
        return
    utils.set_sigterm_handler = lambda handler: None
    try:
        yield
    finally:
        utils.set_sigterm_handler = install


@contextmanager
def _descriptors_to(log_file: Path | None) -> Iterator[None]:
    """File descriptors 1 and 2 point at `log_file` while Ray starts: its C++ core writes there
    directly (the authentication-token line), past Python's sys.stdout and sys.stderr."""
    if log_file is None:
        yield
        return
    for stream in (sys.stdout, sys.stderr):
        with suppress(Exception):
            stream.flush()
    saved = [os.dup(1), os.dup(2)]
    log_fd = os.open(log_file, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    try:
        os.dup2(log_fd, 1)
        os.dup2(log_fd, 2)
        yield
    finally:
        for stream in (sys.stdout, sys.stderr):
            with suppress(Exception):
                stream.flush()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, log_fd):
            os.close(fd)


_saved_output: dict[str, Any] = {}


class _ClosingFileHandler(logging.FileHandler):
    """Appends each line and closes the file again: Ray's lines are few, and a file held open on the
    artifacts root would keep it from being remounted or unmounted under a running scheduler. A log
    that cannot be written (the root full or read-only) is skipped: the runs' own errors say so."""

    def __init__(self, path: Path) -> None:
        super().__init__(path, delay=True)

    def emit(self, record: logging.LogRecord) -> None:
        super().emit(record)
        self.close()

    def handleError(self, record: logging.LogRecord) -> None:  # noqa: N802 - logging's name
        pass


def _route_ray_output(log_file: Path | None) -> None:
    """The "ray" logger writes to `log_file` instead of stderr, and so do the raylet's published
    errors, which Ray prints on the driver's stdout (ray._private.worker.print_to_stdstream)."""
    import ray._private.worker as ray_worker

    if log_file is not None:
        log_file.parent.mkdir(parents=True, exist_ok=True)
    handler: logging.Handler = _ClosingFileHandler(log_file) if log_file else logging.NullHandler()
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    logger = logging.getLogger("ray")
    _saved_output.update(handlers=list(logger.handlers), propagate=logger.propagate,
                         print_to_stdstream=getattr(ray_worker, "print_to_stdstream", None), handler=handler)
    logger.handlers = [handler]
    logger.propagate = False

    def print_to_log(data: dict[str, Any], ignore_prefix: bool) -> None:
        for line in data.get("lines", []):
            handler.handle(logging.makeLogRecord(
                {"name": f"ray.{data.get('pid', 'worker')}", "levelno": logging.WARNING,
                 "levelname": "WARNING", "msg": line}))

    if _saved_output["print_to_stdstream"] is not None:  # Ray 2.x's printer of its raylet's errors
        ray_worker.print_to_stdstream = print_to_log


def _restore_ray_output() -> None:
    import ray._private.worker as ray_worker

    if not _saved_output:
        return
    logger = logging.getLogger("ray")
    logger.handlers = _saved_output["handlers"]
    logger.propagate = _saved_output["propagate"]
    if _saved_output["print_to_stdstream"] is not None:
        ray_worker.print_to_stdstream = _saved_output["print_to_stdstream"]
    _saved_output.pop("handler").close()
    _saved_output.clear()


def disconnect(connected: bool) -> None:
    """Undo `connect`: a local instance stops, a joined cluster keeps running (we only detach)."""
    import ray

    if connected and ray.is_initialized():
        ray.shutdown()
    if connected:
        _restore_ray_output()
