"""The store: varstudy's one SQL database, holding the studies, the job queue and every record.

Only the store writes SQL (design.md); everything else calls `Store`. The database is SQLite by
default (`varstudy.db` in the working directory, or `--db URL` / `$VARSTUDY_DB`) and PostgreSQL by
a `postgresql+psycopg://` URL, on one code path. Its schema is created and upgraded only by the
alembic migrations in the top-level `migrations/` (installed as `varstudy.migrations`).

The contract (the same on every backend; tests/test_store_contract.py checks each clause):

- Runs are content-addressed. `submit` inserts the runs a study lacks and joins every run to the
  study; a run that exists is only joined (its status, records and config are untouched), so a
  study submitted twice creates nothing, and done runs are reused by later studies.
- Status moves `queued -> running -> done | failed | diverged | cancelled`, only by guarded UPDATEs:
  `claim` takes queued runs whose dependencies are all done, with a guarded UPDATE whose
  RETURNING lists the runs this owner won (no run is won twice), and starts a new attempt
  (numbered 1, 2, ... per run). A lease is renewed by
  `heartbeat`; leases are compared on the database's clock. At the next claim of another owner, a
  run whose lease expired is requeued and its attempt becomes `lost`, without spending a retry (its
  scheduler died, not the run); an owner never reaps its own runs.
- `finish_attempt` (optionally with the attempt's last record batch, in the same transaction;
  `finish_attempts` ends several in one transaction, each refused or landing on its own): done and
  diverged are terminal (diverged is never retried); failed (the run raised) counts in `failures`
  and the run is `failed` with the last error once it has failed `max_attempts` times; lost (the
  worker's process or node died, the artifacts folder refused a write) counts in `losses`, capped
  by `max_losses` the same way; otherwise the run is queued again. Stopped puts it back in the queue
  without counting. `release(owner)` stops all of an owner's attempts that way (Ctrl-C).
- `cancel(study)` cancels the study's queued runs, and its running runs while their schedulers hold
  them: such a run is `cancelled` with its lease kept, its scheduler reads `held_cancelled(owner)`,
  stops the attempt, and the run stays cancelled (an attempt that ends done first makes it done).
  Finished runs are untouched.
  `retry_failed(study)` requeues its failed runs with their failure count reset. Both take a
  `Selection` (loaders: the study's runs of given run ids, tasks, methods).
- Records are written in batches, one transaction per batch, tagged with their attempt; only the
  running attempt may write. A run's records are visible (loaders, views) only through its
  completed attempt (`runs.visible_attempt_id`, set when an attempt ends done or diverged), so a
  partial attempt never shows. `carry_over` copies a dead attempt's records up to a checkpoint
  into the attempt that resumes from it, so the completed attempt holds one complete set.
- A database that refuses for now (SQLite locked past the busy timeout, a PostgreSQL lock held past
  `lock_timeout`, a connection refused or dropped) raises StoreUnavailable and writes nothing: the
  same call can be made again. Every other refusal is a plain StoreError.
- NaN and inf round-trip (records.py). Reads return frozen values or pandas frames, never ORM rows.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sqlalchemy import Engine
from sqlalchemy.exc import SQLAlchemyError

from varstudy.store.engine import describe, is_in_memory, make_engine, resolve_url
from varstudy.store.errors import BadInput, NoDatabase, StoreError, StoreUnavailable
from varstudy.store.session import driver_error, session_scope

if TYPE_CHECKING:
    import pandas as pd
    from sqlalchemy.orm import Session

    from agents.records import Record
    from agents.settings import RunSettings
    from varstudy.runspec import RunSpec
    from varstudy.store.imports import ImportResult
    from varstudy.store.loaders import Selection
    from varstudy.store.queue import Cancelled, Claim, Ending, SubmitResult
    from varstudy.store.summary import AttemptSpan, LeaseRow, StatusRow
    from varstudy.vocabulary import Outcome

# A command imports what it uses: opening a store costs neither pandas nor alembic (a read command
# answers in a fraction of a second, tests/test_cli_imports.py), so each method imports the submodule
# it calls, and the value types below are imported on first access (PEP 562).
_LAZY = {
    "Cancelled": "queue", "Claim": "queue", "Ending": "queue", "SubmitResult": "queue",
    "Selection": "loaders", "ALL": "loaders", "ImportResult": "imports",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(f"varstudy.store.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "BadInput",
    "Cancelled",
    "Claim",
    "Ending",
    "NoDatabase",
    "Selection",
    "Store",
    "StoreError",
    "StoreUnavailable",
    "SubmitResult",
]


def _refusal(session: Session, ending: Ending) -> StoreError | None:
    """Finish one attempt of a group; a refusal (raised before anything of it was written) is returned."""
    from varstudy.store import queue

    try:
        queue.finish_attempt(session, ending.attempt_id, ending.outcome, ending.error, ending.env_info,
                             ending.records)
    except StoreError as error:
        return error
    return None


class Store:
    """The results database and job queue behind one URL."""

    def __init__(self, engine: Engine) -> None:
        self.engine = engine

    @classmethod
    def open(cls, url: str | None = None, *, busy_timeout_s: float = 30.0, create: bool = True,
             read_only: bool = False) -> Store:
        """Open the database; one behind the code's schema is refused.

        `create`: a missing SQLite file or a blank database gets the schema (commands that store
        something). Otherwise (commands that read, or act on what is there: status, report,
        resume) the database must exist and hold varstudy's schema, or NoDatabase says how to make
        one; nothing is created or written. `read_only` also makes the connection unable to write.
        """
        from varstudy.store import migrate

        engine = make_engine(resolve_url(url), busy_timeout_s=busy_timeout_s, read_only=read_only,
                             create=create and not read_only)
        if not (create and not read_only) and is_in_memory(engine.url):
            engine.dispose()
            raise NoDatabase(f"{describe(engine.url)} is an in-memory database: it holds nothing to read; "
                             "pass --db sqlite:///PATH or a PostgreSQL URL")
        try:
            migrate.check_revision(engine, migrate_blank=create and not read_only)
        except SQLAlchemyError as error:
            engine.dispose()
            raise driver_error(engine, error) from None
        except StoreError:
            engine.dispose()
            raise
        return cls(engine)

    @property
    def url(self) -> str:
        return describe(self.engine.url)

    def close(self) -> None:
        self.engine.dispose()

    # --- the queue ---
    def submit(self, study: str, spec_text: str, runs: Sequence[RunSpec], *, max_attempts: int = 3,
               max_losses: int = 3, settings: RunSettings | None = None,
               labels: Mapping[str, str] | None = None) -> SubmitResult:
        from varstudy.store import queue

        with session_scope(self.engine, write=True) as session:
            return queue.submit(session, study, spec_text, runs, max_attempts, max_losses, settings, labels)

    def study_labels(self, study: str) -> dict[str, str] | None:
        """{method: label} as the study's latest submit stored them (None: no such study, or stored
        before migration 0010)."""
        from varstudy.store import queue

        with session_scope(self.engine) as session:
            return queue.study_labels(session, study)

    def study_settings(self, study: str) -> RunSettings | None:
        """How the study's runs are recorded, as its latest submit stored it (None: not stored)."""
        from varstudy.store import queue

        with session_scope(self.engine) as session:
            return queue.study_settings(session, study)

    def existing_run_ids(self, ids: Iterable[str]) -> set[str]:
        from varstudy.store import queue

        with session_scope(self.engine) as session:
            return queue.existing_run_ids(session, ids)

    def claim(self, owner: str, lease_seconds: float, limit: int = 1) -> list[Claim]:
        from varstudy.store import queue

        with session_scope(self.engine, write=True) as session:
            won = queue.claim_runs(session, owner, lease_seconds, limit)
        return [run.claim() for run in won]  # configs parsed after the commit

    def heartbeat(self, owner: str, lease_seconds: float) -> None:
        from varstudy.store import queue

        with session_scope(self.engine, write=True) as session:
            queue.heartbeat(session, owner, lease_seconds)

    def finish_attempt(self, attempt_id: int, outcome: Outcome, *, error: str | None = None,
                       env_info: Mapping[str, object] | None = None, records: Sequence[Record] = ()) -> None:
        """`records`: the attempt's last batch, written in the same transaction (one instead of two)."""
        from varstudy.store import queue

        with session_scope(self.engine, write=True) as session:
            queue.finish_attempt(session, attempt_id, outcome, error, env_info, records)

    def finish_attempts(self, endings: Sequence[Ending]) -> list[StoreError | None]:
        """End several attempts (each with its last batch) in one transaction; per ending, None or the
        StoreError that refused it (AttemptEnded: the attempt ended already; else what it sent: a bad
        outcome, a value the database refuses): a refused ending writes nothing and the others still
        land. A database error retries the endings one by one; StoreUnavailable refuses them all."""
        try:
            with session_scope(self.engine, write=True) as session:
                return [_refusal(session, ending) for ending in endings]
        except StoreUnavailable:
            raise  # nothing was written, and no ending was refused: the caller tries again later
        except StoreError as error:
            if len(endings) == 1:
                return [error]
        return [self.finish_attempts([ending])[0] for ending in endings]

    def cancel(self, study: str, selection: Selection | None = None) -> Cancelled:
        """`selection`: None for every run of the study."""
        from varstudy.store import loaders, queue

        with session_scope(self.engine, write=True) as session:
            return queue.cancel(session, study, selection or loaders.ALL)

    def held_cancelled(self, owner: str) -> list[str]:
        """Runs `owner` holds that were cancelled since: the attempts its scheduler must stop."""
        from varstudy.store import queue

        with session_scope(self.engine) as session:
            return queue.held_cancelled(session, owner)

    def retry_failed(self, study: str, *, include_cancelled: bool = False,
                     selection: Selection | None = None) -> int:
        from varstudy.store import loaders, queue

        with session_scope(self.engine, write=True) as session:
            return queue.retry_failed(session, study, include_cancelled=include_cancelled,
                                      selection=selection or loaders.ALL)

    def release(self, owner: str) -> int:
        from varstudy.store import queue

        with session_scope(self.engine, write=True) as session:
            return queue.release(session, owner)

    def status(self, study: str | None = None) -> list[StatusRow]:
        """Run counts per method, variant, task and status, with frames done out of frames budgeted."""
        from varstudy.store import summary

        with session_scope(self.engine) as session:
            return summary.status(session, study)

    def leases(self, study: str | None = None) -> list[LeaseRow]:
        """Running runs with their lease owner and expiry, and the database's clock."""
        from varstudy.store import summary

        with session_scope(self.engine) as session:
            return summary.leases(session, study)

    def attempt_spans(self, study: str | None = None) -> list[AttemptSpan]:
        """When each attempt of a train run ran, and the frames it trained."""
        from varstudy.store import summary

        with session_scope(self.engine) as session:
            return summary.attempt_spans(session, study)

    def run_rows(self, study: str | None = None, **equal: str | None) -> tuple[tuple[str, ...], list[tuple]]:
        """(columns, rows) of the runs layout (load_runs's, without pandas); `equal`: column=value filters."""
        from varstudy.columns import RUN_COLUMNS
        from varstudy.store import summary

        with session_scope(self.engine) as session:
            return RUN_COLUMNS, [tuple(row) for row in session.execute(summary.runs_query(study, **equal))]

    # --- records and checkpoints ---
    def write_records(self, attempt_id: int, records: Sequence[Record]) -> None:
        from varstudy.store import attempts

        with session_scope(self.engine, write=True) as session:
            attempts.write_records(session, attempt_id, records)

    def add_checkpoint(self, attempt_id: int, frame: int, path: str, resumable: bool) -> None:
        from varstudy.store import attempts

        with session_scope(self.engine, write=True) as session:
            attempts.add_checkpoint(session, attempt_id, frame, path, resumable)

    def latest_resumable_checkpoint(self, run_id: str) -> tuple[int, int, str] | None:
        from varstudy.store import attempts

        with session_scope(self.engine) as session:
            return attempts.latest_resumable_checkpoint(session, run_id)

    def carry_over(self, from_attempt: int, to_attempt: int, up_to_frame: int) -> dict[str, int]:
        from varstudy.store import attempts

        with session_scope(self.engine, write=True) as session:
            return attempts.carry_over(session, from_attempt, to_attempt, up_to_frame)

    def checkpoint_path(self, run_id: str, checkpoint: str) -> str | None:
        from varstudy.store import attempts

        with session_scope(self.engine) as session:
            return attempts.checkpoint_path(session, run_id, checkpoint)

    # --- loaders (analysis) ---
    def import_curves(self, paths: Sequence[Path], study: str, method: str | None,
                      curves: pd.DataFrame | None = None) -> ImportResult:
        """Published learning curves (`curves`: as imports.read_all read `paths`) as done runs of `study`,
        in one transaction."""
        from varstudy.store import imports

        with session_scope(self.engine, write=True) as session:
            return imports.import_curves(session, paths, study, method, curves=curves)

    def study_names(self) -> list[str]:
        """Every study of the database (submitted or imported), by name."""
        from varstudy.store import summary

        with session_scope(self.engine) as session:
            return summary.study_names(session)

    def study_spec_text(self, study: str) -> str | None:
        """The experiments file the study was last submitted from (None: no such study)."""
        from varstudy.store import loaders

        with session_scope(self.engine) as session:
            return loaders.study_spec_text(session, study)

    def final_results(self, run_ids: Sequence[str]) -> pd.DataFrame:
        """Status and last evaluation (frame, mean_return) of each listed run, whichever study holds it."""
        from varstudy.store import loaders

        with session_scope(self.engine) as session:
            return loaders.final_results(session, run_ids)

    def load_runs(self, study: str | None = None, run_ids: Sequence[str] | None = None) -> pd.DataFrame:
        """The runs of `study` (None: of every study), or of those of them in `run_ids`."""
        from varstudy.store import loaders

        with session_scope(self.engine) as session:
            return loaders.load_runs(session, study, run_ids)

    def failures(self, study: str | None = None, **equal: str | None) -> list[tuple]:
        """Failed runs (summary.FAILURE_COLUMNS) with the error of their last failed attempt."""
        from varstudy.store import summary

        with session_scope(self.engine) as session:
            return summary.failures(session, study, **equal)

    def load_evals(self, study: str, *, last_only: bool = False, up_to_frame: int | None = None,
                   run_ids: Sequence[str] | None = None, tasks: Sequence[str] | None = None,
                   methods: Sequence[str] | None = None, in_progress: bool = False) -> pd.DataFrame:
        """Evaluation episodes; `run_ids` / `tasks` / `methods` select runs in SQL; `in_progress` reads
        unfinished runs too, through their latest attempt (loaders.py)."""
        from varstudy.store import loaders

        with session_scope(self.engine) as session:
            return loaders.load_evals(session, study, last_only, up_to_frame, run_ids=run_ids, tasks=tasks,
                                      methods=methods, in_progress=in_progress)

    def load_eval_means(self, study: str, *, last_only: bool = False, up_to_frame: int | None = None,
                        run_ids: Sequence[str] | None = None, tasks: Sequence[str] | None = None,
                        methods: Sequence[str] | None = None, in_progress: bool = False) -> pd.DataFrame:
        from varstudy.store import loaders

        with session_scope(self.engine) as session:
            return loaders.load_eval_means(session, study, last_only, up_to_frame, run_ids=run_ids,
                                           tasks=tasks, methods=methods, in_progress=in_progress)

    def load_episodes(
        self,
        study: str,
        *,
        run_ids: Sequence[str] | None = None,
        tasks: Sequence[str] | None = None,
        methods: Sequence[str] | None = None,
        up_to_frame: int | None = None,
    ) -> pd.DataFrame:
        from varstudy.store import loaders

        with session_scope(self.engine) as session:
            return loaders.load_episodes(session, study, run_ids=run_ids, tasks=tasks, methods=methods,
                                         up_to_frame=up_to_frame)

    def load_traces(
        self,
        study: str,
        metrics: Sequence[str] | None = None,
        *,
        run_ids: Sequence[str] | None = None,
        tasks: Sequence[str] | None = None,
        methods: Sequence[str] | None = None,
        up_to_frame: int | None = None,
        steps: bool = True,
    ) -> pd.DataFrame:
        from varstudy.store import loaders

        with session_scope(self.engine) as session:
            return loaders.load_traces(session, study, metrics, run_ids=run_ids, tasks=tasks, methods=methods,
                                       up_to_frame=up_to_frame, steps=steps)

    def runs_with_records(self, study: str, table: str = "traces") -> list[str]:
        """The study's completed runs whose visible attempt has rows in `table` (without reading them)."""
        from varstudy.store import loaders

        with session_scope(self.engine) as session:
            return loaders.runs_with_records(session, study, table)
