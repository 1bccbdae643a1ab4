"""Giving freed heap back to the system: a process's resident memory after its work is done.

glibc keeps the memory that Python and numpy free in its arenas, for reuse; a process that
allocates tens of MB per job (a scan's B-scans, a report's figures) and frees them keeps its
resident size near its peak although it holds no more objects. Over hundreds of scans that
reads as a slowly growing RSS (the soak benchmark's memory figure; tracemalloc: +0.1 MB per
scan of Python objects). ``malloc_trim`` hands the free pages back.

glibc also gives each thread that allocates an arena of its own, up to eight per core; each
keeps its own free memory. The controller (the loop, the bridge client's callbacks, the output
writer) filled to ~370 MB within two minutes of scans with the default, ~335 MB with two arenas
(``bench/bench_soak.py --minutes 8 --console``, MALLOC_ARENA_MAX=2, same step interval p99):
:func:`limit_arenas` at each process's start.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os

M_ARENA_MAX = -8
"""glibc's ``mallopt`` parameter for the number of arenas (malloc.h)."""
ARENAS = 2
"""Arenas per process (:func:`limit_arenas`): one for the main thread, one shared by the rest."""


def _libc() -> ctypes.CDLL | None:
    name = ctypes.util.find_library("c")
    if name is None:
        return None
    try:
        return ctypes.CDLL(name)
    except OSError:
        return None


def limit_arenas(arenas: int = ARENAS) -> bool:
    """Cap glibc's malloc arenas at ``arenas`` (as ``MALLOC_ARENA_MAX`` does), before threads.

    An explicit ``MALLOC_ARENA_MAX`` in the environment wins. True when the cap was set; False
    elsewhere than glibc.
    """
    if "MALLOC_ARENA_MAX" in os.environ:
        return False
    libc = _libc()
    mallopt = getattr(libc, "mallopt", None)
    if mallopt is None:
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    return bool(mallopt(M_ARENA_MAX, arenas))


def return_freed_memory(collect: bool = False) -> None:
    """Give the heap's free pages back to the system (glibc's ``malloc_trim``).

    Elsewhere than glibc, nothing. ``collect``: run a full garbage collection first (a worker
    between jobs; never on a real-time thread, which a full collection would stall for as long
    as the heap is big).
    """
    if collect:
        gc.collect()
    trim = getattr(_libc(), "malloc_trim", None)
    if trim is None:
        return
    trim.argtypes = [ctypes.c_size_t]
    trim(0)
