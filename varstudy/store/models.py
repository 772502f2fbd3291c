"""SQLAlchemy 2 models: the schema of the results database and job queue.

Tables are grouped as the data flows: studies and runs (the queue), attempts (one per claim of a
run), and the records an attempt produces (episodes, eval_episodes, traces, checkpoints). Times are
epoch seconds on the database's clock (see clock.py). Record tables carry both `attempt_id` (which
attempt wrote the row: only the run's completed attempt is visible) and `run_id` (for joins).
Non-finite floats are stored as NULL with a bit mask in `nonfinite` (see records.py).

Migrations create this schema (migrations/versions); tests assert the two never drift apart.
Model classes carry small finders that take the session, as optuna's `_rdb/models.py` does.
"""

from __future__ import annotations

from sqlalchemy import (
    Boolean,
    Float,
    ForeignKey,
    Index,
    Integer,
    MetaData,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

from varstudy.columns import TRACE_METRICS

NAMING = {
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING)


class Study(Base):
    __tablename__ = "studies"
    name: Mapped[str] = mapped_column(String(200), primary_key=True)
    spec_text: Mapped[str] = mapped_column(Text)  # the experiments file the study came from
    settings: Mapped[str | None] = mapped_column(Text, nullable=True)  # agents.settings.RunSettings, JSON
    method_labels: Mapped[str | None] = mapped_column(Text, nullable=True)  # {method: label}, JSON (0010)
    created_at: Mapped[float] = mapped_column(Float)


class Run(Base):
    """A run is also its queue entry: `status` and the lease columns are the job queue."""

    __tablename__ = "runs"
    run_id: Mapped[str] = mapped_column(String(64), primary_key=True)  # content hash, "r1-..."
    method: Mapped[str] = mapped_column(String(200))
    variant: Mapped[str] = mapped_column(String(200))
    task: Mapped[str] = mapped_column(String(200))
    kind: Mapped[str] = mapped_column(String(20))  # train | evaluate
    obs: Mapped[str] = mapped_column(String(20))  # pixels | states
    lr: Mapped[float] = mapped_column(Float)
    seed: Mapped[int] = mapped_column(Integer)
    init_seed: Mapped[int] = mapped_column(Integer)
    data_seed: Mapped[int] = mapped_column(Integer)
    random_action_prob: Mapped[float] = mapped_column(Float)
    budget_frames: Mapped[int] = mapped_column(Integer)
    config: Mapped[str] = mapped_column(Text)  # RunConfig.to_dict() as JSON, fully resolved
    status: Mapped[str] = mapped_column(String(20))  # queued|running|done|failed|diverged|cancelled
    attempts: Mapped[int] = mapped_column(Integer)  # attempts started (claims)
    failures: Mapped[int] = mapped_column(Integer)  # attempts whose run raised (outcome failed)
    max_attempts: Mapped[int] = mapped_column(Integer)  # the run fails at this many failures
    losses: Mapped[int] = mapped_column(Integer, server_default="0")  # attempts lost to their machine
    max_losses: Mapped[int] = mapped_column(Integer, server_default="3")  # ... and fails at this many
    lease_owner: Mapped[str | None] = mapped_column(String(200), index=True)
    lease_expires_at: Mapped[float | None] = mapped_column(Float)
    visible_attempt_id: Mapped[int | None] = mapped_column(Integer, index=True)  # the completed attempt
    error: Mapped[str | None] = mapped_column(Text)  # traceback of the last failure
    created_at: Mapped[float] = mapped_column(Float)
    started_at: Mapped[float | None] = mapped_column(Float)
    ended_at: Mapped[float | None] = mapped_column(Float)
    frames_done: Mapped[int] = mapped_column(Integer)
    wall_seconds: Mapped[float] = mapped_column(Float)


class StudyRun(Base):
    """Membership: a run belongs to every study that asked for it."""

    __tablename__ = "study_runs"
    study: Mapped[str] = mapped_column(ForeignKey("studies.name"), primary_key=True)
    run_id: Mapped[str] = mapped_column(ForeignKey("runs.run_id"), primary_key=True, index=True)


class RunDependency(Base):
    """`run_id` needs checkpoint `checkpoint` ("final" or "frame=N") of `depends_on_run_id`."""

    __tablename__ = "run_dependencies"
    run_id: Mapped[str] = mapped_column(ForeignKey("runs.run_id"), primary_key=True)
    depends_on_run_id: Mapped[str] = mapped_column(ForeignKey("runs.run_id"), primary_key=True, index=True)
    checkpoint: Mapped[str] = mapped_column(String(100), primary_key=True)


class Attempt(Base):
    """One claim of a run: where and how it ran, and how it ended."""

    __tablename__ = "attempts"
    __table_args__ = (UniqueConstraint("run_id", "number"),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    run_id: Mapped[str] = mapped_column(ForeignKey("runs.run_id"))
    number: Mapped[int] = mapped_column(Integer)  # 1, 2, ... per run
    owner: Mapped[str] = mapped_column(String(200))  # the scheduler that claimed it
    host: Mapped[str | None] = mapped_column(String(200))
    device: Mapped[str | None] = mapped_column(String(200))
    # what trained: fp32 | bf16 (config auto resolved)
    precision: Mapped[str | None] = mapped_column(String(10))
    # torch threads it trained with (bf16 sums differ across thread counts)
    torch_threads: Mapped[int | None] = mapped_column(Integer)
    # update kernels it trained with: plain | cpu (run setting auto resolved)
    kernels: Mapped[str | None] = mapped_column(String(10))
    library_versions: Mapped[str | None] = mapped_column(Text)  # JSON {package: version}
    code_version: Mapped[str | None] = mapped_column(String(200))  # git describe
    started_at: Mapped[float] = mapped_column(Float)
    ended_at: Mapped[float | None] = mapped_column(Float)
    outcome: Mapped[str] = mapped_column(String(20), index=True)
    error: Mapped[str | None] = mapped_column(Text)
    frames_per_second: Mapped[float | None] = mapped_column(Float)
    wall_seconds: Mapped[float | None] = mapped_column(Float)
    resumed_from_frame: Mapped[int | None] = mapped_column(Integer)
    frames_done: Mapped[int | None] = mapped_column(Integer)  # the last frame this attempt reached


class Episode(Base):
    __tablename__ = "episodes"
    attempt_id: Mapped[int] = mapped_column(ForeignKey("attempts.id"), primary_key=True)
    episode: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[str] = mapped_column(ForeignKey("runs.run_id"))
    frame: Mapped[int] = mapped_column(Integer)
    step: Mapped[int] = mapped_column(Integer)
    reward: Mapped[float | None] = mapped_column(Float)
    length: Mapped[int] = mapped_column(Integer)
    nonfinite: Mapped[int | None] = mapped_column(Integer)


class EvalEpisode(Base):
    """One evaluation episode (an EvalRecord becomes one row per episode)."""

    __tablename__ = "eval_episodes"
    attempt_id: Mapped[int] = mapped_column(ForeignKey("attempts.id"), primary_key=True)
    frame: Mapped[int] = mapped_column(Integer, primary_key=True)
    episode: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[str] = mapped_column(ForeignKey("runs.run_id"))
    step: Mapped[int] = mapped_column(Integer)
    episode_return: Mapped[float | None] = mapped_column(Float)
    random_action_prob: Mapped[float] = mapped_column(Float)
    nonfinite: Mapped[int | None] = mapped_column(Integer)


class Evaluation(Base):
    """One evaluation's summary (its episodes' mean), computed by the database from eval_episodes.

    Written in the same transaction as the episodes (attempts.summarise_evaluations), so curves
    and final results read one row per evaluation, not one per episode.
    """

    __tablename__ = "evaluations"
    attempt_id: Mapped[int] = mapped_column(ForeignKey("attempts.id"), primary_key=True)
    frame: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[str] = mapped_column(ForeignKey("runs.run_id"))
    step: Mapped[int] = mapped_column(Integer)
    episodes: Mapped[int] = mapped_column(Integer)
    mean_return: Mapped[float | None] = mapped_column(Float)  # NULL: not finite (see nonfinite)
    random_action_prob: Mapped[float] = mapped_column(Float)
    nonfinite: Mapped[int | None] = mapped_column(Integer)


class Trace(Base):
    """One trace point (every K updates); one column per TraceRecord metric."""

    __tablename__ = "traces"
    attempt_id: Mapped[int] = mapped_column(ForeignKey("attempts.id"), primary_key=True)
    update_index: Mapped[int] = mapped_column(Integer, primary_key=True)  # TraceRecord.update
    run_id: Mapped[str] = mapped_column(ForeignKey("runs.run_id"))
    frame: Mapped[int] = mapped_column(Integer)
    step: Mapped[int] = mapped_column(Integer)
    actor_grad_norm: Mapped[float | None] = mapped_column(Float)
    actor_grad_norm_clipped: Mapped[float | None] = mapped_column(Float)
    critic_grad_norm: Mapped[float | None] = mapped_column(Float)
    encoder_grad_norm: Mapped[float | None] = mapped_column(Float)
    mean_abs_action: Mapped[float | None] = mapped_column(Float)
    pre_tanh_norm: Mapped[float | None] = mapped_column(Float)
    actor_weight_norm: Mapped[float | None] = mapped_column(Float)
    mean_q: Mapped[float | None] = mapped_column(Float)
    q_change: Mapped[float | None] = mapped_column(Float)
    nonzero_q_target_frac: Mapped[float | None] = mapped_column(Float)
    nonzero_reward_frac: Mapped[float | None] = mapped_column(Float)
    critic_loss: Mapped[float | None] = mapped_column(Float)
    actor_loss: Mapped[float | None] = mapped_column(Float)
    ssl_loss: Mapped[float | None] = mapped_column(Float)
    lr: Mapped[float | None] = mapped_column(Float)
    nonfinite: Mapped[int | None] = mapped_column(Integer)


class Checkpoint(Base):
    __tablename__ = "checkpoints"
    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    attempt_id: Mapped[int] = mapped_column(ForeignKey("attempts.id"), index=True)
    run_id: Mapped[str] = mapped_column(ForeignKey("runs.run_id"), index=True)
    frame: Mapped[int] = mapped_column(Integer)
    path: Mapped[str] = mapped_column(Text)
    resumable: Mapped[bool] = mapped_column(Boolean)
    created_at: Mapped[float] = mapped_column(Float)


Index("ix_runs_status_created", Run.status, Run.created_at)
Index("ix_attempts_run_id", Attempt.run_id)

assert tuple(c for c in Trace.__table__.c.keys() if c in TRACE_METRICS) == TRACE_METRICS, "traces drifted"
