"""The HTML pieces the pages show and re-fetch while a study runs: every value escaped here.

Tables of the report are drawn by `report.html.grid_html` (the static page's renderer); frames of
the web view's own (progress, runs, attempts) by `frame_table`.
"""

from __future__ import annotations

import html
import math
from collections.abc import Callable, Iterable
from datetime import UTC, datetime
from typing import Any
from urllib.parse import quote

import numpy as np
import pandas as pd
from markupsafe import Markup

from varstudy.output import Grid
from varstudy.report.html import grid_html
from varstudy.scheduler.status import COLUMNS

TIME_COLUMNS = {"started_at", "ended_at"}


def study_url(root: str, study: str) -> str:
    return f"{root}study/{quote(study, safe='')}"


def run_url(root: str, study: str, run_id: str) -> str:
    return f"{study_url(root, study)}/run/{quote(run_id, safe='')}"


def cell(value: Any, column: str = "") -> str:
    """A value as text: numbers with thousands separators, timestamps as UTC, NaN/None empty."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    if column in TIME_COLUMNS and isinstance(value, (int, float)):
        return datetime.fromtimestamp(float(value), UTC).strftime("%Y-%m-%d %H:%M:%S")
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (int, np.integer)):
        return f"{int(value):,}"
    if isinstance(value, float):
        return f"{value:,.2f}" if abs(value) < 1e6 else f"{value:,.0f}"
    return str(value)


def frame_table(frame: pd.DataFrame, *, link: Callable[[dict[str, Any]], str] | None = None,
                table_id: str = "", pre: Iterable[str] = ("error",)) -> Markup:
    """A frame as an HTML table; `link(row)` makes the first column a link; `pre` columns keep lines."""
    if frame.empty:
        return Markup('<p class="c">none</p>')
    keep = set(pre)
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in frame.columns)
    rows = []
    for row in frame.to_dict(orient="records"):
        cells = []
        for i, (column, value) in enumerate(row.items()):
            text = html.escape(cell(value, str(column)))
            if i == 0 and link is not None:
                text = f'<a href="{html.escape(link(row))}">{text}</a>'
            elif column in keep and text:
                text = f"<pre>{text}</pre>"
            klass = ' class="n"' if isinstance(value, (int, float)) and not isinstance(value, bool) else ""
            cells.append(f"<td{klass} data-column=\"{html.escape(str(column))}\">{text}</td>")
        rows.append("<tr>" + "".join(cells) + "</tr>")
    ident = f' id="{html.escape(table_id)}"' if table_id else ""
    return Markup(f"<table{ident}><thead><tr>{head}</tr></thead><tbody>{''.join(rows)}</tbody></table>")


def summary(state: dict[str, Any]) -> str:
    """Counts, frames, throughput, ETA and holder of one study (reads.progress), each in a named span."""
    counts = state["counts"]
    parts = [f'<span data-count="{html.escape(s)}">{counts.get(s, 0):,}</span> {html.escape(s)}'
             for s in COLUMNS if counts.get(s, 0) or s in ("done", "running", "queued")]
    rate = state["frames_per_second"]
    holder = (f"held by {html.escape(', '.join(state['holders']))} (lease alive)" if state["held"]
              else "no scheduler holds it")
    error = state["last_error"]
    return (
        f'<p class="summary"><span data-field="runs">{state["runs"]:,}</span> runs: {", ".join(parts)}</p>'
        f'<p>frames <span data-field="frames">{state["frames_done"]:,} / {state["frames_total"]:,}</span>; '
        f'throughput <span data-field="throughput">{"unknown" if rate is None else f"{rate:,.0f} frames/s"}'
        f'</span>; ETA <span data-field="eta">{html.escape(state["eta"])}</span>; '
        f'<span data-field="held" data-held="{int(state["held"])}">{holder}</span></p>'
        + (f'<p class="error">last error: <span data-field="last-error">{html.escape(error)}</span></p>'
           if error else "")
    )


def studies_table(states: list[dict[str, Any]], root: str) -> Markup:
    if not states:
        return Markup('<p class="c">the database holds no study yet</p>')
    rows = []
    for state in states:
        counts = state["counts"]
        rate = state["frames_per_second"]
        rows.append({
            "study": state["study"], "runs": state["runs"],
            **{s: counts.get(s, 0) for s in COLUMNS},
            "frames": f"{state['frames_done']:,} / {state['frames_total']:,}",
            "frames/s": None if rate is None else round(rate),
            "ETA": state["eta"],
            "scheduler": ", ".join(state["holders"]) if state["held"] else "none",
            "last error": state["last_error"],
        })
    return frame_table(pd.DataFrame(rows), link=lambda row: study_url(root, row["study"]), table_id="studies",
                       pre=())


def progress(state: dict[str, Any]) -> Markup:
    table = pd.DataFrame(state["table"])
    if len(table):
        table = table.assign(frames=[f"{d:,} / {b:,}" for d, b in zip(table.pop("frames_done"),
                                                                         table.pop("budget_frames"),
                                                                         strict=True)])
    return Markup(f"<h2>progress</h2>{summary(state)}{frame_table(table, table_id='progress-table')}")


def grids(items: list[tuple[str, Grid | str]], study: str, root: str) -> Markup:
    """Each table, with links to its text forms; a table that does not apply says why in one line."""
    parts = []
    for name, grid in items:
        if isinstance(grid, str):
            parts.append(f'<h2>table {html.escape(name)}</h2><p class="c">not shown: {html.escape(grid)}</p>')
            continue
        links = " ".join(
            f'<a href="{html.escape(study_url(root, study))}/table/{quote(name)}.{fmt}">{fmt}</a>'
            for fmt in ("json", "csv", "markdown", "latex")
        )
        command = f"varstudy report --study {html.escape(study)} --table {html.escape(name)} --format FORMAT"
        parts.append(f'<div class="grid" data-table="{html.escape(name)}">{grid_html(grid)}'
                     f'<p class="c">as text: {links} (what <code>{command}</code> prints)</p></div>')
    return Markup("".join(parts))


def pending(what: str, shown: str, current: bool) -> Markup:
    """`shown` (the last build), and while a newer one is under way a line the page re-fetches."""
    if current:
        return Markup(shown)
    note = f'<p class="c" data-pending="1">computing {html.escape(what)} ...</p>'
    return Markup(f"{note}{shown}")


def one_grid(title: str, grid: Grid | str) -> Markup:
    if isinstance(grid, str):
        return Markup(f'<h2>{html.escape(title)}</h2><p class="c">{html.escape(grid)}</p>')
    return Markup(grid_html(grid))


def troubles(frame: pd.DataFrame, study: str, root: str) -> Markup:
    table = frame_table(frame, link=lambda row: run_url(root, study, row["run_id"]), table_id="troubles")
    return Markup(f"<h2>failed and diverged runs</h2>{table}")


def runs(frame: pd.DataFrame, study: str, root: str) -> Markup:
    columns = ["run_id", "method", "variant", "task", "seed", "status", "frames_done"]
    shown = frame.drop_duplicates("run_id")[columns]
    table = frame_table(shown, link=lambda row: run_url(root, study, row["run_id"]), table_id="runs-table")
    return Markup(f"<details><summary>all {len(shown):,} runs</summary>{table}</details>")


def run_state(view: dict[str, Any]) -> Markup:
    run = view["run"]
    seeds = f"seed {run['seed']}, init_seed {run['init_seed']}, data_seed {run['data_seed']}"
    evals = view["evals"]
    return Markup(
        f'<p>{html.escape(run["method"])} {html.escape(run["variant"] or "")} on {html.escape(run["task"])}; '
        f"{html.escape(seeds)}; {html.escape(run['kind'])} run; status "
        f'<span data-field="status">{html.escape(run["status"])}</span>, frames '
        f'<span data-field="frames">{run["frames_done"]:,}</span></p>'
        f"<h2>attempts</h2>{frame_table(view['attempts'], table_id='attempts')}"
        f"<h2>checkpoints</h2>{frame_table(view['checkpoints'], table_id='checkpoints')}"
        f"<details><summary>evaluation episodes ({len(evals):,})</summary>"
        f"{frame_table(evals, table_id='eval-episodes')}</details>"
    )
