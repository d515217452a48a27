"""Compiled loops: every hot loop is compiled twice, threaded (numba.prange) and serial, and the
caller picks by the amount of work — below ~2e5 pairs the threads cost more than they save, and on
a busy machine OpenMP's spinning workers can make a small threaded loop 1000x slower."""

from __future__ import annotations

import numba

PARALLEL_WORK = 200_000


def both(fn):
    """(threaded, serial) compilations of ``fn``."""
    return numba.njit(parallel=True, cache=True)(fn), numba.njit(cache=True)(fn)


def pick(kernels: tuple, work: int):
    """The threaded compilation for ``work`` >= PARALLEL_WORK items, else the serial one."""
    return kernels[0] if work >= PARALLEL_WORK else kernels[1]
