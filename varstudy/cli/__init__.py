"""The `varstudy` command: one module per command group, each a thin layer over one API function.

Errors rise out of the commands to `errors.Cli`, which prints each as one line with its exit code."""

from __future__ import annotations

import typer

from varstudy.cli import db, report, runs, serve, spec, submit
from varstudy.cli.errors import Cli

app = typer.Typer(
    cls=Cli,
    help="Seed studies of RL agents: queue runs, train them on Ray, report the variance.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)
app.add_typer(submit.app)  # submit, resume
app.add_typer(runs.app)  # status, runs, cancel, retry
app.add_typer(spec.app)  # validate, expand
app.add_typer(db.app)  # sql, import-curves, and the `db` group (upgrade, current)
app.add_typer(report.app)  # report
app.add_typer(serve.app)  # serve: the live web view


def main() -> None:
    app()
