"""The fast tier's marks name tests that exist, and a new test that starts Ray is marked unasked."""

from __future__ import annotations

import ast
from pathlib import Path
from types import SimpleNamespace

import pytest

from tests.conftest import INTEGRATION_MODULES, INTEGRATION_TESTS, pytest_collection_modifyitems

TESTS = Path(__file__).resolve().parent


def test_every_module_and_test_the_integration_tier_names_exists() -> None:
    missing = [module for module in sorted(INTEGRATION_MODULES) if not (TESTS / f"{module}.py").is_file()]
    for name in sorted(INTEGRATION_TESTS):
        file, _, function = name.partition("::")
        source = TESTS / file
        defined = {node.name for node in ast.walk(ast.parse(source.read_text())) if
                   isinstance(node, ast.FunctionDef)} if source.is_file() else set()
        if function not in defined:
            missing.append(name)
    assert missing == [], f"tests/conftest.py names tests that do not exist: {missing}"


class Item:
    """What the hook reads of a collected test (pytest.Function's attributes)."""

    def __init__(self, module: str, name: str, fixtures: tuple[str, ...] = (), marks: tuple[str, ...] = ()):
        self.module = SimpleNamespace(__name__=f"tests.{module}")
        self.name, self.originalname = f"{name}[param]", name
        self.fixturenames = fixtures
        self.marks = [getattr(pytest.mark, mark).mark for mark in marks]

    def iter_markers(self):  # type: ignore[no-untyped-def]
        return iter(self.marks)

    def add_marker(self, mark) -> None:  # type: ignore[no-untyped-def]
        self.marks.append(mark.mark)


def test_a_test_that_starts_ray_or_is_slow_or_named_is_integration_and_others_are_not() -> None:
    """A new test that asks for local_ray (or is marked slow) lands in the integration tier unasked."""
    items = [Item("test_new", "test_on_ray", fixtures=("tmp_path", "local_ray")),
             Item("test_new", "test_long", marks=("slow",)),
             Item("test_faults", "test_anything"),
             Item("test_loop", "test_tiny_states_run_reports_the_expected_records"),
             Item("test_loop", "test_callback_can_stop_the_run", fixtures=("tmp_path",)),
             Item("test_new", "test_quick", marks=("postgres",))]
    pytest_collection_modifyitems(None, items)  # type: ignore[arg-type]
    tiers = [any(mark.name == "integration" for mark in item.iter_markers()) for item in items]
    assert tiers == [True, True, True, True, False, False]
