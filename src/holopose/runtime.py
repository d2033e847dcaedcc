"""Process settings for steady per-frame latency (no holopose imports: usable from any layer).

Why the allocator matters here: one TinyGedanken forward at batch 1 allocates about a dozen
temporary arrays of 0.4 to 1.6 MB. With glibc's default settings such blocks are often handed
back to the operating system when freed (mmap'd blocks, or a trimmed heap top), so the next
frame gets fresh pages, which the kernel must fault in and zero: about 930 minor page faults
(3.7 MB) per forward on this project's reference CPU, which cost about a third of the forward's
time. Keeping freed blocks in the process removes them (0 faults per forward once warm); see
``benchmarks/allocator_latency.py`` and the README's Speed section.

The same can be had without code, before Python starts:
``MALLOC_MMAP_THRESHOLD_=33554432 MALLOC_TRIM_THRESHOLD_=134217728`` (or a caching allocator
such as jemalloc or tcmalloc through ``LD_PRELOAD``).
"""
from __future__ import annotations

import ctypes
import ctypes.util
import platform
import resource
from typing import Any

__all__ = ["tune_allocator", "allocator_state", "minor_page_faults"]

# mallopt parameter numbers, from glibc's malloc.h
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
#: Upper bound glibc accepts for M_MMAP_THRESHOLD on 64-bit systems (HEAP_MAX_SIZE / 2).
_MMAP_THRESHOLD_MAX = 32 << 20

_applied: dict[str, Any] | None = None


def _glibc() -> Any:
    if platform.system() != "Linux":
        return None
    name = ctypes.util.find_library("c") or "libc.so.6"
    try:
        libc = ctypes.CDLL(name)
        version = libc.gnu_get_libc_version
    except (OSError, AttributeError):  # musl and others have no gnu_get_libc_version
        return None
    version.restype = ctypes.c_char_p
    return libc


def tune_allocator(*, mmap_threshold_mb: int = 32, trim_threshold_mb: int = 128
                   ) -> dict[str, Any]:
    """Keep freed memory blocks in the process instead of returning them to the system.

    Process-wide and lasting (glibc's ``mallopt``): blocks under ``mmap_threshold_mb`` come from
    the heap, and up to ``trim_threshold_mb`` of free heap top is kept. The cost is memory that
    stays mapped after a peak (at most the thresholds, plus fragmentation); the gain is a
    forward pass that touches no fresh page once warm. Call it once, early, in a process that
    measures or controls something frame by frame (the ``track`` and ``bench`` commands do).

    Args:
        mmap_threshold_mb: blocks at least this large (MiB) are still mmap'd (1 to 32).
        trim_threshold_mb: free heap top (MiB) kept before trimming (at least the former).

    Returns:
        What was done: ``{"applied": bool, "allocator": "glibc <version>" or a reason,
        "mmap_threshold_bytes", "trim_threshold_bytes"}``. Not applied (and harmless)
        where the C library is not glibc.

    Raises:
        ValueError: thresholds out of range.
    """
    global _applied
    if not 1 <= mmap_threshold_mb <= _MMAP_THRESHOLD_MAX >> 20:
        raise ValueError(f"mmap_threshold_mb must be in 1..{_MMAP_THRESHOLD_MAX >> 20}, got "
                         f"{mmap_threshold_mb!r}")
    if trim_threshold_mb < mmap_threshold_mb:
        raise ValueError(f"trim_threshold_mb ({trim_threshold_mb}) must be at least "
                         f"mmap_threshold_mb ({mmap_threshold_mb})")
    libc = _glibc()
    mmap_b, trim_b = mmap_threshold_mb << 20, trim_threshold_mb << 20
    if libc is None:
        return {"applied": False, "allocator": f"not glibc ({platform.system()})",
                "mmap_threshold_bytes": None, "trim_threshold_bytes": None}
    ok = bool(libc.mallopt(_M_MMAP_THRESHOLD, mmap_b)) and bool(
        libc.mallopt(_M_TRIM_THRESHOLD, trim_b))
    _applied = {"applied": ok,
                "allocator": "glibc " + libc.gnu_get_libc_version().decode(),
                "mmap_threshold_bytes": mmap_b if ok else None,
                "trim_threshold_bytes": trim_b if ok else None}
    return dict(_applied)


def allocator_state() -> dict[str, Any] | None:
    """What the last :func:`tune_allocator` call in this process did, or None if none ran."""
    return None if _applied is None else dict(_applied)


def minor_page_faults() -> int:
    """Minor page faults of this process so far (``getrusage``): the count of fresh pages the
    kernel mapped in; a difference around a call counts the pages that call touched first."""
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_minflt)
