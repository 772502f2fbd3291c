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

import hashlib
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
from sqlalchemy import insert, update
from sqlalchemy.orm import Session

from agents.config import AgentConfig, Budget, EnvConfig, RunConfig, SeedStreams
from varstudy.runspec import RunSpec, canonical_json
from varstudy.store import queue
from varstudy.store.attempts import summarise_evaluations
from varstudy.store.clock import db_now
from varstudy.store.errors import StoreError
from varstudy.store.models import Attempt, EvalEpisode, Run, Study
from varstudy.store.records import value_to_stored

IMPORT_PREFIX = "i1-"
RETURN_COLUMNS = ("return", "episode_return", "episode_reward")


@dataclass(frozen=True, slots=True)
class ImportResult:
    runs_new: int
    runs_existing: int
    eval_rows: int  # evaluation episodes written (0 for runs that already existed)


def read_curves(path: Path, method: str | None) -> pd.DataFrame:
    """One tidy frame: method, task, seed, frame, episode, episode_return (+ hour if present)."""
    try:
        frame = pd.read_csv(path)
    except (OSError, pd.errors.ParserError, UnicodeDecodeError) as error:
        raise StoreError(f"{path}: cannot read as CSV: {str(error).splitlines()[0]}") from None
    returns = next((c for c in RETURN_COLUMNS if c in frame.columns), None)
    missing = [c for c in ("task", "seed", "frame") if c not in frame.columns] + ([] if returns else ["return"])
    if missing:
        raise StoreError(f"{path}: missing column {missing[0]!r}; expected task, seed, frame and one of "
                         f"{', '.join(RETURN_COLUMNS)} (found {', '.join(map(str, frame.columns))})")
    assert returns is not None
    if method is None and "method" not in frame.columns:
        raise StoreError(f"{path}: no method column; pass --method NAME")
    for column in ("seed", "frame", returns):
        _check_numeric(path, frame, column)
    tidy = pd.DataFrame({
        "method": method if method is not None else frame["method"].astype(str),
        "task": frame["task"].astype(str), "seed": frame["seed"].astype(int),
        "frame": frame["frame"].astype(int), "episode_return": frame[returns].astype(float),
        "hour": frame["hour"].astype(float) if "hour" in frame.columns else math.nan,
    })
    keys = ["method", "task", "seed", "frame"]
    tidy["episode"] = frame["episode"].astype(int) if "episode" in frame.columns else tidy.groupby(keys).cumcount()
    return tidy


def _check_numeric(path: Path, frame: pd.DataFrame, column: str) -> None:
    values = pd.to_numeric(frame[column], errors="coerce")
    bad = values.isna() & frame[column].notna() | frame[column].isna()
    if column in ("seed", "frame"):
        bad |= values.notna() & ((values < 0) | (values % 1 != 0))
    if bad.any():
        row = int(bad.to_numpy().argmax())
        raise StoreError(f"{path}:{row + 2}: column {column!r}: expected a "
                         f"{'non-negative integer' if column in ('seed', 'frame') else 'number'}, "
                         f"found {frame[column].iloc[row]!r}")


def imported_spec(method: str, task: str, seed: int, curve: pd.DataFrame) -> RunSpec:
    """The run an imported curve stands for: DrQ-v2 defaults on `task`, its budget read off the curve."""
    frames = sorted(curve["frame"].unique())
    steps = [b - a for a, b in zip(frames, frames[1:], strict=False) if b > a]
    budget = Budget(frames=max(int(frames[-1]), AgentConfig().num_seed_frames),
                    eval_every_frames=int(min(steps)) if steps else Budget().eval_every_frames,
                    eval_episodes=int(curve.groupby("frame").size().max()))
    spec = RunSpec(RunConfig(env=EnvConfig(task=task), budget=budget, seeds=SeedStreams(seed)), method, "imported")
    digest = hashlib.sha256(f"imported:{method}:{canonical_json(spec.config)}".encode()).hexdigest()
    object.__setattr__(spec, "run_id", IMPORT_PREFIX + digest[:20])  # not trainable: never an r1- id
    return spec


def import_curves(session: Session, paths: Sequence[Path], study: str, method: str | None) -> ImportResult:
    """Store the curves of `paths` as done runs of `study`, all in one transaction."""
    curves = pd.concat([read_curves(Path(p), method) for p in paths], ignore_index=True)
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
        rows.append({"attempt_id": attempt_id, "run_id": spec.run_id, "frame": int(frame),
                     "step": int(frame) // spec.config.env.action_repeat, "episode": int(episode), "episode_return": stored, "random_action_prob": 0.0,
                     "nonfinite": mask})
    session.execute(insert(EvalEpisode), rows)
    summarise_evaluations(session, attempt_id)
    hours = curve["hour"].max()
    session.execute(update(Run).where(Run.run_id == spec.run_id).values(
        status="done", attempts=1, visible_attempt_id=attempt_id, frames_done=int(curve["frame"].max()),
        wall_seconds=0.0 if math.isnan(hours) else float(hours) * 3600.0, started_at=db_now(), ended_at=db_now()))
    return len(rows)
