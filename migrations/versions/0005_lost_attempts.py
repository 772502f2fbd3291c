"""Lost attempts are counted apart from failures: `runs.losses` / `runs.max_losses`, `attempts.frames_done`.

A run's `failures` now count only attempts whose run raised (`failed`); an attempt lost to its
machine (worker process killed, artifacts folder full) counts in `losses`, capped by `max_losses`;
an attempt lost because its scheduler died (lease expired) counts in neither. `attempts.frames_done`
is the last frame an attempt reached, so throughput counts frames trained, not frames resumed.
Existing runs keep their `failures` (which may include old lost attempts) and start at 0 losses.

Revision ID: 0005_lost_attempts
Revises: 0004_trace_update_index
Create Date: 2026-12-15
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0005_lost_attempts"
down_revision = "0004_trace_update_index"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("runs") as batch:
        batch.add_column(sa.Column("losses", sa.Integer(), nullable=False, server_default="0"))
        batch.add_column(sa.Column("max_losses", sa.Integer(), nullable=False, server_default="3"))
    with op.batch_alter_table("attempts") as batch:
        batch.add_column(sa.Column("frames_done", sa.Integer(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("attempts") as batch:
        batch.drop_column("frames_done")
    with op.batch_alter_table("runs") as batch:
        batch.drop_column("max_losses")
        batch.drop_column("losses")
