"""Database commands: read-only SQL, importing published curves, and schema upgrades.

    varstudy sql "SELECT method, avg(mean_return) FROM final_evals GROUP BY method"
    varstudy sql - --format csv < query.sql
    varstudy import-curves data/drqv2-curves/*.csv --study published --method drqv2_published
    varstudy db upgrade          # migrate the database to this varstudy's schema (PostgreSQL: and
                                 # revoke pg_logical_emit_message from PUBLIC, which `varstudy sql` needs)
    varstudy db current          # which schema revision the database is at
"""

from __future__ import annotations

import re
import sys
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from typer.core import TyperCommand

from varstudy.cli.errors import print_error
from varstudy.cli.options import DbOption
from varstudy.output import Format, FormatOption, print_rows
from varstudy.store import BadInput, Store, StoreError, migrate
from varstudy.store.readonly import DEFAULT_TIMEOUT_S, run_query

app = typer.Typer()
db_app = typer.Typer(help="Schema of the database: upgrade it, or show its revision.", no_args_is_help=True)
app.add_typer(db_app, name="db")
errors = Console(stderr=True, soft_wrap=True)


def fail(error: StoreError, code: int | None = None) -> typer.Exit:
    """Print the error as errors.Cli does (one line) and exit with its code.

    The code is `code` if given, else the error's (2: a --db that points nowhere).
    """
    print_error(error)
    return typer.Exit(error.exit_code if code is None else code)


class _PairsCommand(TyperCommand):
    """Lets `-p NAME VALUE` take two values per use (sqlite-utils' query parameters)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        import click

        super().__init__(*args, **kwargs)
        for param in self.params:
            if param.name == "param":
                setattr(param, "type", click.Tuple([click.STRING, click.STRING]))  # noqa: B010
                param.nargs = 2


@app.command("sql", cls=_PairsCommand)
def sql(
    query: Annotated[str, typer.Argument(help="One read-only SQL statement, or - to read it from stdin.")],
    param: Annotated[
        list[Any] | None,
        typer.Option(
            "--param",
            "-p",
            metavar="NAME VALUE",
            parser=lambda v: v,
            help="A named parameter, used as :NAME in the query.",
        ),
    ] = None,
    fmt: FormatOption = Format.table,
    timeout: Annotated[
        float,
        typer.Option(
            "--timeout", metavar="SECONDS", help="Stop the query after this long (on the server too)."
        ),
    ] = DEFAULT_TIMEOUT_S,
    db: DbOption = None,
) -> None:
    """Run a read-only SQL query and print its rows.

    Example: varstudy sql "SELECT task, seed, mean_return FROM final_evals WHERE method = :m" -p m baseline
    """
    if not timeout > 0:
        raise fail(StoreError(f"--timeout: expected a positive number of seconds, found {timeout:g}"), 2)
    try:
        text = sys.stdin.read() if query == "-" else query
        result = run_query(db, text, {name: _typed(value) for name, value in param or []}, timeout_s=timeout)
    except StoreError as error:
        raise fail(error) from None
    except KeyboardInterrupt:
        raise fail(StoreError("interrupted: the query was stopped (on PostgreSQL, cancelled on the server)"),
                   130) from None
    print_rows(result.columns, result.rows, fmt)


def _typed(value: str) -> int | float | str:
    """A parameter that reads as a number is bound as one (so `seed = :s` matches on PostgreSQL too)."""
    if re.fullmatch(r"[+-]?\d+", value):
        return int(value)
    if re.fullmatch(r"[+-]?(\d+\.\d*|\.\d+|\d+)([eE][+-]?\d+)?", value):
        return float(value)
    return value


@app.command("import-curves")
def import_curves_command(
    files: Annotated[
        list[Path], typer.Argument(help="CSV files in long format (task, seed, frame, return).")
    ],
    study: Annotated[str, typer.Option("--study", help="The study the imported runs join.")],
    method: Annotated[
        str | None, typer.Option("--method", help="Method name (else the files' method column).")
    ] = None,
    db: DbOption = None,
) -> None:
    """Import published learning curves as evaluation records of done runs.

    Every file is read and checked first: a malformed one is a one-line error (exit 2) and nothing
    is written (no database is created).

    Example: varstudy import-curves data/drqv2-curves/*.csv --study drqv2 --method drqv2_published
    """
    from varstudy.store.imports import read_all

    if not study.strip():
        raise BadInput("--study: expected a study name, found an empty string")
    curves = read_all(files, method)  # BadInput rises to errors.Cli before the database is opened
    store = Store.open(db)
    try:
        result = store.import_curves(files, study, method, curves)
    finally:
        store.close()
    typer.echo(
        f"imported {result.runs_new} runs ({result.eval_rows} evaluation episodes) into study {study!r}; "
        f"{result.runs_existing} runs were already there"
    )


@db_app.command("upgrade")
def upgrade(db: DbOption = None) -> None:
    """Migrate the database to this varstudy's schema (a blank database is created); on PostgreSQL, as
    the superuser, also revoke pg_logical_emit_message from PUBLIC (`varstudy sql` needs it, once).

    Example: varstudy db upgrade --db sqlite:///varstudy.db
    """
    try:
        shown, before, after = migrate.upgrade_database(db)
    except StoreError as error:
        raise fail(error) from None
    typer.echo(
        f"{shown}: {before or 'blank'} -> {after}" if before != after else f"{shown}: already at {after}"
    )
    _revoke_unbounded(db)


def _revoke_unbounded(db: str | None) -> None:
    """PostgreSQL: the one-time setup `varstudy sql` needs (PUBLIC may not run pg_logical_emit_message),
    done here when the role upgrading may do it, else said with the statement that does it."""
    from varstudy.store.engine import make_engine, resolve_url
    from varstudy.store.readonly.postgres import revoke_unbounded_from_public

    engine = make_engine(resolve_url(db))
    try:
        if engine.dialect.name != "postgresql":
            return
        left = revoke_unbounded_from_public(engine)
    finally:
        engine.dispose()
    if left:
        errors.print(f"[yellow]note:[/] PUBLIC may still run {', '.join(left)} in this database (it writes "
                     "WAL without bound, and `varstudy sql` refuses every role until it cannot); as the "
                     f"superuser, run: REVOKE EXECUTE ON FUNCTION {', '.join(left)} FROM PUBLIC")


@db_app.command("current")
def current(db: DbOption = None) -> None:
    """Show the database's schema revision and this varstudy's (reads only: a missing database is an error).

    Example: varstudy db current
    """
    shown, revision = migrate.database_revision(db)  # a missing SQLite file: NoDatabase, nothing created
    head = migrate.head_revision()
    state = "up to date" if revision == head else "behind: run varstudy db upgrade"
    typer.echo(f"{shown}: {revision or 'blank'} (this varstudy: {head}; {state})")
