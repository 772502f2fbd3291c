"""What the scheduler asks of a store: the queue and record calls it makes, as a Protocol.

varstudy.store.Store is the one implementation; the scheduler's modules (dispatch, execute, status,
heartbeat) are typed against this Protocol, so mypy checks each call they make and a store
with another backend (or a test's stand-in) knows what it must offer.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:
    import pandas as pd

    from agents.records import Record
    from agents.settings import RunSettings
    from varstudy.store.errors import StoreError
    from varstudy.store.queue import Claim, Ending
    from varstudy.store.summary import AttemptSpan, LeaseRow, StatusRow
    from varstudy.vocabulary import Outcome


class SchedulerStore(Protocol):
    """The calls of varstudy.store.Store that the scheduler makes."""

    def claim(self, owner: str, lease_seconds: float, limit: int = 1) -> list[Claim]: ...

    def heartbeat(self, owner: str, lease_seconds: float) -> None: ...

    def release(self, owner: str) -> int: ...

    def held_cancelled(self, owner: str) -> list[str]: ...

    def write_records(self, attempt_id: int, records: Sequence[Record]) -> None: ...

    def add_checkpoint(self, attempt_id: int, frame: int, path: str, resumable: bool) -> None: ...

    def finish_attempt(self, attempt_id: int, outcome: Outcome, *, error: str | None = None,
                       env_info: Mapping[str, object] | None = None,
                       records: Sequence[Record] = ()) -> None: ...

    def finish_attempts(self, endings: Sequence[Ending]) -> list[StoreError | None]: ...

    def carry_over(self, from_attempt: int, to_attempt: int, up_to_frame: int) -> dict[str, int]: ...

    def checkpoint_path(self, run_id: str, checkpoint: str) -> str | None: ...

    def latest_resumable_checkpoint(self, run_id: str) -> tuple[int, int, str] | None: ...

    def final_results(self, run_ids: Sequence[str]) -> pd.DataFrame: ...

    def study_settings(self, study: str) -> RunSettings | None: ...

    def load_runs(self, study: str | None = None, run_ids: Sequence[str] | None = None) -> pd.DataFrame: ...

    def status(self, study: str | None = None) -> list[StatusRow]: ...

    def leases(self, study: str | None = None) -> list[LeaseRow]: ...

    def attempt_spans(self, study: str | None = None) -> list[AttemptSpan]: ...
