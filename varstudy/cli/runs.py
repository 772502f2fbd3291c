"""`varstudy status`, `runs`, `cancel`, `retry`: the queue as the database holds it.

These read (or guardedly update) the store only, so they work while a scheduler runs elsewhere
(`submit --detach`, another machine) and after it stopped.
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Annotated

import typer
from rich.console import Console
from rich.table import Table

from varstudy.cli.errors import InputError
from varstudy.cli.options import DbOption
from varstudy.output import Format, FormatOption, print_grid, print_rows, render, rows_grid

if TYPE_CHECKING:
    from varstudy.store import Store

app = typer.Typer()
console = Console(soft_wrap=True)  # a line of text is one line (tables still fit the width)

Json = Annotated[bool, typer.Option("--json", hidden=True, help="The same as --format json (older scripts).")]


def _chosen_format(fmt: Format | str, json_out: bool) -> Format:
    """--format, or json where the older --json is given."""
    return Format.json if json_out else Format(fmt)


def _store(db: str | None, *, read_only: bool = True) -> Store:
    """The database as it is: never created here (a missing one is a one-line error, raised to errors.Cli)."""
    from varstudy.store import Store

    return Store.open(db, create=False, read_only=read_only)


def _known_study(store, study: str) -> None:  # noqa: ANN001
    if study not in store.study_names():
        raise InputError(f"no study named {study!r} in {store.url}")


@app.command()
def status(
    study: Annotated[str | None, typer.Argument(help="A study (default: every run in the database).")] = None,
    db: DbOption = None, fmt: FormatOption = Format.table, json_out: Json = False,
) -> None:
    """Runs per status, method, task; who holds the study (and whose leases expired); frames, throughput, ETA.

    Example: varstudy status smoke
    """
    from varstudy.scheduler.status import COLUMNS, TABLE_COLUMNS, format_duration, holder_lines, study_status

    store = _store(db)
    if study is not None:
        _known_study(store, study)
    state = study_status(store, study)
    fmt = _chosen_format(fmt, json_out)
    # the rows alone: what a spreadsheet or a paper takes
    if fmt in (Format.csv, Format.markdown, Format.latex):
        print_rows(TABLE_COLUMNS, [[row[c] for c in TABLE_COLUMNS] for row in state.table], fmt)
        return
    if fmt is Format.json:
        print(
            json.dumps(
                {
                    "study": study,
                    "rows": list(state.table),
                    "frames_done": state.frames_done,
                    "frames_total": state.frames_total,
                    "frames_left": state.frames_left,
                    "frames_trained": state.frames_trained,
                    "frames_per_second": state.frames_per_second,
                    "eta_seconds": state.eta_seconds,
                    "schedulers": list(state.holders),
                    "expired_leases": [
                        {
                            "run_id": lease.run_id,
                            "attempt": lease.attempt,
                            "owner": lease.owner,
                            "expired_seconds_ago": round(-lease.seconds_left, 1),
                        }
                        for lease in state.expired
                    ],
                }
            )
        )
        return
    table = Table(title=f"study {study}" if study else "all runs", title_justify="left")
    for column in ("method", "task", *COLUMNS, "frames done"):
        table.add_column(column, justify="left" if column in ("method", "task") else "right")
    for row in state.table:
        cells = [str(row[s]) if row[s] else "" for s in COLUMNS]
        table.add_row(row["method"], row["task"], *cells, f"{row['frames_done']:,}/{row['budget_frames']:,}")
    console.print(table)
    for line in holder_lines(state, study):
        console.print(line, markup=False, highlight=False)
    rate = state.frames_per_second
    eta = (
        format_duration(state.eta_seconds)
        if state.holders or not state.frames_left
        else "none: no scheduler runs it"
    )
    console.print(
        f"frames {state.frames_done:,}/{state.frames_total:,} ({state.frames_left:,} left); "
        f"trained {state.frames_trained:,}; "
        f"throughput {'unknown' if rate is None else f'{rate:,.0f} frames/s'}; "
        f"ETA {eta}"
    )


@app.command("runs")
def list_runs(
    study: Annotated[str | None, typer.Option("--study", help="Only this study's runs.")] = None,
    status_: Annotated[str | None, typer.Option("--status", help="queued, running, done, failed, diverged, "
                                                "cancelled.")] = None,
    method: Annotated[str | None, typer.Option("--method", help="Only this method.")] = None,
    task: Annotated[str | None, typer.Option("--task", help="Only this task.")] = None,
    failed: Annotated[bool, typer.Option("--failed", help="Failed runs with the traceback of each one's last "
                                         "failed attempt.")] = False,
    db: DbOption = None, fmt: FormatOption = Format.table, json_out: Json = False,
) -> None:
    """List runs, filtered.

    Example: varstudy runs --study smoke --status failed; varstudy runs --failed (with tracebacks)
    """
    from varstudy.vocabulary import RUN_STATUSES

    fmt = _chosen_format(fmt, json_out)
    if failed:
        _failed_runs(_store(db).failures(study, method=method, task=task), fmt is Format.json)
        return
    if status_ is not None and status_ not in RUN_STATUSES:
        raise InputError(f"--status: expected one of {', '.join(RUN_STATUSES)}, found {status_!r}")
    columns, found = _store(db).run_rows(study, status=status_, method=method, task=task)
    shown = ("run_id", "study", "method", "variant", "task", "seed", "status", "frames_done")
    at = [columns.index(name) for name in shown]
    rows, seen = [], set()
    for row in found:  # a run of several studies once, under the first
        if row[0] not in seen:
            seen.add(row[0])
            rows.append([row[i] for i in at])
    if fmt is not Format.table:
        print(render(rows_grid(shown, rows), fmt), end="")
        return
    print_grid(rows_grid(shown, rows, title=f"{len(rows)} runs"), fmt, console)


def _failed_runs(rows: list[tuple], json_out: bool) -> None:
    from varstudy.store.summary import FAILURE_COLUMNS

    if json_out:
        print(render(rows_grid(FAILURE_COLUMNS, rows), Format.json), end="")
        return
    console.print(f"{len(rows)} failed runs", markup=False, highlight=False, soft_wrap=True)
    for run_id, method, task, seed, attempts, failures, losses, error in rows:
        console.print(f"\n{run_id}  {method}  {task}  seed {seed}  attempts {attempts} "
                      f"(failed {failures}, lost {losses})", markup=False, highlight=False, soft_wrap=True)
        console.print((error or "(no error stored)").rstrip(), markup=False, highlight=False, soft_wrap=True)


MethodFilter = Annotated[str | None, typer.Option("--method", help="Only this method's runs.")]
TaskFilter = Annotated[str | None, typer.Option("--task", help="Only this task's runs.")]
RunFilter = Annotated[str | None, typer.Option("--run", help="Only this run (its run_id).")]


def _selection(store, study: str, method: str | None, task: str | None, run_id: str | None):  # noqa: ANN001, ANN202
    """The study's runs the filters name; a filter that matches none of them is an error naming what
    the study holds."""
    from varstudy.store import Selection

    columns, runs = store.run_rows(study)
    for option, column, value in (("--method", "method", method), ("--task", "task", task),
                                  ("--run", "run_id", run_id)):
        at = columns.index(column)
        values = {row[at] for row in runs}
        if value is not None and value not in values:
            held = ", ".join(sorted(values))
            raise InputError(f"{option}: study {study!r} has no run with {column} {value!r} (it has: {held})")
    return Selection(run_ids=run_id, tasks=task, methods=method)  # a lone name is one value (loaders._values)


@app.command()
def cancel(study: Annotated[str, typer.Argument(help="The study whose queued and running runs to cancel.")],
           method: MethodFilter = None, task: TaskFilter = None, run_id: RunFilter = None,
           db: DbOption = None) -> None:
    """Cancel a study's queued and running runs, or those of one method, task or run (finished runs
    are untouched). A running run's scheduler stops it within one record of its agent plus the
    study's run.stop_grace_seconds (30 s unless set); the run then stays cancelled.

    Example: varstudy cancel smoke; varstudy cancel pixels-cpu --task cartpole_balance
    """
    store = _store(db, read_only=False)
    _known_study(store, study)
    selection = _selection(store, study, method, task, run_id)
    done = store.cancel(study, selection)
    console.print(f"study {study}: {_runs(done.running, 'running')} asked to stop, "
                  f"{_runs(done.queued, 'queued')} cancelled", markup=False, highlight=False)


def _runs(count: int, status: str) -> str:
    return f"{count} {status} run{'' if count == 1 else 's'}"


@app.command()
def retry(study: Annotated[str, typer.Argument(help="The study whose failed runs to queue again.")],
          method: MethodFilter = None, task: TaskFilter = None, run_id: RunFilter = None,
          cancelled: Annotated[bool, typer.Option("--cancelled", help="Cancelled runs too.")] = False,
          db: DbOption = None) -> None:
    """Queue a study's failed runs again, or those of one method, task or run (then `varstudy resume STUDY`
    runs them); with --cancelled, its cancelled runs too. A run queued again goes on from its latest
    resumable checkpoint.

    Example: varstudy retry smoke; varstudy retry pixels-cpu --task cartpole_balance --cancelled
    """
    store = _store(db, read_only=False)
    _known_study(store, study)
    selection = _selection(store, study, method, task, run_id)
    queued = store.retry_failed(study, include_cancelled=cancelled, selection=selection)
    what = "failed or cancelled" if cancelled else "failed"
    console.print(f"study {study}: {_runs(queued, what)} queued again; run them with: "
                  f"varstudy resume {study}", markup=False, highlight=False)
