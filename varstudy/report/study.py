"""One study's frames, and which of the paper's tables and figures they support.

`StudyData` gives a builder the rows it asks for: each run's final evaluation (`final_evals`),
whole curves (`curves`: one row per evaluation), training episodes and trace metrics of chosen runs
(`episode_rows`, `trace_rows`). Built by hand (tests) it holds the four loader frames and answers
from them; opened on a database (`open_study`) it holds a `StoreSource` that reads each selection
once through the store's loaders, so a figure of four runs reads four runs' rows. `TABLES` and
`FIGURES` map a name to a builder; a builder raises `Unsupported` with the reason when the study's
runs cannot give it (no traces, no pairs, ...), so the CLI can say why and the HTML page can list what
was left out.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from varstudy.analysis import correlation, frames, tables, variance
from varstudy.analysis.intervals import interval_estimates, performance_profiles
from varstudy.analysis.layouts import FIVE_TASKS, LAYOUTS, canonical, task_label
from varstudy.report import figures
from varstudy.report.notes import nothing_finished
from varstudy.report.tables import Grid, eval_variance_grid, mean_std_grid, rel_std_grid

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
        labels = method_labels(source.store.study_spec_text(study))
    except BaseException:
        source.close()
        raise
    return StudyData(study, runs, source=source, labels=labels, in_progress=in_progress)


def method_labels(spec_text: str | None) -> dict[str, str]:
    """{method: label} of the methods that set `label:` in the experiments file a study came from (the
    studies row keeps it); {} for imported curves or a file that does not parse."""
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
                         labels=method_labels(store.study_spec_text(study)))
    finally:
        store.close()


def _need_evals(data: StudyData, frame: int | None) -> pd.DataFrame:
    """The training runs' evaluations enough for final returns at or before `frame` (tables, scores)."""
    return _nonempty(data.train_evals(frame), data)


def _need_curves(data: StudyData) -> pd.DataFrame:
    """The training runs' every evaluation (curves, correlation over time)."""
    return _nonempty(data.train_curves(), data)


def _nonempty(evals: pd.DataFrame, data: StudyData) -> pd.DataFrame:
    if evals.empty:
        raise Unsupported(nothing_finished(data.name, data.runs))
    return evals


def best_layout(data: StudyData) -> str:
    """The paper table whose methods best match the study's (the study's own name when it is one)."""
    if data.name in LAYOUTS:
        return data.name
    present = {canonical(m) for m in data.final_evals()["method"].unique()}
    return max(LAYOUTS, key=lambda name: (len(present & set(LAYOUTS[name].methods)), name == "ideas"))


def mean_std(name: str) -> Callable[[StudyData, Options], Grid]:
    def build(data: StudyData, options: Options) -> Grid:
        table = tables.mean_std_table(_need_evals(data, options.frame), data.runs, name=name,
                                      frame=options.frame, ddof=options.ddof, labels=data.labels)
        intervals = (
            tables.table_intervals(table, seed=options.seed, reps=options.reps) if options.ci else None
        )
        return mean_std_grid(table, intervals)
    return build


def rel_std(data: StudyData, options: Options) -> Grid:
    return rel_std_grid(data.labelled(tables.rel_std_table(_need_evals(data, options.frame), data.runs,
                                                           frame=options.frame, ddof=options.ddof)))


def eval_variance(data: StudyData, options: Options) -> Grid:
    try:
        table = variance.eval_variance_table(_need_evals(data, options.frame), data.runs, frame=options.frame)
    except frames.AnalysisError as error:
        raise Unsupported(str(error)) from error
    return eval_variance_grid(data.labelled(table), extra_rows=options.extra_rows)


TABLES: dict[str, Callable[[StudyData, Options], Grid]] = {
    **{name: mean_std(name) for name in LAYOUTS}, "eval-variance": eval_variance, "rel-std": rel_std}


def _traced(data: StudyData, what: str) -> set[str]:
    traced = set(data.traced_runs())
    if not traced:
        raise Unsupported(f"study {data.name!r} has no {what}")
    return traced


def _task_runs(data: StudyData, options: Options, limit: int | None) -> list[str]:
    """The runs a grid shows: one task and method (options or the first); `limit` spread by return.
    Chosen from the final evaluations and the list of traced runs: no trace is read to choose."""
    final = frames.final_returns(_need_evals(data, options.frame), options.frame)
    traced = _traced(data, "traces (the grid needs actor gradient norms and |a|)")
    final = final[final["run_id"].isin(traced)]
    if final.empty:
        raise Unsupported("no evaluated run has traces")
    task = options.task or sorted(final["task"].unique())[0]
    method = options.method or (
        "baseline" if "baseline" in set(final["method"]) else sorted(final["method"])[0]
    )
    cell = final[(final["task"] == task) & (final["method"] == method)].sort_values(
        "mean_return", ascending=False
    )
    if cell.empty:
        raise Unsupported(f"no traced runs of method {method!r} on task {task!r}")
    return _spread(list(cell["run_id"]), limit)


def grid_metrics(rows: dict[str, str]) -> list[str]:
    """The trace metrics a grid's rows draw ('reward' is the episodes frame's)."""
    names = [
        "actor_grad_norm" if name == "log_actor_grad_norm" else name for name in rows if name != "reward"
    ]
    return list(dict.fromkeys(names))


def grid_rows(spec: str | None, default: str) -> dict[str, str]:
    """The rows a grid figure draws: `spec` (a GRID_ROW_SETS name, or row names joined by commas), else
    the figure's own set; an unknown name is Unsupported, naming what is known."""
    spec = spec or default
    names = figures.GRID_ROW_SETS.get(spec) or tuple(n.strip() for n in spec.split(",") if n.strip())
    unknown = [n for n in names if n not in figures.ROW_LABELS]
    if unknown or not names:
        raise Unsupported(f"--rows {spec!r}: expected one of {', '.join(figures.GRID_ROW_SETS)} or rows of "
                          f"{', '.join(figures.ROW_LABELS)} joined by commas")
    return figures.row_labels(names)


def _grid(default_rows: str, limit: int | None, per_row: int | None = None
          ) -> Callable[[StudyData, Options], Figure]:
    def build(data: StudyData, options: Options) -> Figure:
        rows = grid_rows(options.rows, default_rows)
        ids = _task_runs(data, options, limit)
        traces = data.trace_rows(ids, grid_metrics(rows))
        episodes = data.episode_rows(ids) if "reward" in rows else None
        return figures.run_grid(traces, episodes, ids, rows, per_row)
    return build


def _chosen(frame: pd.DataFrame, options: Options, data: StudyData) -> pd.DataFrame:
    """The rows of the --task and --method given (all of them without); none left is Unsupported."""
    tasks, methods = options.tasks or ((options.task,) if options.task else ()), options.methods or (
        (options.method,) if options.method else ())
    for column, wanted in (("task", tasks), ("method", methods)):
        if wanted:
            missing = sorted(set(wanted) - set(frame[column]))
            if missing:
                held = ", ".join(sorted(set(frame[column])))
                raise Unsupported(f"--{column} {missing[0]!r}: study {data.name!r} has no evaluated runs of "
                                  f"it (it has: {held})")
            frame = frame[frame[column].isin(wanted)]
    return frame


def _learning_curves(data: StudyData, options: Options) -> Figure:
    """Figure 1 as printed: the --task panels in the order given (the paper's three), --method lines."""
    curves = _chosen(_need_curves(data), options, data)
    tasks = options.tasks or ((options.task,) if options.task else None)
    return figures.learning_curves(data.labelled(curves), tasks)


Q_METRICS = {"qstab": "mean_q", "qdiff": "q_change"}
GRID_RUNS, SPARSE_RUNS = 4, 10  # the runs figures grid and sparse-motivation draw (the paper's)
GRID_POPULATION_RUNS = None  # every run of the cell, as the paper's (all 40 seeds)
GRID_POPULATION_COLUMNS = 10  # runs per block of rows: 40 runs draw as 4 blocks of 10 columns
Q_RUNS_PER_METHOD = 10


def prefetch_figures(data: StudyData, options: Options) -> None:
    """Read at once the rows several figures share (the HTML page builds them all): the runs that
    grid, sparse-motivation and grid-population draw from their task x method cell, with every grid
    and sparse-motivation metric and their episodes, and the q figures' runs with both metrics."""
    if data.source is None:
        return
    try:
        ranked = _task_runs(data, options, None)
    except Unsupported:
        return
    ids = sorted(
        {run for limit in (GRID_RUNS, SPARSE_RUNS, GRID_POPULATION_RUNS) for run in _spread(ranked, limit)}
    )
    data.trace_rows(
        ids, list(dict.fromkeys(grid_metrics(figures.GRID_ROWS) + grid_metrics(figures.SPARSE_ROWS)))
    )
    data.episode_rows(ids)
    data.trace_rows(_q_runs(data, options)[1], list(Q_METRICS.values()))


def _reseed(data: StudyData, options: Options) -> Figure:
    summary = correlation.reseed_correlation(_need_curves(data))
    if summary.empty:
        raise Unsupported("no runs share init_seed and data_seed (the reseed study's pairs)")
    return figures.reseed_bars(summary)


def _corr_time(data: StudyData, options: Options) -> Figure:
    over_time = correlation.correlation_over_time(_need_curves(data)).dropna(subset=["r"])
    if over_time.empty:
        raise Unsupported("no runs share init_seed and data_seed (the reseed study's pairs)")
    return figures.correlation_over_time(over_time)


def _random_action(data: StudyData, options: Options) -> Figure:
    if data.runs is not None and "kind" in data.runs.columns:
        evals = data.curves(set(data.runs.loc[data.runs["kind"] == "evaluate", "run_id"]))
    else:
        evals = data.curves()
    if "random_action_prob" not in evals.columns or evals["random_action_prob"].fillna(0).nunique() < 2:
        raise Unsupported("no evaluations with random-action probability p > 0 (the random-action study)")
    return figures.random_action(_chosen(evals, options, data))  # Figure 2 right: --task walker_walk


def _trace_metric(metric: str) -> Callable[[StudyData, Options], Figure]:
    """qstab / qdiff: one task (--task or the first traced one), one metric, up to Q_RUNS_PER_METHOD
    runs of each method (the paper draws 10 seeds per agent)."""
    def build(data: StudyData, options: Options) -> Figure:
        task, ids = _q_runs(data, options)
        traces = data.trace_rows(ids, [metric], up_to_frame=options.frame)  # --frame F: training up to F
        assert traces is not None  # the study has traces
        return figures.trace_by_method(data.labelled(traces), metric, task)
    return build


def _spread(ids: list[str], limit: int | None) -> list[str]:
    """`limit` of `ids` (sorted best first): the best, the worst and evenly spaced ones between."""
    if limit is None or len(ids) <= limit:
        return ids
    return [ids[i] for i in np.unique(np.linspace(0, len(ids) - 1, limit).round().astype(int))]


def _q_runs(data: StudyData, options: Options) -> tuple[str, list[str]]:
    """The task and runs the q figures draw: per method, Q_RUNS_PER_METHOD traced runs spread by final
    return (all of them when there are fewer; by run id when none was evaluated yet)."""
    labels = _traced_labels(data, _traced(data, "traces"))
    task = options.task or sorted(labels["task"].unique())[0]
    cell = labels[labels["task"] == task]
    evals = data.train_evals(options.frame)
    score = (frames.final_returns(evals, options.frame).set_index("run_id")["mean_return"] if not evals.empty
             else pd.Series(dtype=float))
    ids: list[str] = []
    for _, runs in cell.groupby("method"):
        ranked = sorted(runs["run_id"], key=lambda run: (-score.get(run, -np.inf), run))
        ids += _spread(ranked, Q_RUNS_PER_METHOD)
    return task, ids


def _traced_labels(data: StudyData, traced: set[str]) -> pd.DataFrame:
    """run_id, method, task of the traced runs (from the runs frame when there is one)."""
    if data.runs is not None and data.source is not None:
        labels = data.runs
    else:
        labels = data.trace_rows()
        assert labels is not None
    return labels.loc[labels["run_id"].isin(traced), ["run_id", "method", "task"]].drop_duplicates("run_id")


def _many_tasks(data: StudyData, options: Options) -> Figure:
    table = tables.mean_std_table(_need_evals(data, options.frame), data.runs, name=best_layout(data),
                                  frame=options.frame, ddof=options.ddof, labels=data.labels)
    return figures.many_tasks(table.mean, table.std)


def _scores(data: StudyData, options: Options, tasks: Iterable[str] | None = None
            ) -> tuple[dict[str, np.ndarray], str]:
    """rliable's {method label: runs x tasks} over the largest set of tasks (among `tasks`, None: all) on
    which every method has the same number of runs on each task (rliable's layout), and a line saying
    which tasks that is."""
    final = _final_scores(data, options)
    if tasks is not None:
        final = final[final["task"].isin(set(tasks))]
    counts = final.groupby(["method", "task"]).size().unstack()
    complete = counts.loc[:, counts.notna().all()].astype(int)
    if complete.empty:
        raise Unsupported("no task has runs of every method")
    groups: dict[tuple[int, ...], list[str]] = {}
    for task in complete.columns:
        groups.setdefault(tuple(complete[task]), []).append(task)
    signature, tasks = max(groups.items(), key=lambda item: (len(item[1]), sum(item[0])))
    left_out = sorted(set(counts.columns) - set(tasks))
    runs = ", ".join(f"{m} {n}" for m, n in zip(complete.index, signature, strict=True))
    line = f"{len(tasks)} task(s), runs per task: {runs}" + (
        f"; left out: {', '.join(left_out)}" if left_out else ""
    )
    return frames.to_rliable(final, list(complete.index), tasks), line


def _final_scores(data: StudyData, options: Options) -> pd.DataFrame:
    """Final returns of the scored runs, methods by label."""
    final = frames.final_returns(_need_evals(data, options.frame), options.frame)
    usable = frames.usable_runs(data.runs)
    return data.labelled(final if usable is None else final[final["run_id"].isin(usable)])


def profile_task_sets(tasks: Iterable[str]) -> list[tuple[str, list[str]]]:
    """The paper's two panels: the five high-variance tasks present, then the others (its sixteen more)."""
    present = sorted(set(tasks))
    five = [t for t in present if t in FIVE_TASKS]
    more = [t for t in present if t not in FIVE_TASKS]
    sets = [(f"the {len(five)} high-variance task(s)", five), (f"{len(more)} more task(s)", more)]
    return [(title, chosen) for title, chosen in sets if chosen]


def _profiles(data: StudyData, options: Options) -> Figure:
    panels = []
    for title, tasks in profile_task_sets(_final_scores(data, options)["task"]):
        scores, line = _scores(data, options, tasks)
        top = max(float(np.max(s)) for s in scores.values())
        taus = np.linspace(0.0, max(top, 1.0), 41)
        profiles, cis = performance_profiles(scores, taus, seed=options.seed, reps=options.reps)
        panels.append(figures.ProfilePanel(f"{title}\n{line}", profiles, cis, taus))
    return figures.performance_profiles(panels)


def _intervals(data: StudyData, options: Options) -> Figure:
    scores, line = _scores(data, options)
    estimates = interval_estimates(scores, ("mean", "iqm", "std"), seed=options.seed, reps=options.reps,
                                   ddof=options.ddof)
    figure = figures.interval_estimates(estimates)
    figure.suptitle(line, fontsize="small")
    return figure


FIGURES: dict[str, Callable[[StudyData, Options], Figure]] = {
    "learning-curves": _learning_curves,
    "grid": _grid("paper-3", GRID_RUNS),
    "grid-population": _grid("population", GRID_POPULATION_RUNS, GRID_POPULATION_COLUMNS),
    "sparse-motivation": _grid("sparse", SPARSE_RUNS),
    "reseed": _reseed,
    "correlation-over-time": _corr_time,
    "random-action": _random_action,
    "qstab": _trace_metric(Q_METRICS["qstab"]),
    "qdiff": _trace_metric(Q_METRICS["qdiff"]),
    "many-tasks": _many_tasks,
    "perf-profiles": _profiles,
    "interval-estimates": _intervals,
}


def outliers_grid(data: StudyData, options: Options) -> Grid:
    """Outliers by final return (last evaluations); then curves and early traces (the two evidence
    metrics, frames <= EARLY_FRAMES) only of the runs that share a method and task with an outlier."""
    from varstudy.analysis.outliers import EARLY_FRAMES, EVIDENCE_METRICS, find_outliers, outlier_cells

    final = _need_evals(data, None)
    cells = outlier_cells(final, data.runs)
    traced = set(data.traced_runs())
    curves = data.curves(cells) if cells else None
    traces = (
        data.trace_rows(sorted(set(cells) & traced), EVIDENCE_METRICS, EARLY_FRAMES)
        if cells and traced
        else None
    )
    table = find_outliers(final, traces, data.runs, curves=curves)
    caption = (
        "outlier = final return < 0.5 x its task's median (per method); evidence from traces at frames "
        "<= 100000: saturated = median mean |a| >= 0.9, vanishing_grad = median actor grad norm < 0.1 x "
        "the other runs'; separated_at = first evaluation frame from which the run stays below every "
        "non-outlier run"
    )
    notes = () if traced else ("no traces: evidence columns empty",)
    return _frame(data.labelled(table), "outliers", caption, notes)


def seeds_grid(data: StudyData, options: Options, width: float = 50.0) -> Grid:
    from varstudy.analysis.seeds import seeds_needed_table

    table = seeds_needed_table(_need_evals(data, options.frame), data.runs, frame=options.frame, width=width,
                               seed=options.seed, reps=options.reps)
    caption = (f"std_low/std_high: 95% bootstrap interval of the across-run std (seed {options.seed}); "
               f"seeds_needed: runs for a 95% interval of the mean of total width {width:g} "
               "(cautious: with std_high)")
    return _frame(data.labelled(table), "seeds needed", caption)


def reliability_grid(data: StudyData, options: Options) -> Grid:
    from varstudy.analysis.reliability import reliability_table

    table = reliability_table(_need_evals(data, options.frame), data.runs, frame=options.frame,
                              curves=_need_curves(data))
    caption = ("Chan et al. 2020: dispersion_runs = IQR of final returns; risk_runs = CVaR(0.1) of final "
               "returns (mean of the worst 10%, at least one run); dispersion_time / risk_time = median over "
               "runs of the IQR / CVaR(0.1) of the successive differences of each run's evaluation curve")
    return _frame(data.labelled(table), "reliability", caption)


def compare_grid(data: StudyData, options: Options, a: str, b: str) -> Grid:
    from varstudy.analysis.compare import compare_methods

    result = compare_methods(
        _need_evals(data, options.frame),
        a,
        b,
        data.runs,
        frame=options.frame,
        seed=options.seed,
        reps=options.reps,
    )
    notes = list(result.notes)
    if result.improvement is not None:
        poi = result.improvement
        notes.insert(0, f"P({a} > {b}) over tasks = {poi.point:.3f} [{poi.low:.3f}, {poi.high:.3f}] "
                        f"(95% stratified bootstrap, rliable, seed {options.seed})")
    caption = ("per task: two-sided Mann-Whitney U, p_a_beats_b = U/(n_a n_b) (common-language effect size), "
               "rank_biserial = 2 p_a_beats_b - 1; adastop: sequential permutation test replayed over the "
               "runs in 2 interims (alpha 0.05)")
    return _frame(result.tasks, f"compare {a} vs {b}", caption, tuple(notes))


def _frame(table: pd.DataFrame, title: str, caption: str, notes: tuple[str, ...] = ()) -> Grid:
    from varstudy.report.tables import frame_grid

    if table.empty:
        notes = (*notes, "no rows")
    return frame_grid(table, title, caption, notes)


def against_result(data: StudyData, reference: StudyData, options: Options):
    """Our training runs' curves against the reference study's, at their common frames (analysis.against)."""
    from varstudy.analysis.against import compare_against

    tasks = list(options.tasks) or ([options.task] if options.task else None)
    try:
        return compare_against(
            _need_curves(data),
            _need_curves(reference),
            data.runs,
            reference.runs,
            tasks=tasks,
            ddof=options.ddof,
            names=(data.name, reference.name),
            in_progress=data.in_progress,
        )
    except frames.AnalysisError as error:  # the two studies do not overlap: nothing to compare
        raise Unsupported(str(error)) from error


def against_grid(data: StudyData, reference: StudyData, options: Options, compact: bool = False) -> Grid:
    """The --against table; `compact` (the terminal) labels tasks as the paper does, shows the reference
    columns once per task and frame, drops a method column that holds one name, and lets rich wrap the
    headers (spaces for underscores)."""
    result = against_result(data, reference, options)
    caption = (
        f"per task and evaluation frame that both {data.name!r} and {reference.name!r} have: the reference "
        f"runs' n, mean, std (ddof={options.ddof}), min and max of the return (mean over an evaluation's "
        "episodes), and each of our runs' return; ref_below = reference runs strictly below it; "
        "percentile = 100 (below + ties/2) / n; verdict: within, below min or above max of the reference"
    )
    rows = result.rows
    if compact:
        repeated = rows.duplicated(["task", "frame"]).to_numpy()
        rows = rows.assign(task=rows["task"].map(task_label)).astype(object)
        rows.loc[repeated, ["task", "frame", "ref_n", "ref_mean", "ref_std", "ref_min", "ref_max"]] = None
        rows = rows.drop(columns="method") if result.rows["method"].nunique() == 1 else rows
        rows = rows.rename(columns=lambda name: name.replace("_", " "))
    grid = _frame(rows, f"{data.name} against {reference.name}", caption, result.notes)
    return replace(grid, digits=1)


def against_figure(data: StudyData, reference: StudyData, options: Options) -> Figure:
    result = against_result(data, reference, options)
    return figures.against(result.ours, result.reference, (data.name, reference.name), options.ddof)
