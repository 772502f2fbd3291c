"""How big an experiments file and a study may be: checked before anything is parsed in full or queued.

An experiments file is written by a person: a few hundred lines for every study of the paper. The
caps stop a mistake (a generated file gone wrong, `/dev/zero`, a study with one zero too many)
early, with a message, instead of a hang, an exhausted memory or a queue of millions of runs. The
ranges of single fields (hidden_dim, frames, ...) sit beside the fields, in agents/config.py.
"""

from __future__ import annotations

MAX_FILE_BYTES = 1 << 20  # 1 MiB: far above experiments.yaml with every study of the paper
MAX_DEPTH = 32  # nested mappings and lists; experiments.yaml needs 6
MAX_NUMBER_DIGITS = 30  # a longer number is a typo (seeds and frames fit in 20 digits)
DEFAULT_MAX_RUNS = 50_000  # runs one study may expand to without --max-runs (the paper's largest: ~2,000)
