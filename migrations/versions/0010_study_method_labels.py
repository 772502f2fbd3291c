"""studies.method_labels: each method's label as the study's last submit resolved it ({method: label}, JSON).

Before this revision a report found a method's label (the row name in the paper's tables) by parsing
the experiments file text kept in studies.spec_text again, so what it showed depended on that
parser, and a report could not tell the labels a submit queued under from a later reading of the
file. Submit now stores the label of every method of the study (its `label:`, else its name), and a
resubmit replaces them. One JSON column beside studies.settings rather than a table: the mapping is
small, always read whole with its study, and replaced whole by a resubmit; SQL reads it with
json_each (SQLite) or json_each_text (PostgreSQL). Studies submitted before it have NULL, and a
report then parses their stored file text as before.

Revision ID: 0010_study_method_labels
Revises: 0009_attempt_kernels
Create Date: 2026-12-21
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0010_study_method_labels"
down_revision = "0009_attempt_kernels"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("studies") as batch:
        batch.add_column(sa.Column("method_labels", sa.Text(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("studies") as batch:
        batch.drop_column("method_labels")
