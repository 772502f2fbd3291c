"""The study views that `varstudy report` also makes, built by the report's own functions.

Tables through `report.registry.REPORTS` (the numbers `varstudy report --table` prints: finished
runs only, the report's default options), outliers likewise; learning curves through
`report.curves` over every run's latest evaluations (unfinished runs too: a study is watched while
it trains). Each view is cached under the study's `reads.fingerprint`, so a page polled every few
seconds is rebuilt only when a run changed. The slow ones (the tables, outliers and curves of a
study of thousands of runs take seconds) are built on a thread of their own with a store of their
own (`Cache.latest`): a page asks, gets what was built last (or nothing yet) at once, and asks
again on its next poll; no page waits for them.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from concurrent.futures import Executor
from typing import Any

from varstudy.analysis.frames import AnalysisError
from varstudy.output import Grid, render
from varstudy.report import registry
from varstudy.report.curves import curve_bands
from varstudy.report.registry import paper_tables
from varstudy.report.study import Options, StudyData, Unsupported, open_study
from varstudy.serve.reads import fingerprint
from varstudy.store import Store

DEFAULTS = Options()  # what `varstudy report` uses without flags
SEED_LINES_MAX = 400  # runs per method and task whose own line is drawn (all of them below this)


class Cache:
    """The latest value of each (view, study), kept while the study's fingerprint stays the same."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._kept: dict[tuple[str, str], tuple[tuple[Any, ...], Any]] = {}
        self._building: set[tuple[str, str]] = set()

    def get(self, store: Store, view: str, study: str, build: Callable[[], Any]) -> Any:
        key, mark = (view, study), fingerprint(store, study)
        with self._lock:
            kept = self._kept.get(key)
        if kept is not None and kept[0] == mark:
            return kept[1]
        value = build()
        with self._lock:
            self._kept[key] = (mark, value)
        return value

    def latest(self, store: Store, view: str, study: str, build: Callable[[Store], Any],
               builder: Executor, builder_store: Store) -> tuple[Any, bool]:
        """(the last value built, whether it is current). When it is not, a build starts on `builder`
        (with `builder_store`, the store of that thread), unless one is under way."""
        key, mark = (view, study), fingerprint(store, study)
        with self._lock:
            kept = self._kept.get(key)
            if kept is not None and kept[0] == mark:
                return kept[1], True
            start = key not in self._building
            self._building.add(key)
        if start:
            builder.submit(self._build, key, mark, build, builder_store)
        return (kept[1] if kept is not None else None), False

    def _build(self, key: tuple[str, str], mark: tuple[Any, ...], build: Callable[[Store], Any],
               store: Store) -> None:
        try:
            value = build(store)
        except Exception as error:  # noqa: BLE001 - kept as the view's one line (reported by the page)
            value = Failed(f"{type(error).__name__}: {error}".splitlines()[0])
        with self._lock:
            self._kept[key] = (mark, value)
            self._building.discard(key)


class Failed(str):
    """A slow view whose build raised: the page shows this line."""


def _with_study(store: Store, study: str, build: Callable[[StudyData], Any], *,
                in_progress: bool = False) -> Any:
    data = open_study(study, store=store, in_progress=in_progress)
    try:
        return build(data)
    finally:
        data.close()


def table_grids(store: Store, study: str) -> list[tuple[str, Grid | str]]:
    """(name, grid or the reason it does not apply) of each paper table that applies to the study."""
    def build(data: StudyData) -> list[tuple[str, Grid | str]]:
        try:
            names = paper_tables(data)
        except (Unsupported, AnalysisError) as error:
            return [("tables", str(error))]
        return [(name, _grid_or_reason(name, data)) for name in names]
    return _with_study(store, study, build)


def outliers(store: Store, study: str) -> Grid | str:
    return _with_study(store, study, lambda data: _grid_or_reason("outliers", data))


def table_text(store: Store, study: str, table: str, fmt: str) -> str:
    """One table as `varstudy report --study S --table T --format F` prints it."""
    return _with_study(store, study, lambda data: render(registry.grid(table, data, DEFAULTS), fmt))


def _grid_or_reason(name: str, data: StudyData) -> Grid | str:
    try:
        return registry.grid(name, data, DEFAULTS)
    except (Unsupported, AnalysisError) as error:
        return str(error)


def curves(store: Store, study: str) -> dict[str, Any]:
    """Per task, per method: mean, bootstrap band and each run's line (JSON for the page's plots)."""
    def build(data: StudyData) -> dict[str, Any]:
        frame = data.train_curves()
        if frame.empty:
            return {"tasks": []}
        tasks: dict[str, list[dict[str, Any]]] = {}
        for curve in curve_bands(data.labelled(frame)):
            runs = curve.runs[:SEED_LINES_MAX]
            tasks.setdefault(curve.task, []).append({
                "method": curve.method,
                "frames": curve.frames.tolist(),
                "mean": _rounded(curve.mean), "low": _rounded(curve.low), "high": _rounded(curve.high),
                "runs": len(curve.runs),
                # each run's returns at `frames` (null where it has none): the page draws them as one
                # trace, a line per run, so a method is one legend entry however many seeds it has
                "seeds": [seed for _, seed, _, _ in runs],
                "seed_returns": [_aligned(curve.frames, frames, values) for _, _, frames, values in runs],
            })
        return {"tasks": [{"task": task, "methods": methods} for task, methods in sorted(tasks.items())]}
    return _with_study(store, study, build, in_progress=True)


def _aligned(at: Any, frames: Any, values: Any) -> list[float | None]:
    """A run's values at the curve's frames `at` (None where the run has no evaluation there)."""
    by_frame = dict(zip(frames.tolist(), _rounded(values), strict=True))
    return [by_frame.get(frame) for frame in at.tolist()]


def _rounded(values: Any) -> list[float | None]:
    return [None if not (v == v) or v in (float("inf"), float("-inf")) else round(float(v), 2)
            for v in values]
