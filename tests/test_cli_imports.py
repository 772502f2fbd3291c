"""The read commands import only what they use: no pandas, torch, Ray or alembic on the way to an answer.

A read command (`varstudy sql`, `status`, `runs`, `validate`) should answer in a fraction of a second
(bench/read_commands.py times them); most of that time used to be imports. These tests check the
behaviour behind the figure, in a fresh interpreter each: which modules a command leaves loaded.
"""

from __future__ import annotations

import io
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from rich.console import Console

from varstudy.output import Format, print_frame, print_rows
from varstudy.store import Store, StoreError, migrate

ASSETS = Path(__file__).resolve().parent / "store_assets"
HEAVY = ("numpy", "pandas", "torch", "ray", "alembic", "psycopg")


def loaded_after(code: str, heavy: tuple[str, ...] = HEAVY) -> list[str]:
    """The `heavy` modules a fresh interpreter holds after running `code`."""
    probe = f"{code}\nimport sys; print(sorted(m for m in {heavy!r} if m in sys.modules))"
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout.strip().splitlines()[-1].replace("'", '"'))


def test_importing_the_cli_and_its_read_modules_loads_nothing_heavy() -> None:
    modules = ["varstudy.cli", "varstudy.cli.db", "varstudy.cli.runs", "varstudy.cli.spec",
               "varstudy.cli.submit", "varstudy.output", "varstudy.store", "varstudy.store.migrate",
               "varstudy.store.readonly", "varstudy.scheduler"]
    assert loaded_after("\n".join(f"import {m}" for m in modules)) == []


def test_varstudy_sql_answers_without_pandas_or_alembic(tmp_path) -> None:  # type: ignore[no-untyped-def]
    url = f"sqlite:///{tmp_path / 'v.db'}"
    Store.open(url).close()  # a database at head
    code = ("import contextlib, io\nfrom varstudy.cli import app\nout = io.StringIO()\n"
            "with contextlib.redirect_stdout(out):\n"
            f"    app(['sql', 'SELECT count(*) AS n FROM runs', '--db', {url!r}, '-f', 'json'],"
            " standalone_mode=False)\n"
            "assert '\"n\": 0' in out.getvalue(), out.getvalue()")
    assert loaded_after(code) == []
    # nor the experiments-file machinery: the CLI imports varstudy.spec for one constant
    assert loaded_after(code, ("varstudy.spec.expansion", "varstudy.spec.schema", "yaml")) == []


def test_the_spec_packages_lazy_names_are_its_modules_objects_in_any_import_order() -> None:
    """varstudy.spec hands out its parser and expander when first asked: each name is the object its
    module defines, also after a submodule was imported first (a submodule named like one of the
    package's functions once rebound the name to the module: "'module' object is not callable")."""
    code = ("import importlib, varstudy.spec.limits, varstudy.spec.expansion, varstudy.spec.describe\n"
            "import varstudy.spec as spec\n"
            "for name, module in spec._LAZY.items():\n"
            "    home = importlib.import_module('varstudy.spec.' + module)\n"
            "    assert getattr(spec, name) is getattr(home, name)\n"
            "assert callable(spec.expand) and callable(spec.describe_plan)\n"
            "from varstudy.spec import Overrides, expand\n"
            "assert expand.__module__ == 'varstudy.spec.expansion' and Overrides().seeds is None")
    assert loaded_after(code, ()) == []


def test_status_and_runs_answer_without_pandas_torch_ray_or_alembic(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """They read a few summary rows (varstudy.store.summary), on a database with a done study (the
    committed smoke study, upgraded), and what they print names its runs."""
    db = tmp_path / "smoke.db"
    shutil.copy(ASSETS / "smoke-done-8ec406a.db", db)
    url = f"sqlite:///{db}"
    migrate.upgrade_database(url)
    code = ("import contextlib, io\nfrom varstudy.cli import app\nout = io.StringIO()\n"
            "with contextlib.redirect_stdout(out):\n")
    for command in (["status"], ["status", "smoke"], ["runs"], ["runs", "--failed"],
                    ["runs", "--study", "smoke", "--status", "done"]):
        code += f"    app({[*command, '--db', url]!r}, standalone_mode=False)\n"
    code += "assert out.getvalue().count('r1-') >= 8 and 'smoke' in out.getvalue(), out.getvalue()"
    assert loaded_after(code) == []


def test_opening_a_store_at_head_needs_no_alembic(tmp_path) -> None:  # type: ignore[no-untyped-def]
    url = f"sqlite:///{tmp_path / 'v.db'}"
    Store.open(url).close()
    assert loaded_after(f"from varstudy.store import Store\nStore.open({url!r}, create=False).close()") == []


def test_the_scripted_head_is_alembics_head() -> None:
    assert migrate.scripted_head() == migrate.head_revision()


def test_a_database_behind_head_is_still_refused_with_the_command(tmp_path) -> None:  # type: ignore[no-untyped-def]
    engine_url = f"sqlite:///{tmp_path / 'old.db'}"
    store = Store.open(engine_url)
    with store.engine.begin() as connection:
        connection.exec_driver_sql("UPDATE alembic_version SET version_num = '0009_attempt_kernels'")
    store.close()
    with pytest.raises(StoreError, match="behind this varstudy's .*run: varstudy db upgrade"):
        Store.open(engine_url, create=False)


ROWS = [(1, 2.5, None, "a", True), (22, math.nan, "x", "bb", False), (3, math.inf, None, None, None)]
COLUMNS = ["n", "x", "note", "name", "flag"]


@pytest.mark.parametrize("fmt", list(Format))
def test_plain_rows_print_as_the_frame_of_them_prints(fmt: Format) -> None:
    """print_rows (no pandas for table and JSON) gives the text print_frame gives for the same rows."""
    import pandas as pd

    def text(print_it) -> str:  # type: ignore[no-untyped-def]
        out = io.StringIO()
        print_it(Console(file=out, width=100, soft_wrap=True))
        return out.getvalue()

    for rows in (ROWS, ROWS * 3, []):  # few rows, striped rows, none
        frame = pd.DataFrame(rows, columns=COLUMNS, dtype=object)
        expected = text(lambda console, frame=frame: print_frame(frame, fmt, console))
        assert text(lambda console, rows=rows: print_rows(COLUMNS, rows, fmt, console)) == expected
