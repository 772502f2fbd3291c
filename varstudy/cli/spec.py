"""`varstudy validate` and `varstudy expand`: check an experiments file, show what a study would queue.

Both are thin: parse arguments, call varstudy.spec, format. A mistake in the file or in an override
prints one message naming file:line:column and exits with code 2; nothing is written anywhere
(`expand --db` only reads, and never creates a database file).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any, Literal

import typer
from rich.console import Console
from rich.table import Table

from varstudy.spec import Overrides, Spec, SpecError, describe_plan, expand, load_spec
from varstudy.spec.expand import StudyPlan, validate_all

app = typer.Typer()
EXIT_SPEC_ERROR = 2

FileArg = Annotated[Path, typer.Argument(help="The experiments file, e.g. experiments.yaml.", show_default=False)]


@app.command()
def validate(file: FileArg) -> None:
    """Check an experiments file and every study in it (expands each one; touches no database).

    Example: varstudy validate experiments.yaml
    """
    spec = _load(file)
    plans = _or_exit(lambda: validate_all(spec))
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
    study: Annotated[str, typer.Option("--study", help="The study to expand, e.g. ideas.", show_default=False)],
    sets: Annotated[list[str] | None, typer.Option(
        "--set", help="Override a value, e.g. --set budget.frames=20000 (agent.*, env.*, budget.*, run.*).")] = None,
    seeds: Annotated[int | None, typer.Option(help="Keep N seeds of each block (a range grows or shrinks to N).")] = None,
    obs: Annotated[str | None, typer.Option(help="Observation mode: pixels or states.")] = None,
    fmt: Annotated[Literal["table", "json"], typer.Option("--format", help="Output format.")] = "table",
    db: Annotated[str | None, typer.Option(
        help="Database URL to count runs already stored (read only; a missing SQLite file means all new).")] = None,
) -> None:
    """Show what a study would queue (the dry run of submit): runs per method and task, new vs stored,
    frames and an estimate of the compute.

    Example: varstudy expand experiments.yaml --study main --seeds 3 --obs states --set budget.frames=20000
    """
    spec = _load(file)
    overrides = Overrides(sets=tuple(sets or ()), seeds=seeds, obs=obs)
    plan = _or_exit(lambda: expand(spec, study, overrides))
    if plan.deferred:
        plan = _with_sources(spec, study, overrides, db, plan)
    existing, note = existing_run_ids(db, plan.run_ids)
    description = describe_plan(plan, existing)
    if fmt == "json":
        body = description.to_dict() | {"runs": _run_rows(plan, existing), "database": note,
                                        "deferred": plan.deferred_lines(), "sources": list(plan.choices)}
        typer.echo(json.dumps(body, indent=2))
        return
    console = Console()
    console.print(description)
    for line in [*plan.choices, *plan.deferred_lines()]:
        console.print(line)
    if note:
        console.print(note, style="dim")


def _with_sources(spec: Spec, study: str, overrides: Overrides, url: str | None, plan: StudyPlan) -> StudyPlan:
    """The plan with its pretrain rules applied to the database's runs (read only), when there is one."""
    sqlite_path = _sqlite_file(url) if url else None
    if url is None or (sqlite_path is not None and not sqlite_path.exists()):
        return plan
    from varstudy.cli.sources import StoreSources
    from varstudy.spec.choose import SourceError
    from varstudy.store import Store  # type: ignore[attr-defined]

    try:
        return _or_exit(lambda: expand(spec, study, overrides, sources=StoreSources(Store.open(url))))
    except SourceError as error:
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(1) from None


def existing_run_ids(url: str | None, ids: tuple[str, ...]) -> tuple[set[str], str]:
    """Run ids already stored, read without creating anything; (ids, a note on how they were counted)."""
    if url is None:
        return set(), "no --db given: every run counted as new"
    sqlite_path = _sqlite_file(url)
    if sqlite_path is not None and not sqlite_path.exists():
        return set(), f"no database file at {sqlite_path}: every run counted as new"
    try:
        from varstudy.store import Store  # type: ignore[attr-defined]
    except ImportError:
        return set(), "the store is not installed in this checkout: every run counted as new"
    try:
        return set(Store.open(url).existing_run_ids(ids)), f"counted against {url}"
    except Exception as error:  # the store's own errors say what to run (e.g. varstudy db upgrade)
        typer.echo(f"error: cannot read the database {url}: {error}", err=True)
        raise typer.Exit(1) from None


def _sqlite_file(url: str) -> Path | None:
    if not url.startswith("sqlite"):
        return None
    _, _, rest = url.partition(":///")
    if rest in ("", ":memory:"):
        return None
    return Path(rest.split("?", 1)[0])


def _run_rows(plan: StudyPlan, existing: set[str]) -> list[dict[str, Any]]:
    return [{"run_id": r.run_id, "method": r.method, "variant": r.variant, "task": r.task, "kind": r.config.kind,
             "seed": r.config.seeds.seed, "init_seed": r.config.seeds.init_seed, "data_seed": r.config.seeds.data_seed,
             "depends_on": [[d.run_id, d.checkpoint] for d in r.depends_on], "new": r.run_id not in existing}
            for r in plan.runs]


def _headline(doc: str) -> str:
    """The part of a study's doc before its first " - " (what it reproduces), at most 70 characters."""
    head = doc.split(" - ", 1)[0]
    return head if len(head) <= 70 else head[:69] + "…"


def _load(file: Path) -> Spec:
    return _or_exit(lambda: load_spec(file))


def _or_exit(action: Any) -> Any:
    try:
        return action()
    except SpecError as error:
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(EXIT_SPEC_ERROR) from None


__all__ = ["app", "existing_run_ids"]
