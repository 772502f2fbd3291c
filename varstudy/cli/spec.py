"""`varstudy validate` and `varstudy expand`: check an experiments file, show what a study would queue.

Both are thin: parse arguments, call varstudy.spec, format. A mistake in the file or in an override
is a SpecError, which errors.Cli prints as one message naming file:line:column, with exit code 2;
nothing is written anywhere (`expand --db` only reads, and never creates a database).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

from varstudy.cli.options import DbOption, MaxRuns, OnlyMethods, OnlyTasks
from varstudy.output import Format, FormatOption, print_frame
from varstudy.spec.limits import DEFAULT_MAX_RUNS

if TYPE_CHECKING:
    from varstudy.spec import Overrides, Spec
    from varstudy.spec.expansion import StudyPlan

app = typer.Typer()

FileArg = Annotated[
    Path, typer.Argument(help="The experiments file, e.g. experiments.yaml.", show_default=False)
]


@app.command()
def validate(file: FileArg, max_runs: MaxRuns = DEFAULT_MAX_RUNS) -> None:
    """Check an experiments file and every study in it (expands each one; touches no database).

    Example: varstudy validate experiments.yaml
    """
    from varstudy.spec import load_spec
    from varstudy.spec.expansion import validate_all

    spec = load_spec(file)
    plans = validate_all(spec, max_runs=max_runs)
    table = Table(title=f"{file}: {len(spec.methods)} methods, {len(spec.tasks)} task groups, "
                  f"{len(plans)} studies - valid")
    for column in ("study", "runs", "what it reproduces"):
        table.add_column(column, justify="right" if column == "runs" else "left")
    for name, plan in plans.items():
        waiting = f" (+{len(plan.deferred):,} once a source is done)" if plan.deferred else ""
        table.add_row(name, f"{len(plan.runs):,}{waiting}", _headline(spec.studies[name].doc))
    Console().print(table)


@app.command("expand")
def expand_command(
    file: FileArg,
    study: Annotated[
        str, typer.Option("--study", help="The study to expand, e.g. ideas.", show_default=False)
    ],
    sets: Annotated[
        list[str] | None,
        typer.Option(
            "--set",
            help="Override a value, e.g. --set budget.frames=20000 (agent.*, env.*, budget.*, run.*).",
        ),
    ] = None,
    seeds: Annotated[
        int | None, typer.Option(help="Keep N seeds of each block (a range grows or shrinks to N).")
    ] = None,
    obs: Annotated[str | None, typer.Option(help="Observation mode: pixels or states.")] = None,
    tasks: OnlyTasks = None,
    methods: OnlyMethods = None,
    fmt: FormatOption = Format.table,
    db: DbOption = None,
    max_runs: MaxRuns = DEFAULT_MAX_RUNS,
) -> None:
    """Show what a study would queue (the dry run of submit): runs per method and task, new vs stored,
    frames and an estimate of the compute.

    Example: varstudy expand experiments.yaml --study main --seeds 3 --obs states --set budget.frames=20000
    """
    from varstudy.spec import Overrides, describe_plan, expand, load_spec

    spec = load_spec(file)
    overrides = Overrides(sets=tuple(sets or ()), seeds=seeds, obs=obs, tasks=tuple(tasks or ()),
                          methods=tuple(methods or ()))
    plan = expand(spec, study, overrides, max_runs=max_runs)
    if plan.deferred:
        plan = _with_sources(spec, study, overrides, db, plan, max_runs)
    existing, note = existing_run_ids(db, plan.run_ids)
    description = describe_plan(plan, existing)
    if fmt is Format.json:
        body = description.to_dict() | {"runs": _run_rows(plan, existing), "database": note,
                                        "deferred": plan.deferred_lines(), "sources": list(plan.choices)}
        typer.echo(json.dumps(body, indent=2))
        return
    if fmt is not Format.table:  # one row per run
        import pandas as pd

        rows = [row | {"depends_on": " ".join(f"{d}:{c}" for d, c in row["depends_on"])}
                for row in _run_rows(plan, existing)]
        print_frame(pd.DataFrame(rows), fmt)
        return
    console = Console()
    console.print(description)
    for line in [*plan.choices, *plan.deferred_lines()]:
        console.print(line)
    if note:
        console.print(note, style="dim")


def _with_sources(spec: Spec, study: str, overrides: Overrides, url: str | None, plan: StudyPlan,
                  max_runs: int) -> StudyPlan:
    """The plan with its pretrain rules applied to the database's runs (read only), when there is one."""
    if url is None:
        return plan
    from varstudy.cli.sources import expand_with_sources
    from varstudy.store import NoDatabase, Store

    try:
        store = Store.open(url, read_only=True)
    except NoDatabase:  # nothing stored yet: the pretrain runs wait, as without --db
        return plan
    return expand_with_sources(spec, study, overrides, store, max_runs)


def existing_run_ids(url: str | None, ids: tuple[str, ...]) -> tuple[set[str], str]:
    """Run ids already stored, read without creating anything; (ids, a note on how they were counted)."""
    if url is None:
        return set(), "no --db given: every run counted as new"
    from varstudy.store import NoDatabase, Store

    try:
        store = Store.open(url, read_only=True)
    except NoDatabase as missing:  # other StoreErrors (a server down, a schema behind) rise to errors.Cli
        return set(), f"{missing.args[0].split(';')[0]}: every run counted as new"
    try:
        return set(store.existing_run_ids(ids)), f"counted against {store.url}"
    finally:
        store.close()


def _run_rows(plan: StudyPlan, existing: set[str]) -> list[dict[str, Any]]:
    return [
        {
            "run_id": r.run_id,
            "method": r.method,
            "variant": r.variant,
            "task": r.task,
            "kind": r.config.kind,
            "seed": r.config.seeds.seed,
            "init_seed": r.config.seeds.init_seed,
            "data_seed": r.config.seeds.data_seed,
            "depends_on": [[d.run_id, d.checkpoint] for d in r.depends_on],
            "new": r.run_id not in existing,
        }
        for r in plan.runs
    ]


def _headline(doc: str) -> str:
    """The part of a study's doc before its first " - " (what it reproduces), at most 70 characters."""
    head = doc.split(" - ", 1)[0]
    return head if len(head) <= 70 else head[:69] + "…"


__all__ = ["app", "existing_run_ids"]
