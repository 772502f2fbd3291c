"""One study's frames, and which of the paper's tables and figures they support.

`StudyData` bundles the four loader frames of a study (`load_study` reads them through the store;
tests build them by hand). `TABLES` and `FIGURES` map a name to a builder; a builder raises
`Unsupported` with the reason when the study's runs cannot give it (no traces, no pairs, ...), so the
CLI can say why and the HTML page can list what was left out.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from varstudy.analysis import correlation, frames, tables, variance
from varstudy.analysis.intervals import interval_estimates, performance_profiles
from varstudy.analysis.layouts import LAYOUTS, canonical
from varstudy.report import figures
from varstudy.report.tables import Grid, eval_variance_grid, mean_std_grid, rel_std_grid


class Unsupported(Exception):
    """This study's runs cannot give the requested table or figure; the message says why."""


@dataclass(frozen=True)
class StudyData:
    """The loader frames of one study (see varstudy.analysis.frames for their columns)."""

    name: str
    runs: pd.DataFrame | None
    evals: pd.DataFrame
    episodes: pd.DataFrame | None = None
    traces: pd.DataFrame | None = None

    def train_evals(self) -> pd.DataFrame:
        """Evaluations of training runs (evaluate-kind runs hold the random-action study)."""
        return self._train_evals

    @cached_property
    def _train_evals(self) -> pd.DataFrame:
        if self.runs is None or "kind" not in self.runs.columns:
            return self.evals
        evaluate = set(self.runs.loc[self.runs["kind"].fillna("train") != "train", "run_id"])
        if not evaluate:
            return self.evals
        return self.evals[~self.evals["run_id"].isin(evaluate)]


@dataclass(frozen=True)
class Options:
    """Report options shared by every builder (the CLI's flags)."""

    frame: int | None = None
    ddof: int = 0
    ci: bool = False
    seed: int = 0
    reps: int = 1000
    task: str | None = None
    method: str | None = None


NEEDS_TRACES = frozenset({"grid", "grid-population", "sparse-motivation", "qstab", "qdiff"})
NEEDS_EPISODES = frozenset({"grid", "grid-population", "sparse-motivation"})


def load_study(study: str, url: str | None = None, *, episodes: bool = True, traces: bool = True,
               final_only: bool = False, frame: int | None = None) -> StudyData:
    """Read a study's frames through the store's loaders (the only way the report touches the DB).

    Tables need only runs and evals: episodes and traces (millions of rows at full scale) are read
    only when asked for. `final_only` (the TABLES: they score each run by its last evaluation at or
    before `frame`, see analysis.frames) reads only those evaluations' episodes, chosen in SQL: 1% of
    a full-scale study's rows. Figures and analyses over whole curves keep the full load.
    """
    from varstudy.store import Store  # imported late: the analysis itself never needs the store

    store = Store.open(url)
    try:
        runs = store.load_runs(study)
        if runs.empty:
            raise Unsupported(f"study {study!r} has no runs in {url or 'the default database'}")
        evals = store.load_evals(study, last_only=final_only, up_to_frame=frame if final_only else None)
        return StudyData(study, runs, evals,
                         store.load_episodes(study) if episodes else None,
                         store.load_traces(study) if traces else None)
    finally:
        store.close()


def _need_evals(data: StudyData) -> pd.DataFrame:
    evals = data.train_evals()
    if evals.empty:
        raise Unsupported(f"study {data.name!r} has no evaluations yet")
    return evals


def best_layout(data: StudyData) -> str:
    """The paper table whose methods best match the study's (the study's own name when it is one)."""
    if data.name in LAYOUTS:
        return data.name
    present = {canonical(m) for m in data.evals["method"].unique()}
    return max(LAYOUTS, key=lambda name: (len(present & set(LAYOUTS[name].methods)), name == "ideas"))


def mean_std(name: str) -> Callable[[StudyData, Options], Grid]:
    def build(data: StudyData, options: Options) -> Grid:
        table = tables.mean_std_table(_need_evals(data), data.runs, name=name, frame=options.frame,
                                      ddof=options.ddof)
        intervals = tables.table_intervals(table, seed=options.seed, reps=options.reps) if options.ci else None
        return mean_std_grid(table, intervals)
    return build


def rel_std(data: StudyData, options: Options) -> Grid:
    return rel_std_grid(tables.rel_std_table(_need_evals(data), data.runs, frame=options.frame,
                                             ddof=options.ddof))


def eval_variance(data: StudyData, options: Options) -> Grid:
    try:
        table = variance.eval_variance_table(_need_evals(data), data.runs, frame=options.frame)
    except frames.AnalysisError as error:
        raise Unsupported(str(error)) from error
    return eval_variance_grid(table)


TABLES: dict[str, Callable[[StudyData, Options], Grid]] = {
    **{name: mean_std(name) for name in LAYOUTS}, "eval-variance": eval_variance, "rel-std": rel_std}


def _need(frame: pd.DataFrame | None, what: str, data: StudyData) -> pd.DataFrame:
    if frame is None or frame.empty:
        raise Unsupported(f"study {data.name!r} has no {what}")
    return frame


def _task_runs(data: StudyData, options: Options, limit: int | None) -> list[str]:
    """The runs a grid shows: one task and method (options or the first); `limit` spread by return."""
    final = frames.final_returns(_need_evals(data), options.frame)
    traced = set(_need(data.traces, "traces (the grid needs actor gradient norms and |a|)", data)["run_id"])
    final = final[final["run_id"].isin(traced)]
    if final.empty:
        raise Unsupported("no evaluated run has traces")
    task = options.task or sorted(final["task"].unique())[0]
    method = options.method or ("baseline" if "baseline" in set(final["method"]) else sorted(final["method"])[0])
    cell = final[(final["task"] == task) & (final["method"] == method)].sort_values("mean_return", ascending=False)
    if cell.empty:
        raise Unsupported(f"no traced runs of method {method!r} on task {task!r}")
    ids = list(cell["run_id"])
    if limit is not None and len(ids) > limit:  # best, worst and evenly spaced ones between
        ids = [ids[i] for i in np.unique(np.linspace(0, len(ids) - 1, limit).round().astype(int))]
    return ids


def _grid(rows: dict[str, str], limit: int | None) -> Callable[[StudyData, Options], Figure]:
    def build(data: StudyData, options: Options) -> Figure:
        return figures.run_grid(data.traces, data.episodes, _task_runs(data, options, limit), rows)
    return build


def _reseed(data: StudyData, options: Options) -> Figure:
    summary = correlation.reseed_correlation(_need_evals(data))
    if summary.empty:
        raise Unsupported("no runs share init_seed and data_seed (the reseed study's pairs)")
    return figures.reseed_bars(summary)


def _corr_time(data: StudyData, options: Options) -> Figure:
    over_time = correlation.correlation_over_time(_need_evals(data)).dropna(subset=["r"])
    if over_time.empty:
        raise Unsupported("no runs share init_seed and data_seed (the reseed study's pairs)")
    return figures.correlation_over_time(over_time)


def _random_action(data: StudyData, options: Options) -> Figure:
    evals = data.evals
    if data.runs is not None and "kind" in data.runs.columns:
        evaluate = set(data.runs.loc[data.runs["kind"] == "evaluate", "run_id"])
        evals = evals[evals["run_id"].isin(evaluate)]
    if "random_action_prob" not in evals.columns or evals["random_action_prob"].fillna(0).nunique() < 2:
        raise Unsupported("no evaluations with random-action probability p > 0 (the random-action study)")
    return figures.random_action(evals)


def _trace_metric(metric: str) -> Callable[[StudyData, Options], Figure]:
    def build(data: StudyData, options: Options) -> Figure:
        traces = _need(data.traces, "traces", data)
        task = options.task or sorted(traces["task"].unique())[0]
        return figures.trace_by_method(traces, metric, task)
    return build


def _many_tasks(data: StudyData, options: Options) -> Figure:
    table = tables.mean_std_table(_need_evals(data), data.runs, name=best_layout(data), frame=options.frame,
                                  ddof=options.ddof)
    return figures.many_tasks(table.mean, table.std)


def _scores(data: StudyData, options: Options) -> tuple[dict[str, np.ndarray], str]:
    """rliable's {method: runs x tasks} over the largest set of tasks on which every method has the same
    number of runs on each task (rliable's layout), and a line saying which tasks that is."""
    final = frames.final_returns(_need_evals(data), options.frame)
    usable = frames.usable_runs(data.runs)
    final = final if usable is None else final[final["run_id"].isin(usable)]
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
    line = f"{len(tasks)} task(s), runs per task: {runs}" + (f"; left out: {', '.join(left_out)}" if left_out else "")
    return frames.to_rliable(final, list(complete.index), tasks), line


def _profiles(data: StudyData, options: Options) -> Figure:
    scores, line = _scores(data, options)
    top = max(float(np.max(s)) for s in scores.values())
    taus = np.linspace(0.0, max(top, 1.0), 41)
    profiles, cis = performance_profiles(scores, taus, seed=options.seed, reps=options.reps)
    figure = figures.performance_profiles(profiles, cis, taus)
    figure.suptitle(line, fontsize="small")
    return figure


def _intervals(data: StudyData, options: Options) -> Figure:
    scores, line = _scores(data, options)
    estimates = interval_estimates(scores, ("mean", "iqm", "std"), seed=options.seed, reps=options.reps,
                                   ddof=options.ddof)
    figure = figures.interval_estimates(estimates)
    figure.suptitle(line, fontsize="small")
    return figure


FIGURES: dict[str, Callable[[StudyData, Options], Figure]] = {
    "learning-curves": lambda data, options: figures.learning_curves(_need_evals(data)),
    "grid": _grid(figures.GRID_ROWS, 4),
    "grid-population": _grid(figures.GRID_ROWS, None),
    "sparse-motivation": _grid(figures.SPARSE_ROWS, 10),
    "reseed": _reseed,
    "correlation-over-time": _corr_time,
    "random-action": _random_action,
    "qstab": _trace_metric("mean_q"),
    "qdiff": _trace_metric("q_change"),
    "many-tasks": _many_tasks,
    "perf-profiles": _profiles,
    "interval-estimates": _intervals,
}


def outliers_grid(data: StudyData, options: Options) -> Grid:
    from varstudy.analysis.outliers import find_outliers

    table = find_outliers(_need_evals(data), data.traces, data.runs)
    caption = ("outlier = final return < 0.5 x its task's median (per method); evidence from traces at frames "
               "<= 100000: saturated = median mean |a| >= 0.9, vanishing_grad = median actor grad norm < 0.1 x "
               "the other runs'; separated_at = first evaluation frame from which the run stays below every "
               "non-outlier run")
    notes = () if data.traces is not None and not data.traces.empty else ("no traces: evidence columns empty",)
    return _frame(table, "outliers", caption, notes)


def seeds_grid(data: StudyData, options: Options, width: float = 50.0) -> Grid:
    from varstudy.analysis.seeds import seeds_needed_table

    table = seeds_needed_table(_need_evals(data), data.runs, frame=options.frame, width=width,
                               seed=options.seed, reps=options.reps)
    caption = (f"std_low/std_high: 95% bootstrap interval of the across-run std (seed {options.seed}); "
               f"seeds_needed: runs for a 95% interval of the mean of total width {width:g} "
               "(cautious: with std_high)")
    return _frame(table, "seeds needed", caption)


def reliability_grid(data: StudyData, options: Options) -> Grid:
    from varstudy.analysis.reliability import reliability_table

    table = reliability_table(_need_evals(data), data.runs, frame=options.frame)
    caption = ("Chan et al. 2020: dispersion_runs = IQR of final returns; risk_runs = CVaR(0.1) of final "
               "returns (mean of the worst 10%, at least one run); dispersion_time / risk_time = median over "
               "runs of the IQR / CVaR(0.1) of the successive differences of each run's evaluation curve")
    return _frame(table, "reliability", caption)


def compare_grid(data: StudyData, options: Options, a: str, b: str) -> Grid:
    from varstudy.analysis.compare import compare_methods

    result = compare_methods(_need_evals(data), a, b, data.runs, frame=options.frame, seed=options.seed,
                             reps=options.reps)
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
