"""Options shared by commands: the database URL, the run cap (and the output format, in varstudy.output)."""

from __future__ import annotations

from typing import Annotated

import typer

DbOption = Annotated[
    str | None,
    typer.Option("--db", envvar="VARSTUDY_DB", show_envvar=True,
                 help="Database URL: sqlite:///PATH or postgresql+psycopg://USER@HOST/DB (default sqlite:///varstudy.db)."),
]
MaxRuns = Annotated[
    int,
    typer.Option("--max-runs", min=1, help="Refuse a study that expands to more runs than this (a typo's "
                 "extra zero would queue millions)."),
]
OnlyTasks = Annotated[
    list[str] | None,
    typer.Option("--task", help="Only this task's runs (repeatable), and the runs they depend on; "
                 "the rest of the study can be submitted later."),
]
OnlyMethods = Annotated[
    list[str] | None,
    typer.Option("--method", help="Only this method's runs (repeatable), and the runs they depend on."),
]
