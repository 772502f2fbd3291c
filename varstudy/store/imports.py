"""Import published learning curves (long format) as evaluation records, beside our own runs.

A file has columns task, seed, frame and a return (`return`, `episode_return` or `episode_reward`),
and optionally `method` and `episode`; several rows for one task, seed and frame are that
evaluation's episodes (numbered in file order unless an `episode` column says otherwise). Each
(method, task, seed) becomes one done run of variant "imported" in the study, with one attempt
that holds its evaluations. Imported run ids carry their own prefix ("i1-", a hash of the
resolved config and the method), so they never collide with a run varstudy trains, and importing
the same curves again changes nothing.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
from sqlalchemy import insert, update
from sqlalchemy.orm import Session

from agents.config import (
    FRAMES_MAX,
    SEED_MAX,
    AgentConfig,
    Budget,
    ConfigError,
    EnvConfig,
    RunConfig,
    SeedStreams,
)
from agents.digest import sha256_hex
from varstudy.runspec import RunSpec, canonical_json
from varstudy.store import queue
from varstudy.store.attempts import summarise_evaluations
from varstudy.store.clock import db_now
from varstudy.store.errors import BadInput
from varstudy.store.models import Attempt, EvalEpisode, Run, Study
from varstudy.store.records import value_to_stored
from varstudy.textfile import TextProblem, read_text

IMPORT_PREFIX = "i1-"
MAX_CSV_BYTES = 64 << 20  # the published curves are 0.1 MB a task
RETURN_COLUMNS = ("return", "episode_return", "episode_reward")


@dataclass(frozen=True, slots=True)
class ImportResult:
    runs_new: int
    runs_existing: int
    eval_rows: int  # evaluation episodes written (0 for runs that already existed)


def read_curves(path: Path, method: str | None) -> pd.DataFrame:
    """One tidy frame: method, task, seed, frame, episode, episode_return (+ hour if present).

    Every problem is a BadInput naming the file (and the line: the header is line 1), raised before
    anything is written."""
    if method is not None and not method.strip():
        raise BadInput("--method: expected a method name, found an empty string")
    frame = _parse_csv(path)
    returns = next((c for c in RETURN_COLUMNS if c in frame.columns), None)
    missing = [c for c in ("task", "seed", "frame") if c not in frame.columns] + (
        [] if returns else ["return"]
    )
    if missing:
        raise BadInput(f"{path}: missing column {missing[0]!r}; expected task, seed, frame and one of "
                       f"{', '.join(RETURN_COLUMNS)} (found {', '.join(map(str, frame.columns))})")
    assert returns is not None
    if frame.empty:
        raise BadInput(f"{path}: no rows after the header; expected one row per evaluation episode")
    if method is None and "method" not in frame.columns:
        raise BadInput(f"{path}: no method column; pass --method NAME")
    for column in ("seed", "frame", returns, *(["episode"] if "episode" in frame.columns else [])):
        _check_numeric(path, frame, column)
    _check_names(path, frame, "task", _task_problem)
    if method is None:
        _check_names(path, frame, "method", lambda name: None)
    tidy = pd.DataFrame(
        {
            "method": method if method is not None else frame["method"].astype(str).str.strip(),
            "task": frame["task"].astype(str).str.strip(),
            "seed": _numbers(frame["seed"]).astype(int),
            "frame": _numbers(frame["frame"]).astype(int),
            "episode_return": _numbers(frame[returns]).astype(float),
            "hour": pd.to_numeric(frame["hour"], errors="coerce") if "hour" in frame.columns else math.nan,
        }
    )
    keys = ["method", "task", "seed", "frame"]
    tidy["episode"] = (_numbers(frame["episode"]).astype(int) if "episode" in frame.columns
                       else tidy.groupby(keys).cumcount())
    repeated = tidy.duplicated([*keys, "episode"])
    if repeated.any():
        row = int(repeated.to_numpy().argmax())
        raise BadInput(
            f"{path}:{row + 2}: episode {tidy['episode'].iloc[row]} of task {tidy['task'].iloc[row]!r}, "
            f"seed {tidy['seed'].iloc[row]}, frame {tidy['frame'].iloc[row]} appears twice"
        )
    return tidy


def _numbers(column: pd.Series) -> pd.Series:
    return pd.to_numeric(column, errors="coerce")


def _parse_csv(path: Path) -> pd.DataFrame:
    try:
        text = read_text(path, MAX_CSV_BYTES, "a CSV of learning curves")
    except TextProblem as problem:
        where = f"{path}:{problem.line}:{problem.column}" if problem.line else str(path)
        raise BadInput(f"{where}: {problem}") from None
    if not text.strip():
        raise BadInput(f"{path}: the file is empty; expected a header (task, seed, frame, return) and rows")
    _check_widths(path, text)
    try:
        return pd.read_csv(io.StringIO(text), dtype=str, keep_default_na=False, na_values=[""])
    except (pd.errors.ParserError, pd.errors.EmptyDataError, ValueError) as error:
        raise BadInput(f"{path}: cannot read as CSV: {str(error).strip().splitlines()[0]}") from None


def _check_widths(path: Path, text: str) -> None:
    """Every row has the header's number of fields.

    Otherwise pandas would take a wider row's first field as an index.
    """
    try:
        rows = csv.reader(io.StringIO(text))
        header = next(rows)
        for row in rows:
            if row and len(row) != len(header):
                raise BadInput(
                    f"{path}:{rows.line_num}: {len(row)} fields where the header has {len(header)}"
                )
    except csv.Error as error:
        raise BadInput(f"{path}: cannot read as CSV: {error}") from None


def _check_numeric(path: Path, frame: pd.DataFrame, column: str) -> None:
    values = pd.to_numeric(frame[column], errors="coerce")
    integral = column in ("seed", "frame", "episode")
    high = SEED_MAX if column == "seed" else FRAMES_MAX
    if integral:
        bad = values.isna() | (values < 0) | (values % 1 != 0) | (values > high)
    else:  # a return: NaN is kept (a diverged run's evaluation), text or an empty cell is not
        bad = values.isna() & ~frame[column].fillna("").str.strip().str.lower().eq("nan")
    if bad.any():
        row = int(bad.to_numpy().argmax())
        expected = f"an integer in [0, {high:,}]" if integral else "a number"
        raise BadInput(f"{path}:{row + 2}: column {column!r}: expected {expected}, "
                       f"found {frame[column].iloc[row]!r}")


def _check_names(path: Path, frame: pd.DataFrame, column: str, problem_of) -> None:  # noqa: ANN001
    names = frame[column].fillna("").astype(str).str.strip()
    for name in names.unique():
        problem = "an empty name" if not name else problem_of(name)
        if problem:
            row = int((names == name).to_numpy().argmax())
            raise BadInput(f"{path}:{row + 2}: column {column!r}: {problem}")


def _task_problem(name: str) -> str | None:
    """None for a task varstudy or dm-control knows (the published curves include humanoid tasks)."""
    from varstudy.spec.errors import closest
    from varstudy.spec.tasks import is_task, known_tasks

    if is_task(name):
        return None
    suite = _suite_tasks()
    if name in suite:
        return None
    guess = closest(name, [*known_tasks(), *suite])
    return f"unknown task {name!r}" + (f"; did you mean {guess!r}?" if guess else "")


def _suite_tasks() -> tuple[str, ...]:
    try:
        from dm_control import suite
    except ImportError:  # pragma: no cover - the agent side without dm-control
        return ()
    return tuple(f"{domain}_{task}" for domain, task in suite.ALL_TASKS)


def imported_spec(method: str, task: str, seed: int, curve: pd.DataFrame) -> RunSpec:
    """The run an imported curve stands for: DrQ-v2 defaults on `task`, its budget read off the curve."""
    frames = sorted(curve["frame"].unique())
    steps = [b - a for a, b in zip(frames, frames[1:], strict=False) if b > a]
    try:
        budget = Budget(frames=max(int(frames[-1]), AgentConfig().num_seed_frames),
                        eval_every_frames=int(min(steps)) if steps else Budget().eval_every_frames,
                        eval_episodes=int(curve.groupby("frame").size().max()))
    except ConfigError as error:
        raise BadInput(f"the curve of {method!r}, task {task!r}, seed {seed}: budget.{error}") from None
    spec = RunSpec(
        RunConfig(env=EnvConfig(task=task), budget=budget, seeds=SeedStreams(seed)), method, "imported"
    )
    digest = sha256_hex(f"imported:{method}:{canonical_json(spec.config)}")
    object.__setattr__(spec, "run_id", IMPORT_PREFIX + digest[:20])  # not trainable: never an r1- id
    return spec


def read_all(paths: Sequence[Path], method: str | None) -> pd.DataFrame:
    """Every file's curves, checked (BadInput at the first problem): read before a database is opened."""
    if not paths:
        raise BadInput("no CSV files given")
    return pd.concat([read_curves(Path(p), method) for p in paths], ignore_index=True)


def import_curves(session: Session, paths: Sequence[Path], study: str, method: str | None, *,
                  curves: pd.DataFrame | None = None) -> ImportResult:
    """Store the curves of `paths` as done runs of `study`, in one transaction.

    `curves`: the curves as read_all read them.
    """
    if not study.strip():
        raise BadInput("--study: expected a study name, found an empty string")
    curves = read_all(paths, method) if curves is None else curves
    groups = dict(iter(curves.groupby(["method", "task", "seed"], sort=True)))
    specs = {key: imported_spec(str(key[0]), str(key[1]), int(key[2]), g) for key, g in groups.items()}
    existing = queue.existing_run_ids(session, (spec.run_id for spec in specs.values()))
    known = session.get(Study, study)
    spec_text = known.spec_text if known else "imported curves: " + ", ".join(Path(p).name for p in paths)
    result = queue.submit(session, study, spec_text, list(specs.values()), max_attempts=1)
    source = ", ".join(sorted({Path(p).name for p in paths}))
    rows = sum(_store_curve(session, spec, groups[key], source)
               for key, spec in specs.items() if spec.run_id not in existing)
    return ImportResult(runs_new=result.new, runs_existing=result.existing, eval_rows=rows)


def _store_curve(session: Session, spec: RunSpec, curve: pd.DataFrame, source: str) -> int:
    """One done attempt holding the curve's evaluation episodes; the run points at it."""
    attempt_id = session.execute(
        insert(Attempt).values(run_id=spec.run_id, number=1, owner="import-curves", outcome="done",
                               code_version=f"imported from {source}"[:200], started_at=db_now(),
                               ended_at=db_now()).returning(Attempt.id)).scalar_one()
    rows = []
    for frame, episode, value in zip(curve["frame"], curve["episode"], curve["episode_return"], strict=True):
        (stored,), mask = value_to_stored((float(value),))
        rows.append(
            {
                "attempt_id": attempt_id,
                "run_id": spec.run_id,
                "frame": int(frame),
                "step": int(frame) // spec.config.env.action_repeat,
                "episode": int(episode),
                "episode_return": stored,
                "random_action_prob": 0.0,
                "nonfinite": mask,
            }
        )
    session.execute(insert(EvalEpisode), rows)
    summarise_evaluations(session, attempt_id)
    hours = curve["hour"].max()
    session.execute(
        update(Run)
        .where(Run.run_id == spec.run_id)
        .values(
            status="done",
            attempts=1,
            visible_attempt_id=attempt_id,
            frames_done=int(curve["frame"].max()),
            wall_seconds=0.0 if math.isnan(hours) else float(hours) * 3600.0,
            started_at=db_now(),
            ended_at=db_now(),
        )
    )
    return len(rows)
