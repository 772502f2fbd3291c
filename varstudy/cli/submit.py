"""Command group placeholder: filled by its owner issue."""

import typer

app = typer.Typer()
