"""alembic environment: run migrations on the connection varstudy hands over (varstudy/store/migrate.py).

SQLite cannot ALTER most things, so operations render as batch (copy-and-move) there, as optuna's
`_rdb/alembic/env.py` does.
"""

from __future__ import annotations

from alembic import context
from sqlalchemy import Connection

from varstudy.store.models import Base


def run_on(connection: Connection) -> None:
    context.configure(
        connection=connection,
        target_metadata=Base.metadata,
        render_as_batch=connection.dialect.name == "sqlite",
        compare_type=True,
    )
    with context.begin_transaction():
        context.run_migrations()


connection = context.config.attributes.get("connection")
if connection is None:
    raise RuntimeError("run migrations through `varstudy db upgrade` (varstudy/store/migrate.py)")
run_on(connection)
