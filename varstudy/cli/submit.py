"""`varstudy submit` and `varstudy resume`: queue a study and execute it on Ray.

Thin layer: parse the flags, expand the spec (varstudy.spec), queue the plan (varstudy.store),
then hand over to varstudy.scheduler.execute.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.console import Console

from varstudy.cli.errors import InputError
from varstudy.cli.options import DbOption, MaxRuns, OnlyMethods, OnlyTasks
from varstudy.scheduler.ray_setup import DEFAULT_START_TIMEOUT_S, START_TIMEOUT_VARIABLE, RayTarget
from varstudy.spec.limits import DEFAULT_MAX_RUNS

if TYPE_CHECKING:
    from varstudy.scheduler.dispatch import SchedulerOptions
    from varstudy.store import Store

app = typer.Typer()
console = Console(stderr=True, soft_wrap=True)  # a message is one line, whatever the width

Address = Annotated[str | None, typer.Option("--address", help="Join a Ray cluster (HOST:PORT or auto) "
                                             "instead of starting Ray on this machine.")]
CpusPerRun = Annotated[
    float, typer.Option("--cpus-per-run", help="Ray CPUs per run (fractions share a CPU).")
]
GpusPerRun = Annotated[
    float, typer.Option("--gpus-per-run", help="Ray GPUs per run; 0.25 puts 4 runs on a GPU.")
]
MaxParallel = Annotated[
    int | None,
    typer.Option("--max-parallel", help="Most runs at once (default: what the cluster's resources fit)."),
]
Artifacts = Annotated[Path, typer.Option("--artifacts", help="Checkpoints and logs root; on a cluster a path "
                                         "every node sees.")]
Lease = Annotated[float, typer.Option("--lease", help="Seconds a run stays claimed without a heartbeat.")]
Detach = Annotated[bool, typer.Option("--detach", help="Run the scheduler in the background and return; "
                                      "follow it with `varstudy status`.")]
Quiet = Annotated[bool, typer.Option("--quiet", "-q", help="No progress display.")]
Json = Annotated[bool, typer.Option("--json", help="Progress as JSON lines on stdout (scripts, CI logs).")]
BusyTimeout = Annotated[
    float,
    typer.Option(
        "--busy-timeout",
        help="Seconds one database call waits for a lock "
        "before the scheduler backs off and tries again (it never gives up).",
    ),
]
RayStartTimeout = Annotated[
    float,
    typer.Option(
        "--ray-start-timeout",
        envvar=START_TIMEOUT_VARIABLE,
        metavar="SECONDS",
        help="How long Ray may take to start (or a cluster to answer) before the command gives up; "
        "a loaded machine may need longer than Ray's 30 s.",
    ),
]
KeepMemory = Annotated[
    bool,
    typer.Option(
        "--keep-freed-memory/--release-freed-memory",
        help="Training workers keep freed memory for the next update (glibc "
        "malloc; pixel updates ~20% faster, ~500 MB more per run).",
    ),
]


def _options(artifacts: Path, lease: float, cpus: float, gpus: float, max_parallel: int | None,
             keep_freed_memory: bool) -> SchedulerOptions:
    from varstudy.scheduler.dispatch import SchedulerOptions

    for flag, value in (("--lease", lease), ("--cpus-per-run", cpus), ("--gpus-per-run", gpus)):
        if not math.isfinite(value):
            raise InputError(f"{flag} {value}: expected a finite number")
    try:
        return SchedulerOptions(
            artifacts=str(artifacts),
            lease_seconds=lease,
            cpus_per_run=cpus,
            gpus_per_run=gpus,
            max_parallel=max_parallel,
            keep_freed_memory=keep_freed_memory,
        )
    except ValueError as error:
        raise InputError(str(error)) from None


def _execution_args(
    address: str | None,
    cpus: float,
    gpus: float,
    max_parallel: int | None,
    artifacts: Path,
    lease: float,
    db: str | None,
    keep_freed_memory: bool = True,
    busy_timeout: float = 30.0,
    ray_start_timeout: float = DEFAULT_START_TIMEOUT_S,
) -> list[str]:
    """The flags a detached `varstudy resume` needs to run as this command would have."""
    args = ["--cpus-per-run", str(cpus), "--gpus-per-run", str(gpus), "--artifacts", str(artifacts.resolve()),
            "--lease", str(lease), "--busy-timeout", str(busy_timeout), "--json",
            "--ray-start-timeout", str(ray_start_timeout)]
    args += ["--address", address] if address else []
    args += ["--max-parallel", str(max_parallel)] if max_parallel else []
    args += ["--db", db] if db else []
    args += [] if keep_freed_memory else ["--release-freed-memory"]
    return args


def _open_store(db: str | None, *, create: bool = True, read_only: bool = False,
                busy_timeout: float = 30.0) -> Store:
    """The store (its errors rise to errors.Cli); `submit` refuses a database that would keep nothing."""
    from varstudy.store import BadInput, Store
    from varstudy.store.engine import is_in_memory, parse_url, resolve_url

    if create and is_in_memory(parse_url(resolve_url(db))):
        raise BadInput(f"--db {resolve_url(db)!r} is an in-memory database: the runs would train and "
                       "nothing would be kept; pass --db sqlite:///PATH or a PostgreSQL URL")
    return Store.open(db, busy_timeout_s=busy_timeout, create=create, read_only=read_only)


def _check_artifacts(artifacts: Path, study: str) -> None:
    """The artifacts root takes a file (a probe, written and removed), or one line, exit 1."""
    try:
        probe = artifacts / "studies" / f".{study}.probe"
        probe.parent.mkdir(parents=True, exist_ok=True)
        probe.write_bytes(b"varstudy")
        probe.unlink()
    except OSError as error:
        console.print(
            f"[red]error:[/] artifacts folder {artifacts} refused a write: {error.strerror or error} "
            f"({getattr(error, 'filename', None) or artifacts}); free space or fix its permissions"
        )
        raise typer.Exit(1) from None


def _progress_mode(quiet: bool, json_lines: bool) -> str:
    return "json" if json_lines else "quiet" if quiet else "rich"


def _ray_target(address: str | None, ray_start_timeout: float) -> RayTarget:
    if not (math.isfinite(ray_start_timeout) and ray_start_timeout > 0):
        raise InputError(f"--ray-start-timeout {ray_start_timeout:g}: expected a positive number of seconds")
    return RayTarget(address=address, start_timeout_s=ray_start_timeout)


def _run_attached(store: Store, study: str, options: SchedulerOptions, target: RayTarget, mode: str) -> None:
    from varstudy.scheduler.execute import execute_study
    from varstudy.scheduler.progress import make_progress
    from varstudy.store import StoreError

    try:
        outcome = execute_study(store, study, options, target, make_progress(mode))
    except StoreError as error:  # before the loop (the study's runs could not be read) or after it
        console.print(f"[red]error:[/] {error}")
        raise typer.Exit(1) from None
    if outcome.result.artifacts_error:
        console.print(f"[red]stopped claiming:[/] {outcome.result.artifacts_error}")
    if mode != "json":
        summary = ", ".join(f"{n} {status}" for status, n in sorted(outcome.counts.items()))
        note = " (interrupted: runs in flight are queued again)" if outcome.result.interrupted else ""
        console.print(f"study {study}: {summary}{note}")
        if outcome.result.blocked:
            console.print(
                f"[yellow]{outcome.result.blocked} runs wait on dependencies that did not finish[/]"
            )
    raise typer.Exit(outcome.exit_code)


@app.command()
def submit(
    file: Annotated[Path, typer.Argument(help="The experiments file (e.g. experiments.yaml).")],
    study: Annotated[str, typer.Option("--study", help="Which study of the file to run.")],
    sets: Annotated[
        list[str] | None, typer.Option("--set", help="Override a value: --set budget.frames=20000.")
    ] = None,
    seeds: Annotated[
        int | None, typer.Option("--seeds", help="Keep the first N seeds of every block.")
    ] = None,
    obs: Annotated[str | None, typer.Option("--obs", help="pixels or states (fast CPU studies).")] = None,
    tasks: OnlyTasks = None,
    methods: OnlyMethods = None,
    dry_run: Annotated[
        bool, typer.Option("--dry-run", help="Show runs, frames and compute; queue nothing.")
    ] = False,
    address: Address = None,
    cpus_per_run: CpusPerRun = 1.0,
    gpus_per_run: GpusPerRun = 0.0,
    max_parallel: MaxParallel = None,
    artifacts: Artifacts = Path("artifacts"),
    lease: Lease = 45.0,
    detach: Detach = False,
    quiet: Quiet = False,
    json_lines: Json = False,
    db: DbOption = None,
    keep_freed_memory: KeepMemory = True,
    busy_timeout: BusyTimeout = 30.0,
    max_runs: MaxRuns = DEFAULT_MAX_RUNS,
    ray_start_timeout: RayStartTimeout = DEFAULT_START_TIMEOUT_S,
) -> None:
    """Queue a study and train its runs on Ray, with live progress.

    Example: varstudy submit experiments.yaml --study smoke --obs states --set budget.frames=4000;
    varstudy submit experiments.yaml --study pixels-cpu --task cartpole_balance
    """
    from varstudy.cli.sources import expand_with_sources
    from varstudy.scheduler.execute import detach as start_detached
    from varstudy.spec import Overrides, describe_plan, expand, load_spec
    from varstudy.store import StoreError

    options = _options(artifacts, lease, cpus_per_run, gpus_per_run, max_parallel, keep_freed_memory)
    target = _ray_target(address, ray_start_timeout)
    overrides = Overrides(tuple(sets or ()), seeds, obs, tuple(tasks or ()), tuple(methods or ()))
    spec = load_spec(file)
    plan = expand(spec, study, overrides, max_runs=max_runs)  # checked before any database is opened
    # a dry run writes nothing and creates nothing
    store = _open_store(db, create=not dry_run, read_only=dry_run, busy_timeout=busy_timeout)
    if plan.deferred:  # a pretrain rule chooses its source among finished runs: read them
        plan = expand_with_sources(spec, study, overrides, store, max_runs)
    if dry_run:
        Console().print(describe_plan(plan, store.existing_run_ids(plan.run_ids)))
        _print_sources(plan)
        return
    _print_sources(plan)
    if not plan.runs:
        console.print(f"[red]error:[/] study {study}: nothing to queue yet")
        raise typer.Exit(1)
    _check_artifacts(artifacts, study)
    try:
        queued = store.submit(study, plan.spec_text, plan.runs, settings=plan.settings, labels=plan.labels)
    except StoreError as error:
        console.print(f"[red]error:[/] {error}")
        raise typer.Exit(1) from None
    console.print(f"study {study}: {queued.new} runs queued, {queued.existing} already in the database")
    if detach:
        args = _execution_args(address, cpus_per_run, gpus_per_run, max_parallel, artifacts, lease, db,
                               keep_freed_memory, busy_timeout, ray_start_timeout)
        pid, log = start_detached(args, artifacts, study)
        console.print(f"scheduler running in the background (pid {pid}, log {log}); "
                      f"follow it with: varstudy status {study}")
        return
    _run_attached(store, study, replace(options, settings=plan.settings), target,
                  _progress_mode(quiet, json_lines))


def _print_sources(plan) -> None:  # noqa: ANN001 - a StudyPlan
    for line in plan.choices:
        console.print(f"pretrained encoder source, {line}")
    for line in plan.deferred_lines():
        console.print(f"[yellow]{line}[/]")


@app.command()
def resume(
    study: Annotated[str, typer.Argument(help="The study to finish.")],
    address: Address = None, cpus_per_run: CpusPerRun = 1.0, gpus_per_run: GpusPerRun = 0.0,
    max_parallel: MaxParallel = None, artifacts: Artifacts = Path("artifacts"), lease: Lease = 45.0,
    quiet: Quiet = False, json_lines: Json = False, db: DbOption = None, keep_freed_memory: KeepMemory = True,
    busy_timeout: BusyTimeout = 30.0, ray_start_timeout: RayStartTimeout = DEFAULT_START_TIMEOUT_S,
) -> None:
    """Finish a study whose scheduler stopped (killed, Ctrl-C, machine lost): expired leases are reclaimed.

    Example: varstudy resume smoke
    """
    from varstudy.scheduler.execute import study_settings

    options = _options(artifacts, lease, cpus_per_run, gpus_per_run, max_parallel, keep_freed_memory)
    target = _ray_target(address, ray_start_timeout)
    store = _open_store(db, create=False, busy_timeout=busy_timeout)  # resume never creates a database
    from varstudy.scheduler.status import status_counts

    if not status_counts(store, study):
        raise InputError(f"no study named {study!r} in {store.url}; queue it first: varstudy submit FILE "
                         f"--study {study}")
    _check_artifacts(artifacts, study)
    settings, fallback = study_settings(store, study, artifacts)
    if fallback:
        console.print(f"[yellow]{fallback}[/]")
    _run_attached(
        store, study, replace(options, settings=settings), target, _progress_mode(quiet, json_lines)
    )
