"""How tests/store_assets/0001_initial.db was made (run once, at schema revision 0001_initial).

A tiny database of the first released schema: one study of two runs, one done (with an evaluation,
an episode, a trace and a final checkpoint), one queued. test_store_upgrade.py upgrades a copy of it
and keeps using it, so every later migration is tested on real old data (optuna's upgrade assets).
Run from the repository root: `PYTHONPATH=. python tests/store_assets/make_0001_initial.py`.
Rerunning this with a later schema would not reproduce the asset; keep the committed file.
"""

from __future__ import annotations

import math
import sqlite3
import sys
from pathlib import Path

from agents.records import EpisodeRecord, EvalRecord, TraceRecord
from tests.store_runs import tiny_run
from varstudy.store import attempts, migrate, queue
from varstudy.store.engine import make_engine
from varstudy.store.models import TRACE_METRICS
from varstudy.store.session import session_scope


def main(path: Path) -> None:
    path.unlink(missing_ok=True)
    engine = make_engine(f"sqlite:///{path}")
    migrate.upgrade(engine, "0001_initial")
    with session_scope(engine, write=True) as session:
        queue.submit(session, "old", "methods: {baseline: {}}\n", [tiny_run(0), tiny_run(1)], 3)
        [claim] = [won.claim() for won in queue.claim_runs(session, "old-scheduler", 60, 1)]
        trace = TraceRecord(4000, 2000, 0, **{m: 0.5 for m in TRACE_METRICS} | {"ssl_loss": math.nan})
        attempts.write_records(session, claim.attempt_id, [
            EvalRecord(0, 0, (10.0, 20.0)), EvalRecord(8000, 4000, (30.0, 50.0)),
            EpisodeRecord(1000, 500, 0, 12.5, 1000), trace])
        attempts.add_checkpoint(session, claim.attempt_id, 8000, "/old/final.pt", False)
        queue.finish_attempt(session, claim.attempt_id, "done", None, {"host": "old-host"})
    engine.dispose()
    connection = sqlite3.connect(path, isolation_level=None)
    connection.execute("PRAGMA journal_mode=DELETE")  # one self-contained file, no -wal beside it
    connection.execute("VACUUM")
    connection.close()


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).with_name("0001_initial.db"))
