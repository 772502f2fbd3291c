"""Run many `varstudy` command lines as real processes, paying the CLI's import once.

`python tests/cli_runner.py` imports varstudy.cli, reads a JSON list of cases on stdin
({"argv": [...], "cwd": DIR}), and for each forks a child that is exactly the console script
(`varstudy.cli:main` with sys.argv set) with its stdout and stderr on files; anything that escapes
main() is printed by Python's own handler, traceback and all, as a plain `varstudy` would. It
answers with a JSON list of {"code", "stdout", "stderr"}. A fresh interpreter per case would pay
the imports again, where a fork does not, and the child is still a separate process with its own
file descriptors, exit code and exceptions.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import tempfile
import time
from typing import Any

PARALLEL = 3
TIMEOUT_S = 120.0  # a bad-input case that runs this long has got past the checks (then: exit code -9)


def _child(argv: list[str], cwd: str, out: str, err: str) -> None:
    os.setsid()  # its own process group: a case that hangs is killed with whatever it started
    os.chdir(cwd)
    for fd, path in ((1, out), (2, err)):
        handle = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
        os.dup2(handle, fd)
        os.close(handle)
    sys.stdin = open(os.devnull)  # noqa: SIM115 - the child ends with os._exit
    sys.argv = ["varstudy", *argv]
    code = 0
    try:
        from varstudy.cli import main

        main()
    except SystemExit as done:
        code = done.code if isinstance(done.code, int) else (0 if done.code is None else 1)
    except BaseException:  # what the interpreter would do with an uncaught exception
        sys.excepthook(*sys.exc_info())
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def run_all(cases: list[dict[str, Any]]) -> list[dict[str, Any]]:
    results: list[dict[str, Any]] = [{} for _ in cases]
    running: dict[int, tuple[int, str, str]] = {}
    scratch = tempfile.mkdtemp(prefix="cli-runner-")
    pending = list(enumerate(cases))
    started: dict[int, float] = {}
    while pending or running:
        while pending and len(running) < PARALLEL:
            index, case = pending.pop(0)
            out, err = os.path.join(scratch, f"{index}.out"), os.path.join(scratch, f"{index}.err")
            pid = os.fork()
            if pid == 0:
                _child(case["argv"], case["cwd"], out, err)
            running[pid], started[pid] = (index, out, err), time.monotonic()
        pid, status = os.waitpid(-1, os.WNOHANG)
        if pid == 0:
            for late in [p for p in running if time.monotonic() - started[p] > TIMEOUT_S]:
                os.killpg(late, signal.SIGKILL)
            time.sleep(0.02)
            continue
        index, out, err = running.pop(pid)
        with open(out, errors="replace") as o, open(err, errors="replace") as e:
            results[index] = {
                "code": os.waitstatus_to_exitcode(status),
                "stdout": o.read(),
                "stderr": e.read(),
                "seconds": round(time.monotonic() - started.pop(pid), 2),
            }
    return results


if __name__ == "__main__":
    import varstudy.cli  # noqa: F401 - imported once, before any fork

    json.dump(run_all(json.load(sys.stdin)), sys.stdout)
