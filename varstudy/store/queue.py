"""The job queue: the runs table, moved between states only by guarded UPDATEs.

Claiming is one guarded UPDATE for a round of candidate runs, `WHERE status = 'queued'` (and
every dependency done) on each row, and RETURNING says which rows this owner won, so two schedulers
never run the same run (optuna's `set_trial_state_values`). Hot statements are built once per
process (`functools.cache`, bound parameters): building one costs more than running it. Leases
are epoch seconds on the database's clock; an expired lease is reaped at the next claim of another
owner: its attempt becomes `lost`, and the run goes back to the queue without losing a retry.

What a run's retries are spent on: `failures` count attempts whose run raised (outcome `failed`;
the run fails at `max_attempts`); `losses` count attempts lost to their machine while their
scheduler lived (the worker process or node died, the artifacts folder could not be written:
outcome `lost`; the run fails at `max_losses`, so a run that kills its machine every time stops);
an attempt lost because its scheduler died (lease expired) or was stopped (Ctrl-C) counts in
neither: the scheduler's death is not the run's fault. All functions here take a Session opened
by the store's session scope.

Cancelling a running run is a request to its scheduler, made through this table: the run becomes
`cancelled` while its scheduler still holds the lease (`lease_owner` set: "cancelled, still
stopping"). That scheduler reads `held_cancelled` each round, stops the attempt, and finishing it
clears the lease; the run stays `cancelled` (a `done` that won the race stays done). Until then the
lease is renewed and reaped as a running run's, and `retry` leaves the run alone.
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
    Float,
    Integer,
    Select,
    String,
    Table,
    Update,
    and_,
    bindparam,
    case,
    exists,
    func,
    insert,
    select,
    update,
)
from sqlalchemy.orm import Session

from agents.config import AgentConfig, RunConfig
from agents.settings import RunSettings
from varstudy.runspec import Dependency, RunSpec
from varstudy.store import attempts
from varstudy.store.clock import db_now
from varstudy.store.errors import AttemptEnded, StoreError
from varstudy.store.loaders import ALL, Selection
from varstudy.store.models import Attempt, Run, RunDependency, Study, StudyRun
from varstudy.vocabulary import COMPLETED, FINISH_OUTCOMES, Outcome, RunStatus

HELD = ("running", "cancelled")  # statuses of a run a scheduler may hold (cancelled: still stopping)
ENV_FIELDS = ("host", "device", "library_versions", "code_version", "frames_per_second", "wall_seconds",
              "resumed_from_frame", "frames_done", "precision", "torch_threads", "kernels")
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
    # `config` as stored (JSON of to_dict()): a worker's Job takes it without a to_dict()
    config_json: str = ""


def existing_run_ids(session: Session, ids: Iterable[str]) -> set[str]:
    wanted = list(dict.fromkeys(ids))
    found: set[str] = set()
    for start in range(0, len(wanted), _CHUNK):
        chunk = wanted[start:start + _CHUNK]
        found.update(session.scalars(select(Run.run_id).where(Run.run_id.in_(chunk))))
    return found


def submit(session: Session, study: str, spec_text: str, runs: Sequence[RunSpec],
           max_attempts: int, max_losses: int = 3, settings: RunSettings | None = None,
           labels: Mapping[str, str] | None = None) -> SubmitResult:
    """Insert the study, the runs it lacks and its memberships; an existing run is only joined to it.
    `settings`: how workers record the study's runs, `labels`: {method: label} of its methods (each the
    latest submit's; None keeps what is stored)."""
    unique = list({run.run_id: run for run in runs}.values())
    existing = existing_run_ids(session, (run.run_id for run in unique))
    _check_dependencies(session, unique, existing)
    _upsert_study(session, study, spec_text, None if settings is None else settings.to_json(),
                  None if labels is None else json.dumps(dict(sorted(labels.items()))))
    new = [run for run in unique if run.run_id not in existing]
    if new:
        session.execute(
            insert(Run).values(created_at=db_now()), [_run_row(run, max_attempts, max_losses) for run in new]
        )
        deps = [{"run_id": r.run_id, "depends_on_run_id": d.run_id, "checkpoint": d.checkpoint}
                for r in new for d in r.depends_on]
        if deps:
            session.execute(insert(RunDependency), deps)
    members = set(session.scalars(select(StudyRun.run_id).where(StudyRun.study == study)))
    joins = [{"study": study, "run_id": run.run_id} for run in unique if run.run_id not in members]
    if joins:
        session.execute(insert(StudyRun), joins)
    return SubmitResult(new=len(new), existing=len(existing))


def _upsert_study(session: Session, study: str, spec_text: str, settings: str | None,
                  labels: str | None) -> None:
    if not study:
        raise StoreError("study name: expected a non-empty name")
    row = session.get(Study, study)
    if row is None:
        session.execute(insert(Study).values(name=study, spec_text=spec_text, settings=settings,
                                             method_labels=labels, created_at=db_now()))
        return
    if row.spec_text != spec_text:
        row.spec_text = spec_text  # the latest spec that asked for this study
    if settings is not None and row.settings != settings:
        row.settings = settings
    if labels is not None and row.method_labels != labels:
        row.method_labels = labels


def study_labels(session: Session, study: str) -> dict[str, str] | None:
    """{method: label} stored with the study; None for no such study or one submitted before 0010."""
    text = session.scalar(select(Study.method_labels).where(Study.name == study))
    return None if text is None else {str(k): str(v) for k, v in json.loads(text).items()}


def study_settings(session: Session, study: str) -> RunSettings | None:
    """The settings stored with the study; None for no such study or one submitted before 0007."""
    text = session.scalar(select(Study.settings).where(Study.name == study))
    return None if text is None else RunSettings.from_json(text)


def _check_dependencies(session: Session, runs: Sequence[RunSpec], existing: set[str]) -> None:
    known = existing | {run.run_id for run in runs}
    needed = {d.run_id for run in runs for d in run.depends_on} - known
    missing = needed - existing_run_ids(session, needed)
    if missing:
        run = next(r for r in runs if any(d.run_id in missing for d in r.depends_on))
        raise StoreError(f"run {run.run_id} ({run.method}, {run.task}) depends on {sorted(missing)[0]}, "
                         "which is neither in this submission nor in the database")


def _lr(config: RunConfig) -> float:
    """The runs row's lr: DrQ-v2's, or another agent's `lr` / `learning_rate` field (0 if it has none)."""
    if isinstance(config.agent, AgentConfig):
        return config.agent.lr
    values = config.agent.values()
    value = values.get("lr", values.get("learning_rate"))
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else 0.0


def _run_row(run: RunSpec, max_attempts: int, max_losses: int) -> dict[str, object]:
    config, seeds = run.config, run.config.seeds.resolved()
    return {
        "run_id": run.run_id, "method": run.method, "variant": run.variant, "task": config.env.task,
        "kind": config.kind, "obs": config.env.obs.value, "lr": _lr(config), "seed": seeds.seed,
        "init_seed": seeds.init_seed, "data_seed": seeds.data_seed,
        "random_action_prob": config.random_action_prob, "budget_frames": config.budget.frames,
        "config": json.dumps(config.to_dict(), sort_keys=True), "status": "queued", "attempts": 0,
        "failures": 0, "max_attempts": max_attempts, "losses": 0, "max_losses": max_losses, "frames_done": 0,
        "wall_seconds": 0.0,
    }


def reap_expired(session: Session, owner: str = "") -> list[str]:
    """Runs whose lease expired go back to the queue, their attempts `lost`, no retry spent (a run
    cancelled while its scheduler held it stays cancelled, its lease cleared).

    `owner`'s own runs are never reaped: an owner that claims is alive, and its leases may have run
    out only because the database refused its heartbeats for a while (locked, unreachable).
    """
    connection = session.connection()
    expired = connection.execute(_reap_statement(), {"p_owner": owner}).all()
    # the attempt ended when its lease ran out (its scheduler's last heartbeat + the lease), not now
    if expired:
        connection.execute(
            _lost_attempt_update(), [{"p_run": run_id, "p_ended": ended} for run_id, ended in expired]
        )
    return [run_id for run_id, _ in expired]


@functools.cache
def _lost_attempt_update() -> Update:
    return (update(Attempt).where(Attempt.run_id == bindparam("p_run"), Attempt.outcome == "running")
            .values(outcome="lost", ended_at=bindparam("p_ended", type_=Float), error="lease expired"))


@functools.cache
def _reap_statement() -> Update:
    """Built once: the reaper runs at every claim, and building a statement costs more than running it."""
    message = "lease expired: scheduler " + func.coalesce(Run.lease_owner, "?") + " stopped heartbeating"
    # SET reads the old row: ended_at is when the lease ran out
    return (update(Run)
            .where(Run.status.in_(HELD), Run.lease_expires_at < db_now(),
                   Run.lease_owner != bindparam("p_owner", type_=String))
            .values(status=_unless_cancelled("queued"), lease_owner=None, lease_expires_at=None,
                    error=message, ended_at=Run.lease_expires_at)
            .returning(Run.run_id, Run.ended_at))


def _unless_cancelled(status: Any) -> ColumnElement[str]:
    """`status`, except for a run cancelled while it was held: that one stays cancelled."""
    return case((Run.status == "cancelled", "cancelled"), else_=status)


def _failed_or_queued(count: Any, cap: Any) -> ColumnElement[str]:
    """After one more failure (or loss): `failed` once `cap` of them are reached, else back to the queue."""
    return case((count + 1 >= cap, "failed"), else_="queued")


def _claimable_on(runs: Any) -> ColumnElement[bool]:
    """`runs` (the runs table or an alias of it) is queued, and every dependency is done."""
    dependency = cast(Table, RunDependency.__table__).alias()
    target = cast(Table, Run.__table__).alias()
    blocked = exists().where(
        dependency.c.run_id == runs.c.run_id,
        target.c.run_id == dependency.c.depends_on_run_id,
        target.c.status != "done",
    )
    return and_(runs.c.status == "queued", ~blocked)


@functools.cache
def _claimable() -> ColumnElement[bool]:
    """Queued, and every dependency done (built once: Core aliases, no ORM adaptation per call)."""
    return _claimable_on(Run.__table__)


@functools.cache
def _candidates() -> Select[Any]:
    """Up to :p_wanted claimable runs, oldest first."""
    return (select(Run.run_id).where(_claimable()).order_by(Run.created_at, Run.run_id)
            .limit(bindparam("p_wanted", type_=Integer)))


@functools.cache
def _claim_statement() -> Update:
    """One guarded UPDATE for the candidates: the WHERE repeats the guard on each row, so a row another
    owner took in between is not updated (and not returned): RETURNING lists exactly the runs won.
    (The candidates come as a list, not a subquery: SQLite would then scan every queued run.)"""
    return (update(Run).where(Run.run_id.in_(bindparam("p_runs", expanding=True)), _claimable())
            .values(status="running", lease_owner=bindparam("p_owner"),
                    lease_expires_at=db_now() + bindparam("p_lease", type_=Float),
                    attempts=Run.attempts + 1, started_at=func.coalesce(Run.started_at, db_now()))
            .returning(Run.run_id, Run.attempts, Run.config, Run.method, Run.variant, Run.created_at))


@dataclass(frozen=True, slots=True)
class Won:
    """A run this owner won and the attempt started for it, before its config is parsed."""

    run_id: str
    attempt_id: int
    attempt_number: int
    config: str  # JSON
    method: str
    variant: str
    depends_on: tuple[Dependency, ...]

    def claim(self) -> Claim:
        return Claim(run_id=self.run_id, attempt_id=self.attempt_id, attempt_number=self.attempt_number,
                     config=RunConfig.from_dict(json.loads(self.config)), method=self.method,
                     depends_on=self.depends_on, variant=self.variant, config_json=self.config)


def claim_runs(session: Session, owner: str, lease_seconds: float, limit: int) -> list[Won]:
    """Claim up to `limit` runs for `owner`, oldest first, with one guarded UPDATE per round.

    A round's candidates that another owner won in the meantime are not updated, and the next round
    picks others, so an empty list means that nothing claimable is left, not that this owner lost
    a race. Configs are parsed by `Won.claim`, after the commit: the write lock is held
    for SQL only.
    """
    # built before BEGIN
    statements = (_candidates(), _claim_statement(), _dependencies_of(), _attempt_insert())
    reap_expired(session, owner)
    connection = session.connection()  # Core statements: the ORM's bulk-update bookkeeping is not needed
    won: list[Any] = []  # rows of run_id, attempt number, config, method, variant, created_at
    while len(won) < limit:
        wanted = limit - len(won)
        candidates = connection.execute(statements[0], {"p_wanted": wanted}).scalars().all()
        if not candidates:
            break  # nothing claimable is left
        won.extend(connection.execute(statements[1], {"p_runs": candidates, "p_owner": owner,
                                                      "p_lease": float(lease_seconds)}).all())
        if len(candidates) < wanted:
            break  # the queue ran short (candidates lost to another owner leave it short too: asked again)
    won.sort(key=lambda row: (row[5], row[0]))
    return _start_attempts(connection, owner, [tuple(row[:5]) for row in won])


@functools.cache
def _attempt_insert() -> Any:
    return (insert(Attempt).values(started_at=db_now(), outcome="running")
            .returning(Attempt.id, sort_by_parameter_order=True))


@functools.cache
def _dependencies_of() -> Select[str, str, str]:
    return (select(RunDependency.run_id, RunDependency.depends_on_run_id, RunDependency.checkpoint)
            .where(RunDependency.run_id.in_(bindparam("p_runs", expanding=True))))


def _start_attempts(
    connection: Connection, owner: str, won: list[tuple[str, int, str, str, str]]
) -> list[Won]:
    if not won:
        return []
    deps: dict[str, list[Dependency]] = {run_id: [] for run_id, *_ in won}
    for run_id, target, checkpoint in connection.execute(_dependencies_of(), {"p_runs": list(deps)}):
        deps[run_id].append(Dependency(target, checkpoint))
    ids = connection.execute(_attempt_insert(), [{"run_id": run_id, "number": number, "owner": owner}
                                                 for run_id, number, *_ in won]).scalars().all()
    return [Won(run_id, attempt_id, number, config, method, variant,
                tuple(sorted(deps[run_id], key=lambda d: (d.run_id, d.checkpoint))))
            for attempt_id, (run_id, number, config, method, variant) in zip(ids, won, strict=True)]


def heartbeat(session: Session, owner: str, lease_seconds: float) -> int:
    """Renew every lease `owner` holds (cancelled runs still stopping included); returns how many."""
    statement = (update(Run).where(Run.lease_owner == owner, Run.status.in_(HELD))
                 .values(lease_expires_at=db_now() + lease_seconds))
    result = cast(CursorResult[Any], session.execute(statement))
    return int(result.rowcount)


@dataclass(frozen=True, slots=True)
class Ending:
    """How one attempt ended, with the records of its last batch (written in the same transaction)."""

    attempt_id: int
    outcome: Outcome
    error: str | None = None
    env_info: Mapping[str, object] | None = None
    records: Sequence[Any] = ()


def finish_attempt(session: Session, attempt_id: int, outcome: Outcome, error: str | None,
                   env_info: Mapping[str, object] | None, records: Sequence[Any] = ()) -> None:
    """End an attempt and move its run: done/diverged are terminal, failed and lost count (each against its
    own cap), stopped requeues.

    `records` (the attempt's last batch) are written first, in this transaction, so a short run costs
    one transaction instead of two; the attempt is checked before anything is written.
    """
    if outcome not in FINISH_OUTCOMES:
        raise StoreError(f"outcome: expected one of {', '.join(FINISH_OUTCOMES)}, found {outcome!r}")
    outcome = Outcome(outcome)  # a plain word from a caller outside the typed code becomes its member
    info = _env_values(env_info or {})
    connection = session.connection()
    attempt = connection.execute(_attempt_row(), {"p_id": attempt_id}).first()
    if attempt is None:
        raise AttemptEnded(f"attempt {attempt_id} does not exist")
    if attempt.outcome != "running":
        raise AttemptEnded(
            f"attempt {attempt_id} of run {attempt.run_id} already ended as {attempt.outcome!r}"
        )
    if records:
        attempts.write_records(session, attempt_id, records)
    frames_done = info.pop("frames_done", None)
    attempt_update, run_update = _finish_statements(outcome, tuple(sorted(info)), frames_done is not None)
    values = {"p_id": attempt_id, "p_outcome": outcome, "p_error": error, "p_frames_done": frames_done,
              **{f"p_{key}": value for key, value in info.items()}}
    connection.execute(attempt_update, {key: values[key] for key in _param_names(attempt_update)})
    params = {"p_id": attempt_id, "p_run": attempt.run_id, "p_owner": attempt.owner, "p_error": error,
              "p_frames_done": frames_done, "p_wall": info.get("wall_seconds")}
    connection.execute(run_update, {key: params[key] for key in _param_names(run_update)})


@functools.cache
def _attempt_row() -> Select[str, str, str]:
    return select(Attempt.run_id, Attempt.outcome, Attempt.owner).where(Attempt.id == bindparam("p_id"))


@functools.cache
def _finish_statements(outcome: Outcome, info_keys: tuple[str, ...],
                       frames_done: bool) -> tuple[Update, Update]:
    """The attempt's and the run's UPDATE for one outcome and set of env keys (built once each)."""
    frames: dict[str, Any] = {"frames_done": bindparam("p_frames_done", type_=Integer)} if frames_done else {}
    attempt = (update(Attempt).where(Attempt.id == bindparam("p_id"))
               .values(outcome=bindparam("p_outcome"), ended_at=db_now(), error=bindparam("p_error"),
                       **{key: bindparam(f"p_{key}") for key in info_keys}, **frames))
    guard = and_(
        Run.run_id == bindparam("p_run"), Run.status.in_(HELD), Run.lease_owner == bindparam("p_owner")
    )
    values = _run_transition(outcome, bindparam("p_id", type_=Integer), bindparam("p_error", type_=String))
    if frames_done:
        values["frames_done"] = bindparam("p_frames_done", type_=Integer)
    if "wall_seconds" in info_keys:
        values["wall_seconds"] = Run.wall_seconds + bindparam("p_wall", type_=Float)
    run = update(Run).where(guard).values(lease_owner=None, lease_expires_at=None, **values)
    return attempt, run


@functools.cache
def _param_names(statement: Update) -> frozenset[str]:
    """The bound parameters a cached statement takes (a done run's UPDATE takes no error, say)."""
    return frozenset(name for name in statement.compile().params if name.startswith("p_"))


def _run_transition(outcome: Outcome, attempt_id: Any, error: Any) -> dict[str, object]:
    """The run's new values; a run cancelled while held stays cancelled unless the attempt completed."""
    if outcome.value in COMPLETED:  # its records become visible
        return {"status": RunStatus(outcome), "visible_attempt_id": attempt_id, "ended_at": db_now(),
                "error": error if outcome == Outcome.diverged else None}
    if outcome == Outcome.stopped:  # back to the queue, or a cancelled run's stop: it ended now
        return {"status": _unless_cancelled("queued"),
                "ended_at": case((Run.status == "cancelled", db_now()), else_=Run.ended_at)}
    if outcome == Outcome.lost:  # the machine's fault (worker died, artifacts unwritable): the separate cap
        return {
            "status": _unless_cancelled(_failed_or_queued(Run.losses, Run.max_losses)),
            "losses": Run.losses + 1,
            "error": error,
            "ended_at": db_now(),
        }
    return {"status": _unless_cancelled(_failed_or_queued(Run.failures, Run.max_attempts)),
            "failures": Run.failures + 1, "error": error, "ended_at": db_now()}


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


def _selected(study: str, selection: Selection) -> Any:
    """The condition `Run.run_id in` the study's runs that `selection` (loaders.Selection) names."""
    return Run.run_id.in_(selection.where(select(Run.run_id).where(Run.run_id.in_(study_run_ids(study)))))


@dataclass(frozen=True, slots=True)
class Cancelled:
    """What `cancel` did: running runs asked to stop (their schedulers end the attempts), queued runs
    cancelled."""

    running: int
    queued: int


def cancel(session: Session, study: str, selection: Selection = ALL) -> Cancelled:
    """The study's queued runs become cancelled (never claimed); its running runs become cancelled
    while their schedulers hold them, which asks each scheduler to stop the attempt (module docstring).
    A running run whose lease expired (its scheduler is gone) is reaped first, and cancelled as queued."""
    reap_expired(session)
    chosen = _selected(study, selection)
    running = session.execute(update(Run).where(Run.status == "running", chosen).values(status="cancelled"))
    queued = session.execute(
        update(Run).where(Run.status == "queued", chosen).values(status="cancelled", ended_at=db_now())
    )
    return Cancelled(*(int(cast(CursorResult[Any], result).rowcount) for result in (running, queued)))


def held_cancelled(session: Session, owner: str) -> list[str]:
    """Runs `owner` holds that were cancelled since it claimed them: its attempts to stop."""
    statement = select(Run.run_id).where(Run.lease_owner == owner, Run.status == "cancelled")
    return list(session.scalars(statement))


def retry_failed(session: Session, study: str, *, include_cancelled: bool = False,
                 selection: Selection = ALL) -> int:
    """Failed runs of the study (and cancelled ones, if asked) go back to the queue with fresh failures
    and losses."""
    statuses = ("failed", "cancelled") if include_cancelled else ("failed",)
    # a cancelled run still held is still stopping: queued now, it would run twice
    statement = (update(Run)
                 .where(Run.status.in_(statuses), Run.lease_owner.is_(None), _selected(study, selection))
                 .values(status="queued", failures=0, losses=0, ended_at=None))
    result = cast(CursorResult[Any], session.execute(statement))
    return int(result.rowcount)


def release(session: Session, owner: str) -> int:
    """Hand back every run `owner` holds (Ctrl-C): queued again, attempts stopped, no failure counted;
    a run cancelled while held stays cancelled. Returns how many went back to the queue."""
    queued = session.execute(
        update(Run).where(Run.lease_owner == owner, Run.status == "running")
        .values(status="queued", lease_owner=None, lease_expires_at=None).returning(Run.run_id)
    ).scalars().all()
    settled = session.execute(
        update(Run).where(Run.lease_owner == owner, Run.status == "cancelled")
        .values(lease_owner=None, lease_expires_at=None, ended_at=db_now()).returning(Run.run_id)
    ).scalars().all()
    run_ids = [*queued, *settled]
    if run_ids:
        session.execute(update(Attempt).where(Attempt.run_id.in_(run_ids), Attempt.outcome == "running")
                        .values(outcome="stopped", ended_at=db_now()))
    return len(queued)
