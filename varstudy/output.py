"""Every text varstudy prints: one `Grid`, one renderer per format (table, csv, json, markdown, latex).

One option set for the whole CLI, as sqlite-utils' `output_options`. Whatever prints rows goes
through a `Grid`: the report's tables (titled, with a caption, notes, a bold mask and fixed
decimals, built by varstudy.report.tables), the frames of `status`, `runs`, `expand`
(`print_frame`) and the rows of `varstudy sql` (`print_rows`). The report, its HTML page and
`varstudy serve` print the same text because they call the same renderer.

Two cell styles. A grid with `digits` (the report's) rounds floats to that many decimals and reads
NaN as a missing cell (empty; JSON null). A grid with `digits=None` (a frame, rows of SQL) shows
values as stored: floats to 6 significant digits, NaN as nan, inf as inf (JSON: the strings "nan",
"inf", "-inf", since JSON has no such numbers); None prints as empty (JSON: null). CSV keeps full
precision in both. Numeric columns are right-justified. Nothing here imports pandas: a frame is
read through its columns and `itertuples` only.
"""

from __future__ import annotations

import csv
import enum
import io
import json
import math
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.console import Console
from rich.markup import escape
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


def as_format(fmt: Format | str) -> Format:
    """A Format from itself or its name ('md' is markdown); ValueError names the formats."""
    if fmt == "md":
        return Format.markdown
    try:
        return Format(fmt)
    except ValueError:
        raise ValueError(f"unknown format {fmt!r}; expected one of {', '.join(Format)}") from None


@dataclass(frozen=True)
class Grid:
    """A table to render: `cells[i][j]` is a number, a string, a bool, None (empty) or an interval
    (point, low, high); `bold[i][j]` marks the cells shown bold. Untitled grids are plain rows."""

    title: str
    header: tuple[str, ...]
    cells: tuple[tuple[object, ...], ...]
    bold: tuple[tuple[bool, ...], ...]
    caption: str = ""
    notes: tuple[str, ...] = ()
    digits: int | None = 1  # decimals of floats; None: as stored (6 significant digits, nan shown)
    extra: Mapping[str, object] = field(default_factory=dict)  # JSON-only structured content
    small_as_scientific: bool = False  # 1.2e-05 instead of 0.00 (diagnostics; never in paper tables)


def rows_grid(columns: Sequence[Any], rows: Iterable[Sequence[Any]], title: str = "", caption: str = "",
              notes: Sequence[str] = (), digits: int | None = None,
              small_as_scientific: bool = False) -> Grid:
    """Plain rows (Python or NumPy values, as a driver or a frame holds them) as a grid, nothing bold."""
    cells = tuple(tuple(_plain(value) for value in row) for row in rows)
    bold = tuple((False,) * len(row) for row in cells)
    return Grid(title, tuple(str(c) for c in columns), cells, bold, caption, tuple(notes), digits,
                small_as_scientific=small_as_scientific)


def frame_to_grid(frame: pd.DataFrame, title: str = "", caption: str = "", notes: Sequence[str] = (),
                  digits: int | None = None, small_as_scientific: bool = False) -> Grid:
    """A frame's rows as a grid (its index left out)."""
    return rows_grid(frame.columns, frame.itertuples(index=False, name=None), title, caption, notes,
                     digits, small_as_scientific)


def _plain(value: object) -> object:
    """NumPy scalars as Python values; pandas' missing markers (NaT, NA) as None."""
    if type(value).__name__ in ("NaTType", "NAType"):
        return None
    if hasattr(value, "item") and type(value).__module__ == "numpy":
        return value.item()  # type: ignore[attr-defined]
    return value


def format_cell(value: object, digits: int | None, small_as_scientific: bool = False) -> str:
    """A number with `digits` decimals; (point, low, high) as 'point [low, high]'; None as ''.

    With `digits`, NaN is '' and a bool is yes/no; with `small_as_scientific`, a non-zero value that
    would print as 0 gets two significant digits. With `digits=None`: 6 significant digits, NaN as nan.
    """
    if value is None:
        return ""
    if isinstance(value, tuple):
        point, low, high = value
        return f"{format_cell(point, digits)} [{format_cell(low, digits)}, {format_cell(high, digits)}]"
    if isinstance(value, bool):
        return str(value) if digits is None else ("yes" if value else "no")
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if digits is None:
            return "nan" if math.isnan(value) else f"{value:.6g}"
        if small_as_scientific and value != 0 and abs(value) < 0.5 * 10**-digits:
            return f"{value:.1e}"
        return "" if math.isnan(value) else f"{value:.{digits}f}"
    return str(value)


def numeric_columns(grid: Grid) -> tuple[bool, ...]:
    """Per column: some value is present and every present one is a number or an interval."""
    def numeric(values: Iterable[object]) -> bool:
        present = [v for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]
        return bool(present) and all(
            isinstance(v, tuple) or (isinstance(v, (int, float)) and not isinstance(v, bool)) for v in present
        )

    return tuple(numeric(row[j] for row in grid.cells) for j in range(len(grid.header)))


def _text(grid: Grid, value: object) -> str:
    return format_cell(value, grid.digits, grid.small_as_scientific)


def _cells(grid: Grid, bold_open: str, bold_close: str,
           escape_text: Callable[[str], str] = lambda s: s) -> list[list[str]]:
    return [
        [
            f"{bold_open}{escape_text(_text(grid, v))}{bold_close}" if b else escape_text(_text(grid, v))
            for v, b in zip(row, mask, strict=True)
        ]
        for row, mask in zip(grid.cells, grid.bold, strict=True)
    ]


def _caption(grid: Grid) -> str:
    return "\n".join([grid.caption, *(f"note: {n}" for n in grid.notes)]).strip()


# -- the renderers, one per format ------------------------------------------------------------------


def rich_table(grid: Grid) -> Table:
    """A rich Table for a terminal: bold cells bold, rows striped past six, 'no rows' when empty."""
    caption = "\n".join(filter(None, ["" if grid.cells else "no rows", _caption(grid)]))
    table = Table(title=escape(grid.title) or None, title_justify="left", caption=escape(caption) or None,
                  caption_justify="left", header_style="bold",
                  row_styles=["", "dim"] if len(grid.cells) > 6 else None)
    for name, right in zip(grid.header, numeric_columns(grid), strict=True):
        table.add_column(escape(name), justify="right" if right else "left")
    for row in _cells(grid, "[bold]", "[/bold]", escape):
        table.add_row(*row)
    return table


def render_table(grid: Grid) -> str:
    """The rich table as plain text (no colour), wide enough not to cut a cell of the paper's tables."""
    buffer = io.StringIO()
    console = Console(file=buffer, width=max(100, 14 * len(grid.header)), color_system=None)
    console.print(rich_table(grid))
    return buffer.getvalue()


def render_csv(grid: Grid) -> str:
    """Full-precision numbers (machine-readable); intervals as 'point [low, high]'; NaN empty."""
    raw = grid.digits is None
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(grid.header)
    for row in grid.cells:
        writer.writerow([_csv_value(value, raw) for value in row])
    return buffer.getvalue()


def _csv_value(value: object, raw: bool) -> object:
    if isinstance(value, tuple):
        return format_cell(value, 6)
    if isinstance(value, float) and not math.isfinite(value):
        return str(value) if raw and not math.isnan(value) else ""
    return "" if value is None else value


def render_json(grid: Grid) -> str:
    """An untitled grid: a list of row objects. A titled one: title, convention, notes, columns, rows,
    the bold cells' columns per row, and its extra content."""
    raw = grid.digits is None
    rows = [{h: _json_value(v, raw) for h, v in zip(grid.header, row, strict=True)} for row in grid.cells]
    if not grid.title:
        return json.dumps(rows, indent=2, allow_nan=False, default=str) + "\n"
    best = [[h for h, b in zip(grid.header, mask, strict=True) if b] for mask in grid.bold]
    payload = {"title": grid.title, "convention": grid.caption, "notes": list(grid.notes),
               "columns": list(grid.header), "rows": rows, "bold": best, **grid.extra}
    return json.dumps(payload, indent=2, default=str) + "\n"


def _json_value(value: object, raw: bool) -> object:
    if isinstance(value, tuple):
        return {name: _json_value(v, False) for name, v in zip(("point", "low", "high"), value, strict=True)}
    value = _plain(value)
    if isinstance(value, float) and not math.isfinite(value):
        if not raw:
            return None
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    return value


def render_markdown(grid: Grid) -> str:
    """A pipe table (numeric columns right-aligned), the title bold above it, the caption in italics."""
    def cell(text: str) -> str:
        return text.replace("|", "\\|")

    lines = [f"**{grid.title}**", ""] if grid.title else []
    lines += ["| " + " | ".join(cell(h) for h in grid.header) + " |",
              "|" + "|".join(" ---: " if right else " --- " for right in numeric_columns(grid)) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in _cells(grid, "**", "**", cell)]
    caption = _caption(grid)
    if caption:
        lines += ["", *(f"_{line}_" for line in caption.splitlines())]
    return "\n".join(lines) + "\n"


LATEX_SPECIALS = {"\\": r"\textbackslash{}", "_": r"\_", "%": r"\%", "&": r"\&", "#": r"\#", "$": r"\$",
                  "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}"}


def _latex_escape(text: str) -> str:
    return re.sub(r"[\\_%&#${}~^]", lambda match: LATEX_SPECIALS[match.group()], text)


def render_latex(grid: Grid) -> str:
    """A booktabs tabular; the paper's tables with $\\mu$/$\\sigma$ metric names, \\textbf for the best,
    a rule between metrics; the caption and notes as comments under it."""
    symbols = {"mean": r"$\mu$", "std": r"$\sigma$", "n": r"$n$", "iqm": "IQM"}
    paper = grid.header[:1] == ("metric",)
    cells = _cells(grid, r"\textbf{", "}", _latex_escape)
    if paper:
        cells = [[symbols.get(row[0], row[0]), *row[1:]] for row in cells]
    spec = "".join("r" if right else "l" for right in numeric_columns(grid))
    lines = [r"\begin{tabular}{" + spec + "}", r"\toprule",
             " & ".join(_latex_escape(h) for h in grid.header) + r" \\", r"\midrule"]
    previous = None
    for row in cells:
        if paper and previous is not None and row[0] != previous:
            lines.append(r"\midrule")
        previous = row[0]
        lines.append(" & ".join(row) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}"]
    lines += [f"% {line}" for line in _caption(grid).splitlines()]
    return "\n".join(lines) + "\n"


RENDERERS: dict[Format, Callable[[Grid], str]] = {
    Format.table: render_table, Format.csv: render_csv, Format.json: render_json,
    Format.markdown: render_markdown, Format.latex: render_latex,
}


def render(grid: Grid, fmt: Format | str) -> str:
    """The grid as text in format `fmt` (a Format or its name, or 'md'; 'table' without colour)."""
    return RENDERERS[as_format(fmt)](grid)


def print_grid(grid: Grid, fmt: Format | str = Format.table, console: Console | None = None) -> None:
    """Print the grid to `console` (stdout by default): a rich table, or the format's text as it is."""
    fmt = as_format(fmt)
    console = console or Console(soft_wrap=True)
    if fmt is Format.table:
        console.print(rich_table(grid))
    else:
        console.file.write(render(grid, fmt))


def print_frame(frame: pd.DataFrame, fmt: Format | str = Format.table,
                console: Console | None = None) -> None:
    """Print a frame's rows in format `fmt` (untitled, values as stored)."""
    print_grid(frame_to_grid(frame), fmt, console)


def print_rows(columns: Sequence[str], rows: Sequence[Sequence[Any]], fmt: Format | str = Format.table,
               console: Console | None = None) -> None:
    """Print plain rows (Python values, as a driver returns them) as print_frame prints a frame of them."""
    print_grid(rows_grid(columns, rows), fmt, console)


def format_frame(frame: pd.DataFrame, fmt: Format | str) -> str:
    """The text of a frame's rows in format `fmt`."""
    return render(frame_to_grid(frame), fmt)
