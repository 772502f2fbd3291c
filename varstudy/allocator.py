"""glibc malloc settings for a process that trains: keep freed memory for the next update.

With glibc's defaults every block above a threshold (at most 32 MB, raised as big blocks are
freed) is a fresh `mmap`, and memory freed at the top of the heap goes back to the OS past a
trim threshold. A pixel update at batch 256 frees and reallocates feature maps of tens of MB
every time, so each update pays for page faults and zeroing of memory it just gave back. Here
blocks under 256 MB are kept on the heap and up to 1 GB of freed memory is kept: far fewer page
faults per update, for a process that grows and then stays flat. The replay's big arrays (GBs)
stay mmapped. The plain reference layout gains more from it, which is why the agent's speed
targets are measured under glibc's defaults. `python bench/agent.py --only allocator` measures
both (its figures: bench/README-agent-speed.md, "Allocator").

A process-wide choice, so the training worker makes it (varstudy.worker.execute), never the
agent's modules, which may be imported by any process.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

M_TRIM_THRESHOLD = -1  # glibc's mallopt parameter numbers (malloc.h)
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD_BYTES = 256 << 20  # blocks under this come from the heap and are reused
TRIM_THRESHOLD_BYTES = 1 << 30  # freed memory at the heap's top kept up to this


def keep_freed_memory() -> bool:
    """Set both thresholds in this process; False where the C library has no `mallopt` (not glibc)."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and bool(mallopt(M_TRIM_THRESHOLD,
                                                                                 TRIM_THRESHOLD_BYTES))
