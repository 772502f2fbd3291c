"""Evaluation summaries: one row per evaluation (its episodes' mean), so curves read 10x fewer rows.

Creates `evaluations`, fills it from the existing `eval_episodes` (a data migration: the SQL is
written out here, frozen, not imported from the models), and rebuilds the views on it. A mean
is non-finite when an episode is: NaN if any is NaN or both infinities occur, else that infinity
(stored as NULL with the `nonfinite` code of varstudy/store/records.py).

Revision ID: 0003_evaluations
Revises: 0002_views
Create Date: 2026-12-14
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0003_evaluations"
down_revision = "0002_views"
branch_labels = None
depends_on = None

FLAG = "SUM(CASE WHEN nonfinite = {} THEN 1 ELSE 0 END)"
FILL = f"""
INSERT INTO evaluations (attempt_id, run_id, frame, step, episodes, mean_return, random_action_prob,
                         nonfinite)
SELECT attempt_id, MIN(run_id), frame, MIN(step), COUNT(*),
       CASE WHEN COUNT(nonfinite) = 0 THEN AVG(episode_return) END,
       MIN(random_action_prob),
       CASE WHEN COUNT(nonfinite) = 0 THEN NULL
            WHEN {FLAG.format(1)} > 0 OR ({FLAG.format(2)} > 0 AND {FLAG.format(3)} > 0) THEN 1
            WHEN {FLAG.format(2)} > 0 THEN 2 ELSE 3 END
FROM eval_episodes GROUP BY attempt_id, frame
"""
LABELS = (
    "r.run_id, r.method, r.variant, r.task, r.kind, r.seed, r.init_seed, r.data_seed, r.random_action_prob"
)
EVAL_MEANS = f"""
CREATE VIEW eval_means AS
SELECT {LABELS}, v.frame, v.episodes, v.mean_return
FROM runs r JOIN evaluations v ON v.attempt_id = r.visible_attempt_id
"""
FINAL_EVALS = f"""
CREATE VIEW final_evals AS
SELECT {LABELS}, v.frame, v.episodes, v.mean_return
FROM runs r JOIN evaluations v ON v.attempt_id = r.visible_attempt_id
WHERE v.frame = (SELECT MAX(x.frame) FROM evaluations x WHERE x.attempt_id = r.visible_attempt_id)
"""


def upgrade() -> None:
    op.create_table(
        "evaluations",
        sa.Column("attempt_id", sa.Integer(), nullable=False),
        sa.Column("frame", sa.Integer(), nullable=False),
        sa.Column("run_id", sa.String(length=64), nullable=False),
        sa.Column("step", sa.Integer(), nullable=False),
        sa.Column("episodes", sa.Integer(), nullable=False),
        sa.Column("mean_return", sa.Float(), nullable=True),
        sa.Column("random_action_prob", sa.Float(), nullable=False),
        sa.Column("nonfinite", sa.Integer(), nullable=True),
        sa.ForeignKeyConstraint(
            ["attempt_id"], ["attempts.id"], name=op.f("fk_evaluations_attempt_id_attempts")
        ),
        sa.ForeignKeyConstraint(["run_id"], ["runs.run_id"], name=op.f("fk_evaluations_run_id_runs")),
        sa.PrimaryKeyConstraint("attempt_id", "frame", name=op.f("pk_evaluations")),
    )
    op.execute(FILL)
    op.execute("DROP VIEW final_evals")
    op.execute("DROP VIEW eval_means")
    op.execute(EVAL_MEANS)
    op.execute(FINAL_EVALS)


def downgrade() -> None:
    op.execute("DROP VIEW final_evals")
    op.execute("DROP VIEW eval_means")
    op.execute(_OLD_EVAL_MEANS)
    op.execute(_OLD_FINAL_EVALS)
    op.drop_table("evaluations")


# The 0002 views, written out again (a migration never imports another one).
_OLD_LABELS = LABELS
_OLD_EVAL_MEANS = f"""
CREATE VIEW eval_means AS
SELECT {_OLD_LABELS}, e.frame, COUNT(*) AS episodes, AVG(e.episode_return) AS mean_return
FROM runs r JOIN eval_episodes e ON e.attempt_id = r.visible_attempt_id
GROUP BY r.run_id, e.frame
"""
_OLD_FINAL_EVALS = f"""
CREATE VIEW final_evals AS
SELECT {_OLD_LABELS}, e.frame, COUNT(*) AS episodes, AVG(e.episode_return) AS mean_return
FROM runs r JOIN eval_episodes e ON e.attempt_id = r.visible_attempt_id
WHERE e.frame = (SELECT MAX(x.frame) FROM eval_episodes x WHERE x.attempt_id = r.visible_attempt_id)
GROUP BY r.run_id, e.frame
"""
