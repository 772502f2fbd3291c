"""`varstudy report --html DIR`: one self-contained page per study.

Every table and figure the study's runs support, figures embedded as base64 PNG (the page needs no
other file and no network), and a list of what was left out and why.
"""

from __future__ import annotations

import base64
import html
import io
from collections.abc import Callable
from functools import partial
from pathlib import Path

from matplotlib.figure import Figure

from varstudy.analysis.frames import AnalysisError
from varstudy.output import Grid, format_cell
from varstudy.report.registry import REPORTS, paper_tables
from varstudy.report.study import FIGURES, Options, StudyData, Unsupported, compare_grid, prefetch_figures

STYLE = (
    "body{font-family:sans-serif;margin:2em;max-width:1400px}table{border-collapse:collapse;margin:1em 0}\n"
    "td,th{border:1px solid #ccc;padding:2px 8px;text-align:right}th{background:#eee}\n"
    "td.l{text-align:left}p.c{color:#444;font-size:90%}img{max-width:100%;border:1px solid #ddd}"
)


def grid_html(grid: Grid) -> str:
    """A grid as an HTML table, bold cells in <b>, its caption and notes under it."""
    head = "".join(f"<th>{html.escape(h)}</th>" for h in grid.header)
    body = []
    for row, mask in zip(grid.cells, grid.bold, strict=True):
        cells = []
        for value, bold in zip(row, mask, strict=True):
            text = html.escape(format_cell(value, grid.digits, grid.small_as_scientific))
            klass = ' class="l"' if isinstance(value, str) else ""
            cells.append(f"<td{klass}>{'<b>' + text + '</b>' if bold else text}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    notes = "".join(f"<br>note: {html.escape(n)}" for n in grid.notes)
    return (f"<h2>{html.escape(grid.title)}</h2><table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}"
            f"</tbody></table><p class=\"c\">{html.escape(grid.caption)}{notes}</p>")


def figure_html(name: str, figure: Figure) -> str:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=80)
    encoded = base64.b64encode(buffer.getvalue()).decode("ascii")
    return (
        f"<h2>figure {html.escape(name)}</h2>"
        f'<img alt="{html.escape(name)}" src="data:image/png;base64,{encoded}">'
    )


def page_sections(data: StudyData, options: Options) -> tuple[list[str], list[str]]:
    """(HTML sections, 'name: reason' for each item the study does not support)."""
    sections: list[str] = []
    skipped: list[str] = []
    builders: list[tuple[str, Callable[[], Grid]]]
    builders = [(f"table {name}", partial(REPORTS[name].build, data, options))  # type: ignore[misc]
                for name in paper_tables(data)]
    builders += [(label, partial(REPORTS[name].build, data, options))  # type: ignore[misc]
                 for label, name in (("reliability", "reliability"), ("seeds needed", "seeds-needed"),
                                     ("outliers", "outliers"))]
    builders += [(f"compare {a} vs {b}", partial(compare_grid, data, options, a, b)) for a, b in _pairs(data)]
    for label, build in builders:
        try:
            sections.append(grid_html(build()))
        except (Unsupported, AnalysisError) as error:
            skipped.append(f"{label}: {error}")
    prefetch_figures(data, options)  # the grids' runs and the q figures' task, each read once for all
    for name in FIGURES:
        try:
            sections.append(figure_html(name, REPORTS[name].build(data, options)))  # type: ignore[arg-type]
        except (Unsupported, AnalysisError) as error:
            skipped.append(f"figure {name}: {error}")
    return sections, skipped


def _pairs(data: StudyData, most: int = 3) -> list[tuple[str, str]]:
    """Each other method against baseline, for studies of at most `most` methods (bootstraps cost)."""
    methods = sorted(data.train_evals()["method"].unique())
    if "baseline" not in methods or len(methods) > most:
        return []
    return [(m, "baseline") for m in methods if m != "baseline"]


def write_study_page(data: StudyData, directory: Path, options: Options) -> Path:
    """Write DIR/<study>.html and return its path."""
    sections, skipped = page_sections(data, options)
    runs = len(data.runs) if data.runs is not None else data.final_evals()["run_id"].nunique()
    left_out = "".join(f"<li>{html.escape(s)}</li>" for s in skipped)
    page = (
        f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>varstudy: '
        f"{html.escape(data.name)}</title><style>{STYLE}</style></head><body>"
        f"<h1>study {html.escape(data.name)}</h1><p>{runs} runs; bootstrap seed {options.seed}, "
        f"{options.reps} replications; frame {options.frame or 'last evaluation'}; ddof {options.ddof}</p>"
        + "".join(sections)
        + (f"<h2>not included</h2><ul>{left_out}</ul>" if skipped else "")
        + "</body></html>\n"
    )
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"{data.name}.html"
    path.write_text(page, encoding="utf-8")
    return path
