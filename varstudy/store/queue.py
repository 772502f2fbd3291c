"""The job queue: the runs table, moved between states only by guarded UPDATEs.

Claiming is one UPDATE per run, `WHERE status = 'queued'` (and every dependency done), and the
row count says whether this owner won, so two schedulers never run the same run (optuna's
`set_trial_state_values`). Leases are epoch seconds on the database's clock; an expired lease
is reaped at the next claim: its attempt becomes `lost`, which counts as a failure. All
functions here take a Session opened by the store's session scope.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, cast

from sqlalchemy import (
    ColumnElement,
    Connection,
    CursorResult,
    Select,
    Table,
    and_,
    case,
    exists,
    func,
    insert,
    select,
    update,
)
from sqlalchemy.orm import Session

from agents.config import RunConfig
from varstudy.runspec import Dependency, RunSpec
from varstudy.store.clock import db_now
from varstudy.store.errors import StoreError
from varstudy.store.models import Attempt, Run, RunDependency, Study, StudyRun

ENV_FIELDS = ("host", "device", "library_versions", "code_version", "frames_per_second", "wall_seconds",
              "resumed_from_frame", "frames_done")
FINISH_OUTCOMES = ("done", "failed", "diverged", "stopped", "lost")
_CHUNK = 500


@dataclass(frozen=True, slots=True)
class SubmitResult:
    new: int  # runs inserted by this submission
    existing: int  # runs that were already in the database (added to the study only)


@dataclass(frozen=True, slots=True)
class Claim:
    run_id: str
    attempt_id: int
    attempt_number: int
    config: RunConfig
    method: str
    depends_on: tuple[Dependency, ...]
    variant: str = ""


def existing_run_ids(session: Session, ids: Iterable[str]) -> set[str]:
    wanted = list(dict.fromkeys(ids))
    found: set[str] = set()
    for start in range(0, len(wanted), _CHUNK):
        chunk = wanted[start:start + _CHUNK]
        found.update(session.scalars(select(Run.run_id).where(Run.run_id.in_(chunk))))
    return found


def submit(session: Session, study: str, spec_text: str, runs: Sequence[RunSpec],
           max_attempts: int) -> SubmitResult:
    """Insert the study, the runs it lacks and its memberships; an existing run is only joined to it."""
    unique = list({run.run_id: run for run in runs}.values())
    existing = existing_run_ids(session, (run.run_id for run in unique))
    _check_dependencies(session, unique, existing)
    _upsert_study(session, study, spec_text)
    new = [run for run in unique if run.run_id not in existing]
    if new:
        session.execute(insert(Run).values(created_at=db_now()), [_run_row(run, max_attempts) for run in new])
        deps = [{"run_id": r.run_id, "depends_on_run_id": d.run_id, "checkpoint": d.checkpoint}
                for r in new for d in r.depends_on]
        if deps:
            session.execute(insert(RunDependency), deps)
    members = set(session.scalars(select(StudyRun.run_id).where(StudyRun.study == study)))
    joins = [{"study": study, "run_id": run.run_id} for run in unique if run.run_id not in members]
    if joins:
        session.execute(insert(StudyRun), joins)
    return SubmitResult(new=len(new), existing=len(existing))


def _upsert_study(session: Session, study: str, spec_text: str) -> None:
    if not study:
        raise StoreError("study name: expected a non-empty name")
    row = session.get(Study, study)
    if row is None:
        session.execute(insert(Study).values(name=study, spec_text=spec_text, created_at=db_now()))
    elif row.spec_text != spec_text:
        row.spec_text = spec_text  # the latest spec that asked for this study


def _check_dependencies(session: Session, runs: Sequence[RunSpec], existing: set[str]) -> None:
    known = existing | {run.run_id for run in runs}
    needed = {d.run_id for run in runs for d in run.depends_on} - known
    missing = needed - existing_run_ids(session, needed)
    if missing:
        run = next(r for r in runs if any(d.run_id in missing for d in r.depends_on))
        raise StoreError(f"run {run.run_id} ({run.method}, {run.task}) depends on {sorted(missing)[0]}, "
                         "which is neither in this submission nor in the database")


def _run_row(run: RunSpec, max_attempts: int) -> dict[str, object]:
    config, seeds = run.config, run.config.seeds.resolved()
    return {
        "run_id": run.run_id, "method": run.method, "variant": run.variant, "task": config.env.task,
        "kind": config.kind, "obs": config.env.obs.value, "lr": config.agent.lr, "seed": seeds.seed,
        "init_seed": seeds.init_seed, "data_seed": seeds.data_seed,
        "random_action_prob": config.random_action_prob, "budget_frames": config.budget.frames,
        "config": json.dumps(config.to_dict(), sort_keys=True), "status": "queued", "attempts": 0,
        "failures": 0, "max_attempts": max_attempts, "frames_done": 0, "wall_seconds": 0.0,
    }


def reap_expired(session: Session) -> list[str]:
    """Runs whose lease expired go back to the queue (or fail after max_attempts); attempts -> lost."""
    connection = session.connection()
    message = "lease expired: scheduler " + func.coalesce(Run.lease_owner, "?") + " stopped heartbeating"
    expired = connection.execute(
        update(Run)
        .where(Run.status == "running", Run.lease_expires_at < db_now())
        .values(status=_failed_or_queued(), failures=Run.failures + 1, lease_owner=None, lease_expires_at=None,
                error=message)
        .returning(Run.run_id)
    ).scalars().all()
    if expired:
        connection.execute(update(Attempt).where(Attempt.run_id.in_(expired), Attempt.outcome == "running")
                           .values(outcome="lost", ended_at=db_now(), error="lease expired"))
    return list(expired)


def _failed_or_queued() -> ColumnElement[str]:
    """After one more failure: `failed` once max_attempts failures are reached, else back to the queue."""
    return case((Run.failures + 1 >= Run.max_attempts, "failed"), else_="queued")


@functools.cache
def _claimable() -> ColumnElement[bool]:
    """Queued, and every dependency done (built once: Core aliases, no ORM adaptation per call)."""
    dependency = cast(Table, RunDependency.__table__).alias("dependency")
    target = cast(Table, Run.__table__).alias("target")
    blocked = exists().where(dependency.c.run_id == Run.run_id, target.c.run_id == dependency.c.depends_on_run_id,
                             target.c.status != "done")
    return and_(Run.status == "queued", ~blocked)


def claim(session: Session, owner: str, lease_seconds: float, limit: int) -> list[Claim]:
    """Claim up to `limit` runs for `owner`, oldest first, each with one guarded UPDATE.

    Candidates another owner wins in the meantime are skipped, and the next candidates tried, so
    an empty list means that nothing claimable is left, not that this owner lost a race.
    """
    reap_expired(session)
    connection = session.connection()  # Core statements: the ORM's bulk-update bookkeeping is not needed
    won: list[tuple[str, int, str, str, str]] = []  # run_id, attempt number, config, method, variant
    tried: set[str] = set()
    while len(won) < limit:
        candidates = [run_id for run_id in connection.scalars(
            select(Run.run_id).where(_claimable()).order_by(Run.created_at, Run.run_id)
            .limit(len(tried) + 2 * limit + 8)) if run_id not in tried]
        if not candidates:
            break
        for run_id in candidates[: limit - len(won)]:
            tried.add(run_id)
            row = connection.execute(
                update(Run).where(Run.run_id == run_id, _claimable())
                .values(status="running", lease_owner=owner, lease_expires_at=db_now() + lease_seconds,
                        attempts=Run.attempts + 1, started_at=func.coalesce(Run.started_at, db_now()))
                .returning(Run.attempts, Run.config, Run.method, Run.variant)
            ).first()
            if row is not None:  # this owner won the run
                won.append((run_id, *row))
    return _start_attempts(connection, owner, won)


def _start_attempts(connection: Connection, owner: str, won: list[tuple[str, int, str, str, str]]) -> list[Claim]:
    deps: dict[str, list[Dependency]] = {run_id: [] for run_id, *_ in won}
    if won:
        for run_id, target, checkpoint in connection.execute(
                select(RunDependency.run_id, RunDependency.depends_on_run_id, RunDependency.checkpoint)
                .where(RunDependency.run_id.in_(deps))):
            deps[run_id].append(Dependency(target, checkpoint))
    claims = []
    for run_id, number, config, method, variant in won:
        attempt_id = connection.execute(
            insert(Attempt).values(run_id=run_id, number=number, owner=owner, started_at=db_now(), outcome="running")
            .returning(Attempt.id)).scalar_one()
        claims.append(Claim(run_id=run_id, attempt_id=attempt_id, attempt_number=number,
                            config=RunConfig.from_dict(json.loads(config)), method=method,
                            depends_on=tuple(sorted(deps[run_id], key=lambda d: (d.run_id, d.checkpoint))),
                            variant=variant))
    return claims


def heartbeat(session: Session, owner: str, lease_seconds: float) -> int:
    """Renew every lease `owner` holds; returns how many."""
    statement = (update(Run).where(Run.lease_owner == owner, Run.status == "running")
                 .values(lease_expires_at=db_now() + lease_seconds))
    result = cast(CursorResult[Any], session.execute(statement))
    return int(result.rowcount)


def finish_attempt(session: Session, attempt_id: int, outcome: str, error: str | None,
                   env_info: Mapping[str, object] | None) -> None:
    """End an attempt and move its run: done/diverged are terminal, failed/lost count, stopped requeues."""
    if outcome not in FINISH_OUTCOMES:
        raise StoreError(f"outcome: expected one of {', '.join(FINISH_OUTCOMES)}, found {outcome!r}")
    attempt = session.get(Attempt, attempt_id)
    if attempt is None:
        raise StoreError(f"attempt {attempt_id} does not exist")
    if attempt.outcome != "running":
        raise StoreError(f"attempt {attempt_id} of run {attempt.run_id} already ended as {attempt.outcome!r}")
    info = _env_values(env_info or {})
    frames_done = info.pop("frames_done", None)
    session.execute(update(Attempt).where(Attempt.id == attempt_id)
                    .values(outcome=outcome, ended_at=db_now(), error=error, **info))
    guard = and_(Run.run_id == attempt.run_id, Run.status == "running", Run.lease_owner == attempt.owner)
    values = _run_transition(outcome, attempt_id, error)
    if frames_done is not None:
        values["frames_done"] = frames_done
    if info.get("wall_seconds") is not None:
        values["wall_seconds"] = Run.wall_seconds + info["wall_seconds"]
    session.execute(update(Run).where(guard).values(lease_owner=None, lease_expires_at=None, **values))


def _run_transition(outcome: str, attempt_id: int, error: str | None) -> dict[str, object]:
    if outcome in ("done", "diverged"):
        return {"status": outcome, "visible_attempt_id": attempt_id, "ended_at": db_now(),
                "error": error if outcome == "diverged" else None}
    if outcome == "stopped":
        return {"status": "queued"}
    return {"status": _failed_or_queued(), "failures": Run.failures + 1, "error": error,
            "ended_at": db_now()}


def _env_values(env_info: Mapping[str, object]) -> dict[str, object]:
    unknown = sorted(set(env_info) - set(ENV_FIELDS))
    if unknown:
        raise StoreError(f"env_info.{unknown[0]}: unknown key; expected {', '.join(ENV_FIELDS)}")
    values = dict(env_info)
    if isinstance(values.get("library_versions"), Mapping):
        values["library_versions"] = json.dumps(values["library_versions"], sort_keys=True)
    return values


def study_run_ids(study: str) -> Select[Any]:
    return select(StudyRun.run_id).where(StudyRun.study == study)


def cancel(session: Session, study: str) -> int:
    """Queued runs of the study become cancelled (never claimed); running and finished runs are untouched."""
    statement = (update(Run).where(Run.status == "queued", Run.run_id.in_(study_run_ids(study)))
                 .values(status="cancelled", ended_at=db_now()))
    result = cast(CursorResult[Any], session.execute(statement))
    return int(result.rowcount)


def retry_failed(session: Session, study: str, *, include_cancelled: bool = False) -> int:
    """Failed runs of the study (and cancelled ones, if asked) go back to the queue with fresh failures."""
    statuses = ("failed", "cancelled") if include_cancelled else ("failed",)
    statement = (update(Run).where(Run.status.in_(statuses), Run.run_id.in_(study_run_ids(study)))
                 .values(status="queued", failures=0, ended_at=None))
    result = cast(CursorResult[Any], session.execute(statement))
    return int(result.rowcount)


def release(session: Session, owner: str) -> int:
    """Hand back every run `owner` holds (Ctrl-C): queued again, attempts stopped, no failure counted."""
    run_ids = session.execute(
        update(Run).where(Run.lease_owner == owner, Run.status == "running")
        .values(status="queued", lease_owner=None, lease_expires_at=None).returning(Run.run_id)
    ).scalars().all()
    if run_ids:
        session.execute(update(Attempt).where(Attempt.run_id.in_(run_ids), Attempt.outcome == "running")
                        .values(outcome="stopped", ended_at=db_now()))
    return len(run_ids)
