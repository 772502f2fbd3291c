"""The dry-run summary of a plan: runs per method and task, new vs already stored, frames, compute.

Compute is an estimate, with its assumptions stated in the output:
- pixels (the paper's setup): GPU-hours at the paper's scale, PIXEL_GPU_HOURS_PER_MILLION_FRAMES per
  million training frames (DrQ-v2 on one V100-class GPU, evaluation included), and
  PIXEL_EVAL_GPU_SECONDS_PER_FRAME for the frames of evaluate-only runs;
- states: CPU-hours from a model of the update's cost with one torch thread (a fixed part and one
  proportional to batch x hidden^2, the STATES_* constants below), plus a per-frame acting cost.
Only new runs count: runs already in the database are not trained again.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from rich.console import Group
from rich.table import Table
from rich.text import Text

from agents.config import AgentConfig, ObsMode, RunConfig
from varstudy.runspec import RunSpec
from varstudy.spec.expansion import StudyPlan

EPISODE_FRAMES = 1000  # dm-control episodes: 1000 physics steps = 500 agent steps at action repeat 2
PIXEL_GPU_HOURS_PER_MILLION_FRAMES = 8.0
PIXEL_EVAL_GPU_SECONDS_PER_FRAME = 0.004
STATES_UPDATE_OVERHEAD_SECONDS = 0.023  # per update, whatever the size (measured, one thread, busy machine)
STATES_UPDATE_SECONDS_PER_UNIT = 2.6e-9  # per update and per batch x hidden^2
STATES_SECONDS_PER_FRAME = 0.0005  # physics + acting

ASSUMPTIONS = (
    f"pixels: {PIXEL_GPU_HOURS_PER_MILLION_FRAMES:g} GPU-hours per 1M training frames (DrQ-v2, one "
    f"V100-class GPU, evaluation included); evaluate runs {PIXEL_EVAL_GPU_SECONDS_PER_FRAME * 1000:g} "
    "GPU-ms per frame",
    f"states: {STATES_UPDATE_OVERHEAD_SECONDS * 1000:g} ms + {STATES_UPDATE_SECONDS_PER_UNIT * 1000:g} "
    f"ms x batch x hidden^2 per update, plus {STATES_SECONDS_PER_FRAME * 1000:g} ms per frame acting and "
    "physics, on one CPU core (measured on a busy 2-core machine)",
    f"an episode is {EPISODE_FRAMES} frames; only new runs are counted",
    "another agent's runs (agent: module:function) count their physics and evaluations only: its own "
    "updates have no model here",
)


@dataclass(frozen=True)
class PlanDescription:
    """Counts and estimates of one plan; renders with rich, converts to plain data for JSON."""

    study: str
    rows: tuple[dict[str, Any], ...]  # method, variant, task, kind, runs, new, existing, frames
    totals: dict[str, Any]
    settings: dict[str, Any]
    assumptions: tuple[str, ...] = field(default=ASSUMPTIONS)

    def to_dict(self) -> dict[str, Any]:
        return {"study": self.study, "rows": list(self.rows), "totals": self.totals,
                "settings": self.settings, "assumptions": list(self.assumptions)}

    def to_frame(self) -> Any:
        import pandas as pd

        return pd.DataFrame(list(self.rows))

    def __rich__(self) -> Group:
        table = Table(title=f"study {self.study}: {self.totals['runs']:,} runs "
                      f"({self.totals['new']:,} new, {self.totals['existing']:,} already in the database)")
        for name in ("method", "variant", "kind", "tasks", "runs", "new", "existing", "frames"):
            table.add_column(name, justify="left" if name in ("method", "variant", "kind") else "right")
        for (method, variant, kind), rows in _by_method(self.rows).items():
            total = {k: sum(r[k] for r in rows) for k in ("runs", "new", "existing", "frames")}
            table.add_row(method, variant, kind, str(len(rows)), *(f"{total[k]:,}" for k in
                                                                   ("runs", "new", "existing", "frames")))
        tasks = list(dict.fromkeys(r["task"] for r in self.rows))
        t = self.totals
        summary = Text(
            f"tasks ({len(tasks)}): {', '.join(tasks)}\n"
            f"total frames {t['frames']:,} (new: {t['new_frames']:,}); estimated compute for the new runs: "
            f"{_hours(t['gpu_hours'], 'GPU')} (pixels), {_hours(t['cpu_hours'], 'CPU')} (states)\n"
            f"worker: trace every {self.settings['trace_every_updates']} updates, checkpoints at frames "
            f"{list(self.settings['checkpoint_frames'])}, resumable every "
            f"{self.settings['resumable_every_frames']} frames")
        notes = Text("assumptions: " + "; ".join(self.assumptions), style="dim")
        return Group(table, summary, notes)


def _hours(hours: float, unit: str) -> str:
    if hours == 0 or hours >= 10:
        return f"{hours:,.0f} {unit}-hours"
    return f"{hours:.2f} {unit}-hours (~{hours * 60:.0f} min)" if hours < 1 else f"{hours:.1f} {unit}-hours"


def _by_method(rows: Iterable[dict[str, Any]]) -> dict[tuple[str, str, str], list[dict[str, Any]]]:
    grouped: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for row in rows:
        grouped.setdefault((row["method"], row["variant"], row["kind"]), []).append(row)
    return grouped


def describe_plan(plan: StudyPlan, existing: Iterable[str] = ()) -> PlanDescription:
    """Summarise `plan`; `existing` is the set of run ids the database already holds."""
    have = set(existing)
    groups: dict[tuple[str, str, str, str], Counter] = {}
    gpu = cpu = 0.0
    for run in plan.runs:
        key = (run.method, run.variant, run.task, run.config.kind)
        counts = groups.setdefault(key, Counter())
        old = run.run_id in have
        frames = run_frames(run.config)
        counts.update(runs=1, new=0 if old else 1, existing=1 if old else 0, frames=frames,
                      new_frames=0 if old else frames)
        if not old:
            hours = compute_hours(run)
            gpu, cpu = gpu + hours[0], cpu + hours[1]
    rows = tuple(
        {
            "method": k[0],
            "variant": k[1],
            "task": k[2],
            "kind": k[3],
            "runs": c["runs"],
            "new": c["new"],
            "existing": c["existing"],
            "frames": c["frames"],
        }
        for k, c in groups.items()
    )
    totals: dict[str, Any] = {name: sum(c[name] for c in groups.values())
                              for name in ("runs", "new", "existing", "frames", "new_frames")}
    totals.update(gpu_hours=round(gpu, 3), cpu_hours=round(cpu, 3))
    settings = {**plan.settings.to_dict(), "overrides": list(plan.overrides)}
    return PlanDescription(plan.study, rows, totals, settings)


def run_frames(config: RunConfig) -> int:
    """Environment frames a run steps: its training budget, or its evaluation episodes."""
    if config.kind == "evaluate":
        return config.budget.eval_episodes * EPISODE_FRAMES
    return config.budget.frames


def compute_hours(run: RunSpec) -> tuple[float, float]:
    """(GPU-hours, CPU-hours) estimated for one run, per the module's stated assumptions."""
    config = run.config
    if config.env.obs == ObsMode.pixels:
        if config.kind == "evaluate":
            return run_frames(config) * PIXEL_EVAL_GPU_SECONDS_PER_FRAME / 3600, 0.0
        return config.budget.frames / 1e6 * PIXEL_GPU_HOURS_PER_MILLION_FRAMES, 0.0
    agent, budget = config.agent, config.budget
    acting = run_frames(config) * STATES_SECONDS_PER_FRAME
    if config.kind == "evaluate":
        return 0.0, acting / 3600
    evals = (budget.frames // budget.eval_every_frames + 1) * budget.eval_episodes * EPISODE_FRAMES
    if not isinstance(agent, AgentConfig):  # not DrQ-v2: its update cost is unknown here (see ASSUMPTIONS)
        return 0.0, (acting + evals * STATES_SECONDS_PER_FRAME) / 3600
    frames_per_update = config.env.action_repeat * agent.update_every_steps
    updates = max(budget.frames - agent.num_seed_frames, 0) / frames_per_update
    per_update = (
        STATES_UPDATE_OVERHEAD_SECONDS
        + STATES_UPDATE_SECONDS_PER_UNIT * agent.batch_size * agent.hidden_dim**2
    )
    return 0.0, (updates * per_update + acting + evals * STATES_SECONDS_PER_FRAME) / 3600
