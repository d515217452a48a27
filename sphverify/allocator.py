"""How this process and its workers take memory: most arrays of a case are per-pair tables of
tens to hundreds of MB that live for one operator, and the C library's defaults make every one
of them cost page faults anew.

glibc serves each from a fresh mmap and returns it on free, so every one is page-faulted in
anew, and numpy asks for transparent huge pages on them, so each fault may first compact
memory. Measured on the default suite, cold, 2 workers: 3 min 07 s as is, 2 min 47 s without
numpy's huge-page advice, 2 min 37 s with glibc also keeping freed memory for reuse (system
time 57 s -> 26 s). The threshold below which glibc takes memory from its heap, not from mmap,
must lie above the largest such array: at 32 MB a 200 MB array still costs ~800 page faults on
every allocation, at 2 GiB none (measured; glibc 2.36 takes any value that fits a C int). A
process then holds its largest case's memory until it exits, which is what the memory budget
(``budget``) already charges a worker.
"""

from __future__ import annotations

import contextlib
import os
import platform

import numpy as np

__all__ = ["WORKER_ENVIRONMENT", "keep_freed_memory", "no_huge_pages"]

# The environment a worker process starts in (a variable the user has set is left as it is).
WORKER_ENVIRONMENT = {"NUMPY_MADVISE_HUGEPAGE": "0",
                      "MALLOC_MMAP_THRESHOLD_": str(2**31 - 1),
                      "MALLOC_TRIM_THRESHOLD_": str(2**31 - 1)}
_MALLOPT = {"MALLOC_MMAP_THRESHOLD_": -3, "MALLOC_TRIM_THRESHOLD_": -1}   # glibc's M_ numbers


def keep_freed_memory() -> bool:
    """The glibc settings of :data:`WORKER_ENVIRONMENT` in this process, by ``mallopt`` (glibc
    reads the variables only when a process starts): for a serial run and for the benchmark,
    whose ratios would otherwise depend on which stage first grew glibc's adaptive threshold.
    A variable the user has set is left alone. From then on this process keeps freed memory for
    reuse (glibc has no call back to its adaptive threshold). False where it cannot be set (a C
    library other than glibc). Measured on square-2d, serial, one thread, twice each: 29-31 s
    as glibc starts (system time 8-8.6 s), 22.6-22.8 s so (system time 1.8 s)."""
    import ctypes

    if platform.libc_ver()[0] != "glibc":
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    return all(bool(mallopt(param, int(WORKER_ENVIRONMENT[name])))
               for name, param in _MALLOPT.items() if name not in os.environ)


@contextlib.contextmanager
def no_huge_pages():
    """numpy's huge-page advice off in this process while the block runs, as
    :data:`WORKER_ENVIRONMENT` turns it off in the workers (numpy reads the variable only when
    it is imported, so here it is numpy's own switch); the user's NUMPY_MADVISE_HUGEPAGE, when
    set, is left to decide. Measured on catalogue-annulus, serial, one thread: 35-39 s with the
    advice, 27-30 s without (system time 10-11 s -> 4.5-4.9 s)."""
    toggle = getattr(getattr(np, "_core", None) and np._core.multiarray,
                     "_set_madvise_hugepage", None)
    if toggle is None or "NUMPY_MADVISE_HUGEPAGE" in os.environ:
        yield
        return
    previous = toggle(False)
    try:
        yield
    finally:
        toggle(previous)
