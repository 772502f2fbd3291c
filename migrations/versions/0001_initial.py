"""The initial schema: studies, runs (the queue), membership, dependencies, attempts and records.

Revision ID: 0001_initial
Revises:
Create Date: 2026-12-14
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = '0001_initial'
down_revision = None
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table('runs',
    sa.Column('run_id', sa.String(length=64), nullable=False),
    sa.Column('method', sa.String(length=200), nullable=False),
    sa.Column('variant', sa.String(length=200), nullable=False),
    sa.Column('task', sa.String(length=200), nullable=False),
    sa.Column('kind', sa.String(length=20), nullable=False),
    sa.Column('obs', sa.String(length=20), nullable=False),
    sa.Column('lr', sa.Float(), nullable=False),
    sa.Column('seed', sa.Integer(), nullable=False),
    sa.Column('init_seed', sa.Integer(), nullable=False),
    sa.Column('data_seed', sa.Integer(), nullable=False),
    sa.Column('random_action_prob', sa.Float(), nullable=False),
    sa.Column('budget_frames', sa.Integer(), nullable=False),
    sa.Column('config', sa.Text(), nullable=False),
    sa.Column('status', sa.String(length=20), nullable=False),
    sa.Column('attempts', sa.Integer(), nullable=False),
    sa.Column('failures', sa.Integer(), nullable=False),
    sa.Column('max_attempts', sa.Integer(), nullable=False),
    sa.Column('lease_owner', sa.String(length=200), nullable=True),
    sa.Column('lease_expires_at', sa.Float(), nullable=True),
    sa.Column('visible_attempt_id', sa.Integer(), nullable=True),
    sa.Column('error', sa.Text(), nullable=True),
    sa.Column('created_at', sa.Float(), nullable=False),
    sa.Column('started_at', sa.Float(), nullable=True),
    sa.Column('ended_at', sa.Float(), nullable=True),
    sa.Column('frames_done', sa.Integer(), nullable=False),
    sa.Column('wall_seconds', sa.Float(), nullable=False),
    sa.PrimaryKeyConstraint('run_id', name=op.f('pk_runs'))
    )
    with op.batch_alter_table('runs', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_runs_lease_owner'), ['lease_owner'], unique=False)
        batch_op.create_index('ix_runs_status_created', ['status', 'created_at'], unique=False)
        batch_op.create_index(batch_op.f('ix_runs_visible_attempt_id'), ['visible_attempt_id'], unique=False)

    op.create_table('studies',
    sa.Column('name', sa.String(length=200), nullable=False),
    sa.Column('spec_text', sa.Text(), nullable=False),
    sa.Column('created_at', sa.Float(), nullable=False),
    sa.PrimaryKeyConstraint('name', name=op.f('pk_studies'))
    )
    op.create_table('attempts',
    sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
    sa.Column('run_id', sa.String(length=64), nullable=False),
    sa.Column('number', sa.Integer(), nullable=False),
    sa.Column('owner', sa.String(length=200), nullable=False),
    sa.Column('host', sa.String(length=200), nullable=True),
    sa.Column('device', sa.String(length=200), nullable=True),
    sa.Column('library_versions', sa.Text(), nullable=True),
    sa.Column('code_version', sa.String(length=200), nullable=True),
    sa.Column('started_at', sa.Float(), nullable=False),
    sa.Column('ended_at', sa.Float(), nullable=True),
    sa.Column('outcome', sa.String(length=20), nullable=False),
    sa.Column('error', sa.Text(), nullable=True),
    sa.Column('frames_per_second', sa.Float(), nullable=True),
    sa.Column('wall_seconds', sa.Float(), nullable=True),
    sa.Column('resumed_from_frame', sa.Integer(), nullable=True),
    sa.ForeignKeyConstraint(['run_id'], ['runs.run_id'], name=op.f('fk_attempts_run_id_runs')),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_attempts')),
    sa.UniqueConstraint('run_id', 'number', name=op.f('uq_attempts_run_id_number'))
    )
    with op.batch_alter_table('attempts', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_attempts_outcome'), ['outcome'], unique=False)
        batch_op.create_index('ix_attempts_run_id', ['run_id'], unique=False)

    op.create_table(
        "run_dependencies",
        sa.Column("run_id", sa.String(length=64), nullable=False),
        sa.Column("depends_on_run_id", sa.String(length=64), nullable=False),
        sa.Column("checkpoint", sa.String(length=100), nullable=False),
        sa.ForeignKeyConstraint(
            ["depends_on_run_id"], ["runs.run_id"], name=op.f("fk_run_dependencies_depends_on_run_id_runs")
        ),
        sa.ForeignKeyConstraint(["run_id"], ["runs.run_id"], name=op.f("fk_run_dependencies_run_id_runs")),
        sa.PrimaryKeyConstraint(
            "run_id", "depends_on_run_id", "checkpoint", name=op.f("pk_run_dependencies")
        ),
    )
    with op.batch_alter_table('run_dependencies', schema=None) as batch_op:
        batch_op.create_index(
            batch_op.f("ix_run_dependencies_depends_on_run_id"), ["depends_on_run_id"], unique=False
        )

    op.create_table('study_runs',
    sa.Column('study', sa.String(length=200), nullable=False),
    sa.Column('run_id', sa.String(length=64), nullable=False),
    sa.ForeignKeyConstraint(['run_id'], ['runs.run_id'], name=op.f('fk_study_runs_run_id_runs')),
    sa.ForeignKeyConstraint(['study'], ['studies.name'], name=op.f('fk_study_runs_study_studies')),
    sa.PrimaryKeyConstraint('study', 'run_id', name=op.f('pk_study_runs'))
    )
    with op.batch_alter_table('study_runs', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_study_runs_run_id'), ['run_id'], unique=False)

    op.create_table('checkpoints',
    sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
    sa.Column('attempt_id', sa.Integer(), nullable=False),
    sa.Column('run_id', sa.String(length=64), nullable=False),
    sa.Column('frame', sa.Integer(), nullable=False),
    sa.Column('path', sa.Text(), nullable=False),
    sa.Column('resumable', sa.Boolean(), nullable=False),
    sa.Column('created_at', sa.Float(), nullable=False),
    sa.ForeignKeyConstraint(['attempt_id'], ['attempts.id'], name=op.f('fk_checkpoints_attempt_id_attempts')),
    sa.ForeignKeyConstraint(['run_id'], ['runs.run_id'], name=op.f('fk_checkpoints_run_id_runs')),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_checkpoints'))
    )
    with op.batch_alter_table('checkpoints', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_checkpoints_attempt_id'), ['attempt_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_checkpoints_run_id'), ['run_id'], unique=False)

    op.create_table('episodes',
    sa.Column('attempt_id', sa.Integer(), nullable=False),
    sa.Column('episode', sa.Integer(), nullable=False),
    sa.Column('run_id', sa.String(length=64), nullable=False),
    sa.Column('frame', sa.Integer(), nullable=False),
    sa.Column('step', sa.Integer(), nullable=False),
    sa.Column('reward', sa.Float(), nullable=True),
    sa.Column('length', sa.Integer(), nullable=False),
    sa.Column('nonfinite', sa.Integer(), nullable=True),
    sa.ForeignKeyConstraint(['attempt_id'], ['attempts.id'], name=op.f('fk_episodes_attempt_id_attempts')),
    sa.ForeignKeyConstraint(['run_id'], ['runs.run_id'], name=op.f('fk_episodes_run_id_runs')),
    sa.PrimaryKeyConstraint('attempt_id', 'episode', name=op.f('pk_episodes'))
    )
    op.create_table(
        "eval_episodes",
        sa.Column("attempt_id", sa.Integer(), nullable=False),
        sa.Column("frame", sa.Integer(), nullable=False),
        sa.Column("episode", sa.Integer(), nullable=False),
        sa.Column("run_id", sa.String(length=64), nullable=False),
        sa.Column("step", sa.Integer(), nullable=False),
        sa.Column("episode_return", sa.Float(), nullable=True),
        sa.Column("random_action_prob", sa.Float(), nullable=False),
        sa.Column("nonfinite", sa.Integer(), nullable=True),
        sa.ForeignKeyConstraint(
            ["attempt_id"], ["attempts.id"], name=op.f("fk_eval_episodes_attempt_id_attempts")
        ),
        sa.ForeignKeyConstraint(["run_id"], ["runs.run_id"], name=op.f("fk_eval_episodes_run_id_runs")),
        sa.PrimaryKeyConstraint("attempt_id", "frame", "episode", name=op.f("pk_eval_episodes")),
    )
    op.create_table('traces',
    sa.Column('attempt_id', sa.Integer(), nullable=False),
    sa.Column('update', sa.Integer(), nullable=False),
    sa.Column('run_id', sa.String(length=64), nullable=False),
    sa.Column('frame', sa.Integer(), nullable=False),
    sa.Column('step', sa.Integer(), nullable=False),
    sa.Column('actor_grad_norm', sa.Float(), nullable=True),
    sa.Column('actor_grad_norm_clipped', sa.Float(), nullable=True),
    sa.Column('critic_grad_norm', sa.Float(), nullable=True),
    sa.Column('encoder_grad_norm', sa.Float(), nullable=True),
    sa.Column('mean_abs_action', sa.Float(), nullable=True),
    sa.Column('pre_tanh_norm', sa.Float(), nullable=True),
    sa.Column('actor_weight_norm', sa.Float(), nullable=True),
    sa.Column('mean_q', sa.Float(), nullable=True),
    sa.Column('q_change', sa.Float(), nullable=True),
    sa.Column('nonzero_q_target_frac', sa.Float(), nullable=True),
    sa.Column('nonzero_reward_frac', sa.Float(), nullable=True),
    sa.Column('critic_loss', sa.Float(), nullable=True),
    sa.Column('actor_loss', sa.Float(), nullable=True),
    sa.Column('ssl_loss', sa.Float(), nullable=True),
    sa.Column('lr', sa.Float(), nullable=True),
    sa.Column('nonfinite', sa.Integer(), nullable=True),
    sa.ForeignKeyConstraint(['attempt_id'], ['attempts.id'], name=op.f('fk_traces_attempt_id_attempts')),
    sa.ForeignKeyConstraint(['run_id'], ['runs.run_id'], name=op.f('fk_traces_run_id_runs')),
    sa.PrimaryKeyConstraint('attempt_id', 'update', name=op.f('pk_traces'))
    )


def downgrade() -> None:
    op.drop_table('traces')
    op.drop_table('eval_episodes')
    op.drop_table('episodes')
    with op.batch_alter_table('checkpoints', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_checkpoints_run_id'))
        batch_op.drop_index(batch_op.f('ix_checkpoints_attempt_id'))

    op.drop_table('checkpoints')
    with op.batch_alter_table('study_runs', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_study_runs_run_id'))

    op.drop_table('study_runs')
    with op.batch_alter_table('run_dependencies', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_run_dependencies_depends_on_run_id'))

    op.drop_table('run_dependencies')
    with op.batch_alter_table('attempts', schema=None) as batch_op:
        batch_op.drop_index('ix_attempts_run_id')
        batch_op.drop_index(batch_op.f('ix_attempts_outcome'))

    op.drop_table('attempts')
    op.drop_table('studies')
    with op.batch_alter_table('runs', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_runs_visible_attempt_id'))
        batch_op.drop_index('ix_runs_status_created')
        batch_op.drop_index(batch_op.f('ix_runs_lease_owner'))

    op.drop_table('runs')
