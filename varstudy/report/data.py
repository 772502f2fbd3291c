"""One study's rows as the report reads them, and the options every report takes.

`StudyData` gives a builder the rows it asks for: each run's final evaluation (`final_evals`),
whole curves (`curves`: one row per evaluation), training episodes and trace metrics of chosen runs
(`episode_rows`, `trace_rows`). Built by hand (tests) it holds the four loader frames and answers
from them; opened on a database (`open_study`) it holds a `StoreSource` that reads each selection
once through the store's loaders, so a figure of four runs reads four runs' rows. A builder
(table_builders, figure_builders) raises `Unsupported` with the reason when the study's runs cannot
give what it makes (no traces, no pairs, ...), so the CLI can say why and a page can list what was
left out.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import pandas as pd

from varstudy.report.notes import nothing_finished

if TYPE_CHECKING:
    from varstudy.report.source import StoreSource
    from varstudy.store import Store

class Unsupported(Exception):
    """This study's runs cannot give the requested table or figure; the message says why."""


@dataclass(frozen=True)
class StudyData:
    """One study's rows (see varstudy/columns.py for their columns): the loader frames given by
    hand, or a `source` that reads what is asked for (then the frames are None)."""

    name: str
    runs: pd.DataFrame | None
    evals: pd.DataFrame | None = None
    episodes: pd.DataFrame | None = None
    traces: pd.DataFrame | None = None
    source: StoreSource | None = field(default=None, repr=False, compare=False)
    labels: Mapping[str, str] = field(default_factory=dict)  # method -> its experiments.yaml `label:`
    in_progress: bool = False  # the source reads unfinished runs too (their latest attempts)

    def label(self, method: str) -> str:
        """How tables and figures show a method: its `label:` when the study's file gives one."""
        return self.labels.get(method, method)

    def labelled(self, frame: pd.DataFrame) -> pd.DataFrame:
        """`frame` with its method column shown by label (figures and non-paper tables)."""
        if not self.labels or "method" not in frame.columns:
            return frame
        return frame.assign(method=frame["method"].map(self.label))

    def final_evals(self, frame: int | None = None) -> pd.DataFrame:
        """Evaluations enough for each run's final return at or before `frame` (analysis.frames): from a
        source only each run's last one; by hand the whole evals frame."""
        if self.source is not None:
            return self.source.final_evals(frame)
        if self.evals is None:
            raise Unsupported(f"study {self.name!r} has no evaluations yet")
        return self.evals

    def train_evals(self, frame: int | None = None) -> pd.DataFrame:
        """`final_evals` of training runs (evaluate-kind runs hold the random-action study)."""
        return self._train(self.final_evals(frame))

    def curves(self, run_ids: Iterable[str] | None = None) -> pd.DataFrame:
        """Every evaluation of the runs (None: all), in the evals layout; from a source one row per
        evaluation holding its mean (what every curve and correlation over time draws)."""
        if self.source is not None:
            return self.source.curves(run_ids)
        return _rows(self.final_evals(), run_ids)

    def train_curves(self) -> pd.DataFrame:
        return self._train(self.curves())

    def traced_runs(self) -> list[str]:
        """Ids of the runs that have traces (from a source without reading them)."""
        if self.source is not None:
            return self.source.traced_runs()
        return [] if self.traces is None else sorted(self.traces["run_id"].unique())

    def trace_rows(self, run_ids: Iterable[str] | None = None, metrics: Iterable[str] | None = None,
                   up_to_frame: int | None = None) -> pd.DataFrame | None:
        """Trace rows of the runs (None: all), at least the `metrics` columns, frames <= `up_to_frame`."""
        if self.source is not None:
            return self.source.traces(run_ids, metrics, up_to_frame)
        if self.traces is None:
            return None
        rows = _rows(self.traces, run_ids)
        return rows if up_to_frame is None else rows[rows["frame"] <= up_to_frame]

    def episode_rows(self, run_ids: Iterable[str] | None = None) -> pd.DataFrame | None:
        if self.source is not None:
            return self.source.episodes(run_ids)
        return None if self.episodes is None else _rows(self.episodes, run_ids)

    def close(self) -> None:
        if self.source is not None:
            self.source.close()

    def _train(self, evals: pd.DataFrame) -> pd.DataFrame:
        evaluate = self._evaluate_runs
        return evals if not evaluate else evals[~evals["run_id"].isin(evaluate)]

    @property
    def _evaluate_runs(self) -> set[str]:
        if self.runs is None or "kind" not in self.runs.columns:
            return set()
        return set(self.runs.loc[self.runs["kind"].fillna("train") != "train", "run_id"])


def _rows(frame: pd.DataFrame, run_ids: Iterable[str] | None) -> pd.DataFrame:
    return frame if run_ids is None else frame[frame["run_id"].isin(set(run_ids))]


@dataclass(frozen=True)
class Options:
    """Report options shared by every builder (the CLI's flags)."""

    frame: int | None = None
    ddof: int = 0
    ci: bool = False
    seed: int = 0
    reps: int = 1000
    task: str | None = None  # the task of single-task figures (grid, qstab, qdiff): the first --task
    method: str | None = None
    tasks: tuple[str, ...] = ()  # every --task: the panels of learning-curves and random-action
    methods: tuple[str, ...] = ()  # every --method: the lines they draw
    rows: str | None = None  # grid figures: a GRID_ROW_SETS name or rows joined by commas
    extra_rows: bool = False  # eval-variance: alg_raw, gain, runs and episodes beside the paper's two


def implied_study(flag: str, request_name: str | None, names: list[str]) -> tuple[str, str]:
    """The study a report without --study reads, and why: of the database's studies `names`, the one
    named like the table or figure (`--table ideas` reads study `ideas`), else the only one; else
    Unsupported, naming them."""
    if request_name is not None and request_name in names:
        return request_name, f"the study named like {flag} {request_name}"
    if len(names) == 1:
        return names[0], "the database's only study"
    held = ", ".join(names) if names else "none"
    named = f"; none is named {request_name!r}" if request_name else ""
    raise Unsupported(
        f"which study? pass --study NAME (the database holds {len(names)} studies: {held}{named})"
    )


def open_store(url: str | None = None) -> Store:
    """The database, read-only (a report never creates or writes one); one store serves every study
    a report reads (its study, --against's, the lookup of an implied study)."""
    from varstudy.store import Store  # imported late: the analysis itself never needs the store

    return Store.open(url, read_only=True)


def open_study(study: str, url: str | None = None, store: Store | None = None, *,
               in_progress: bool = False) -> StudyData:
    """The study on its database, read lazily: each builder reads only the rows it shows (close it
    after). Through `store` when given (its opener closes it), else a store of its own on `url`.
    `in_progress`: evaluations of unfinished runs too, from their latest attempts (--against only)."""
    from varstudy.report.source import StoreSource

    if store is None:
        source = StoreSource.open(study, url, in_progress=in_progress)
    else:
        source = StoreSource(store, study, owns_store=False, in_progress=in_progress)
    try:
        runs = source.runs()
        if runs.empty:
            raise Unsupported(f"study {study!r} has no runs in {source.store.url}")
        labels = stored_labels(source.store, study)
    except BaseException:
        source.close()
        raise
    return StudyData(study, runs, source=source, labels=labels, in_progress=in_progress)


def stored_labels(store: Store, study: str) -> dict[str, str]:
    """{method: label} as the study's submit stored them; a study stored before migration 0010 has none,
    so its labels come from the experiments file text its row keeps, parsed now."""
    labels = store.study_labels(study)
    return method_labels(store.study_spec_text(study)) if labels is None else labels


def method_labels(spec_text: str | None) -> dict[str, str]:
    """{method: label} of the methods that set `label:` in an experiments file text (a study's kept
    text, for studies stored before labels were); {} for imported curves or a file that does not parse."""
    import yaml

    try:
        methods = (yaml.safe_load(spec_text or "") or {}).get("methods") or {}
    except (yaml.YAMLError, AttributeError):
        return {}
    if not isinstance(methods, dict):
        return {}
    return {name: str(body["label"]) for name, body in methods.items()
            if isinstance(body, dict) and body.get("label") not in (None, "")}


def load_study(study: str, url: str | None = None, *, episodes: bool = True, traces: bool = True,
               final_only: bool = False, frame: int | None = None) -> StudyData:
    """Read a study's whole frames through the store's loaders into a hand-style StudyData (scripts that
    want everything in pandas; the report itself reads through `open_study`).

    `final_only` reads only each run's last evaluation at or before `frame`, chosen in SQL.
    """
    from varstudy.store import Store  # imported late: the analysis itself never needs the store

    store = Store.open(url, read_only=True)
    try:
        runs = store.load_runs(study)
        if runs.empty:
            raise Unsupported(f"study {study!r} has no runs in {url or 'the default database'}")
        evals = store.load_evals(study, last_only=final_only, up_to_frame=frame if final_only else None)
        return StudyData(study, runs, evals,
                         store.load_episodes(study) if episodes else None,
                         store.load_traces(study) if traces else None,
                         labels=stored_labels(store, study))
    finally:
        store.close()


def need_evals(data: StudyData, frame: int | None) -> pd.DataFrame:
    """The training runs' evaluations enough for final returns at or before `frame` (tables, scores)."""
    return _nonempty(data.train_evals(frame), data)


def need_curves(data: StudyData) -> pd.DataFrame:
    """The training runs' every evaluation (curves, correlation over time)."""
    return _nonempty(data.train_curves(), data)


def _nonempty(evals: pd.DataFrame, data: StudyData) -> pd.DataFrame:
    if evals.empty:
        raise Unsupported(nothing_finished(data.name, data.runs))
    return evals
