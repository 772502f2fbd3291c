"""The tests' tiny smoke agent (tests/tiny.py) is the smoke study's."""

from __future__ import annotations

from pathlib import Path

from tests.tiny import SMOKE
from varstudy.spec import Overrides, expand, load_spec

ROOT = Path(__file__).resolve().parent.parent


def test_smoke_is_the_smoke_studys_baseline_agent() -> None:
    """The scheduler and store tests' runs are the ones `varstudy submit --study smoke` queues."""
    plan = expand(load_spec(ROOT / "experiments.yaml"), "smoke", Overrides())
    baselines = {run.config.agent for run in plan.runs if run.method == "baseline"}
    assert baselines == {SMOKE}

