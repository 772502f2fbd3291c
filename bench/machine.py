"""The machine a benchmark ran on, printed beside its figures and stored in its JSON (every bench/ script).

A timing means little without the CPU behind it: bf16 is much faster than fp32 on a CPU with AMX
and no faster on one without native bf16 (README "Performance"), so every figure carries the CPU's
model, its AMX / AVX-512 / AVX512-BF16 support (agents.precision, the check `precision: auto`
uses), torch's threads, the cores and the load average at the time.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from agents.precision import detect_capabilities  # noqa: E402


def capabilities() -> dict[str, object]:
    """The JSON entry: agents.precision.Capabilities of the CPU, plus cores and load average."""
    return {**detect_capabilities("cpu").as_dict(), "cores": os.cpu_count(), "load_average": os.getloadavg()}


def header() -> str:
    """The line printed beside every figure."""
    load = ", ".join(f"{value:.1f}" for value in os.getloadavg())
    return f"{detect_capabilities('cpu').describe()}; {os.cpu_count()} cores; load average {load}"
