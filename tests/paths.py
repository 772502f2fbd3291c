"""Where the tests find the repository's data: the published DrQ-v2 curves ship in `data/drqv2-curves/`."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CURVES = ROOT / "data" / "drqv2-curves"
