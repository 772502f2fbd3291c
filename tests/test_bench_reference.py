"""bench/reference.py measures the reference code itself: without it, it says how to get it; a checkout
whose files are not those of commit c0c650b is refused (nothing is measured against a changed copy)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _bench(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(ROOT / "bench/reference.py"), *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
    )


def test_a_missing_reference_says_how_to_fetch_it(tmp_path) -> None:
    result = _bench("--reference", str(tmp_path / "drqv2"))
    assert result.returncode == 1 and "Traceback" not in result.stderr
    assert f"the reference code is not at {tmp_path / 'drqv2'}" in result.stderr
    assert (f"git clone https://github.com/facebookresearch/drqv2 {tmp_path / 'drqv2'} && "
            f"git -C {tmp_path / 'drqv2'} checkout c0c650b") in result.stderr
    assert result.stdout == ""  # nothing measured


def test_a_changed_checkout_is_refused(tmp_path) -> None:
    for name in ("drqv2.py", "train.py", "replay_buffer.py", "dmc.py"):
        (tmp_path / name).write_text("# not the reference\n")
    result = _bench("--reference", str(tmp_path), "--reference-python", sys.executable)
    assert result.returncode == 1
    for name in ("drqv2.py", "train.py", "replay_buffer.py", "dmc.py"):
        assert f"{name} differs from the reference's at c0c650b" in result.stderr
