"""Keep freed heap memory in the process for reuse (glibc), for the training and scoring loops.

Why: every training step allocates and frees the same large tensors (activations, gradients,
batches). glibc serves blocks above its mmap threshold with a fresh ``mmap`` and trims the heap
top back to the OS on free, so the next step faults every page in again, zero-filled by the
kernel. A whole `make train` took 434 million minor page faults and 1030 s of system time
(17 of its 124 CPU-minutes). With large mmap and trim thresholds the blocks stay in
the heap and are reused: a seq2seq SL20 micro-benchmark went from 1.6 M to 0.12 M faults and
26 % less CPU (docs/models.md, "A whole `make train`, measured"). Numerics are untouched (same
losses, same weights); the price is that memory freed after the peak is not returned until the
process exits.
"""
from __future__ import annotations

import ctypes
import ctypes.util

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD, _M_ARENA_MAX = -1, -3, -8   # mallopt(3) parameters (glibc)
MMAP_THRESHOLD = 1 << 30        # bytes; blocks up to this size come from the heap
TRIM_THRESHOLD = (1 << 31) - 1  # bytes of free heap top kept (mallopt takes an int)


def keep_freed_memory() -> bool:
    """Set glibc's mmap and trim thresholds and one malloc arena for this process (and the
    workers it forks later).
    Returns False, changing nothing, where the C library has no mallopt (not glibc)."""
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError, TypeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    # One arena for every thread. A thread's first malloc gives it an arena of its own, and a
    # child forked from that thread keeps it: multiprocessing.Pool forks its replacement workers
    # (maxtasksperchild) from its worker-handler thread. Such arenas grow in 64 MB heaps that are
    # unmapped whole once empty, whatever the trim threshold, so those workers faulted every
    # step in again (3.1 M faults per CPU-minute, as with glibc's defaults).
    # The training and scoring loops allocate from one thread (1 torch thread), so one arena
    # costs no lock contention that matters.
    # mallopt returns 1 on success; a value glibc refuses leaves its default in place.
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)) & bool(
        mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD)) & bool(mallopt(_M_ARENA_MAX, 1))
