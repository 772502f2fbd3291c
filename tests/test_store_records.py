"""Unit tests of the row encoding (in-memory SQLite where a database is needed) and the output formats."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
from rich.console import Console

from agents.records import EvalRecord, TraceRecord
from tests.store_runs import tiny_run
from varstudy.output import format_frame, print_frame, render, rows_grid
from varstudy.store import Store, StoreError
from varstudy.store.models import TRACE_METRICS
from varstudy.store.records import columns_to_stored, restore_nonfinite, stored_to_value, value_to_stored

pytest_plugins = ("tests.store_support",)
ODD = [1.5, math.nan, math.inf, -math.inf, -0.0, 5e-324, 1.7976931348623157e308]


def test_value_to_stored_encodes_each_kind_of_non_finite_value() -> None:
    stored, mask = value_to_stored(ODD)
    assert stored == [1.5, None, None, None, -0.0, 5e-324, 1.7976931348623157e308]
    assert mask == (1 << 2) | (2 << 4) | (3 << 6)
    back = stored_to_value(stored, mask)
    assert (
        back[0] == 1.5 and math.isnan(back[1]) and back[2:4] == [math.inf, -math.inf] and back[4:] == ODD[4:]
    )
    assert value_to_stored([1.0, 2.0]) == ([1.0, 2.0], None)


def test_the_batch_and_frame_paths_agree_with_the_scalar_pair() -> None:
    rng = np.random.default_rng(3)
    matrix = rng.normal(size=(50, len(ODD)))
    matrix[rng.random(matrix.shape) < 0.2] = math.nan
    matrix[rng.random(matrix.shape) < 0.1] = math.inf
    matrix[rng.random(matrix.shape) < 0.1] = -math.inf
    stored, masks = columns_to_stored(matrix.T.tolist())
    rows = [list(row) for row in zip(*stored, strict=True)]
    for row, stored_row, mask in zip(matrix, rows, masks, strict=True):
        assert (stored_row, mask) == value_to_stored(row.tolist())
    finite = matrix[np.isfinite(matrix).all(axis=1)]  # the all-finite fast path encodes the same
    assert finite.size and columns_to_stored(finite.T.tolist()) == (finite.T.tolist(), [None] * len(finite))
    columns = [f"c{i}" for i in range(len(ODD))]
    frame = pd.DataFrame(rows, columns=columns).assign(nonfinite=masks)
    restored = restore_nonfinite(frame, columns[2:], columns)  # a subset of columns, positions by full order
    np.testing.assert_array_equal(restored[columns[2:]].to_numpy(dtype=float), matrix[:, 2:])
    assert "nonfinite" not in restored


def test_load_traces_picks_metrics_and_load_evals_the_last_evaluation(memory_store: Store) -> None:
    memory_store.submit("s", "", [tiny_run(0)])
    [claim] = memory_store.claim("a", 60)
    metrics = {name: 1.0 for name in TRACE_METRICS} | {"mean_q": 7.0, "ssl_loss": math.nan}
    memory_store.write_records(
        claim.attempt_id,
        [
            TraceRecord(4000, 2000, 0, **metrics),
            EvalRecord(0, 0, (1.0, 2.0)),
            EvalRecord(2000, 1000, (3.0, 4.0)),
        ],
    )
    memory_store.finish_attempt(claim.attempt_id, "done")
    traces = memory_store.load_traces("s", metrics=["mean_q", "ssl_loss"])
    assert list(traces.columns) == [
        "run_id",
        "method",
        "variant",
        "task",
        "seed",
        "frame",
        "step",
        "update_index",
        "mean_q",
        "ssl_loss",
    ]
    assert traces["mean_q"].tolist() == [7.0] and math.isnan(traces["ssl_loss"][0])
    with pytest.raises(StoreError, match="unknown trace metric 'q'"):
        memory_store.load_traces("s", metrics=["q"])
    last = memory_store.load_evals("s", last_only=True)
    assert last[["frame", "episode", "episode_return"]].values.tolist() == [[2000, 0, 3.0], [2000, 1, 4.0]]
    assert memory_store.load_eval_means("s", last_only=True)[
        ["frame", "episodes", "mean_return"]
    ].values.tolist() == [[2000, 2, 3.5]]
    at = memory_store.load_evals("s", last_only=True, up_to_frame=1999)  # the analysis' "at or before F"
    assert at[["frame", "episode", "episode_return"]].values.tolist() == [[0, 0, 1.0], [0, 1, 2.0]]
    assert at["run_id"].tolist() == [claim.run_id] * 2 and at["random_action_prob"].tolist() == [0.0, 0.0]
    assert memory_store.load_evals("s", last_only=True, up_to_frame=-1).empty
    assert (
        memory_store.load_evals("nope").empty and list(memory_store.load_evals("nope").columns)[0] == "run_id"
    )


FRAME = pd.DataFrame({"method": ["base_line", "pnorm"], "mean": [1.25, math.nan], "n": [3, 4],
                      "best": [math.inf, None]})


def test_output_formats() -> None:
    assert format_frame(FRAME, "csv").splitlines() == [
        "method,mean,n,best",
        "base_line,1.25,3,inf",
        "pnorm,,4,",
    ]
    assert json.loads(format_frame(FRAME, "json")) == [
        {"method": "base_line", "mean": 1.25, "n": 3, "best": "inf"},
        {"method": "pnorm", "mean": "nan", "n": 4, "best": "nan"},
    ]
    assert format_frame(FRAME, "markdown").splitlines() == [  # numbers right-aligned, NaN shown as stored
        "| method | mean | n | best |",
        "| --- | ---: | ---: | ---: |",
        "| base_line | 1.25 | 3 | inf |",
        "| pnorm | nan | 4 | nan |",
    ]
    latex = format_frame(FRAME, "latex")
    assert "base\\_line & 1.25 & 3 & inf" in latex and "\\toprule" in latex
    assert "\\begin{tabular}{lrrr}" in latex and "pnorm & nan & 4 & nan \\\\" in latex
    console = Console(record=True, width=80)
    print_frame(FRAME, "table", console=console)
    text = console.export_text()
    assert "base_line" in text and "1.25" in text and "nan" in text
    with pytest.raises(ValueError, match="unknown format 'xml'"):
        format_frame(FRAME, "xml")


def test_a_frame_prints_through_the_report_grids_renderers() -> None:
    """A frame is an untitled Grid: the same text as the grid of its rows; cells are never rich markup."""
    grid = rows_grid(FRAME.columns, FRAME.itertuples(index=False, name=None))
    assert grid.title == "" and grid.digits is None and grid.cells[0] == ("base_line", 1.25, 3, math.inf)
    for fmt in ("table", "csv", "json", "markdown", "latex"):
        assert format_frame(FRAME, fmt) == render(grid, fmt)
    marked = pd.DataFrame({"note": ["[red]x[/red]"], "t": [pd.NaT], "v": [0.123456789]})
    text = format_frame(marked, "table")
    assert "[red]x[/red]" in text and "NaT" not in text and "0.123457" in text
    assert json.loads(format_frame(marked, "json")) == [{"note": "[red]x[/red]", "t": None, "v": 0.123456789}]
    assert format_frame(marked, "csv").splitlines()[1] == "[red]x[/red],,0.123456789"  # full precision
