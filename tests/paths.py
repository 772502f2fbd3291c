"""Where the tests find the shared data: `../shared` beside the checkout (CI), else this machine's copy."""

from __future__ import annotations

from pathlib import Path

_CANDIDATES = (Path(__file__).resolve().parents[2] / "shared", Path("/work/shared"))
SHARED = next((path for path in _CANDIDATES if path.is_dir()), _CANDIDATES[0])
CURVES = SHARED / "data" / "drqv2-curves"
