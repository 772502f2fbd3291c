"""varstudy.allocator: a training process that keeps freed memory stops paying page faults for it.

Each case runs bench/allocator_probe.py in its own Python process (the setting is process-wide and
must not reach the test process): pixel updates at batch 256, whose 40-65 MB feature maps glibc
by default maps anew (and the kernel zero-fills) on every update, ~100,000 minor page faults each.
With the memory kept, the maps come from the heap that the previous update freed.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

PROBE = Path(__file__).resolve().parent.parent / "bench" / "allocator_probe.py"


def _faults_per_pixel_update(mode: str) -> float:
    out = subprocess.run(
        [sys.executable, str(PROBE), mode, "--impls", "ours", "--updates", "2", "--warmup", "3"],
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])["ours_faults_per_update"]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_kept_memory_saves_the_page_faults_of_every_pixel_update() -> None:
    default, kept = _faults_per_pixel_update("default"), _faults_per_pixel_update("keep")
    assert default > 50_000, default  # fresh mappings for the feature maps, every update
    assert kept < default / 10, (kept, default)
