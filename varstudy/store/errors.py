"""The errors the store raises: a one-line message a person can act on, and the exit code it earns."""

from __future__ import annotations


class StoreError(RuntimeError):
    """A database problem, said in one line (what failed, where, and what to do)."""

    exit_code = 1  # the environment: a server down, a lock held, a schema to upgrade


class StoreUnavailable(StoreError):
    """The database refused for now (locked by another process, unreachable, connection dropped).

    Nothing of the refused transaction was written; the same call may be made again later. The
    scheduler waits with backoff on this error and keeps its runs; every other StoreError means the
    write itself was refused (an attempt that is not running any more, a bad value).
    """


class AttemptEnded(StoreError):
    """The attempt a write names is not running any more (its lease was taken over, or it was finished).

    Nothing was written. The run is not this attempt's to finish: whoever holds it now does. Every other
    refusal of a write (a value out of the column's range, a constraint, a value the driver refuses) is
    about what the attempt sent, and fails that attempt alone (varstudy/scheduler/dispatch.py).
    """


class NoDatabase(StoreError):
    """The database named does not exist (or holds no varstudy schema).

    This command does not create one.
    """

    exit_code = 2  # the --db given points nowhere: a usage mistake


class BadInput(StoreError):
    """A file or value handed to the store is malformed (a CSV to import); nothing was written."""

    exit_code = 2
