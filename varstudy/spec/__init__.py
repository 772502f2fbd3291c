"""experiments.yaml: parse, validate and expand studies into content-addressed runs.

    spec = load_spec(Path("experiments.yaml"))          # SpecError on any mistake, with file:line:col
    plan = expand(spec, "ideas", Overrides(seeds=3))     # StudyPlan(study, runs, spec_text, ...)
    describe_plan(plan, existing=set())                  # the dry-run summary (rich renderable)

Nothing here touches a database: `submit` (scheduler) hands a plan to the store.
"""

from __future__ import annotations

import functools
import importlib
from pathlib import Path
from typing import TYPE_CHECKING, Any

from varstudy.spec.errors import Loc, SpecError
from varstudy.spec.limits import DEFAULT_MAX_RUNS

if TYPE_CHECKING:
    from varstudy.spec.describe import PlanDescription, describe_plan
    from varstudy.spec.expansion import StudyPlan, expand
    from varstudy.spec.model import Spec
    from varstudy.spec.overrides import Overrides

# Imported where first used (PEP 562), so a command that needs only a constant of this package (every
# CLI command imports varstudy.spec.limits) does not load the parser, the expander and their imports.
_LAZY = {"PlanDescription": "describe", "describe_plan": "describe", "StudyPlan": "expansion",
         "expand": "expansion", "Spec": "model", "Overrides": "overrides"}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


@functools.lru_cache(maxsize=8)
def parse_spec(text: str, file: str = "experiments.yaml", max_runs: int = DEFAULT_MAX_RUNS) -> Spec:
    """Parse and validate text (every study is expanded once, so cross-study mistakes are caught;
    a study of more than `max_runs` runs is refused before it is built).

    Cached by (text, file, max_runs): a Spec is immutable, and submit/expand/tests read the same file often.
    """
    from varstudy.spec.expansion import validate_all
    from varstudy.spec.schema import parse_document
    from varstudy.spec.yaml_loader import load_document

    spec = parse_document(load_document(text, file))
    validate_all(spec, max_runs=max_runs)
    return spec


def load_spec(path: Path | str, *, max_runs: int = DEFAULT_MAX_RUNS) -> Spec:
    """Read, parse and validate an experiments file; SpecError names file, line, column and key.

    The file is read with the caps of limits.py (size, then UTF-8 without NUL: read_text). Its folder
    joins $VARSTUDY_AGENT_PATH, where a method's `agent: module:function` is looked for (agents/plugin.py),
    so a user's agent file beside the experiments file is found here and by local Ray workers."""
    from varstudy.spec.reading import read_text

    path = Path(path)
    from agents.plugin import add_agent_folders

    add_agent_folders(str(path.resolve().parent))
    shown = path.name if path.parent == Path(".") else str(path)
    return parse_spec(read_text(path, shown), shown, max_runs)


__all__ = ["Loc", "Overrides", "PlanDescription", "Spec", "SpecError", "StudyPlan", "describe_plan",
           "expand", "load_spec", "parse_spec"]
