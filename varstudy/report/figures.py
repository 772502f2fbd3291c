"""The paper's figures, each a function of tidy frames that returns a matplotlib Figure.

No pyplot state: figures are built with `matplotlib.figure.Figure` (Agg), and the caller decides
the format and path (`save`). Frames follow `varstudy.analysis.frames`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from varstudy.analysis.frames import by_variant, eval_curves  # noqa: E402
from varstudy.analysis.intervals import Interval  # noqa: E402
from varstudy.analysis.layouts import task_label  # noqa: E402

LOG_EPSILON = 1e-10  # added before the log of the gradient norm, as the paper's grid population


def _figure(rows: int, columns: int, width: float = 3.2, height: float = 2.4) -> tuple[Figure, np.ndarray]:
    # constrained layout costs seconds on a 5 x 40 grid: large grids get fixed margins instead
    layout: Literal["constrained"] | None = "constrained" if rows * columns <= 8 else None
    size = (max(4.0, width * columns), max(3.0, height * rows))
    figure = Figure(figsize=size, layout=layout)
    axes = np.asarray(figure.subplots(rows, columns, squeeze=False))
    if layout is None:  # margins in inches, so labels fit whatever the grid's size
        figure.subplots_adjust(left=0.9 / size[0], right=1 - 0.15 / size[0], bottom=0.45 / size[1],
                               top=1 - 0.35 / size[1], wspace=0.45, hspace=0.3)
    return figure, axes


def learning_curves(evals: pd.DataFrame, tasks: Sequence[str] | None = None) -> Figure:
    """Figure 1: top row mean return +- one std over runs (one line per method, and per sweep variant:
    'baseline lr=0.001'); bottom row each run."""
    curves = by_variant(eval_curves(evals))
    tasks = list(tasks) if tasks is not None else sorted(curves["task"].unique())
    figure, axes = _figure(2, len(tasks))
    for j, task in enumerate(tasks):
        cell = curves[curves["task"] == task]
        for method, group in cell.groupby("method"):
            stats = group.groupby("frame")["mean_return"].agg(["mean", "std"]).fillna(0.0)
            line, = axes[0, j].plot(stats.index, stats["mean"], label=method)
            axes[0, j].fill_between(stats.index, stats["mean"] - stats["std"], stats["mean"] + stats["std"],
                                    color=line.get_color(), alpha=0.2)
            for _, run in group.groupby("run_id"):
                axes[1, j].plot(run["frame"], run["mean_return"], color=line.get_color(), lw=0.8, alpha=0.7)
        axes[0, j].set_title(task_label(task))
        axes[1, j].set_xlabel("frame")
    axes[0, 0].set_ylabel("mean return (+- std)")
    axes[1, 0].set_ylabel("individual runs")
    axes[0, 0].legend(fontsize="small")
    return figure


GRID_ROWS = {
    "reward": "reward",
    "actor_grad_norm": "actor grad norm",
    "log_actor_grad_norm": "log10 grad norm",
    "mean_abs_action": "mean |a|",
    "actor_weight_norm": "actor weight norm",
}
SPARSE_ROWS = {"reward": "reward", "nonzero_q_target_frac": "fnz(Q target)",
               "nonzero_reward_frac": "fnz(reward)"}
ROW_LABELS = {**GRID_ROWS, **SPARSE_ROWS}  # every row a grid figure can draw
# the paper's grids, by name (`--rows NAME`, or the rows themselves: `--rows reward,mean_abs_action`)
GRID_ROW_SETS = {
    "paper-3": ("reward", "actor_grad_norm", "mean_abs_action"),  # Figure grid (the baseline)
    "paper-4": ("reward", "actor_grad_norm", "actor_weight_norm", "mean_abs_action"),  # the combined agent
    "abs-action": ("mean_abs_action",),  # both pnorm and penalty, all seeds: |a| does not saturate
    "population": ("reward", "mean_abs_action", "actor_weight_norm", "actor_grad_norm",
                   "log_actor_grad_norm"),  # grid population: the five quantities, all 40 seeds
    "sparse": tuple(SPARSE_ROWS),  # sparse motivation
    "rewards": ("reward",),  # the rewards of Figure grid's runs
}


def row_labels(names: Sequence[str]) -> dict[str, str]:
    """{row: label} of the named rows, in their order (names from ROW_LABELS)."""
    return {name: ROW_LABELS[name] for name in names}


def run_grid(traces: pd.DataFrame, episodes: pd.DataFrame | None, run_ids: Sequence[str],
             rows: Mapping[str, str] = GRID_ROWS, per_row: int | None = None) -> Figure:
    """Figures grid / grid population / sparse motivation: a row per quantity, a column per run.

    'reward' is the training-episode return (episodes frame); 'log_actor_grad_norm' is
    log10(actor grad norm + 1e-10); the rest are trace columns against frame. With `per_row`, runs
    wrap after that many columns into a further block of rows (40 runs: 4 blocks of 10 columns), so
    a population stays legible; the last block's unused axes are removed.
    """
    columns = min(len(run_ids), per_row or len(run_ids))
    blocks = -(-len(run_ids) // columns)
    figure, axes = _figure(len(rows) * blocks, columns, width=2.4, height=1.8)
    for k, run_id in enumerate(run_ids):
        block, j = divmod(k, columns)
        trace = traces[traces["run_id"] == run_id].sort_values("frame")
        for i, (name, label) in enumerate(rows.items()):
            ax = axes[block * len(rows) + i, j]
            if name == "reward":
                run = episodes[episodes["run_id"] == run_id] if episodes is not None else trace.iloc[0:0]
                ax.plot(run["frame"], run["reward"], lw=0.8)
            elif name == "log_actor_grad_norm":
                ax.plot(trace["frame"], np.log10(trace["actor_grad_norm"] + LOG_EPSILON), lw=0.8)
            else:
                ax.plot(trace["frame"], trace[name], lw=0.8)
            _sparse_ticks(ax, bottom=i == len(rows) - 1)
            if j == 0:
                ax.set_ylabel(label, fontsize="small")
        axes[block * len(rows), j].set_title(_run_title(trace, k), fontsize="small")
    for k in range(len(run_ids), blocks * columns):  # the last block's empty columns
        for i in range(len(rows)):
            figure.delaxes(axes[(blocks - 1) * len(rows) + i, k % columns])
    return figure


def _run_title(trace: pd.DataFrame, j: int) -> str:
    """'seed 3, lr=0.001' (the run's seed and variant), or 'run j' when the rows do not say."""
    if trace.empty or "seed" not in trace.columns:
        return f"run {j + 1}"
    first = trace.iloc[0]
    variant = first.get("variant")
    return f"seed {first['seed']}" + (f", {variant}" if isinstance(variant, str) and variant else "")


def _sparse_ticks(ax, bottom: bool) -> None:
    """Few, small tick labels (text is most of a big grid's drawing time); x labels on the last row."""
    ax.locator_params(nbins=3)
    ax.tick_params(labelsize=6, labelbottom=bottom)


def reseed_bars(reseed: pd.DataFrame) -> Figure:
    """Figure reseed: per task, Pearson r between paired runs averaged over time (+- its std)."""
    figure, axes = _figure(1, 1, width=max(4.0, 0.8 * len(reseed)))
    ax = axes[0, 0]
    labels = [task_label(t) for t in reseed["task"]]
    ax.bar(labels, reseed["mean_r"], yerr=reseed["std_r"].fillna(0.0), capsize=3)
    ax.axhline(0.0, color="black", lw=0.8)
    ax.set_ylabel("correlation (paired runs)")
    ax.tick_params(axis="x", labelrotation=30)
    return figure


def correlation_over_time(over_time: pd.DataFrame) -> Figure:
    """Figure correlation over time: r across pairs at each evaluation, a line per task."""
    figure, axes = _figure(1, 1, width=6)
    ax = axes[0, 0]
    for task, group in over_time.groupby("task"):
        ax.plot(group["frame"], group["r"], label=task_label(task))
    ax.axhline(0.0, color="black", lw=0.8)
    ax.set_xlabel("frame")
    ax.set_ylabel("correlation")
    ax.legend(fontsize="small")
    return figure


def random_action(evals: pd.DataFrame) -> Figure:
    """Figure random action: mean return (+- std over policies) against the random-action probability p."""
    curves = eval_curves(evals, random_action_prob=None)
    if "random_action_prob" not in evals.columns:
        raise ValueError("the evals frame has no random_action_prob column")
    probs = evals.groupby("run_id")["random_action_prob"].first()
    curves = curves.assign(p=curves["run_id"].map(probs))
    tasks = sorted(curves["task"].unique())
    figure, axes = _figure(1, len(tasks))
    for j, task in enumerate(tasks):
        stats = curves[curves["task"] == task].groupby("p")["mean_return"].agg(["mean", "std"]).fillna(0.0)
        axes[0, j].errorbar(stats.index, stats["mean"], yerr=stats["std"], marker="o", capsize=3)
        axes[0, j].set_title(task_label(task))
        axes[0, j].set_xlabel("random action probability p")
    axes[0, 0].set_ylabel("return")
    return figure


def trace_by_method(traces: pd.DataFrame, metric: str, task: str, window: int = 10) -> Figure:
    """Figures qstab (metric mean_q) and qdiff (q_change): a panel per method, a line per run,
    smoothed by a moving average of `window` traces (the paper uses ten)."""
    cell = traces[traces["task"] == task]
    methods = sorted(cell["method"].unique())
    figure, axes = _figure(1, max(1, len(methods)))
    for j, method in enumerate(methods):
        for _, run in cell[cell["method"] == method].groupby("run_id"):
            run = run.sort_values("frame")
            axes[0, j].plot(run["frame"], run[metric].rolling(window, min_periods=1).mean(), lw=0.8)
        axes[0, j].set_title(f"{method}: {task_label(task)}")
        axes[0, j].set_xlabel("frame")
    axes[0, 0].set_ylabel({"mean_q": "average Q", "q_change": "|dQ| across an update"}.get(metric, metric))
    return figure


def many_tasks(mean: pd.DataFrame, std: pd.DataFrame) -> Figure:
    """Figure many tasks: grouped bars of the per-task mean (top) and std (bottom), a bar per method."""
    tasks = [c for c in mean.columns if c != "avg"]
    figure, axes = _figure(2, 1, width=max(6.0, 0.6 * len(tasks)), height=3.0)
    width = 0.8 / max(1, len(mean.index))
    positions = np.arange(len(tasks))
    for k, method in enumerate(mean.index):
        axes[0, 0].bar(positions + k * width, mean.loc[method, tasks], width, label=method)
        axes[1, 0].bar(positions + k * width, std.loc[method, tasks], width, label=method)
    for ax, label in ((axes[0, 0], "mean return"), (axes[1, 0], "std of return")):
        ax.set_xticks(positions + width * (len(mean.index) - 1) / 2, [task_label(t) for t in tasks],
                      rotation=60, fontsize="small")
        ax.set_ylabel(label)
    axes[0, 0].legend(fontsize="small")
    return figure


@dataclass(frozen=True)
class ProfilePanel:
    """One panel of the performance-profiles figure: its title and rliable's profiles over `taus`."""

    title: str
    profiles: Mapping[str, np.ndarray]
    cis: Mapping[str, np.ndarray]
    taus: np.ndarray


def performance_profiles(panels: Sequence[ProfilePanel]) -> Figure:
    """Figure perf profiles: a panel per task set (the paper: the five high-variance tasks, the sixteen
    more), P(score > tau) per method with its bootstrap band (from `intervals`)."""
    figure, axes = _figure(1, len(panels), width=5)
    for j, panel in enumerate(panels):
        ax = axes[0, j]
        for method, profile in panel.profiles.items():
            line, = ax.plot(panel.taus, profile, label=method)
            ax.fill_between(
                panel.taus, panel.cis[method][0], panel.cis[method][1], color=line.get_color(), alpha=0.2
            )
        ax.set_title(panel.title, fontsize="small")
        ax.set_xlabel("return tau")
        ax.legend(fontsize="small")
    axes[0, 0].set_ylabel("fraction of runs with score > tau")
    return figure


def interval_estimates(estimates: Mapping[str, Mapping[str, Interval]]) -> Figure:
    """rliable-style interval estimates: a panel per statistic, a bar (point, CI) per method."""
    statistics = list(next(iter(estimates.values())).keys())
    methods = list(estimates)
    figure, axes = _figure(1, len(statistics), width=3.0, height=max(2.0, 0.5 * len(methods)))
    for j, name in enumerate(statistics):
        for i, method in enumerate(methods):
            ci = estimates[method][name]
            axes[0, j].barh(i, ci.high - ci.low, left=ci.low, height=0.6, alpha=0.6)
            axes[0, j].plot([ci.point], [i], "k|", markersize=14)
        axes[0, j].set_yticks(range(len(methods)), methods if j == 0 else [""] * len(methods))
        axes[0, j].set_title(name.upper() if name == "iqm" else name)
    return figure


def save(figure: Figure, directory: Path, name: str, formats: Sequence[str] = ("png", "pdf")) -> list[Path]:
    """Write the figure as DIR/NAME.png and DIR/NAME.pdf; return the paths."""
    directory.mkdir(parents=True, exist_ok=True)
    paths = [directory / f"{name}.{fmt}" for fmt in formats]
    for path in paths:
        figure.savefig(path, dpi=110)
    return paths


def against(ours: pd.DataFrame, reference: pd.DataFrame, names: tuple[str, str], ddof: int = 0) -> Figure:
    """Figure against: a panel per task; the reference study's runs (thin grey), its mean +- std (band),
    and each of our runs on top (a colour per method), over the frames our runs cover."""
    tasks = sorted(ours["task"].unique())
    figure, axes = _figure(1, len(tasks), width=4.0, height=3.0)
    for j, task in enumerate(tasks):
        ax, mine, theirs = axes[0, j], ours[ours["task"] == task], reference[reference["task"] == task]
        last = int(mine["frame"].max())
        steps = np.diff(np.sort(theirs["frame"].unique()))
        shown = theirs[theirs["frame"] <= last + (int(steps.min()) if len(steps) else 0)]
        for _, run in shown.groupby("run_id"):
            ax.plot(run["frame"], run["mean_return"], color="0.6", lw=0.6, alpha=0.8)
        stats = shown.groupby("frame")["mean_return"].agg(["mean", lambda v: float(np.std(v, ddof=ddof))])
        stats.columns = ["mean", "std"]
        ax.plot(stats.index, stats["mean"], color="black", lw=1.6, label=f"{names[1]} mean")
        ax.fill_between(stats.index, stats["mean"] - stats["std"], stats["mean"] + stats["std"], color="0.3",
                        alpha=0.2, label=f"{names[1]} +- std")
        for k, (method, group) in enumerate(mine.groupby("method")):
            for i, (_, run) in enumerate(group.groupby("run_id")):
                ax.plot(run["frame"], run["mean_return"], color=f"C{k}", lw=1.2, marker="o", markersize=3,
                        label=f"{names[0]} {method}" if i == 0 else None)
        ax.set_xlim(0, last)
        ax.set_title(task_label(task))
        ax.set_xlabel("frame")
    axes[0, 0].set_ylabel("evaluation return")
    axes[0, 0].legend(fontsize="x-small")
    return figure
