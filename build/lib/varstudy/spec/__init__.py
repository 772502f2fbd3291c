"""experiments.yaml: parse, validate and expand studies into content-addressed runs.

    spec = load_spec(Path("experiments.yaml"))          # SpecError on any mistake, with file:line:col
    plan = expand(spec, "ideas", Overrides(seeds=3))     # StudyPlan(study, runs, spec_text, ...)
    describe_plan(plan, existing=set())                  # the dry-run summary (rich renderable)

Nothing here touches a database: `submit` (scheduler) hands a plan to the store.
"""

from __future__ import annotations

import functools
from pathlib import Path

from varstudy.spec.describe import PlanDescription, describe_plan
from varstudy.spec.errors import Loc, SpecError
from varstudy.spec.expand import StudyPlan, expand, validate_all
from varstudy.spec.model import Spec
from varstudy.spec.overrides import Overrides
from varstudy.spec.schema import parse_document
from varstudy.spec.yaml_loader import load_document


@functools.lru_cache(maxsize=8)
def parse_spec(text: str, file: str = "experiments.yaml") -> Spec:
    """Parse and validate text (every study is expanded once, so cross-study mistakes are caught).

    Cached by (text, file): a Spec is immutable, and submit/expand/tests read the same file often.
    """
    spec = parse_document(load_document(text, file))
    validate_all(spec)
    return spec


def load_spec(path: Path | str) -> Spec:
    """Read, parse and validate an experiments file; SpecError names file, line, column and key."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SpecError(f"no such file: {path}", loc=Loc(str(path), 0, 0), expected="an experiments file",
                        found="nothing") from None
    except (OSError, UnicodeDecodeError) as error:
        raise SpecError(f"cannot read {path}: {error}", loc=Loc(str(path), 0, 0)) from None
    return parse_spec(text, path.name if path.parent == Path(".") else str(path))


__all__ = ["Loc", "Overrides", "PlanDescription", "Spec", "SpecError", "StudyPlan", "describe_plan",
           "expand", "load_spec", "parse_spec"]
