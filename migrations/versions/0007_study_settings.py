"""studies.settings: how workers record the study's runs (agents.settings.RunSettings as JSON).

Before this revision the settings lay in a JSON file under the artifacts root, so a resume with
another `--artifacts` (or from another machine) silently used the defaults. Studies submitted
before it have NULL; `varstudy resume` then reads the old file when it is there, and says so
when it falls back to the defaults.

Revision ID: 0007_study_settings
Revises: 0006_attempt_precision
Create Date: 2026-12-20
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0007_study_settings"
down_revision = "0006_attempt_precision"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("studies") as batch:
        batch.add_column(sa.Column("settings", sa.Text(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("studies") as batch:
        batch.drop_column("settings")
