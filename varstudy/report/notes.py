"""What a report says about the runs it could not use: methods with no finished run, studies with none.

A table is built from finished runs (done or diverged: they have evaluations); a method whose runs
all failed, were cancelled or have not finished would otherwise vanish from it without a word.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import pandas as pd

from varstudy.vocabulary import COMPLETED, IN_PROGRESS


class ReadStudy(Protocol):
    """What the notes need of a study as a report read it (report.data.StudyData is one): this module
    imports nothing of the report, so the report's modules import it without a circle."""

    @property
    def runs(self) -> pd.DataFrame | None: ...

    @property
    def in_progress(self) -> bool: ...


def _counts(runs: pd.DataFrame) -> str:
    counts = runs["status"].value_counts()
    return ", ".join(f"{n} {status}" for status, n in sorted(counts.items()))


def left_out_notes(runs: pd.DataFrame | None, shown: Sequence[str] = COMPLETED) -> tuple[str, ...]:
    """One note per method none of whose runs finished, and per task of another method where none of
    the method's runs on it finished, with those runs' statuses: no cell vanishes without a word.
    `shown`: the statuses whose runs the report shows (--in-progress shows unfinished ones too)."""
    if runs is None or runs.empty or "status" not in runs.columns:
        return ()
    runs = runs.drop_duplicates("run_id")
    notes = []
    for method, group in runs.groupby("method", sort=True):
        if not group["status"].isin(shown).any():
            notes.append(
                f"method {method!r} is left out: none of its {len(group)} runs finished ({_counts(group)})"
            )
            continue
        for task, cell in group.groupby("task", sort=True):
            if not cell["status"].isin(shown).any():
                notes.append(
                    f"method {method!r} on {task} is left out: none of its {len(cell)} runs there finished "
                    f"({_counts(cell)})"
                )
    return tuple(notes)


def shown_notes(data: ReadStudy) -> tuple[str, ...]:
    """`left_out_notes` of a study as the report read it (with --in-progress, unfinished runs are shown)."""
    return left_out_notes(data.runs, (*COMPLETED, *IN_PROGRESS) if data.in_progress else COMPLETED)


def nothing_finished(study: str, runs: pd.DataFrame | None) -> str:
    """Why a study has nothing to report: every run failed or was cancelled, or none has finished yet."""
    if runs is None or runs.empty or "status" not in runs.columns:
        return f"study {study!r} has no evaluations yet"
    runs = runs.drop_duplicates("run_id")
    if runs["status"].isin(("failed", "cancelled")).all():
        return (
            f"study {study!r}: all {len(runs)} runs failed or were cancelled ({_counts(runs)}); nothing to "
            f"report (see `varstudy runs --study {study} --status failed`, "
            f"requeue with `varstudy retry {study}`)"
        )
    return f"study {study!r} has no evaluations yet ({_counts(runs)})"
