"""The one-way data flow of design.md, checked on the source: who may import whom.

spec -> store -> scheduler -> worker -> agents, and store -> analysis -> report. The agent knows
nothing of the database or Ray; the analysis nothing of Ray, torch or the store; only the store
speaks SQL (no other module imports sqlalchemy or opens a session).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

# (package, module prefixes it must never import, at module level or inside a function)
RULES = [
    ("agents", ("varstudy", "ray", "sqlalchemy", "alembic")),
    (
        "varstudy/analysis",
        (
            "ray",
            "torch",
            "sqlalchemy",
            "varstudy.store",
            "varstudy.scheduler",
            "varstudy.worker",
            "varstudy.cli",
            "varstudy.report",
        ),
    ),
    ("varstudy/spec", ("ray", "torch", "sqlalchemy", "varstudy.store", "varstudy.scheduler", "varstudy.cli")),
    ("varstudy/scheduler", ("sqlalchemy", "varstudy.cli", "varstudy.report", "varstudy.store.session")),
    ("varstudy/cli", ("sqlalchemy", "varstudy.store.session")),
    ("varstudy/report", ("sqlalchemy", "ray", "varstudy.scheduler", "varstudy.store.session")),
    ("varstudy/worker.py", ("sqlalchemy", "varstudy.store")),
]


def imported_modules(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def sources(where: str) -> list[Path]:
    path = ROOT / where
    return [path] if path.suffix == ".py" else sorted(path.rglob("*.py"))


@pytest.mark.parametrize(("where", "forbidden"), RULES, ids=[rule[0] for rule in RULES])
def test_no_module_imports_against_the_flow(where: str, forbidden: tuple[str, ...]) -> None:
    offences = [f"{path.relative_to(ROOT)} imports {name}" for path in sources(where)
                for name in sorted(imported_modules(path))
                if any(name == bad or name.startswith(bad + ".") for bad in forbidden)]
    assert not offences, "\n".join(offences)


def test_the_rules_see_what_they_check() -> None:
    """A rule over a folder that moved would pass on nothing: each names files that exist, and the
    checker finds a forbidden import where one is."""
    for where, _ in RULES:
        assert sources(where), where
    assert "sqlalchemy.orm" in imported_modules(ROOT / "varstudy" / "store" / "session.py")
