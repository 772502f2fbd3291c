"""The one place where a failed command becomes a message and an exit code.

Every command lets its errors rise: a SpecError (the experiments file or an override), a SourceError
(a pretrain rule's source runs cannot give what it needs: 1), a RayStartError (Ray did not start
or its cluster did not answer: 1), a StoreError
(the database; `exit_code` 2 when the --db given points nowhere or an input file is malformed, 1 for
the environment: a server down, a lock held), a click usage error (a flag unknown or out of range),
or `InputError` below. `Cli.main` prints each as ONE line on stderr, `error: ...`, and exits with
2 (usage or input) or 1 (environment); Ctrl-C exits 130, and so does SIGTERM (`kill PID`), which
is Ctrl-C here (the scheduler turns both into a stop at a safe point: scheduler/interrupt.py).
typer's boxed usage panel is not used, so scripts and people see the same line. Anything else is a
bug and keeps its traceback.
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import typer
from typer.core import TyperGroup

USAGE, ENVIRONMENT, INTERRUPTED = 2, 1, 130
# typer's own click (vendored since typer 0.24, the click package before): its exceptions, found
# through the one typer exports, so that the handler catches what typer's parser raises
_click = sys.modules[typer.BadParameter.__module__]
ClickException, UsageError, NoArgsIsHelp = _click.ClickException, _click.UsageError, _click.NoArgsIsHelpError


class InputError(Exception):
    """A command-line value that parsed but cannot be used (an --out file that exists, a bad --frame)."""

    exit_code = USAGE


def one_line(text: object) -> str:
    """The message on one line (a driver's multi-line detail joined with '; ')."""
    parts = [part.strip() for part in str(text).strip().splitlines() if part.strip()]
    return "; ".join(parts) or "failed"


def print_error(message: object) -> None:
    typer.echo(f"{typer.style('error:', fg='red')} {one_line(message)}", err=True)


def known_error(error: BaseException) -> int | None:
    """The exit code of an error the project raises on purpose, else None (a bug: keep the traceback).

    The spec and store modules are looked up in sys.modules: an error of theirs can only have been
    raised once they are imported, and `varstudy --help` stays free of their imports."""
    if isinstance(error, InputError):
        return USAGE
    choose = sys.modules.get("varstudy.spec.choose")
    if choose is not None and isinstance(error, choose.SourceError):
        return ENVIRONMENT  # the source runs in the database cannot give what a pretrain rule needs
    spec_errors = sys.modules.get("varstudy.spec.errors")
    if spec_errors is not None and isinstance(error, spec_errors.SpecError):
        return USAGE
    ray_setup = sys.modules.get("varstudy.scheduler.ray_setup")
    if ray_setup is not None and isinstance(error, ray_setup.RayStartError):
        return ENVIRONMENT
    store_errors = sys.modules.get("varstudy.store.errors")
    if store_errors is not None and isinstance(error, store_errors.StoreError):
        return int(getattr(error, "exit_code", ENVIRONMENT))
    return None


class Cli(TyperGroup):
    """The top-level group: runs a command and turns every expected failure into one line."""

    def main(self, args: Sequence[str] | None = None, prog_name: str | None = None,  # type: ignore[override]
             complete_var: str | None = None, standalone_mode: bool = True, **extra: Any) -> Any:
        code = self._run(args, prog_name, complete_var, **extra)
        if not standalone_mode:
            return code
        sys.exit(code)

    def _run(self, args: Sequence[str] | None, prog_name: str | None, complete_var: str | None,
             **extra: Any) -> int:
        with _sigterm_as_ctrl_c():
            return self._run_command(args, prog_name, complete_var, **extra)

    def _run_command(self, args: Sequence[str] | None, prog_name: str | None, complete_var: str | None,
                     **extra: Any) -> int:
        try:
            result = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except NoArgsIsHelp as error:  # `varstudy db` alone: its help, as click prints it
            typer.echo(error.format_message(), err=True)
            return error.exit_code
        except UsageError as error:
            where = f" (see: {error.ctx.command_path} --help)" if error.ctx is not None else ""
            print_error(f"{error.format_message()}{where}")
            return error.exit_code
        except ClickException as error:
            print_error(error.format_message())
            return error.exit_code
        except (typer.Abort, KeyboardInterrupt):
            print_error("interrupted")
            return INTERRUPTED
        except Exception as error:
            code = known_error(error)
            if code is None:
                raise
            print_error(error)
            return code
        return result if isinstance(result, int) else 0



def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


@contextmanager
def _sigterm_as_ctrl_c() -> Iterator[None]:
    """SIGTERM raises KeyboardInterrupt as Ctrl-C does (main thread only; by default it would end the
    process silently, status 143)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
