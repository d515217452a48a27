"""Fixed-radius neighbour search: a numba cell-linked list giving CSR pairs.

For query points x (n, d) and source points y (m, d), ``pairs(x, y, radius)`` returns the CSR
structure (indptr, indices) of all (i, j) with |x_i - y_j| < radius (1 - CUT_MARGIN), indices sorted
within each row. The margin makes the pair set independent of rounding at the cut: on a lattice
aligned with the support (3h/eps an integer, say), the neighbours at exactly one support radius
would otherwise be kept on one side of a particle and dropped on the other by the last bit of the
positions, which breaks the lattice's mirror symmetry (and the identities it gives, such as
sum_j V_j grad W_ij = 0). Pairs within 1e-10 relative of the cut are dropped on both sides; a kernel
that vanishes at its cut loses O(1e-10) of a contribution.

Both sets are sorted once by cell (a counting sort on cells of side radius / SUBCELLS; Hockney &
Eastwood 1988; Monaghan 2005 section 9), so each query scans 2 SUBCELLS + 1 contiguous runs of
sources, in increasing sorted position. A row therefore comes out ordered by the sources' sorted
positions, which is their original order whenever the sources already are in cell order; otherwise
the row is put in order in a scratch row per chunk of queries (packed (index, position) keys,
no allocation per row: an insertion sort for a short row, whose runs are nearly merged; for
a long one, where insertion would cost O(k^2) -- the continuous level's rows hold 1e4 Gauss
nodes in quadrature-cell order --, a merge of its ascending runs, one per cell scanned, in
O(k log r) for r runs; measured 1.25x faster searches than a general sort on the dummy layer
of catalogue-annulus-arc-continuous). Queries are independent: the rows are the same
bits on any number of threads. ``search`` computes each pair's geometry and kernel values in
the same pass when asked (the fused path of ``operators.block``). scipy's cKDTree is used
only as a check in the tests and as the baseline in the benchmark.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, partial

import numba
import numpy as np

from .jit import both, choices, ordered, pick
from .kernels import pair_weights

__all__ = ["Pairs", "pairs", "search", "CUT_MARGIN", "SUBCELLS"]

CUT_MARGIN = 1e-10
SUBCELLS = 2          # cells per radius along each axis (measured: 2 beats 1 and 3 in 2-D and 3-D)
INDEX = np.int32      # source indices (an index set past 2^31 particles does not fit in memory)
_COUNT, _INDICES, _BLOCK = 0, 1, 2
_CHUNK = 256          # queries per scratch row
_INSERTION = 64       # rows up to this long out of order are insertion-sorted, longer ones merged


@dataclass(frozen=True)
class Pairs:
    """CSR neighbour lists: row i holds the sources indices[indptr[i]:indptr[i+1]]."""

    indptr: np.ndarray     # (n + 1,) int64
    indices: np.ndarray    # (n_pairs,) int32
    n_sources: int

    @property
    def n_pairs(self) -> int:
        return len(self.indices)

    @cached_property
    def rows(self) -> np.ndarray:
        """The query index of every pair."""
        return np.repeat(np.arange(len(self.indptr) - 1, dtype=INDEX), np.diff(self.indptr))


@dataclass(frozen=True)
class _Grid:
    """Cells of side 1/inv over [lo, lo + ncell/inv); ``ncell`` padded to 3 axes with ones in
    front, the last axis being the one whose neighbouring cells are contiguous."""

    lo: np.ndarray
    inv: float
    ncell: np.ndarray


def _grid(x: np.ndarray, y: np.ndarray, radius: float) -> _Grid:
    """Cells of side radius / SUBCELLS covering both sets; coarser where that would give far more
    cells than points (a sparse set over a large box), which only lengthens the runs scanned."""
    dim = x.shape[1]
    # per axis: numpy's reduction over axis 0 of an (n, d) array is ~10x slower than over a column
    lo = np.array([min(x[:, a].min(), y[:, a].min()) for a in range(dim)])
    extent = np.array([max(x[:, a].max(), y[:, a].max()) for a in range(dim)]) - lo
    cell = float(radius) / SUBCELLS
    budget = 4 * (len(x) + len(y)) + 64
    while np.prod(np.floor(extent / cell) + 1) > budget:
        cell *= 2.0
    ncell = np.ones(3, np.int64)
    ncell[3 - dim:] = np.floor(extent / cell).astype(np.int64) + 1
    return _Grid(lo, 1.0 / cell, ncell)


@numba.njit(inline="always")
def _cell(p, lo, inv, n):
    return min(max(int((p - lo) * inv), 0), n - 1)


@numba.njit(inline="always")
def _coords(p, j, lo, inv, ncell):
    """Cell coordinates (a, b, c) of point j, on the padded axes."""
    d = p.shape[1]
    a = _cell(p[j, 0], lo[0], inv, ncell[0]) if d == 3 else 0
    b = _cell(p[j, d - 2], lo[d - 2], inv, ncell[1]) if d >= 2 else 0
    c = _cell(p[j, d - 1], lo[d - 1], inv, ncell[2])
    return a, b, c


@numba.njit(cache=True)
def _cell_sort(p, lo, inv, ncell):
    """(order, start): a stable counting sort of the points by cell; the points of cell key are
    order[start[key]:start[key + 1]], in increasing index."""
    m = p.shape[0]
    key = np.empty(m, np.int64)
    start = np.zeros(ncell[0] * ncell[1] * ncell[2] + 1, np.int64)
    for j in range(m):
        a, b, c = _coords(p, j, lo, inv, ncell)
        key[j] = (a * ncell[1] + b) * ncell[2] + c
        start[key[j] + 1] += 1
    for k in range(len(start) - 1):
        start[k + 1] += start[k]
    fill = start[:-1].copy()
    order = np.empty(m, np.int64)
    for j in range(m):
        order[fill[key[j]]] = j
        fill[key[j]] += 1
    return order, start


@numba.njit(inline="always")
def _merge_pass(src, k, dst) -> int:
    """Merge each two neighbouring ascending runs of src[:k] into dst[:k]; the runs left."""
    runs, i = 0, 0
    while i < k:
        m = i + 1
        while m < k and src[m - 1] < src[m]:
            m += 1
        e = m + 1 if m < k else m
        while e < k and src[e - 1] < src[e]:
            e += 1
        p, q, o = i, m, i
        while p < m and q < e:
            if src[p] < src[q]:
                dst[o] = src[p]
                p += 1
            else:
                dst[o] = src[q]
                q += 1
            o += 1
        for r in range(p, m):
            dst[o] = src[r]
            o += 1
        for r in range(q, e):
            dst[o] = src[r]
            o += 1
        runs += 1
        i = e
    return runs


@numba.njit(inline="always")
def _merge_runs(row, k, spare) -> None:
    """Sort row[:k] (distinct keys), a concatenation of ascending runs -- one per scanned cell,
    whose sources are in increasing index --, by merging neighbouring runs pass by pass
    (a natural merge sort: O(k log r) for r runs, against O(k log k) for a general sort;
    ``spare`` is scratch of the same length)."""
    while True:
        if _merge_pass(row, k, spare) == 1:
            row[:k] = spare[:k]
            return
        if _merge_pass(spare, k, row) == 1:
            return


def _walk_py(mode, xs, qorder, ys, order, vs, start, lo, inv, ncell, span, r2, indptr,
             indices, dx, w, f, sid, c, h, longest):
    """One pass over the queries, sorted by cell (xs[t] is query qorder[t], ys[s] is source
    order[s]): count the neighbours (mode _COUNT, returned per query), or write their indices
    (_INDICES), or the indices, dx = x_i - y_j (dx[k, pair]), w and f (_BLOCK; vs are the sorted
    source volumes, c = C_d h^-d, sid the kernel shape). Queries go in chunks of _CHUNK, each
    with a scratch row of ``longest`` entries (original index << 32 | sorted position)."""
    n, d = xs.shape
    counts = np.zeros(n if mode == _COUNT else 0, np.int64)
    for chunk in numba.prange((n + _CHUNK - 1) // _CHUNK):
        row, spare = np.empty(longest, np.int64), np.empty(longest, np.int64)
        for t in range(chunk * _CHUNK, min(n, (chunk + 1) * _CHUNK)):
            x0 = xs[t, 0]
            x1 = xs[t, 1] if d >= 2 else 0.0
            x2 = xs[t, 2] if d >= 3 else 0.0
            a, b, cc = _coords(xs, t, lo, inv, ncell)
            k = 0
            ordered, last = True, -1
            for aa in range(max(a - span, 0), min(a + span + 1, ncell[0])):
                for bb in range(max(b - span, 0), min(b + span + 1, ncell[1])):
                    base = (aa * ncell[1] + bb) * ncell[2]
                    for s in range(start[base + max(cc - span, 0)],
                                   start[base + min(cc + span + 1, ncell[2])]):
                        e = x0 - ys[s, 0]
                        acc = e * e
                        if d >= 2:
                            e = x1 - ys[s, 1]
                            acc += e * e
                        if d >= 3:
                            e = x2 - ys[s, 2]
                            acc += e * e
                        if acc < r2:
                            if mode != _COUNT:
                                j = order[s]
                                row[k] = (j << 32) | s
                                ordered = ordered and j > last
                                last = j
                            k += 1
            if mode == _COUNT:
                counts[qorder[t]] = k
                continue
            if not ordered and k > _INSERTION:  # by original index: keys are distinct
                _merge_runs(row, k, spare)
            elif not ordered:                  # insertion sort: short rows, runs nearly merged
                for p in range(1, k):
                    key = row[p]
                    q = p - 1
                    while q >= 0 and row[q] > key:
                        row[q + 1] = row[q]
                        q -= 1
                    row[q + 1] = key
            k0 = indptr[qorder[t]]
            for p in range(k):
                s = row[p] & 0xFFFFFFFF
                indices[k0 + p] = row[p] >> 32
                if mode == _BLOCK:
                    e = x0 - ys[s, 0]
                    dx[0, k0 + p] = e
                    acc = e * e
                    if d >= 2:
                        e = x1 - ys[s, 1]
                        dx[1, k0 + p] = e
                        acc += e * e
                    if d >= 3:
                        e = x2 - ys[s, 2]
                        dx[2, k0 + p] = e
                        acc += e * e
                    w[k0 + p], f[k0 + p] = pair_weights(sid, np.sqrt(acc), vs[s] * c, h)
    return counts


_walk = both(_walk_py)


def search(x: np.ndarray, y: np.ndarray, radius: float, volume: np.ndarray | None = None,
           sid: int = -1, c: float = 0.0, h: float = 1.0):
    """The one neighbour search: all pairs with |x_i - y_j| < radius (1 - CUT_MARGIN), and, if
    ``volume`` is given, in the same pass dx = x_i - y_j as a (d, n_pairs) array, w = V_j W_ij
    and f = V_j W'(r_ij) / r_ij of kernel shape ``sid`` (``kernels.pair_weights`` with
    v = V_j c, c = C_d h^-d). Two passes over the queries: count, then fill.

    Returns (Pairs, dx, w, f), the last three empty without ``volume``.
    """
    x, y = np.ascontiguousarray(x, float), np.ascontiguousarray(y, float)
    n, dim = x.shape
    block = volume is not None
    dx = np.zeros((dim, 0))
    w = f = np.zeros(0)
    if len(y) >= 2**31 or n >= 2**31:
        raise ValueError(f"{max(n, len(y))} points: the search indexes at most 2^31 - 1")
    if len(y) == 0 or n == 0 or not radius > 0:
        return Pairs(np.zeros(n + 1, np.int64), np.zeros(0, INDEX), len(y)), dx, w, f
    g = _grid(x, y, radius)
    order, start = _cell_sort(y, g.lo, g.inv, g.ncell)
    qorder, _ = _cell_sort(x, g.lo, g.inv, g.ncell)
    xs, ys = x[qorder], y[order]
    vs = np.ascontiguousarray(volume, float)[order] if block else w
    r2 = (float(radius) * (1.0 - CUT_MARGIN)) ** 2
    scanned = n * len(y) * (2 * SUBCELLS + 1) ** dim / max(len(start) - 1, 1)
    indptr = np.zeros(n + 1, np.int64)
    args = (g.lo, g.inv, g.ncell, SUBCELLS, r2)
    counts = pick(_walk, scanned)(_COUNT, xs, qorder, ys, order, vs, start, *args, indptr,
                                  np.zeros(0, INDEX), dx, w, f, sid, c, h, 0)
    np.cumsum(counts, out=indptr[1:])
    npairs = int(indptr[-1])
    indices = np.empty(npairs, INDEX)
    if block:
        dx, w, f = np.empty((dim, npairs)), np.empty(npairs), np.empty(npairs)
    pick(_walk, scanned + npairs)(_BLOCK if block else _INDICES, xs, qorder, ys, order, vs, start,
                                  *args, indptr, indices, dx, w, f, sid, c, h, counts.max())
    return Pairs(indptr, indices, len(y)), dx, w, f


def pairs(x: np.ndarray, y: np.ndarray, radius: float) -> Pairs:
    """All pairs (i, j) with |x_i - y_j| < radius (1 - CUT_MARGIN), as CSR over the queries."""
    return search(x, y, radius)[0]


def warm_up(reverse: bool = False) -> None:
    """Run the compilations of the walk that may run here (``jit.choices``) once on a few
    points, in ``jit.ordered`` order (loads the cached machine code, or compiles it)."""
    x = np.zeros((4, 2))
    g = _grid(x, x, 1.0)
    order, start = _cell_sort(x, g.lo, g.inv, g.ncell)

    calls = [partial(fn, mode, x, order, x, order, np.ones(4), start, g.lo, g.inv, g.ncell,
                     SUBCELLS, 1.0, np.arange(0, 20, 4), np.zeros(16, INDEX), np.zeros((2, 16)),
                     np.zeros(16), np.zeros(16), 4, 1.0, 1.0, 4)
             for fn in choices(_walk) for mode in (_COUNT, _BLOCK)]
    for call in ordered(calls, reverse):
        call()
