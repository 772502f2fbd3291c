"""The report's figures, by name: each a function (StudyData, Options) -> matplotlib Figure.

They choose the runs a figure shows (the paper's number, spread by final return) and read only
those runs' rows and the metrics drawn; report.figures draws them.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from varstudy.analysis import correlation, frames, tables
from varstudy.analysis.intervals import interval_estimates, performance_profiles
from varstudy.analysis.layouts import FIVE_TASKS
from varstudy.report import figures
from varstudy.report.data import Options, StudyData, Unsupported, need_curves, need_evals
from varstudy.report.table_builders import against_result, best_layout


def _traced(data: StudyData, what: str) -> set[str]:
    traced = set(data.traced_runs())
    if not traced:
        raise Unsupported(f"study {data.name!r} has no {what}")
    return traced


def _task_runs(data: StudyData, options: Options, limit: int | None) -> list[str]:
    """The runs a grid shows: one task and method (options or the first); `limit` spread by return.
    Chosen from the final evaluations and the list of traced runs: no trace is read to choose."""
    final = frames.final_returns(need_evals(data, options.frame), options.frame)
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
    curves = _chosen(need_curves(data), options, data)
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
    summary = correlation.reseed_correlation(need_curves(data))
    if summary.empty:
        raise Unsupported("no runs share init_seed and data_seed (the reseed study's pairs)")
    return figures.reseed_bars(summary)


def _corr_time(data: StudyData, options: Options) -> Figure:
    over_time = correlation.correlation_over_time(need_curves(data)).dropna(subset=["r"])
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
    table = tables.mean_std_table(need_evals(data, options.frame), data.runs, name=best_layout(data),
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
    final = frames.final_returns(need_evals(data, options.frame), options.frame)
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



def against_figure(data: StudyData, reference: StudyData, options: Options) -> Figure:
    result = against_result(data, reference, options)
    return figures.against(result.ours, result.reference, (data.name, reference.name), options.ddof)
