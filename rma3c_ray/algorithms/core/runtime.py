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

__all__ = ["tune_malloc", "bf16_unsupported", "cpu_has_bf16"]

# CPU flags (/proc/cpuinfo) of instructions that compute bf16 dot products natively: AVX-512 BF16 (vdpbf16ps)
# and AMX tiles. Without them oneDNN emulates bf16 with fp32 arithmetic plus conversions: measured 8-28x
# SLOWER than fp32 on an AVX2-only EPYC (issue #17's note), so bf16 is refused there, not silently slow.
BF16_CPU_FLAGS = ("avx512_bf16", "amx_bf16")
BF16_ARM_FEATURES = ("bf16",)  # aarch64's cpuinfo says "Features" (BFMMLA, BFDOT: Graviton3, Neoverse V1/N2)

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


def cpu_has_bf16(cpuinfo: str) -> bool:
    """Whether a /proc/cpuinfo text lists a native bf16 dot-product unit on every CPU: x86 "flags" with one of
    ``BF16_CPU_FLAGS``, aarch64 "Features" with ``BF16_ARM_FEATURES``."""
    wanted = {"flags": BF16_CPU_FLAGS, "Features": BF16_ARM_FEATURES}
    lines = [(key.strip(), value.split()) for key, sep, value in (line.partition(":") for line in cpuinfo.splitlines())
             if sep and key.strip() in wanted]
    return bool(lines) and all(any(f in flags for f in wanted[key]) for key, flags in lines)


def bf16_unsupported(device=None) -> str | None:
    """Why bf16 matmuls would not be fast on ``device`` (None / "cpu": this machine's CPU), or None when they
    are: a CUDA device needs compute capability 8.0 or later, a CPU native bf16 units (``cpu_has_bf16``)."""
    import torch  # deferred: torch is slow to import

    dev = torch.device(device or "cpu")
    if dev.type == "cuda":
        # compute capability 8 (Ampere) and later have bf16 tensor cores; torch.cuda.is_bf16_supported() also
        # says yes for older GPUs that only emulate it
        if torch.cuda.is_available() and torch.cuda.get_device_capability(dev)[0] >= 8:
            return None
        return "this CUDA device has no native bf16 (it needs compute capability 8.0 or later)"
    if dev.type != "cpu":
        return f"bf16 is only supported on cpu and cuda learners, not {dev.type}"
    try:
        with open("/proc/cpuinfo") as f:
            info = f.read()
    except OSError:
        return "cannot read /proc/cpuinfo to check the CPU for bf16 units"
    if cpu_has_bf16(info):
        return None
    return (f"this CPU has no native bf16 units (none of the flags {', '.join(BF16_CPU_FLAGS)}; on ARM the "
            f"feature bf16): bf16 would be emulated, several times slower than fp32")
