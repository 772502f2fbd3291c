"""attempts.precision: the precision that actually trained the attempt (fp32 or bf16).

A run's config may say `precision: auto`, which resolves to bf16 only on a device with native bf16
(agents/precision.py); the config, and so the run's id, keeps `auto`, and the attempt records what
the machine gave. Attempts made before this revision have NULL.

Revision ID: 0006_attempt_precision
Revises: 0005_lost_attempts
Create Date: 2026-12-15
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0006_attempt_precision"
down_revision = "0005_lost_attempts"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("attempts") as batch:
        batch.add_column(sa.Column("precision", sa.String(10), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("attempts") as batch:
        batch.drop_column("precision")
