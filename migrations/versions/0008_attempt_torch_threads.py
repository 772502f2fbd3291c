"""attempts.torch_threads: the torch threads an attempt trained with.

A run in bf16 (and any run whose matrix products split their sums across threads) gives other
numbers under another thread count, so "same seeds, same device, same numbers" needs the thread
count beside the device and the precision to say whether two attempts should agree. Workers set it
from the run's whole CPUs (`--cpus-per-run`). Attempts made before this revision have NULL.

Revision ID: 0008_attempt_torch_threads
Revises: 0007_study_settings
Create Date: 2026-12-20
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0008_attempt_torch_threads"
down_revision = "0007_study_settings"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("attempts") as batch:
        batch.add_column(sa.Column("torch_threads", sa.Integer(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("attempts") as batch:
        batch.drop_column("torch_threads")
