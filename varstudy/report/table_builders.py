"""The report's tables and analyses, by name: each a function (StudyData, Options) -> Grid.

`TABLES` holds the paper's tables (report.registry lists them with the figures); the analyses
beyond the paper (outliers, seeds needed, reliability, compare, against) are functions here too.
They compute through varstudy.analysis and lay out through report.tables into varstudy.output's Grid.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import pandas as pd

from varstudy.analysis import frames, tables, variance
from varstudy.analysis.layouts import LAYOUTS, canonical, task_label
from varstudy.output import Grid
from varstudy.report.data import Options, StudyData, Unsupported, need_curves, need_evals
from varstudy.report.tables import eval_variance_grid, mean_std_grid, rel_std_grid


def best_layout(data: StudyData) -> str:
    """The paper table whose methods best match the study's (the study's own name when it is one)."""
    if data.name in LAYOUTS:
        return data.name
    present = {canonical(m) for m in data.final_evals()["method"].unique()}
    return max(LAYOUTS, key=lambda name: (len(present & set(LAYOUTS[name].methods)), name == "ideas"))


def mean_std(name: str) -> Callable[[StudyData, Options], Grid]:
    def build(data: StudyData, options: Options) -> Grid:
        table = tables.mean_std_table(need_evals(data, options.frame), data.runs, name=name,
                                      frame=options.frame, ddof=options.ddof, labels=data.labels)
        intervals = (
            tables.table_intervals(table, seed=options.seed, reps=options.reps) if options.ci else None
        )
        return mean_std_grid(table, intervals)
    return build


def rel_std(data: StudyData, options: Options) -> Grid:
    return rel_std_grid(data.labelled(tables.rel_std_table(need_evals(data, options.frame), data.runs,
                                                           frame=options.frame, ddof=options.ddof)))


def eval_variance(data: StudyData, options: Options) -> Grid:
    try:
        table = variance.eval_variance_table(need_evals(data, options.frame), data.runs, frame=options.frame)
    except frames.AnalysisError as error:
        raise Unsupported(str(error)) from error
    return eval_variance_grid(data.labelled(table), extra_rows=options.extra_rows)


TABLES: dict[str, Callable[[StudyData, Options], Grid]] = {
    **{name: mean_std(name) for name in LAYOUTS}, "eval-variance": eval_variance, "rel-std": rel_std}




def outliers_grid(data: StudyData, options: Options) -> Grid:
    """Outliers by final return (last evaluations); then curves and early traces (the two evidence
    metrics, frames <= EARLY_FRAMES) only of the runs that share a method and task with an outlier."""
    from varstudy.analysis.outliers import EARLY_FRAMES, EVIDENCE_METRICS, find_outliers, outlier_cells

    final = need_evals(data, None)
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

    table = seeds_needed_table(need_evals(data, options.frame), data.runs, frame=options.frame, width=width,
                               seed=options.seed, reps=options.reps)
    caption = (f"std_low/std_high: 95% bootstrap interval of the across-run std (seed {options.seed}); "
               f"seeds_needed: runs for a 95% interval of the mean of total width {width:g} "
               "(cautious: with std_high)")
    return _frame(data.labelled(table), "seeds needed", caption)


def reliability_grid(data: StudyData, options: Options) -> Grid:
    from varstudy.analysis.reliability import reliability_table

    table = reliability_table(need_evals(data, options.frame), data.runs, frame=options.frame,
                              curves=need_curves(data))
    caption = ("Chan et al. 2020: dispersion_runs = IQR of final returns; risk_runs = CVaR(0.1) of final "
               "returns (mean of the worst 10%, at least one run); dispersion_time / risk_time = median over "
               "runs of the IQR / CVaR(0.1) of the successive differences of each run's evaluation curve")
    return _frame(data.labelled(table), "reliability", caption)


def compare_grid(data: StudyData, options: Options, a: str, b: str) -> Grid:
    from varstudy.analysis.compare import compare_methods

    result = compare_methods(
        need_evals(data, options.frame),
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
            need_curves(data),
            need_curves(reference),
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
