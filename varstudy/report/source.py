"""The report's reads of one study: each table and figure asks for its own rows, each selection is read once.

`StoreSource` wraps an open `Store` and a study name. Its methods are the four selections the
report makes (each run's last evaluation, per-evaluation means of some runs, training episodes of
some runs, some trace metrics of some runs); every result is kept, and a later request that a kept
one covers (its runs and metrics among those kept, its frames within the kept ones) is cut from it
in pandas instead of read again, so the HTML page, which builds everything, reads each row at most
about once. `loads` lists what was read (kind, rows, seconds): the benchmark's report requests.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np
import pandas as pd

from varstudy.columns import EVAL_COLUMNS, STEP_COLUMNS, TRACE_COLUMNS, TRACE_METRICS
from varstudy.store import Store


@dataclass(frozen=True)
class Load:
    """One read through the store: what (`kind` and its selection), how many rows, how long."""

    kind: str
    rows: int
    seconds: float


@dataclass(frozen=True)
class _Kept:
    run_ids: frozenset[str] | None  # None: every run of the study
    metrics: frozenset[str] | None
    up_to_frame: int | None
    frame: pd.DataFrame

    def covers(
        self, run_ids: frozenset[str] | None, metrics: frozenset[str] | None, up_to_frame: int | None
    ) -> bool:
        return (
            (self.run_ids is None or (run_ids is not None and run_ids <= self.run_ids))
            and (self.metrics is None or (metrics is not None and metrics <= self.metrics))
            and (self.up_to_frame is None or (up_to_frame is not None and up_to_frame <= self.up_to_frame))
        )


def means_as_evals(means: pd.DataFrame) -> pd.DataFrame:
    """A load_eval_means frame in the load_evals layout, one 'episode' holding each evaluation's mean
    (as imported curves are): every curve the analysis draws from it is the episodes' curve."""
    frame = means.rename(columns={"mean_return": "episode_return"}).assign(episode=0)
    return frame.reindex(columns=list(EVAL_COLUMNS))


class StoreSource:
    """Lazy, memoised reads of one study through an open store (closed by `close`)."""

    def __init__(self, store: Store, study: str, *, owns_store: bool = True,
                 in_progress: bool = False) -> None:
        self.store, self.study, self.owns_store = store, study, owns_store
        self.in_progress = in_progress  # evaluations of unfinished runs too (store.load_evals)
        self.loads: list[Load] = []
        self._kept: dict[str, list[_Kept]] = {}
        self._single: dict[object, object] = {}

    @classmethod
    def open(cls, study: str, url: str | None = None, *, in_progress: bool = False) -> StoreSource:
        """Read-only: a report never creates a database or writes to one (a missing one is NoDatabase)."""
        return cls(Store.open(url, read_only=True), study, in_progress=in_progress)

    def close(self) -> None:
        if self.owns_store:
            self.store.close()

    def _timed(self, kind: str, read: Callable[[], object]) -> object:
        start = time.perf_counter()
        result = read()
        self.loads.append(Load(kind, len(result), time.perf_counter() - start))  # type: ignore[arg-type]
        return result

    def _once(self, key: object, kind: str, read: Callable[[], object]) -> object:
        if key not in self._single:
            self._single[key] = self._timed(kind, read)
        return self._single[key]

    def runs(self) -> pd.DataFrame:
        return self._once("runs", "runs", lambda: self.store.load_runs(self.study))  # type: ignore[return-value]

    def final_evals(self, frame: int | None) -> pd.DataFrame:
        """The episodes of each run's last evaluation at or before `frame` (the tables' rows)."""
        return self._once(("final", frame), f"last evaluations (frame {frame})",  # type: ignore[return-value]
                          lambda: self.store.load_evals(self.study, last_only=True, up_to_frame=frame,
                                                        in_progress=self.in_progress))

    def traced_runs(self) -> list[str]:
        return self._once("traced", "runs with traces",  # type: ignore[return-value]
                          lambda: self.store.runs_with_records(self.study, "traces"))

    def curves(self, run_ids: Iterable[str] | None = None) -> pd.DataFrame:
        """Every evaluation of the runs (None: all) in the load_evals layout, one row per evaluation read
        from the `evaluations` summary. A run with an evaluation whose stored mean is NaN (an episode was
        NaN) gets its episodes instead, so its curve is the pandas mean over the finite ones, as before."""
        def read(ids: list[str] | None) -> pd.DataFrame:
            means = self.store.load_eval_means(self.study, run_ids=ids, in_progress=self.in_progress)
            odd = sorted(set(means.loc[means["mean_return"].isna(), "run_id"]))
            frame = means_as_evals(means)
            if not odd:
                return frame
            episodes = self.store.load_evals(self.study, run_ids=odd, in_progress=self.in_progress)
            frame = pd.concat([frame[~frame["run_id"].isin(odd)], episodes], ignore_index=True)
            return frame.sort_values(["run_id", "frame", "episode"], kind="stable", ignore_index=True)
        return self._select("curves", run_ids, None, None, read, "eval means")

    def episodes(self, run_ids: Iterable[str] | None = None) -> pd.DataFrame:
        return self._select("episodes", run_ids, None, None,
                            lambda ids: self.store.load_episodes(self.study, run_ids=ids), "episodes")

    def traces(self, run_ids: Iterable[str] | None = None, metrics: Iterable[str] | None = None,
               up_to_frame: int | None = None) -> pd.DataFrame:
        chosen = None if metrics is None else frozenset(metrics)
        def read(ids: list[str] | None) -> pd.DataFrame:
            order = None if chosen is None else [m for m in TRACE_METRICS if m in chosen]
            return self.store.load_traces(
                self.study, order, run_ids=ids, up_to_frame=up_to_frame, steps=False
            )

        frame = self._select("traces", run_ids, chosen, up_to_frame, read, "traces")
        columns = [c for c in TRACE_COLUMNS if (c not in TRACE_METRICS or chosen is None or c in chosen)
                   and c not in STEP_COLUMNS]  # the report draws against frames
        return frame if list(frame.columns) == columns else frame[columns]

    def _select(
        self,
        kind: str,
        run_ids: Iterable[str] | None,
        metrics: frozenset[str] | None,
        up_to_frame: int | None,
        read: Callable[[list[str] | None], pd.DataFrame],
        label: str,
    ) -> pd.DataFrame:
        ids = None if run_ids is None else frozenset(run_ids)
        for kept in self._kept.get(kind, []):
            if kept.covers(ids, metrics, up_to_frame):
                return _cut(kept.frame, ids, up_to_frame if kept.up_to_frame != up_to_frame else None)
        what = f"{label} ({'all runs' if ids is None else f'{len(ids)} runs'}"
        what += (f", {len(metrics)} metrics" if metrics is not None else "") + (
            f", frames <= {up_to_frame}" if up_to_frame is not None else "") + ")"
        frame: pd.DataFrame = self._timed(what, lambda: read(None if ids is None else sorted(ids)))  # type: ignore[assignment]
        self._kept.setdefault(kind, []).append(_Kept(ids, metrics, up_to_frame, frame))
        return frame


def _cut(frame: pd.DataFrame, run_ids: frozenset[str] | None, up_to_frame: int | None) -> pd.DataFrame:
    """The rows of a kept frame that a narrower request asks for (order kept, index renumbered)."""
    mask = np.ones(len(frame), dtype=bool)
    if run_ids is not None:
        mask &= frame["run_id"].isin(run_ids).to_numpy()
    if up_to_frame is not None:
        mask &= frame["frame"].to_numpy() <= up_to_frame
    return frame if mask.all() else frame[mask].reset_index(drop=True)
