"""varstudy.allocator: in a training process a freed feature map stays in the heap for the next update.

A pixel update at batch 256 frees and reallocates feature maps of tens of MB every time; under
glibc's defaults each is a fresh mapping (page faults, zero-filled pages) and goes back to the OS
when freed. Each case runs a block of the first convolution's output size through malloc and free
in its own Python process (the setting is process-wide and must not reach the test process) and
reads glibc's own accounting (`mallinfo2`: bytes mapped for blocks, bytes kept free in the heap).
That accounting is exact, whatever the kernel counts as a page fault or does with huge pages, so
the test cannot flake; what the setting buys in time is bench/agent.py's (`--only allocator`).
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

FEATURE_MAP_BYTES = 256 * 32 * 41 * 41 * 4  # batch 256 x 32 channels x 41 x 41 (84 px, stride 2), fp32

CHILD = """
import ctypes, json, sys

from varstudy.allocator import keep_freed_memory

kept = keep_freed_memory() if sys.argv[1] == "keep" else None
libc = ctypes.CDLL("libc.so.6")
if not hasattr(libc, "mallinfo2"):
    print(json.dumps({"skip": "glibc before 2.33 has no mallinfo2"}))
    raise SystemExit


class Info(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in (
        "arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks",
        "keepcost")]


libc.mallinfo2.restype = Info
libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
libc.free.argtypes = [ctypes.c_void_p]
size = int(sys.argv[2])
before = libc.mallinfo2()
block = libc.malloc(size)
ctypes.memset(block, 1, size)  # written, as a feature map is
held = libc.mallinfo2()
libc.free(block)
freed = libc.mallinfo2()
again = libc.malloc(size)
print(json.dumps({"kept": kept, "mapped": held.hblkhd - before.hblkhd, "free_in_heap": freed.fordblks,
                  "reused": again == block}))
"""


def _one_block(mode: str) -> dict:
    out = subprocess.run([sys.executable, "-c", CHILD, mode, str(FEATURE_MAP_BYTES)], capture_output=True,
                         text=True, timeout=120, check=True)
    result = json.loads(out.stdout.strip().splitlines()[-1])
    if "skip" in result:
        pytest.skip(result["skip"])
    return result


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_a_freed_feature_map_stays_in_the_heap_and_the_next_one_reuses_it() -> None:
    kept = _one_block("keep")
    assert kept["kept"] is True  # glibc took both thresholds
    assert kept["mapped"] == 0, kept  # the block came from the heap, not a mapping of its own
    assert kept["free_in_heap"] >= FEATURE_MAP_BYTES, kept  # freed, it stayed in the process
    assert kept["reused"], kept  # and the next block of that size is the same memory


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_under_glibc_defaults_the_same_block_is_mapped_and_given_back() -> None:
    """Why the worker sets it: without the setting, the block is its own mapping and is unmapped
    when freed (glibc maps any block above 32 MB however its dynamic threshold has grown)."""
    default = _one_block("default")
    assert default["mapped"] >= FEATURE_MAP_BYTES, default
    assert default["free_in_heap"] < FEATURE_MAP_BYTES, default
