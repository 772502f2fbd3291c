"""Shared output formats for every command that prints rows: table, csv, json, markdown, latex.

One option set for the whole CLI, as sqlite-utils' `output_options`: commands build a pandas frame
and call `print_frame(frame, fmt)`, or hand plain rows to `print_rows(columns, rows, fmt)` (`varstudy
sql`: its table and JSON are printed without importing pandas). Non-finite floats print as nan / inf /
-inf (JSON: the strings "nan", "inf", "-inf", since JSON has no such numbers); missing values print
as empty (JSON: null).
"""

from __future__ import annotations

import enum
import json
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

if TYPE_CHECKING:
    import pandas as pd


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


def print_rows(columns: Sequence[str], rows: Sequence[Sequence[Any]], fmt: Format | str = Format.table,
               console: Console | None = None) -> None:
    """Print plain rows (Python values, as a driver returns them) as print_frame prints a frame of
    dtype object holding them; the table and JSON are made without pandas."""
    fmt = Format(fmt)
    console = console or Console(soft_wrap=True)
    if fmt is Format.table:
        numeric = {i for i in range(len(columns)) if _all_numbers(row[i] for row in rows)}
        console.print(_table(columns, rows, numeric))
    elif fmt is Format.json:
        console.print(_json_rows(columns, rows), markup=False, highlight=False, soft_wrap=True, end="")
    else:
        import pandas as pd

        print_frame(pd.DataFrame(list(rows), columns=list(columns), dtype=object), fmt, console)


def format_frame(frame: pd.DataFrame, fmt: Format | str) -> str:
    """The text of `frame` in a plain-text format (csv, json, markdown, latex)."""
    fmt = Format(fmt)
    if fmt is Format.csv:
        return frame.to_csv(index=False)
    if fmt is Format.json:
        return _json_rows(frame.columns, frame.itertuples(index=False, name=None))
    if fmt is Format.markdown:
        return frame.to_markdown(index=False) + "\n"
    if fmt is Format.latex:
        return frame.to_latex(index=False, escape=True, float_format=_number)
    return frame.to_string(index=False) + "\n"


def rich_table(frame: pd.DataFrame) -> Table:
    numeric = {i for i, c in enumerate(frame.columns) if _is_numeric(frame.iloc[:, i])}
    return _table(frame.columns, list(frame.itertuples(index=False, name=None)), numeric)


def _table(columns: Sequence[Any], rows: Sequence[Sequence[Any]], numeric: set[int]) -> Table:
    """Columns right-aligned where `numeric` holds their position; every other row dim past six rows."""
    table = Table(show_header=True, header_style="bold", row_styles=["", "dim"] if len(rows) > 6 else None)
    for i, column in enumerate(columns):
        table.add_column(str(column), justify="right" if i in numeric else "left")
    for row in rows:
        table.add_row(*(_cell(value) for value in row))
    if not rows:
        table.caption = "no rows"
    return table


def _is_numeric(column: pd.Series) -> bool:
    import pandas as pd  # the caller holds a frame: pandas is loaded

    if pd.api.types.is_numeric_dtype(column) and not pd.api.types.is_bool_dtype(column):
        return True
    return _all_numbers(column.dropna())


def _all_numbers(values: Any) -> bool:
    """Some value is present, and every present one (not None, not NaN) is an int or float, not a bool."""
    present = [v for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]
    return len(present) > 0 and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present)


def _json_rows(columns: Sequence[Any], rows: Any) -> str:
    records = [{str(k): _json_value(v) for k, v in zip(columns, row, strict=True)} for row in rows]
    return json.dumps(records, indent=2, allow_nan=False) + "\n"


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
    if type(value).__name__ == "NaTType":  # pandas' missing timestamp (pandas is loaded if it occurs)
        return None
    return value
