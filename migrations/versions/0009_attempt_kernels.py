"""attempts.kernels: the update kernels an attempt trained with, beside its precision and threads.

The worker setting `kernels` (auto, plain or cpu) picks how the agent's update is computed: the
modules' own forward passes (plain) or fused CPU kernels over the same parameters (cpu). Both
compute the same update, to rounding, so two attempts that should agree to the bit need the same
kernels as well as the same device, precision and thread count. Workers record the kernels they
trained with (`plain` or `cpu`, never `auto`). Attempts made before this revision have NULL.

Revision ID: 0009_attempt_kernels
Revises: 0008_attempt_torch_threads
Create Date: 2026-12-21
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0009_attempt_kernels"
down_revision = "0008_attempt_torch_threads"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("attempts") as batch:
        batch.add_column(sa.Column("kernels", sa.String(10), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("attempts") as batch:
        batch.drop_column("kernels")
