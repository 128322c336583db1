"""Process-level CPU settings for a learner process (opt-in; nothing here runs on import).

Why: an update round allocates and frees hundreds of (n, B, 64) activation/gradient tensors (~0.8 MB each at
n=3, B=1024). glibc's malloc serves them from the heap but trims the freed top of the heap back to the OS after
every step (its dynamic trim threshold is only 2x the largest freed chunk), so each step touches fresh pages again:
~10k page faults per RMA3C round here, and an op that writes a fresh 0.8 MB buffer runs ~2x slower than one that
reuses memory. Raising the trim and mmap thresholds keeps the freed memory in the process for reuse (the
process keeps its peak heap, a few tens of MB for this learner).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

__all__ = ["tune_malloc"]

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3


def tune_malloc(trim_threshold: int = 1 << 30, mmap_threshold: int = 1 << 25) -> bool:
    """Ask glibc malloc to keep freed memory for reuse (see the module doc). Returns True when applied (Linux
    glibc), False elsewhere (no-op). Process-wide; call it once in a learner/benchmark process. glibc caps the
    mmap threshold at 32 MiB (larger values are refused)."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    ok_trim = mallopt(_M_TRIM_THRESHOLD, int(min(trim_threshold, 2**31 - 1)))
    ok_mmap = mallopt(_M_MMAP_THRESHOLD, int(min(mmap_threshold, 2**31 - 1)))
    return bool(ok_trim and ok_mmap)
