"""Giving freed heap back to the system: a process's resident memory after its work is done.

glibc keeps the memory that Python and numpy free in its arenas, for reuse; a process that
allocates tens of MB per job (a scan's B-scans, a report's figures) and frees them keeps its
resident size near its peak although it holds no more objects. Over hundreds of scans that
reads as a slowly growing RSS (the soak benchmark's memory figure; tracemalloc: +0.1 MB per
scan of Python objects). ``malloc_trim`` hands the free pages back.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc


def return_freed_memory(collect: bool = False) -> None:
    """Give the heap's free pages back to the system (glibc's ``malloc_trim``).

    Elsewhere than glibc, nothing. ``collect``: run a full garbage collection first (a worker
    between jobs; never on a real-time thread, which a full collection would stall for as long
    as the heap is big).
    """
    if collect:
        gc.collect()
    name = ctypes.util.find_library("c")
    if name is None:
        return
    try:
        trim = ctypes.CDLL(name).malloc_trim
    except (OSError, AttributeError):
        return
    trim.argtypes = [ctypes.c_size_t]
    trim(0)
