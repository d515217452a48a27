"""Compiled loops: every hot loop is compiled twice, threaded (numba.prange) and serial, and the
caller picks by the amount of work, so that no thread is started for a small loop.

PARALLEL_WORK is the work, in pairs (or candidate pairs scanned by the search), below which a loop
runs serially. Measured on the 2-core machine this was written on, shared with other jobs (load
average 4-6), median of >= 5 calls, threaded time / serial time: the fused search + pair block
1.0 at 2e4-2e5 pairs, 0.6-1.35 at 6e5-6e6; a mat-vec 1.2-1.5 at 2e4-2e5 pairs, 0.8-1.1 above.
On a loaded machine a second thread gains little at any size and costs up to 1.7x on small
loops; below 2e5 pairs a loop takes under ~0.3 ms serially, about what waking a sleeping worker
can cost, so small loops never start threads.

OpenMP's worker threads spin for a while after every threaded loop. On a machine shared with
other work they take the core from the serial code that follows: a 0.5 ms serial loop run right
after a threaded one took 8 ms (median of 50, 2 cores, load ~4). Unless the user chose otherwise,
the workers are told to sleep instead (``OMP_WAIT_POLICY=PASSIVE``, read when numba first starts
its OpenMP threads, i.e. at the first threaded loop).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import types  # noqa: E402

import numba  # noqa: E402  (after the OpenMP setting)

PARALLEL_WORK = 200_000


def both(fn):
    """(threaded, serial) compilations of ``fn``. The serial one compiles a copy named
    ``<name>_serial``: numba's on-disk cache keys a function by its name and line, not by its
    flags, so under one name the two would load each other's machine code (whichever was
    compiled first)."""
    serial = types.FunctionType(fn.__code__, fn.__globals__, fn.__name__ + "_serial",
                                fn.__defaults__, fn.__closure__)
    serial.__qualname__ = fn.__qualname__ + "_serial"
    serial.__doc__ = fn.__doc__
    return numba.njit(parallel=True, cache=True)(fn), numba.njit(cache=True)(serial)


def choices(kernels: tuple) -> tuple:
    """The compilations :func:`pick` may return on this process's threads: both, or the serial
    one alone on one thread (a process-pool worker), so that warming up compiles nothing that
    will not run (the threaded compilations take about 2.5x as long to compile)."""
    return kernels if numba.get_num_threads() > 1 else kernels[1:]


def ordered(calls: list, reverse: bool) -> list:
    """``calls`` in their order, or reversed: two processes that warm up at once from an empty
    cache walk the list from opposite ends, each compiling about half of it and loading the
    other half from numba's on-disk cache as the other process writes it."""
    return calls[::-1] if reverse else calls


def pick(kernels: tuple, work: float):
    """The threaded compilation for ``work`` >= PARALLEL_WORK items on more than one thread,
    else the serial one."""
    threaded = work >= PARALLEL_WORK and numba.get_num_threads() > 1
    return kernels[0] if threaded else kernels[1]
