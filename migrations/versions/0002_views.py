"""Views that make SQL pleasant: evaluation means per run and frame, and each run's final evaluation.

Both read only each run's visible attempt (runs.visible_attempt_id: the attempt that completed as
done or diverged), so a crashed or retried attempt never shows. Non-finite returns are NULL in the
tables (see varstudy/store/records.py) and so are left out of the means.

Revision ID: 0002_views
Revises: 0001_initial
Create Date: 2026-12-14
"""

from __future__ import annotations

from alembic import op

revision = "0002_views"
down_revision = "0001_initial"
branch_labels = None
depends_on = None

RUN_LABELS = (
    "r.run_id, r.method, r.variant, r.task, r.kind, r.seed, r.init_seed, r.data_seed, r.random_action_prob"
)

EVAL_MEANS = f"""
CREATE VIEW eval_means AS
SELECT {RUN_LABELS}, e.frame, COUNT(*) AS episodes, AVG(e.episode_return) AS mean_return
FROM runs r JOIN eval_episodes e ON e.attempt_id = r.visible_attempt_id
GROUP BY r.run_id, e.frame
"""

FINAL_EVALS = f"""
CREATE VIEW final_evals AS
SELECT {RUN_LABELS}, e.frame, COUNT(*) AS episodes, AVG(e.episode_return) AS mean_return
FROM runs r JOIN eval_episodes e ON e.attempt_id = r.visible_attempt_id
WHERE e.frame = (SELECT MAX(x.frame) FROM eval_episodes x WHERE x.attempt_id = r.visible_attempt_id)
GROUP BY r.run_id, e.frame
"""


def upgrade() -> None:
    op.execute(EVAL_MEANS)
    op.execute(FINAL_EVALS)


def downgrade() -> None:
    op.execute("DROP VIEW final_evals")
    op.execute("DROP VIEW eval_means")
