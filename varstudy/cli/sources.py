"""The database side of a pretrain rule (varstudy.spec.choose): the source runs' results and checkpoints.

`expand` and `submit` both expand a study whose pretrain rule chooses among finished runs through
`expand_with_sources`; a SourceError rises to cli/errors.py (one line, exit 1)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any


class StoreSources:
    """`SourceResults` read through an open store (`Store.final_results`, `Store.checkpoint_path`)."""

    def __init__(self, store: Any) -> None:
        self.store = store

    def results(self, run_ids: Sequence[str]) -> Mapping[str, tuple[str, float | None]]:
        frame = self.store.final_results(run_ids)
        return {
            row.run_id: (row.status, None if not math.isfinite(row.mean_return) else float(row.mean_return))
            for row in frame.itertuples(index=False)
        }

    def has_checkpoint(self, run_id: str, checkpoint: str) -> bool:
        return self.store.checkpoint_path(run_id, checkpoint) is not None


def expand_with_sources(spec: Any, study: str, overrides: Any, store: Any, max_runs: int) -> Any:
    """The study's plan with its pretrain rules applied to the runs in `store` (read only)."""
    from varstudy.spec import expand

    return expand(spec, study, overrides, sources=StoreSources(store), max_runs=max_runs)
