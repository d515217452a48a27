"""The pair block: the pairs between targets and one source set, with their kernel values.

A block carries, per pair, dx = x_i - y_j, the volume-weighted kernel ``w = V_j W_ij`` and
``f = V_j W'(r_ij)/r_ij`` (so V_j grad_i W_ij = f x_ij), and the compiled passes over its CSR pairs
(row sums, mat-vecs, moments, row combinations and scalings) that the operator forms are built
from (``operators.forms``). ``block`` finds the pairs and their values in one search
(``neighbors.search``); ``make_block`` computes the values on given pairs.

A coefficient that is a product of two per-pair factors (the gradient's f x_ij,k, the Morris
Laplacian's -2 f) is kept as a ``Product`` and never stored: every pass forms c_ij = a_ij b_ij as
it reads the pair -- one rounding, the number a stored product holds -- so an operator that a real
SPH code would evaluate straight from its kernel values is evaluated that way here, without a
per-pair array written once and read once.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import partial

import numba
import numpy as np
import scipy.sparse as sp
from numba import types
from numba.extending import overload
from numpy.lib.mixins import NDArrayOperatorsMixin

from .. import neighbors
from ..jit import both, choices, ordered, pick
from ..kernels import Kernel, compiled_shape, pair_weights
from ..neighbors import Pairs

__all__ = ["Wall", "Block", "Product", "dense", "block", "make_block", "warm_up", "absmatvec"]


@dataclass(frozen=True, eq=False)
class Product(NDArrayOperatorsMixin):
    """A pair coefficient c_ij = a_ij b_ij kept as its two factors (``b`` a number: the same on
    every pair). The passes of ``Block`` form each c_ij as they read it; ``dense`` stores it,
    and so does any numpy arithmetic on it (``-c``, ``c * x``, ``np.abs(c)``: arrays), so a
    form or a plugin that computes with coefficients needs to know nothing of products."""

    a: np.ndarray
    b: np.ndarray | float

    @classmethod
    def of(cls, a: np.ndarray, b: np.ndarray | float) -> "Product":
        """a_ij b_ij, or a_ij b for a number b."""
        return cls(np.ascontiguousarray(a, float),
                   np.ascontiguousarray(b, float) if np.ndim(b) else float(b))

    def __len__(self) -> int:
        return len(self.a)

    def __array__(self, dtype=None, copy=None):
        out = dense(self)
        return out if dtype is None else out.astype(dtype)

    def __array_ufunc__(self, ufunc, method, *inputs, **kwargs):
        inputs = tuple(dense(v) if isinstance(v, Product) else v for v in inputs)
        return getattr(ufunc, method)(*inputs, **kwargs)


def dense(c: np.ndarray | Product) -> np.ndarray:
    """The coefficient ``c`` as a stored array (a ``Product`` multiplied out, by the compiled
    pass that every other pass forms its c_ij with: the same numbers)."""
    if not isinstance(c, Product):
        return c
    out = np.empty(len(c.a))
    pick(_product, len(out))(c.a, c.b, out)
    return out


def _factors(c: np.ndarray | Product) -> tuple[np.ndarray, np.ndarray | float | None]:
    """(a, b) with c_ij = a_ij b_ij; a stored coefficient: (c, None)."""
    if isinstance(c, Product):
        return c.a, c.b
    return np.ascontiguousarray(c, float), None


def _at(a, b, k):
    """c_k = a_k b_k, a_k b for a number b, a_k for b None (compiled for each: ``_at_typed``)."""


@overload(_at, inline="always")
def _at_typed(a, b, k):
    if isinstance(b, types.Array):
        return lambda a, b, k: a[k] * b[k]
    if isinstance(b, types.NoneType):
        return lambda a, b, k: a[k]
    return lambda a, b, k: a[k] * b


@dataclass(frozen=True)
class Wall:
    """What a block of wall quadrature nodes carries besides its pairs: the outward unit normal
    at every node, the wall distance of every target, and 1.0 on the nodes of walls with
    Dirichlet data (0.0 where the wall gives Neumann data). With ``pair_depth`` the distance a
    wall term divides by is that of each pair, |(x_i - y_s) . n_s|, kept above ``pair_depth``
    (Ferrand et al. 2013's wall-shear term), instead of the target's own wall distance."""

    normal: np.ndarray      # (n_sources, d)
    depth: np.ndarray       # (n_targets,)
    dirichlet: np.ndarray   # (n_sources,)
    pair_depth: float = 0.0  # > 0: the wall distance of a pair is max(|x_is . n_s|, pair_depth)


@dataclass(frozen=True)
class Block:
    """Pair data between the targets and one source set.

    ``channel`` says what the sources are: "volume" (particles, images, dummies, quadrature
    nodes: w = V_j W_ij), or the nodes of a boundary quadrature on the walls, whose pairs carry
    w = A_s W(x_i - y_s) (A_s the node's area) and whose values are the wall's data: "value"
    (the trace u_w) or "flux" (du/dn); ``wall`` holds their normals. An operator form with
    boundary-integral terms (``OperatorForm.wall_terms``) gives them their coefficients.
    """

    pairs: Pairs
    dx: np.ndarray        # (npairs, d): x_i - y_j (a view of a (d, npairs) array when compiled)
    w: np.ndarray         # (npairs,): V_j W_ij
    f: np.ndarray         # (npairs,): V_j W'(r_ij) / r_ij   (0 for the self pair)
    y: np.ndarray         # (n_sources, d) source positions
    channel: str = "volume"
    wall: Wall | None = None
    volume: np.ndarray | None = None   # (n_sources,) V_j (or a node's area), unscaled

    @property
    def surface(self) -> bool:
        return self.channel != "volume"

    def kept(self, keep: np.ndarray) -> "Block":
        """The same pairs over the sources where the mask ``keep`` holds, renumbered in their
        order (every paired source must be kept): a neighbour search of the kept sources alone
        gives these pairs, so no second search is made."""
        index = np.cumsum(keep) - 1
        p = self.pairs
        pairs = Pairs(p.indptr, index[p.indices].astype(p.indices.dtype), int(keep.sum()))
        return replace(self, pairs=pairs, y=self.y[keep],
                       volume=None if self.volume is None else self.volume[keep],
                       wall=None if self.wall is None else replace(
                           self.wall, normal=self.wall.normal[keep],
                           dirichlet=self.wall.dirichlet[keep]))

    @property
    def n_targets(self) -> int:
        return len(self.pairs.indptr) - 1

    def matrix(self, data: np.ndarray | Product) -> sp.csr_matrix:
        """The (n_targets, n_sources) CSR matrix with ``data`` on the pairs."""
        p = self.pairs
        return sp.csr_matrix((dense(data), p.indices, p.indptr),
                             shape=(self.n_targets, p.n_sources))

    def rowsum(self, data: np.ndarray | Product) -> np.ndarray:
        """sum_j data_ij for every target i."""
        a, b = _factors(data)
        return pick(_csr_rowsum, len(a))(self.pairs.indptr, a, b)

    def matvec(self, data: np.ndarray | Product, v: np.ndarray) -> np.ndarray:
        """sum_j data_ij v_j for every target i."""
        a, b = _factors(data)
        return pick(_csr_matvec, len(a))(self.pairs.indptr, self.pairs.indices, a, b, v)

    def absmatvec(self, data: np.ndarray | Product, v: np.ndarray) -> np.ndarray:
        """sum_j |data_ij| v_j for every target i."""
        a, b = _factors(data)
        return pick(_csr_absmatvec, len(a))(self.pairs.indptr, self.pairs.indices, a, b, v)

    def matvecs(self, data: list[np.ndarray | Product], v: np.ndarray) -> list[np.ndarray]:
        """[sum_j d_ij v_j for d in data]: the same numbers as ``matvec`` on each, up to three
        per pass over the pairs (the indices and v_j are read once for all)."""
        p, out = self.pairs, []
        for k in range(0, len(data), 3):
            group = [_factors(d) for d in data[k:k + 3]]
            m = len(group)
            group = group + [group[0]] * (3 - m)
            res = pick(_csr_matvec3, m * p.n_pairs)(p.indptr, p.indices,
                                                     *[f for ab in group for f in ab], v, m)
            out += list(res[:m])
        return out

    def moments(self, data: np.ndarray | Product, order: int,
                full: bool = False) -> np.ndarray:
        """Per target the moment of ``data`` over its pairs in xi = y_j - x_i: sum_j d_ij xi_a
        (order 1, (n, d)) or sum_j (d_ij xi_a) xi_b (order 2, (n, d, d); the upper triangle
        mirrored unless ``full``), each sum in the pairs' order -- the numbers of
        ``rowsum(data * xi[:, a] * xi[:, b])`` without its per-pair temporaries."""
        a, b = _factors(data)
        sums = pick(_csr_moments, len(a))(self.pairs.indptr, a, b, np.asarray(self.dx), order,
                                          full)
        return sums[:, :, 0] if order == 1 else sums

    def direction_tensor(self, factor: float) -> np.ndarray:
        """(d, d, npairs): ((factor f_ij / r_ij^2) dx_a) dx_b on every pair (the self pair, r = 0,
        divided by 1): factor V_j W'(r)/r e_ij (x) e_ij with e_ij = x_ij / r_ij, the Cleary
        Laplacian's weights, in one pass (r^2 summed over the axes in turn)."""
        out = np.empty((self.dx.shape[1],) * 2 + (len(self.f),))
        pick(_direction_tensor, len(self.f))(self.f, np.asarray(self.dx), float(factor), out)
        return out

    def rowcombine(self, weights: np.ndarray, data: list[np.ndarray | Product]) -> np.ndarray:
        """sum_k weights_ik data_k,ij over the pairs, k < 3, added in k's order: the numbers of
        ``sum(weights[rows, k] * data[k] for k)`` without its per-pair temporaries."""
        m = len(data)
        group = [_factors(d) for d in data]
        group = group + [group[0]] * (3 - m)
        out = np.empty(self.pairs.n_pairs)
        pick(_csr_rowcombine, len(out))(self.pairs.indptr, np.ascontiguousarray(weights, float),
                                        *[f for ab in group for f in ab], m, out)
        return out

    def scaled(self, row_factor: np.ndarray | None = None,
               source_mask: np.ndarray | None = None) -> "Block":
        """Rows scaled by ``row_factor`` (Shepard) and/or pairs to masked-out sources zeroed:
        w and f times s_ij = row_factor_i source_mask_j (dx and the pairs are shared); the
        volumes of masked-out sources become 0 (forms that weigh pairs by V_j alone, MPS)."""
        p, n = self.pairs, len(self.w)
        rf = np.ones(0) if row_factor is None else np.ascontiguousarray(row_factor, float)
        sm = np.ones(0) if source_mask is None else np.ascontiguousarray(source_mask, float)
        w, f = np.empty(n), np.empty(n)
        pick(_csr_scale, n)(p.indptr, p.indices, self.w, self.f, rf, sm, w, f)
        volume = self.volume if source_mask is None or self.volume is None else \
            self.volume * np.asarray(source_mask, float)
        return Block(p, self.dx, w, f, self.y, self.channel, self.wall, volume)


def _csr_matvec_py(indptr, indices, a, b, v):
    n = len(indptr) - 1
    out = np.zeros(n)
    for i in numba.prange(n):
        s = 0.0
        for k in range(indptr[i], indptr[i + 1]):
            s += _at(a, b, k) * v[indices[k]]
        out[i] = s
    return out


_csr_matvec = both(_csr_matvec_py)


def _csr_absmatvec_py(indptr, indices, a, b, v):
    n = len(indptr) - 1
    out = np.zeros(n)
    for i in numba.prange(n):
        s = 0.0
        for k in range(indptr[i], indptr[i + 1]):
            s += abs(_at(a, b, k)) * v[indices[k]]
        out[i] = s
    return out


_csr_absmatvec = both(_csr_absmatvec_py)


def absmatvec(P, v: np.ndarray) -> np.ndarray:
    """|P| v for a scipy CSR matrix P, by the compiled pass (threaded for a large P)."""
    indices = P.indices.astype(neighbors.INDEX, copy=False)
    return pick(_csr_absmatvec, P.nnz)(P.indptr.astype(np.int64), indices,
                                       P.data.astype(float, copy=False), None,
                                       np.ascontiguousarray(v, dtype=float))


def _csr_matvec3_py(indptr, indices, a0, b0, a1, b1, a2, b2, v, m):
    """(sum_j d0_ij v_j, ...) for the first m of d0, d1, d2 (d = a b): each sum in the order of
    _csr_matvec, the rows' indices and v_j read once."""
    n = len(indptr) - 1
    o0, o1, o2 = np.zeros(n), np.zeros(n if m > 1 else 0), np.zeros(n if m > 2 else 0)
    for i in numba.prange(n):
        s0 = s1 = s2 = 0.0
        for k in range(indptr[i], indptr[i + 1]):
            vj = v[indices[k]]
            s0 += _at(a0, b0, k) * vj
            if m > 1:
                s1 += _at(a1, b1, k) * vj
            if m > 2:
                s2 += _at(a2, b2, k) * vj
        o0[i] = s0
        if m > 1:
            o1[i] = s1
        if m > 2:
            o2[i] = s2
    return o0, o1, o2


_csr_matvec3 = both(_csr_matvec3_py)


def _csr_rowsum_py(indptr, a, b):
    n = len(indptr) - 1
    out = np.zeros(n)
    for i in numba.prange(n):
        s = 0.0
        for k in range(indptr[i], indptr[i + 1]):
            s += _at(a, b, k)
        out[i] = s
    return out


_csr_rowsum = both(_csr_rowsum_py)


def _csr_moments_py(indptr, ca, cb, dx, order, full):
    """out[i, a, b] = sum_k (c_k xi_k,a) xi_k,b (order 2; b >= a unless ``full``, the rest
    mirrored) or out[i, a, 0] = sum_k c_k xi_k,a (order 1), c = ca cb, xi = -dx, summed in k's
    order (a row's pairs read once per component: they are in cache, and the sum stays in a
    register)."""
    n, d = len(indptr) - 1, dx.shape[1]
    out = np.zeros((n, d, d))
    for i in numba.prange(n):
        for a in range(d):
            if order == 1:
                s = 0.0
                for k in range(indptr[i], indptr[i + 1]):
                    s += _at(ca, cb, k) * -dx[k, a]
                out[i, a, 0] = s
                continue
            for b in range(0 if full else a, d):
                s = 0.0
                for k in range(indptr[i], indptr[i + 1]):
                    s += _at(ca, cb, k) * -dx[k, a] * -dx[k, b]
                out[i, a, b] = s
        if order == 2 and not full:
            for a in range(d):
                for b in range(a):
                    out[i, a, b] = out[i, b, a]
    return out


_csr_moments = both(_csr_moments_py)


def _direction_tensor_py(f, dx, factor, out):
    """out[a, b, k] = ((factor f_k / q_k) dx_k,a) dx_k,b, q_k = sum_a dx_k,a^2 (1 where 0)."""
    n, d = len(f), dx.shape[1]
    for k in numba.prange(n):
        q = 0.0
        for a in range(d):
            q += dx[k, a] * dx[k, a]
        g = (factor * f[k]) / (q if q > 0 else 1.0)
        for a in range(d):
            for b in range(d):
                out[a, b, k] = (g * dx[k, a]) * dx[k, b]


_direction_tensor = both(_direction_tensor_py)


def _csr_rowcombine_py(indptr, weights, a0, b0, a1, b1, a2, b2, m, out):
    """out_ij = 0 + weights_i0 d0_ij [+ weights_i1 d1_ij [+ weights_i2 d2_ij]] (m terms,
    d = a b)."""
    n = len(indptr) - 1
    for i in numba.prange(n):
        for k in range(indptr[i], indptr[i + 1]):
            s = 0.0
            s += weights[i, 0] * _at(a0, b0, k)
            if m > 1:
                s += weights[i, 1] * _at(a1, b1, k)
            if m > 2:
                s += weights[i, 2] * _at(a2, b2, k)
            out[k] = s


_csr_rowcombine = both(_csr_rowcombine_py)


def _csr_scale_py(indptr, indices, w, f, row_factor, source_mask, w_out, f_out):
    """w_out, f_out = s w, s f with s_ij = row_factor_i source_mask_j (an empty array: 1)."""
    n = len(indptr) - 1
    for i in numba.prange(n):
        for k in range(indptr[i], indptr[i + 1]):
            s = 1.0
            if len(row_factor):
                s = s * row_factor[i]
            if len(source_mask):
                s = s * source_mask[indices[k]]
            w_out[k] = w[k] * s
            f_out[k] = f[k] * s


_csr_scale = both(_csr_scale_py)


def _product_py(a, b, out):
    """out = a * b elementwise, or a * b for a number b."""
    for k in numba.prange(len(a)):
        out[k] = _at(a, b, k)


_product = both(_product_py)


def _pair_block_py(indptr, indices, x, y, volume, sid, c, h, dx, w, f):
    """dx[:, k] = x_i - y_j, (w, f) by ``kernels.pair_weights`` for every stored pair k = (i, j)."""
    n, d = x.shape
    for i in numba.prange(n):
        for k in range(indptr[i], indptr[i + 1]):
            j = indices[k]
            acc = 0.0
            for a in range(d):
                e = x[i, a] - y[j, a]
                dx[a, k] = e
                acc += e * e
            w[k], f[k] = pair_weights(sid, np.sqrt(acc), volume[j] * c, h)


_pair_block = both(_pair_block_py)


def warm_up(reverse: bool = False) -> None:
    """Run the compilations of the loops the study uses that may run here (``jit.choices``)
    once, in ``jit.ordered`` order, for a stored coefficient and a ``Product`` of two arrays or
    of an array and a number (loads the machine code, or compiles it; the study's blocks come
    from ``block``, so make_block's pass compiles on its first call)."""
    indptr, indices, data = np.array([0, 1]), np.zeros(1, neighbors.INDEX), np.ones(1)
    out = np.zeros((2, 1))
    dx, weights, tensor = np.zeros((2, 2)), np.ones((1, 3)), np.zeros((2, 2, 2))
    calls = []
    for matvec, matvec3, absmatvec, rowsum, scale, product, moments, tensor_of, rowcombine in zip(
            *map(choices, (_csr_matvec, _csr_matvec3, _csr_absmatvec, _csr_rowsum, _csr_scale,
                           _product, _csr_moments, _direction_tensor, _csr_rowcombine))):
        calls.append(partial(scale, indptr, indices, data, data, data, data, out[0], out[1]))
        for b in (None, data, 1.0):
            calls += [partial(matvec, indptr, indices, data, b, data),
                      partial(matvec3, indptr, indices, *[data, b] * 3, data, 3),
                      partial(absmatvec, indptr, indices, data, b, data),
                      partial(rowsum, indptr, data, b),
                      partial(rowcombine, indptr, weights, *[data, b] * 3, 3, out[0])]
            if b is not None:               # dense() multiplies Products alone
                calls.append(partial(product, data, b, out[0]))
            # both layouts of the blocks' dx: (n, d) and (d, n).T
            calls += [partial(moments, indptr, data, b, d, 2, False) for d in (dx, dx.T)]
        calls += [partial(tensor_of, dx[0], d, 1.0, tensor) for d in (dx, dx.T)]  # two pairs
    for call in ordered(calls, reverse):
        call()


def block(x: np.ndarray, y: np.ndarray, volume: np.ndarray, kernel: Kernel, h: float) -> Block:
    """The pairs between targets ``x`` and sources ``y`` (volumes ``volume``) within the
    kernel's support, with their kernel values: one search whose pass also computes dx, w and f
    (``neighbors.search``) for a built-in kernel; the search, then ``make_block``, for a
    kernel given as numpy functions."""
    dim = x.shape[1]
    sid = compiled_shape(kernel, dim)
    if sid is None:
        return make_block(x, y, volume, neighbors.pairs(x, y, kernel.support(h)), kernel, h)
    p, dx, w, f = neighbors.search(x, y, kernel.support(h), volume, sid,
                                   kernel.norm[dim] / h**dim, h)
    return Block(p, dx.T, w, f, y, volume=volume)


def make_block(x: np.ndarray, y: np.ndarray, volume: np.ndarray, pairs: Pairs, kernel: Kernel,
               h: float) -> Block:
    """Kernel values on the given pairs between targets ``x`` and sources ``y`` (volumes
    ``volume``): dx = x_i - y_j, r = |dx|, q = r/h, v = V_j C_d h^-d, w = v w(q) and
    f = v w'(q) / (r h) (0 at r = 0). A compiled pass over the pairs for a built-in kernel;
    numpy arrays of the same formulas for a kernel given as numpy functions."""
    dim = x.shape[1]
    sid = compiled_shape(kernel, dim)
    c = kernel.norm[dim] / h**dim
    if sid is not None:
        n = pairs.n_pairs
        dx, w, f = np.empty((dim, n)), np.empty(n), np.empty(n)
        pick(_pair_block, n)(pairs.indptr, pairs.indices, np.ascontiguousarray(x, float),
                             np.ascontiguousarray(y, float),
                             np.ascontiguousarray(volume, float), sid, c, h, dx, w, f)
        return Block(pairs, dx.T, w, f, y, volume=volume)
    rows, cols = pairs.rows, pairs.indices
    dx = x[rows] - y[cols]
    r2 = dx[:, 0] * dx[:, 0]
    for k in range(1, dim):             # summed in the order of the compiled loops
        r2 += dx[:, k] * dx[:, k]
    r = np.sqrt(r2)
    shape, slope = kernel.shape(dim)
    q = r / h
    v = volume[cols] * c
    w = v * shape(q)
    f = np.divide(v * slope(q), r * h, out=np.zeros_like(r), where=r > 0)
    return Block(pairs, dx, w, f, y, volume=volume)
