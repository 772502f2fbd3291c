"""Record batches into rows: the loop's typed records become rows of episodes, eval_episodes and traces.

Non-finite values (a diverged run's losses, `ssl_loss` when SSL is off) are stored as NULL with a
bit mask in the row's `nonfinite` column: two bits per float column, in the table's float-column
order (FLOAT_COLUMNS), 1 = NaN, 2 = +inf, 3 = -inf; NULL when every value is finite. The pair
`value_to_stored` / `stored_to_value` is the only place that encodes this (optuna's
`value_to_stored_repr`); `decode_nonfinite` (`restore_nonfinite` on a frame) is its vectorised reading for the
loaders, tested against it. In SQL a NULL metric therefore reads as "not a finite number".
"""

from __future__ import annotations

import itertools
import math
import operator
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pandas as pd

from agents.records import EpisodeRecord, EvalRecord, TraceRecord
from varstudy.store.models import TRACE_METRICS

FLOAT_COLUMNS: dict[str, tuple[str, ...]] = {
    "episodes": ("reward",),
    "eval_episodes": ("episode_return",),
    "evaluations": ("mean_return",),
    "traces": TRACE_METRICS,
}
_CODE = {"nan": 1, "inf": 2, "-inf": 3}
_VALUE = {1: math.nan, 2: math.inf, 3: -math.inf}


def value_to_stored(values: Sequence[float]) -> tuple[list[float | None], int | None]:
    """Floats as stored: non-finite ones become None, flagged in the returned mask (None if all finite)."""
    stored: list[float | None] = list(values)
    mask = 0
    for position, value in enumerate(values):
        if not math.isfinite(value):
            code = 1 if math.isnan(value) else (2 if value > 0 else 3)
            mask |= code << (2 * position)
            stored[position] = None
    return stored, (mask or None)


def stored_to_value(stored: Sequence[float | None], mask: int | None) -> list[float]:
    """The inverse of value_to_stored."""
    values = [math.nan if value is None else float(value) for value in stored]
    for position in range(len(values)):
        code = ((mask or 0) >> (2 * position)) & 3
        if code:
            values[position] = _VALUE[code]
    return values


def decode_nonfinite(columns: dict[str, np.ndarray], present: Sequence[str],
                     order: Sequence[str]) -> dict[str, np.ndarray]:
    """Vectorised stored_to_value over column arrays: restore the `present` float columns (bit positions
    from the table's float-column `order`) from the float `nonfinite` array (NaN = every value finite),
    which is removed. Numpy masks only: no per-row Python."""
    masks = np.asarray(columns.pop("nonfinite"), dtype=float)
    flagged = ~np.isnan(masks)
    if flagged.any():
        bits = masks[flagged].astype(np.int64)
        for name in present:
            codes = (bits >> (2 * order.index(name))) & 3
            column = np.array(columns[name], dtype=float)  # a copy: the caller's array stays as read
            column[flagged] = np.choose(codes, (column[flagged], math.nan, math.inf, -math.inf))
            columns[name] = column
    return columns


def restore_nonfinite(frame: pd.DataFrame, present: Sequence[str], order: Sequence[str]) -> pd.DataFrame:
    """decode_nonfinite on a frame with a `nonfinite` column (ints or None), which is dropped."""
    masks = pd.to_numeric(frame.pop("nonfinite"), errors="raise").to_numpy(dtype=float, na_value=math.nan)
    decoded = decode_nonfinite({**{name: frame[name].to_numpy() for name in present}, "nonfinite": masks},
                               present, order)
    for name in present:
        frame[name] = decoded[name]
    return frame


def columns_to_stored(
    columns: Sequence[Sequence[float]],
) -> tuple[list[Sequence[float | None]], list[int | None]]:
    """value_to_stored over float columns at once (the batch path); same encoding.

    Returns the stored columns (a finite column is passed through as it is; None replaces the
    non-finite values of the others) and one mask per row. The finiteness test is vectorised, so
    per-row Python runs only over the columns that hold a non-finite value.
    """
    count = len(columns[0]) if columns else 0
    stored: list[Sequence[float | None]] = []
    bits: np.ndarray | None = None
    for position, column in enumerate(columns):
        values = np.fromiter(column, dtype=float, count=count)
        finite = np.isfinite(values)
        if finite.all():  # passed through when it holds Python floats (the loop's records do)
            stored.append(column if count and type(column[0]) is float else values.tolist())
            continue
        codes = np.where(np.isnan(values), 1, np.where(values > 0, 2, 3)) * ~finite
        shifted = codes.astype(np.int64) << (2 * position)
        bits = shifted if bits is None else bits | shifted
        stored.append([None if code else value for value, code in zip(column, codes.tolist(), strict=True)])
    masks: list[int | None] = [None] * count if bits is None else [mask or None for mask in bits.tolist()]
    return stored, masks


# Row layouts: each builder returns tuples in the order of its table's ROW_COLUMNS.
ROW_COLUMNS: dict[str, tuple[str, ...]] = {
    "episodes": ("attempt_id", "run_id", "frame", "step", "episode", "length", "reward", "nonfinite"),
    "eval_episodes": ("attempt_id", "run_id", "frame", "step", "episode", "random_action_prob",
                      "episode_return", "nonfinite"),
    "traces": ("attempt_id", "run_id", "frame", "step", "update_index", *TRACE_METRICS, "nonfinite"),
}
Row = tuple[Any, ...]
_EPISODE_KEY = operator.attrgetter("frame", "step", "episode", "length")
_TRACE_FIELDS = operator.attrgetter("frame", "step", "update", *TRACE_METRICS)


def _rows(
    attempt_id: int, run_id: str, keys: Sequence[Sequence[Any]], values: Sequence[Sequence[float]]
) -> list[Row]:
    """(attempt_id, run_id, *key, *stored values, mask) per row, for insert_ignoring_duplicates.

    `keys` and `values` are columns: the rows are zipped from them in C, with no per-row Python
    (building each tuple by unpacking took three times as long).
    """
    stored, masks = columns_to_stored(values)
    count = len(masks)
    return list(
        zip(
            itertools.repeat(attempt_id, count),
            itertools.repeat(run_id, count),
            *keys,
            *stored,
            masks,
            strict=True,
        )
    )


def _columns(
    records: Sequence[Any], getter: Callable[[Any], tuple[Any, ...]], width: int
) -> list[tuple[Any, ...]]:
    """The records' `getter` fields as `width` columns (one transpose in C)."""
    return list(zip(*map(getter, records), strict=True)) if records else [() for _ in range(width)]


def episode_rows(attempt_id: int, run_id: str, records: Sequence[EpisodeRecord]) -> list[Row]:
    return _rows(attempt_id, run_id, _columns(records, _EPISODE_KEY, 4), [[float(r.reward) for r in records]])


def eval_rows(attempt_id: int, run_id: str, records: Sequence[EvalRecord]) -> list[Row]:
    """One row per evaluation episode (episode = 0..n-1 within the evaluation)."""
    keys = _columns([(r.frame, r.step, episode, r.random_action_prob) for r in records
                     for episode in range(len(r.episode_returns))], tuple, 4)
    return _rows(attempt_id, run_id, keys, [[float(v) for r in records for v in r.episode_returns]])


def trace_rows(attempt_id: int, run_id: str, records: Sequence[TraceRecord]) -> list[Row]:
    columns = _columns(records, _TRACE_FIELDS, 3 + len(TRACE_METRICS))
    return _rows(attempt_id, run_id, columns[:3], columns[3:])
