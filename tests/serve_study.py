"""A small study written through the real store, for the web view's tests: two methods x two seeds
done (evaluations of two episodes, traces, a checkpoint), one failed, one diverged, one running
under a live lease and one queued."""

from __future__ import annotations

import math

from agents.records import EpisodeRecord, EvalRecord, TraceRecord
from tests.store_runs import tiny_run
from varstudy.store import Store

STUDY = "web"
HALF = "web-half"  # the baseline's two done runs and a method none of whose runs has finished
FRAMES = (0, 2000, 4000, 6000, 8000)


def trace(frame: int, update: int, level: float) -> TraceRecord:
    return TraceRecord(frame, frame // 2, update, 1.0 + level, 1.0, 2.0, 0.5, 0.3 + level / 10, 1.5, 10.0,
                       5.0 + level, 0.1, 0.9, 0.5, 0.2, -1.0, math.nan, 1e-4)


def populate(url: str) -> dict[str, str]:
    """Write the study (and HALF); returns {role: run_id} (done runs 'baseline-0'... and 'failed',
    'diverged', 'running', 'queued'; HALF's queued 'waiting')."""
    wider = {"combined": {"hidden_dim": 48}}  # another config: another run id
    runs = {f"{method}-{seed}": tiny_run(seed, method=method, **wider.get(method, {}))
            for method in ("baseline", "combined") for seed in (0, 1)}
    runs |= {"failed": tiny_run(2), "diverged": tiny_run(3), "running": tiny_run(4), "queued": tiny_run(5)}
    store = Store.open(url)
    try:
        store.submit(STUDY, "methods: {}\n", list(runs.values()))
        ids = {role: spec.run_id for role, spec in runs.items()}
        by_id = {run_id: role for role, run_id in ids.items()}
        claims = store.claim("tester", 600, limit=len(runs))
        for claim in claims:
            role = by_id[claim.run_id]
            if role == "queued":
                store.finish_attempt(claim.attempt_id, "stopped")
                continue
            base = 100.0 * (1 + (role.startswith("combined"))) + 10 * ("1" in role)
            reached = FRAMES if role != "running" else FRAMES[:2]
            store.write_records(claim.attempt_id, [
                *(EvalRecord(f, f // 2, (base * f / 8000, base * f / 8000 + 2.0)) for f in reached),
                *(EpisodeRecord(f, f // 2, i, base, 1000) for i, f in enumerate(reached[1:])),
                *(trace(f, i, base / 100) for i, f in enumerate(reached[1:])),
            ])
            if role == "running":
                continue
            if role in ("failed",):
                for attempt in range(3):
                    store.finish_attempt(claim.attempt_id, "failed", error="Traceback ...\nValueError: boom")
                    if attempt < 2:
                        claim = next(c for c in store.claim("tester", 600) if c.run_id == claim.run_id)
                continue
            store.add_checkpoint(claim.attempt_id, 8000, f"/artifacts/{claim.run_id}/final.pt", False)
            outcome = "diverged" if role == "diverged" else "done"
            error = "diverged: Q is nan" if outcome == "diverged" else None
            info = {"host": "testhost", "device": "cpu", "precision": "fp32", "torch_threads": 2}
            store.finish_attempt(claim.attempt_id, outcome, error=error, env_info=info)
        waiting = tiny_run(7, method="penalty", hidden_dim=40)
        store.submit(HALF, "methods: {}\n", [runs["baseline-0"], runs["baseline-1"], waiting])
        return ids | {"waiting": waiting.run_id}
    finally:
        store.close()
