"""Rename traces.update to traces.update_index: UPDATE is an SQL keyword, so `SELECT update FROM traces`
was a syntax error on SQLite and every query had to quote the column.

Revision ID: 0004_trace_update_index
Revises: 0003_evaluations
Create Date: 2026-12-14
"""

from __future__ import annotations

from alembic import op

revision = "0004_trace_update_index"
down_revision = "0003_evaluations"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.execute('ALTER TABLE traces RENAME COLUMN "update" TO update_index')  # SQLite >= 3.25 and PostgreSQL


def downgrade() -> None:
    op.execute('ALTER TABLE traces RENAME COLUMN update_index TO "update"')
