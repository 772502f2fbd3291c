"""Record batches into rows: the loop's typed records become rows of episodes, eval_episodes and traces.

Non-finite values (a diverged run's losses, `ssl_loss` when SSL is off) are stored as NULL with a
bit mask in the row's `nonfinite` column: two bits per float column, in the table's float-column
order (FLOAT_COLUMNS), 1 = NaN, 2 = +inf, 3 = -inf; NULL when every value is finite. The pair
`value_to_stored` / `stored_to_value` is the only place that encodes this (optuna's
`value_to_stored_repr`); `restore_nonfinite` is its vectorised reading for the loaders, tested
against it. In SQL a NULL metric therefore reads as "not a finite number".
"""

from __future__ import annotations

import math
import operator
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
import pandas as pd

from agents.records import EpisodeRecord, EvalRecord, TraceRecord
from varstudy.store.models import TRACE_METRICS

FLOAT_COLUMNS: dict[str, tuple[str, ...]] = {
    "episodes": ("reward",),
    "eval_episodes": ("episode_return",),
    "traces": TRACE_METRICS,
}
_CODE = {"nan": 1, "inf": 2, "-inf": 3}
_VALUE = {1: math.nan, 2: math.inf, 3: -math.inf}
_TRACE_GETTER = operator.attrgetter(*TRACE_METRICS)
_TRACE_COLUMNS = ("frame", "step", "update", *TRACE_METRICS)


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


def restore_nonfinite(frame: pd.DataFrame, columns: Sequence[str]) -> pd.DataFrame:
    """Vectorised stored_to_value over a frame that has `columns` and `nonfinite`; drops `nonfinite`."""
    masks = frame.pop("nonfinite")
    flagged = masks.notna().to_numpy()
    if flagged.any():
        bits = masks.to_numpy()[flagged].astype(np.int64)
        for position, name in enumerate(columns):
            codes = (bits >> (2 * position)) & 3
            column = frame[name].to_numpy(dtype=float, copy=True)
            selected = column[flagged]
            for code, value in _VALUE.items():
                selected[codes == code] = value
            column[flagged] = selected
            frame[name] = column
    return frame


def episode_rows(attempt_id: int, run_id: str, records: Iterable[EpisodeRecord]) -> list[dict[str, Any]]:
    rows = []
    for r in records:
        (reward,), mask = value_to_stored((r.reward,))
        rows.append({"attempt_id": attempt_id, "run_id": run_id, "frame": r.frame, "step": r.step,
                     "episode": r.episode, "reward": reward, "length": r.length, "nonfinite": mask})
    return rows


def eval_rows(attempt_id: int, run_id: str, records: Iterable[EvalRecord]) -> list[dict[str, Any]]:
    """One row per evaluation episode (episode = 0..n-1 within the evaluation)."""
    rows = []
    for r in records:
        for episode, value in enumerate(r.episode_returns):
            (stored,), mask = value_to_stored((value,))
            rows.append({"attempt_id": attempt_id, "run_id": run_id, "frame": r.frame, "step": r.step,
                         "episode": episode, "episode_return": stored,
                         "random_action_prob": r.random_action_prob, "nonfinite": mask})
    return rows


def trace_rows(attempt_id: int, run_id: str, records: Iterable[TraceRecord]) -> list[dict[str, Any]]:
    rows = []
    for r in records:
        stored, mask = value_to_stored(_TRACE_GETTER(r))
        row = dict(zip(_TRACE_COLUMNS, (r.frame, r.step, r.update, *stored), strict=True))
        row.update(attempt_id=attempt_id, run_id=run_id, nonfinite=mask)
        rows.append(row)
    return rows
