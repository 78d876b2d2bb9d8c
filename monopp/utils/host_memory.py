"""Keep freed host memory for reuse, so that a CPU training step does not page-fault.

PyTorch on the CPU allocates every tensor with the C library's ``malloc``. glibc serves a
block above its mmap threshold (128 KiB at start, raised adaptively) with a fresh ``mmap``
and gives the memory back to the kernel when it is freed, and it trims the top of its heap
whenever more than the trim threshold is free. A training step allocates and frees the same
few hundred activation and gradient buffers every step, so each step touches fresh pages
again: at the demo size (192x64, batch 4) about 15 000 minor page faults a step, each a trap
into the kernel (costly in a virtual machine, more so on a busy host).

:func:`keep_freed_memory` sets glibc's mmap threshold to its largest value (32 MiB on a 64-bit
system: blocks up to that size come from the heap) and turns heap trimming off, so freed
blocks are reused by the next step. The process keeps its peak memory instead of returning
it between steps. Nothing about the computation changes: the same kernels on the same
values, bit for bit. Elsewhere (macOS, Windows, a C library without ``mallopt``) it does
nothing and says so by returning False.
"""

from __future__ import annotations

import ctypes
import sys

__all__ = ["MMAP_THRESHOLD_MAX", "keep_freed_memory"]

# glibc's mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD = -1
_M_TOP_PAD = -2
_M_MMAP_THRESHOLD = -3

MMAP_THRESHOLD_MAX = 32 * 1024 * 1024
"""glibc's upper bound for M_MMAP_THRESHOLD on a 64-bit system (4 MiB * sizeof(long))."""

_TOP_PAD = 64 * 1024 * 1024  # grow the heap in steps of 64 MiB: fewer brk calls
_NEVER = 2**31 - 1  # the largest int mallopt takes: trim only above 2 GiB free at the top

_applied: bool | None = None


def keep_freed_memory() -> bool:
    """Tell glibc's malloc to keep freed blocks (up to 32 MiB each) for reuse.

    Process-wide and idempotent (the first call decides; later calls return its answer).
    DataLoader workers forked afterwards inherit the setting.

    Returns:
        True when glibc accepted the three settings; False on another platform or C library
        (nothing changed there).
    """
    global _applied
    if _applied is not None:
        return _applied
    _applied = False
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:  # musl and others name it differently; their malloc is not glibc's
        return False
    mallopt = getattr(libc, "mallopt", None)
    if mallopt is None:
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    settings = (
        (_M_MMAP_THRESHOLD, MMAP_THRESHOLD_MAX),
        (_M_TRIM_THRESHOLD, _NEVER),
        (_M_TOP_PAD, _TOP_PAD),
    )
    _applied = all(mallopt(param, value) == 1 for param, value in settings)
    return _applied
