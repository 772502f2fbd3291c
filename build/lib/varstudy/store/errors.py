"""The one error the store raises: a one-line message a person can act on."""

from __future__ import annotations


class StoreError(RuntimeError):
    """A database problem, said in one line (what failed, where, and what to do)."""
