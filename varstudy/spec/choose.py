"""Rules that choose a pretrain study's encoder source among another study's finished runs.

The paper: "For each task, we pick a run with above-average final performance and use its
convolutional weights at episode 500." Which run is above average is known only once the source
study's runs are done, while a run's id is fixed when it is queued. So a rule is resolved when the
pretrain runs are queued (`varstudy submit`, `varstudy expand --db`): every candidate finished, the
rule picks one, and the pretrain run depends on that run (run_dependencies holds the choice, and the
chosen id is part of the pretrain run's content hash). The choice is a pure function of stored
results, so submitting the study again gives the same run ids. Until the candidates are finished the
pretrain runs are not queued (SourcePending says why); the study's other runs are.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from varstudy.vocabulary import SETTLED

RULES = {
    "smallest-above-mean": "the run whose final return is the smallest above the mean of the task's "
                           "finished runs (ties: the lowest seed)",
}


class SourcePending(Exception):
    """The rule cannot choose yet (candidates still queued or running, or not in the database)."""


class SourceError(Exception):
    """The rule cannot choose at all (no finished run has a score, the chosen one lacks the checkpoint)."""


@dataclass(frozen=True, slots=True)
class Candidate:
    """One source run as the database holds it: `final_return` is its last evaluation's mean (None
    without a finite one), `status` None when the run is not in the database."""

    run_id: str
    seed: int
    status: str | None
    final_return: float | None


@dataclass(frozen=True, slots=True)
class Choice:
    """The chosen run and why: its final return and the mean it is above."""

    run_id: str
    seed: int
    final_return: float
    mean: float
    rule: str


def choose(rule: str, candidates: Sequence[Candidate], what: str) -> Choice:
    """Apply `rule` to every candidate of one task; `what` names them in messages ("verify's baseline
    runs of walker_walk"). Only `done` runs with a finite final return are scored (as the tables score)."""
    if rule not in RULES:
        raise SourceError(f"unknown rule {rule!r}; expected one of {', '.join(RULES)}")
    missing = [c for c in candidates if c.status is None]
    if missing:
        raise SourcePending(f"{len(missing)} of {len(candidates)} of {what} are not in the database yet")
    waiting = [c for c in candidates if c.status not in SETTLED]
    if waiting:
        raise SourcePending(f"{len(waiting)} of {len(candidates)} of {what} are not finished "
                            f"({', '.join(sorted({str(c.status) for c in waiting}))})")
    scored = [c for c in candidates if c.status == "done" and c.final_return is not None
              and math.isfinite(c.final_return)]
    if not scored:
        raise SourceError(f"none of {what} finished with a finite final return")
    return _smallest_above_mean(scored, rule)


def _smallest_above_mean(scored: Sequence[Candidate], rule: str) -> Choice:
    mean = sum(c.final_return for c in scored) / len(scored)  # type: ignore[misc]
    above = [c for c in scored if c.final_return > mean]  # type: ignore[operator]
    pool = above or scored  # every run equal: none is above, take the best (all are)
    best = min(pool, key=lambda c: (c.final_return, c.seed)) if above else max(
        pool, key=lambda c: (c.final_return, -c.seed))
    return Choice(best.run_id, best.seed, float(best.final_return), mean, rule)  # type: ignore[arg-type]


def candidates_from(
    results: Mapping[str, tuple[str, float | None]], seeds: Mapping[str, int]
) -> list[Candidate]:
    """Candidates from {run_id: (status, final_return)} as read from the store; ids absent there are
    not in the database (status None)."""
    out = []
    for run_id, seed in seeds.items():
        status, final = results.get(run_id, (None, None))
        out.append(Candidate(run_id, seed, status, final))
    return out
