"""varstudy.allocator: a training process that keeps freed memory stops paying page faults for it.

Each case runs in its own Python process (the setting is process-wide and must not reach the test
process): pixel updates at batch 256, whose 40-65 MB feature maps glibc by default maps anew
(and the kernel zero-fills) on every update, ~100,000 minor page faults each. With the memory kept,
the maps come from the heap that the previous update freed.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PROBE = """
import resource, sys
from varstudy.allocator import keep_freed_memory
if sys.argv[1] == "keep":
    assert keep_freed_memory()
import torch
from bench.update_speed import make_batch, _ours
batch, update = make_batch("pixels", 256, torch.device("cpu")), _ours("pixels", "fp32", torch.device("cpu"))
g = torch.Generator().manual_seed(0)
for _ in range(3):  # the kept heap grows over the first updates
    update(batch, g)
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(2):
    update(batch, g)
print((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) // 2)
"""


def _faults_per_pixel_update(mode: str) -> int:
    out = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, timeout=300,
                         cwd=ROOT, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}, check=True)
    return int(out.stdout.strip())


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_kept_memory_saves_the_page_faults_of_every_pixel_update() -> None:
    default, kept = _faults_per_pixel_update("default"), _faults_per_pixel_update("keep")
    assert default > 50_000, default  # fresh mappings for the feature maps, every update
    assert kept < default / 10, (kept, default)
