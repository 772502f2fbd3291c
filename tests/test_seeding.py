"""agents.seeding.set_deterministic: torch's switches on, without loading torch.compile's machinery."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

PROBE = """
import sys, torch
from agents.seeding import set_deterministic
set_deterministic(True)
on = (torch.are_deterministic_algorithms_enabled(), torch.is_deterministic_algorithms_warn_only_enabled())
loaded = "torch._inductor.config" in sys.modules
set_deterministic(False)
print(on, loaded, torch.are_deterministic_algorithms_enabled())
import torch._inductor.config as inductor
set_deterministic(True)
print(inductor.deterministic)
"""


def test_set_deterministic_switches_torch_and_sets_inductor_only_where_loaded() -> None:
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, cwd=ROOT,
                         timeout=120, check=True).stdout.split("\n")
    assert out[0] == "(True, True) False False"  # on, warn-only; inductor not imported; off again
    assert out[1] == "True"  # once inductor is loaded, its flag follows
