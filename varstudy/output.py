"""Shared output formats for every command that prints rows: table, csv, json, markdown, latex.

One option set for the whole CLI, as sqlite-utils' `output_options`: commands build a pandas frame
and call `print_frame(frame, fmt)`. Non-finite floats print as nan / inf / -inf (JSON: the strings
"nan", "inf", "-inf", since JSON has no such numbers); missing values print as empty (JSON: null).
"""

from __future__ import annotations

import enum
import json
import math
from typing import Annotated, Any

import pandas as pd
import typer
from rich.console import Console
from rich.table import Table


class Format(enum.StrEnum):
    table = "table"
    csv = "csv"
    json = "json"
    markdown = "markdown"
    latex = "latex"


FormatOption = Annotated[Format, typer.Option("--format", "-f", help="Output format.", case_sensitive=False)]


def print_frame(
    frame: pd.DataFrame, fmt: Format | str = Format.table, console: Console | None = None
) -> None:
    """Print `frame` in format `fmt` (a Format or its name) to `console` (stdout by default)."""
    console = console or Console(soft_wrap=True)
    fmt = Format(fmt)
    if fmt is Format.table:
        console.print(rich_table(frame))
        return
    console.print(format_frame(frame, fmt), markup=False, highlight=False, soft_wrap=True, end="")


def format_frame(frame: pd.DataFrame, fmt: Format | str) -> str:
    """The text of `frame` in a plain-text format (csv, json, markdown, latex)."""
    fmt = Format(fmt)
    if fmt is Format.csv:
        return frame.to_csv(index=False)
    if fmt is Format.json:
        rows = [{str(k): _json_value(v) for k, v in row.items()} for row in frame.to_dict(orient="records")]
        return json.dumps(rows, indent=2, allow_nan=False) + "\n"
    if fmt is Format.markdown:
        return frame.to_markdown(index=False) + "\n"
    if fmt is Format.latex:
        return frame.to_latex(index=False, escape=True, float_format=_number)
    return frame.to_string(index=False) + "\n"


def rich_table(frame: pd.DataFrame) -> Table:
    table = Table(show_header=True, header_style="bold", row_styles=["", "dim"] if len(frame) > 6 else None)
    numeric = {c for c in frame.columns if _is_numeric(frame[c])}
    for column in frame.columns:
        table.add_column(str(column), justify="right" if column in numeric else "left")
    for row in frame.itertuples(index=False):
        table.add_row(*(_cell(value) for value in row))
    if frame.empty:
        table.caption = "no rows"
    return table


def _is_numeric(column: pd.Series) -> bool:
    if pd.api.types.is_numeric_dtype(column) and not pd.api.types.is_bool_dtype(column):
        return True
    values = column.dropna()
    return len(values) > 0 and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def _number(value: float) -> str:
    return f"{value:.6g}"


def _cell(value: Any) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "nan" if isinstance(value, float) else ""
    if isinstance(value, float):
        return _number(value)
    return str(value)


def _json_value(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if hasattr(value, "item"):  # numpy scalars
        return _json_value(value.item())
    if value is pd.NaT:
        return None
    return value
