"""`varstudy report`: the paper's tables and figures, and the statistics beyond them, for one study.

Thin: parse, load the study's frames through the store, call one builder, format.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from varstudy.cli.errors import InputError
from varstudy.cli.options import DbOption

app = typer.Typer()

HELP = """Tables and figures of a study, from the database.

Examples:
  varstudy report --study ideas --table ideas --frame 1000000 --format md
  varstudy report --study drqv2 --table rel-std --frame 980000
  varstudy report --study ideas --figure learning-curves --out figs/
  varstudy report --study main --figure learning-curves --task walker_walk --task hopper_hop \
      --task finger_turn_hard --method baseline --out figs/   (Figure 1 as printed)
  varstudy report --study ideas --figure grid --method both_pnorm --rows abs-action --out figs/
  varstudy report --study main --compare combined baseline --seed 1
  varstudy report --study ideas --html site/
  varstudy report --study pixels-cpu --against drqv2 --task cartpole_balance
  varstudy report --study pixels-cpu --against drqv2 --figure against --out figs/
  varstudy report --study pixels-cpu --against drqv2 --in-progress   (before its runs finish)
"""


@app.command("report", help=HELP)
def report(
    study: Annotated[str | None, typer.Option(help="study name (as given to submit / import-curves)")] = None,
    table: Annotated[
        str | None,
        typer.Option(
            help="ideas, features, main, sparse, critic-ablation, lr, "
            "high-lr, tune-lambda, eval-variance, rel-std"
        ),
    ] = None,
    figure: Annotated[str | None, typer.Option(help="figure name (see --figure list)")] = None,
    out: Annotated[Path | None, typer.Option(help="directory for --figure (PNG and PDF)")] = None,
    frame: Annotated[
        int | None,
        typer.Option(
            help="score each run at its last evaluation <= FRAME; qstab and qdiff draw training up to FRAME"
        ),
    ] = None,
    format: Annotated[str, typer.Option("--format", "-f", help="table|md|markdown|latex|csv|json")] = "table",
    ddof: Annotated[int, typer.Option(help="0 = population std (the paper), 1 = sample std")] = 0,
    ci: Annotated[
        bool, typer.Option("--ci", help="stratified bootstrap CIs (mean, std, IQM) per cell")
    ] = False,
    seed: Annotated[int, typer.Option(help="seed of every bootstrap (same DB + seed = same intervals)")] = 0,
    reps: Annotated[int, typer.Option(help="bootstrap replications")] = 1000,
    task: Annotated[
        list[str] | None,
        typer.Option(help="task of the per-task figures (grid, qstab, ...); repeatable: the panels of "
                     "learning-curves and random-action, in the order given"),
    ] = None,
    method: Annotated[
        list[str] | None,
        typer.Option(help="method of the grid figures; repeatable: the lines of learning-curves and "
                     "random-action"),
    ] = None,
    rows: Annotated[
        str | None,
        typer.Option(help="rows of a grid figure: paper-3, paper-4, abs-action, population, sparse, rewards, "
                     "or rows joined by commas (reward,actor_grad_norm,mean_abs_action,...)"),
    ] = None,
    extra_rows: Annotated[
        bool, typer.Option("--extra-rows", help="eval-variance: alg_raw, gain, runs, episodes too")
    ] = False,
    outliers: Annotated[
        bool, typer.Option("--outliers", help="runs that failed to learn, with evidence")
    ] = False,
    seeds_needed: Annotated[bool, typer.Option("--seeds-needed", help="seeds for an interval width")] = False,
    width: Annotated[
        float, typer.Option(help="total width of the mean's 95% interval (--seeds-needed)")
    ] = 50.0,
    reliability: Annotated[bool, typer.Option("--reliability", help="Chan et al. 2020 metrics")] = False,
    compare: Annotated[tuple[str, str] | None, typer.Option(help="compare methods A B")] = None,
    html: Annotated[
        Path | None, typer.Option(help="write DIR/<study>.html with every supported item")
    ] = None,
    against: Annotated[
        str | None,
        typer.Option(
            help="another study (e.g. imported published curves): our runs "
            "in its distribution at the frames both evaluated; with "
            "--figure against, its curves and ours"
        ),
    ] = None,
    in_progress: Annotated[
        bool,
        typer.Option(
            "--in-progress",
            help="with --against: our unfinished runs too (running, queued, cancelled), each read "
            "through its latest attempt and named in a note",
        ),
    ] = False,
    db: DbOption = None,
) -> None:
    from varstudy.report.request import Request, flag_problem

    request = Request(study=study, table=table, figure=figure, out=out, fmt=format, outliers=outliers,
                      seeds_needed=seeds_needed, width=width, reliability=reliability, compare=compare,
                      html=html, db=db, against=against, in_progress=in_progress)
    problem = flag_problem(request, frame=frame, ddof=ddof, reps=reps, seed=seed)
    if problem:  # before the analysis is imported (seconds): a bad flag fails at once
        raise InputError(problem)
    from varstudy.report import run

    tasks, methods = tuple(task or ()), tuple(method or ())
    options = run.Options(frame=frame, ddof=ddof, ci=ci, seed=seed, reps=reps,
                          task=tasks[0] if tasks else None, method=methods[0] if methods else None,
                          tasks=tasks, methods=methods, rows=rows, extra_rows=extra_rows)
    raise typer.Exit(run.execute(request, options))
