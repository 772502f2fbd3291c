"""The errors the store raises: one-line messages a person can act on."""

from __future__ import annotations


class StoreError(RuntimeError):
    """A database problem, said in one line (what failed, where, and what to do)."""


class StoreUnavailable(StoreError):
    """The database refused for now (locked by another process, unreachable, connection dropped).

    Nothing of the refused transaction was written; the same call may be made again later. The
    scheduler waits with backoff on this error and keeps its runs; every other StoreError means the
    write itself was refused (an attempt that is not running any more, a bad value).
    """
