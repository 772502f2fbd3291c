"""Which rows and columns each of the paper's tables has, and in what order.

A table's rows are the methods present in the study, ordered as in the paper (unknown methods after,
alphabetically); its columns are the tasks present, in the paper's order. Method names are matched
loosely (`both_pnorm`, `both pnorm` and `Both-PNorm` are the same method) through ALIASES, which
also know experiments.yaml's names (`self_supervised_10k`, `combined_ssl_ac`, ...). In the sparse and
critic-ablation tables the paper's "baseline" row is `combined`.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass

FIVE_TASKS = ("acrobot_swingup", "finger_turn_hard", "hopper_hop", "reacher_hard", "walker_walk")
SPARSE_TASKS = ("cartpole_swingup_sparse", "finger_turn_hard", "pendulum_swingup", "reacher_hard")

# canonical key -> accepted spellings (after `normalize`); the first spelling is the label.
ALIASES: dict[str, tuple[str, ...]] = {
    "baseline": ("baseline",),
    "penalty": ("penalty", "actionpenalty", "pretanhpenalty"),
    "actorpnorm": ("actor pnorm", "actorpnorm"),
    "bothpnorm": ("both pnorm", "bothpnorm"),
    "layernorm": ("layer norm", "layernorm"),
    "lrwarmup": ("lr warmup", "lrwarmup"),
    "gradclip1": ("grad clip 1", "gradclip1"),
    "gradclip10": ("grad clip 10", "gradclip10"),
    "spectral": ("spectral", "spectralnorm"),
    "scaledown": ("scale down", "scaledown"),
    "outputnorm": ("output norm", "outputnorm"),
    "ssl10k": ("self-supervised 10k", "selfsupervised10k", "ssl10k"),
    "ssl20k": ("self-supervised 20k", "selfsupervised20k", "ssl20k"),
    "pretrain": ("pretrain",),
    "pretrainsmalllr": ("pretrain + small lr", "pretrainsmalllr"),
    "combined": ("combined",),
    "combinedpp": ("combined++", "combinedpp", "combinedplusplus"),
    "sslac": ("ssl+ac", "sslac", "combinedsslac"),
    "sslnz": ("ssl+nz", "sslnz", "combinedsslnz"),
    "acnz": ("ac+nz", "acnz", "combinedacnz"),
    "nz": ("nz", "combinednz"),
    "ac": ("ac", "combinedac"),
    "ssl": ("ssl", "sslall", "combinedssl"),
    "sslnzac": ("ssl+nz+ac", "sslnzac", "combinedsslnzac"),
    "avgactor": ("avg actor", "avgactor"),
    "avgboth": ("avg both", "avgboth"),
    "avgcritic": ("avg critic", "avgcritic"),
}


@dataclass(frozen=True, slots=True)
class Layout:
    """One paper table: its method order, task order, and whether it has an average column."""

    name: str
    methods: tuple[str, ...]  # canonical keys, in the paper's order
    tasks: tuple[str, ...]
    average: bool = True
    # "lr" or "action_penalty": a column per value of that agent field, not per task
    columns_by: str | None = None
    same_as: tuple[tuple[str, str], ...] = ()  # (method key, the paper's row key it fills in this table)
    note: str = ""  # printed under the table


LAYOUTS: dict[str, Layout] = {
    "ideas": Layout(
        "ideas",
        (
            "baseline",
            "penalty",
            "actorpnorm",
            "bothpnorm",
            "layernorm",
            "lrwarmup",
            "gradclip1",
            "gradclip10",
            "spectral",
            "scaledown",
            "outputnorm",
        ),
        FIVE_TASKS,
    ),
    "features": Layout(
        "features", ("baseline", "ssl10k", "ssl20k", "pretrain", "pretrainsmalllr"), FIVE_TASKS
    ),
    "main": Layout("main", ("baseline", "combined", "combinedpp"), FIVE_TASKS),
    "sparse": Layout(
        "sparse",
        ("baseline", "combined", "sslac", "sslnz", "acnz", "nz", "ac", "ssl", "sslnzac"),
        SPARSE_TASKS,
        average=False,
        same_as=(("avgcritic", "ac"),),
        note="the paper's row 'baseline' of this table is combined; its 'ac' is avg critic (the same runs)",
    ),
    "critic-ablation": Layout(
        "critic-ablation",
        ("baseline", "combined", "avgactor", "avgboth", "avgcritic"),
        SPARSE_TASKS,
        note="the paper's row 'baseline' of this table is combined",
    ),
    "lr": Layout(
        "lr", ("baseline", "combined", "combinedpp"), ("walker_walk",), average=False, columns_by="lr"
    ),
    "high-lr": Layout("high-lr", ("baseline", "combined", "combinedpp"), FIVE_TASKS[:4]),
    # appendix "Tuning lambda": a column per action penalty lambda (the baseline's is 0), on hopper hop
    "tune-lambda": Layout(
        "tune-lambda", ("baseline", "penalty"), ("hopper_hop",), average=False, columns_by="action_penalty"
    ),
}
MEAN_STD_TABLES = tuple(LAYOUTS)


def normalize(name: str) -> str:
    """Lower-case alphanumerics only, with '++' kept as 'pp' (combined++ is not combined)."""
    return re.sub(r"[^a-z0-9]", "", name.lower().replace("++", "pp"))


def canonical(method: str) -> str:
    """The ALIASES key of a method name, or its normalized form when unknown."""
    key = normalize(method)
    for canon, spellings in ALIASES.items():
        if key in {normalize(s) for s in spellings}:
            return canon
    return key


def row_key(method: str, layout: Layout) -> str:
    """The paper's row a method fills in this table (its canonical key, or the row it is the same as)."""
    key = canonical(method)
    return dict(layout.same_as).get(key, key)


def paper_label(method: str, layout: Layout) -> str | None:
    """The paper's own label of the row where this table names it differently ('ac' for avg critic)."""
    key = canonical(method)
    return ALIASES[row_key(method, layout)][0] if key in dict(layout.same_as) else None


def order_methods(methods: Iterable[str], layout: Layout) -> list[str]:
    """The methods present, in the paper's order for this table; unknown ones after, alphabetically."""
    rank = {key: i for i, key in enumerate(layout.methods)}
    return sorted(set(methods), key=lambda m: (rank.get(row_key(m, layout), len(rank)), m))


def order_tasks(tasks: Iterable[str], layout: Layout | None = None) -> list[str]:
    """The tasks present, in the table's order; other tasks after, alphabetically."""
    rank = {t: i for i, t in enumerate(layout.tasks if layout else ())}
    return sorted(set(tasks), key=lambda t: (rank.get(t, len(rank)), t))


def task_label(task: str) -> str:
    """A task as the paper writes it in a column header ('walker_walk' -> 'walker walk')."""
    return task.replace("_", " ")
