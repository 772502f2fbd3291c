"""`varstudy serve`: the live web view over the database (varstudy/serve/)."""

from __future__ import annotations

from typing import Annotated

import typer

from varstudy.cli.errors import InputError
from varstudy.cli.options import DbOption

app = typer.Typer()


@app.command()
def serve(
    db: DbOption = None,
    host: Annotated[str, typer.Option(help="Address to listen on; any but loopback needs --token.")]
    = "127.0.0.1",
    port: Annotated[int, typer.Option(help="Port to listen on.")] = 8080,
    token: Annotated[str | None, typer.Option(envvar="VARSTUDY_SERVE_TOKEN", show_envvar=True,
                                              help="Secret every request must carry (?token=, then a "
                                                   "cookie).")]
    = None,
) -> None:
    """A live web view of the studies, read-only: progress, learning curves, the paper's tables, runs.

    Example: varstudy serve --db sqlite:///varstudy.db   (then open http://127.0.0.1:8080/)
    """
    from varstudy.serve import bind, host_problem
    from varstudy.serve import serve as run_server

    problem = host_problem(host, token, port)
    if problem:
        raise InputError(problem)
    try:
        bind(host, port).close()  # an address in use or not ours: one line, before the database opens
    except OSError as error:
        reason = error.strerror or error
        raise InputError(f"--host {host} --port {port}: cannot listen there ({reason})") from None
    run_server(db, host, port, token)
