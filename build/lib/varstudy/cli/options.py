"""Options shared by every command: the database URL (and the output format, in varstudy.output)."""

from __future__ import annotations

from typing import Annotated

import typer

DbOption = Annotated[
    str | None,
    typer.Option("--db", envvar="VARSTUDY_DB", show_envvar=True,
                 help="Database URL: sqlite:///PATH or postgresql+psycopg://USER@HOST/DB (default sqlite:///varstudy.db)."),
]
