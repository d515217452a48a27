"""SPH operators as sparse matrices over neighbour pairs.

Notation (docs/theory.md §1.1): x_ij = x_i - x_j, V_j the source volume,
grad_i W_ij = W'(r) x_ij / r, K_ij = -W'(r)/r >= 0. Every operator is assembled from *blocks*: one
block per source particle set (the fluid, its periodic images, its wall ghosts). A block carries,
per pair, the volume-weighted kernel ``w = V_j W_ij`` and ``f = V_j W'(r_ij)/r_ij`` (so
V_j grad_i W_ij = f x_ij).

An operator is a table of scalar entries, each a set of per-pair coefficients on every block plus
a diagonal on the targets' own values (the ``- u_i`` of the difference forms). Its value is

    sum_b R_b u_b + S u_t,

with u_b the values on block b's sources. ``Assembled.apply`` evaluates it by compiled mat-vecs;
``Assembled.matrices`` returns the very same coefficients as sparse R_b and S. Composed with the
map u_b = P_b u + a_b from the fluid unknowns to the source values (see ``boundary``), it is the
affine operator  M u + c,  M = sum_b R_b P_b + S,  c = sum_b R_b a_b — the matrix the stability
analysis uses, built from the same numbers.
Vector quantities are stacked component-major: [all x-components, all y-components, ...].

Forms (Monaghan 2005, Rep. Prog. Phys. 68; Bonet & Lok 1999, CMAME 180; Morris, Fox & Zhu 1997,
JCP 136; Cleary & Monaghan 1999, JCP 148):
  interpolation plain       sum V_j u_j W_ij
  gradient standard         sum V_j u_j grad_i W_ij
  gradient difference       sum V_j (u_j - u_i) grad_i W_ij
  gradient symmetric        sum V_j (u_j + u_i) grad_i W_ij
  gradient corrected        L_i sum V_j (u_j - u_i) grad_i W_ij,
                            L_i = [sum V_j grad_i W_ij (x) (x_j - x_i)]^-1   (Bonet-Lok)
  divergence (same forms)   with u_j grad_i W_ij -> u_j . grad_i W_ij
  laplacian morris          2 sum V_j (u_i - u_j) (x_ij . grad_i W_ij) / r_ij^2
  laplacian cleary          2 (d+2) sum V_j K_ij [(u_j - u_i) . x_ji] x_ji / r_ij^2
                            (vector; its continuum limit is lap u + 2 grad div u, so it equals
                            lap u only for divergence-free fields)
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Callable

import numba
import numpy as np
import scipy.sparse as sp

from . import neighbors, plugins
from .jit import both, pick
from .kernels import Kernel, compiled_shape, pair_weights
from .neighbors import Pairs

__all__ = ["Block", "Wall", "Entry", "Assembled", "OperatorForm", "OPERATORS",
           "register_operator", "get_operator", "block", "make_block", "assemble"]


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

    @property
    def n_targets(self) -> int:
        return len(self.pairs.indptr) - 1

    def matrix(self, data: np.ndarray) -> sp.csr_matrix:
        """The (n_targets, n_sources) CSR matrix with ``data`` on the pairs."""
        p = self.pairs
        return sp.csr_matrix((data, p.indices, p.indptr), shape=(self.n_targets, p.n_sources))

    def rowsum(self, data: np.ndarray) -> np.ndarray:
        """sum_j data_ij for every target i."""
        return pick(_csr_rowsum, len(data))(self.pairs.indptr, data)

    def matvec(self, data: np.ndarray, v: np.ndarray) -> np.ndarray:
        """sum_j data_ij v_j for every target i."""
        return pick(_csr_matvec, len(data))(self.pairs.indptr, self.pairs.indices, data, v)

    def absmatvec(self, data: np.ndarray, v: np.ndarray) -> np.ndarray:
        """sum_j |data_ij| v_j for every target i."""
        return pick(_csr_absmatvec, len(data))(self.pairs.indptr, self.pairs.indices, data, v)
    def product(self, a: np.ndarray, b: np.ndarray | float) -> np.ndarray:
        """a_ij b_ij over the pairs (or a_ij b for a number b): numpy's products, by a compiled
        pass threaded by the work."""
        out = np.empty(len(a))
        factor = np.ascontiguousarray(b, float) if np.ndim(b) else np.full(1, float(b))
        pick(_product, len(a))(np.ascontiguousarray(a, float), factor, out)
        return out

    def matvecs(self, data: list[np.ndarray], v: np.ndarray) -> list[np.ndarray]:
        """[sum_j d_ij v_j for d in data]: the same numbers as ``matvec`` on each, up to three
        per pass over the pairs (the indices and v_j are read once for all)."""
        p, out = self.pairs, []
        for k in range(0, len(data), 3):
            group = data[k:k + 3]
            m = len(group)
            group = group + [group[0]] * (3 - m)
            res = pick(_csr_matvec3, m * p.n_pairs)(p.indptr, p.indices, *group, v, m)
            out += list(res[:m])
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


def _csr_matvec_py(indptr, indices, data, v):
    n = len(indptr) - 1
    out = np.zeros(n)
    for i in numba.prange(n):
        s = 0.0
        for k in range(indptr[i], indptr[i + 1]):
            s += data[k] * v[indices[k]]
        out[i] = s
    return out


_csr_matvec = both(_csr_matvec_py)


def _csr_absmatvec_py(indptr, indices, data, v):
    n = len(indptr) - 1
    out = np.zeros(n)
    for i in numba.prange(n):
        s = 0.0
        for k in range(indptr[i], indptr[i + 1]):
            s += abs(data[k]) * v[indices[k]]
        out[i] = s
    return out


_csr_absmatvec = both(_csr_absmatvec_py)
def _csr_matvec3_py(indptr, indices, d0, d1, d2, v, m):
    """(sum_j d0_ij v_j, ...) for the first m of d0, d1, d2: each sum in the order of
    _csr_matvec, the rows' indices and v_j read once."""
    n = len(indptr) - 1
    o0, o1, o2 = np.zeros(n), np.zeros(n if m > 1 else 0), np.zeros(n if m > 2 else 0)
    for i in numba.prange(n):
        s0 = s1 = s2 = 0.0
        for k in range(indptr[i], indptr[i + 1]):
            vj = v[indices[k]]
            s0 += d0[k] * vj
            if m > 1:
                s1 += d1[k] * vj
            if m > 2:
                s2 += d2[k] * vj
        o0[i] = s0
        if m > 1:
            o1[i] = s1
        if m > 2:
            o2[i] = s2
    return o0, o1, o2


_csr_matvec3 = both(_csr_matvec3_py)


def _csr_rowsum_py(indptr, data):
    n = len(indptr) - 1
    out = np.zeros(n)
    for i in numba.prange(n):
        s = 0.0
        for k in range(indptr[i], indptr[i + 1]):
            s += data[k]
        out[i] = s
    return out


_csr_rowsum = both(_csr_rowsum_py)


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
    """out = a * b elementwise, or a * b[0] for a single-entry b."""
    n = len(a)
    if len(b) == 1 and n != 1:
        for k in numba.prange(n):
            out[k] = a[k] * b[0]
    else:
        for k in numba.prange(n):
            out[k] = a[k] * b[k]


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


def warm_up() -> None:
    """Run both compilations of the loops the study uses once (loads the machine code; the
    study's blocks come from ``block``, so make_block's pass compiles on its first call)."""
    indptr, indices, data = np.array([0, 1]), np.zeros(1, neighbors.INDEX), np.ones(1)
    out = np.zeros((2, 1))
    for matvec, matvec3, absmatvec, rowsum, scale, product in zip(
            _csr_matvec, _csr_matvec3, _csr_absmatvec, _csr_rowsum, _csr_scale, _product):
        matvec(indptr, indices, data, data)
        matvec3(indptr, indices, data, data, data, data, 3)
        absmatvec(indptr, indices, data, data)
        rowsum(indptr, data)
        scale(indptr, indices, data, data, data, data, out[0], out[1])
        product(data, data, out[0])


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


@dataclass(frozen=True)
class Entry:
    """One scalar entry of an operator: sum_b sum_j coef[b]_ij u_b,j + diag_i u_i + const_i
    (``const``: terms that carry no unknown, e.g. pair-dependent ghost values; None for 0)."""

    coef: list[np.ndarray]
    diag: np.ndarray
    const: np.ndarray | None = None


@dataclass
class Assembled:
    """An operator on ``blocks``: the (n_out x n_in) table of scalar entries.

    ``apply`` gives its values; ``matrices`` the same operator as sparse matrices
    (R_b per block and S, component-major) for the stability analysis.
    """

    entries: list[list[Entry]]
    blocks: list[Block]

    @property
    def n_out(self) -> int:
        return len(self.entries)

    @property
    def n_in(self) -> int:
        return len(self.entries[0])

    def apply(self, sources: list[np.ndarray], own: np.ndarray) -> np.ndarray:
        """Values (n, n_out) from the source values of each block (n_src_b, n_in) and the
        targets' own values (n, n_in)."""
        out = np.zeros((len(own), self.n_out))
        for c in range(self.n_in):       # each output gets its terms in the order (c, diag, b)
            column = [row[c] for row in self.entries]
            for a, e in enumerate(column):
                out[:, a] += e.diag * own[:, c]
            for ib, (b, u) in enumerate(zip(self.blocks, sources)):
                values = b.matvecs([e.coef[ib] for e in column], np.ascontiguousarray(u[:, c]))
                for a, v in enumerate(values):
                    out[:, a] += v
        for a, row in enumerate(self.entries):
            for e in row:
                if e.const is not None:
                    out[:, a] += e.const
        return out

    def constant(self) -> np.ndarray:
        """The terms without an unknown, stacked per output (component-major), (n_out n,)."""
        n = self.blocks[0].n_targets
        out = np.zeros((self.n_out, n))
        for a, row in enumerate(self.entries):
            for e in row:
                if e.const is not None:
                    out[a] += e.const
        return out.ravel()

    def bound(self, sources: list[np.ndarray], own: np.ndarray) -> np.ndarray:
        """sum over entries of sum_j |coef_ij| e_j + |diag_i| e_i: how far the operator can move
        when its input values carry errors of size e (per source, and per target) — (n,)."""
        out = np.zeros(len(own))
        for row in self.entries:
            for e in row:
                out += np.abs(e.diag) * own
                for b, coef, err in zip(self.blocks, e.coef, sources):
                    out += b.absmatvec(coef, np.ascontiguousarray(err))
        return out

    def matrices(self) -> tuple[list[sp.csr_matrix], sp.csr_matrix]:
        """(R_b per block, S): sum_b R_b u_b + S u_t, vectors stacked component-major."""
        R = [sp.bmat([[b.matrix(e.coef[ib]) for e in row] for row in self.entries], format="csr")
             for ib, b in enumerate(self.blocks)]
        S = sp.bmat([[sp.diags(e.diag) for e in row] for row in self.entries], format="csr")
        return R, S


def _entry(blocks: list[Block], coef: Callable[[Block], np.ndarray], self_sign: float) -> Entry:
    """sum_b sum_j coef_ij (u_j + self_sign u_i); wall flux nodes carry du/dn, not a value of u,
    so they take no self term."""
    cs = [coef(b) for b in blocks]
    if self_sign == 0.0:
        return Entry(cs, np.zeros(blocks[0].n_targets))
    return Entry(cs, self_sign * sum(b.rowsum(c) for b, c in zip(blocks, cs)
                                     if b.channel != "flux"))


def _combine(entries: list[Entry], weights: np.ndarray, blocks: list[Block]) -> Entry:
    """sum_k diag(weights[:, k]) entry_k: a row-wise linear combination of entries."""
    coef = [sum(weights[b.pairs.rows, k] * e.coef[ib] for k, e in enumerate(entries))
            for ib, b in enumerate(blocks)]
    return Entry(coef, sum(weights[:, k] * e.diag for k, e in enumerate(entries)))


def _zero(b: Block) -> np.ndarray:
    return np.zeros(b.pairs.n_pairs)


def _grad_kernel(b: Block, k: int) -> np.ndarray:
    """Component k of V_j grad_i W_ij on a volume block; on a wall's value nodes A_s W_is n_k,
    the boundary term of the integration by parts int_Omega u grad_x W + oint u W n dS
    = int_Omega grad u W (Macia et al. 2012, PTP 128:439, eq. 14); 0 on flux nodes."""
    if b.channel == "volume":
        return b.product(b.f, b.dx[:, k])
    if b.channel == "value":
        return b.w * b.wall.normal[b.pairs.indices, k]
    return _zero(b)


def _grad_entries(blocks: list[Block], dim: int, form: str, x_t: np.ndarray) -> list[Entry]:
    """Component k of sum V_j (u_j + s u_i) grad_i W_ij, s by form; Bonet-Lok corrected if asked."""
    sign = {"standard": 0.0, "difference": -1.0, "symmetric": 1.0, "corrected": -1.0}[form]
    parts = [_entry(blocks, lambda b, k=k: _grad_kernel(b, k), sign) for k in range(dim)]
    if form != "corrected":
        return parts
    L = _moment_inverse(blocks, dim)
    return [_combine(parts, L[:, a, :], blocks) for a in range(dim)]


def _moment_inverse(blocks: list[Block], dim: int) -> np.ndarray:
    """L_i = [sum V_j grad_i W_ij (x) (x_j - x_i)]^-1 over all blocks (Bonet & Lok 1999, eq. 45);
    a wall's value nodes add oint W n (x) (y - x_i) dS, so that with boundary integrals the
    moment is the integral of grad(y - x_i) W = gamma I and L = I/gamma."""
    M = np.zeros((blocks[0].n_targets, dim, dim))
    for b in blocks:
        for k in range(dim):
            for m in range(dim):
                if b.channel == "volume":
                    M[:, k, m] -= b.rowsum(b.f * b.dx[:, k] * b.dx[:, m])
                else:
                    M[:, k, m] -= b.rowsum(_grad_kernel(b, k) * b.dx[:, m])
    return np.linalg.inv(M)


def _interpolation(blocks, dim, x_t):
    return Assembled([[_entry(blocks, lambda b: b.w if not b.surface else _zero(b), 0.0)]],
                     blocks)


def _gradient(form):
    def build(blocks, dim, x_t):
        return Assembled([[e] for e in _grad_entries(blocks, dim, form, x_t)], blocks)
    return build


def _divergence(form):
    def build(blocks, dim, x_t):
        return Assembled([_grad_entries(blocks, dim, form, x_t)], blocks)
    return build


def _morris_kernel(b: Block) -> np.ndarray:
    """-2 V_j W'/r on a volume block. On the walls: with Dirichlet data the Takeda wall term
    (2/d_i) A_s W_is (u_w - u_i), the Takeda extension integrated in closed form over the region
    behind a flat wall (docs/theory.md §4.6; Takeda et al. 1994); with Neumann data the naive
    term 2 A_s W_is du/dn (docs/theory.md §4.6: it leaves an O(1) error)."""
    if b.channel == "volume":
        return b.product(b.f, -2.0)
    j = b.pairs.indices
    if b.channel == "value":
        if b.wall.pair_depth > 0:
            depth = np.maximum(np.abs(np.einsum("ij,ij->i", b.dx, b.wall.normal[j])),
                               b.wall.pair_depth)
        else:
            depth = b.wall.depth[b.pairs.rows]
        return 2.0 * b.w * b.wall.dirichlet[j] / depth
    return 2.0 * b.w * (1.0 - b.wall.dirichlet[j])


def _morris(blocks, dim, x_t):
    return Assembled([[_entry(blocks, _morris_kernel, -1.0)]], blocks)


def _cleary(blocks, dim, x_t):
    r2 = [np.einsum("ij,ij->i", b.dx, b.dx) for b in blocks]
    fr = {id(b): -2.0 * (dim + 2) * b.f / np.where(q > 0, q, 1.0) for b, q in zip(blocks, r2)}
    return Assembled([[_entry(blocks, lambda b, a=a, c=c: fr[id(b)] * b.dx[:, a] * b.dx[:, c], -1.0)
                       for c in range(dim)] for a in range(dim)], blocks)


@dataclass(frozen=True)
class OperatorForm:
    """One operator variant: what it acts on, what it returns, and how it is built.

    ``order`` is the operator's differential order (0 interpolation, 1 gradient and divergence,
    2 Laplacian): it sets the scale of relative errors (:meth:`scale`) and, with the
    smoothness of an extension, its predicted near-wall order.
    """

    operator: str
    variant: str
    acts_on: str                   # "scalar" | "vector"
    build: Callable
    exact: Callable                # exact(field, x) -> (n, n_out)
    note: str = ""
    order: int = 0
    quantity: str = "value"        # what a reference must supply: value | gradient | ...
    wall_terms: bool = False       # gives wall nodes boundary-integral terms (else: coefficient 0)
    params: tuple[str, ...] = ()   # keywords of ``build`` that ``assemble`` passes (e.g. MPS radii)
    renormalisable: bool = True    # built from the kernel (False: MPS weights; W/gamma is moot)
    by_family: bool = True         # included when a scene names the operator alone ("gradient")

    def scale(self, field, x: np.ndarray, exact: np.ndarray, length: float) -> float:
        """The size that relative errors divide by, taken from the field over the particles.

        The largest of max |exact value| and max |D^k u| (k = ``order``; the Frobenius norm of
        the k-th derivative tensor, where the field provides it); if both vanish (a Laplacian
        of a linear field, a gradient of a constant), the next lower derivative divided by the
        domain's ``length`` per missing order, max |D^j u| / length^(k - j). So a relative error
        does not change when the field is multiplied by a constant, and is never divided by an
        arbitrary 1. nan for a field that is zero at every particle.
        """
        sizes = [_largest(np.linalg.norm(exact.reshape(len(exact), -1), axis=1))]
        derivative = _derivative_sizes(field, x, self.order)
        sizes.append(derivative.get(self.order, 0.0))
        if max(sizes) > 0:
            return max(sizes)
        for j in range(self.order - 1, -1, -1):
            if derivative.get(j, 0.0) > 0:
                return derivative[j] / length ** (self.order - j)
        return float("nan")


def _largest(values: np.ndarray) -> float:
    return float(np.max(values)) if len(values) else 0.0


def _derivative_sizes(field, x: np.ndarray, up_to: int) -> dict[int, float]:
    """max over x of |D^j u| for j <= up_to, for the derivatives the field provides."""
    out = {0: _largest(np.linalg.norm(field.value(x), axis=1))}
    if up_to >= 1:
        out[1] = _largest(np.linalg.norm(field.gradient(x).reshape(len(x), -1), axis=1))
    if up_to >= 2 and hasattr(field, "hessian"):
        out[2] = _largest(np.linalg.norm(field.hessian(x).reshape(len(x), -1), axis=1))
    return out


OPERATORS: dict[tuple[str, str], OperatorForm] = {}


def register_operator(form: OperatorForm) -> OperatorForm:
    """Add ``form`` to the registry; a registration from a user's module names that module as a
    plugin (``sphverify.plugins``), so process workers load it."""
    OPERATORS[(form.operator, form.variant)] = form
    plugins.note(sys._getframe(1).f_globals.get("__name__"))
    return form


def get_operator(operator: str, variant: str) -> OperatorForm:
    try:
        return OPERATORS[(operator, variant)]
    except KeyError:
        valid = ", ".join(f"{o}/{v}" for o, v in sorted(OPERATORS))
        raise KeyError(f"unknown operator '{operator}/{variant}' (valid: {valid})") from None


def assemble(form: OperatorForm, blocks: list[Block], x_t: np.ndarray, **params) -> Assembled:
    """Build ``form`` on ``blocks`` with target positions ``x_t``; ``params`` holds what some
    forms need beyond the pairs (``spacing``, the particle spacing; ``mps_re``, the MPS radii in
    units of it), of which each form gets the keys it names in ``OperatorForm.params``."""
    missing = [k for k in form.params if k not in params]
    if missing:
        raise ValueError(f"{form.operator}/{form.variant} needs {', '.join(missing)}")
    kw = {k: params[k] for k in form.params}
    if form.wall_terms or not any(b.surface for b in blocks):
        return form.build(blocks, x_t.shape[1], x_t, **kw)
    return _without_walls(form, blocks, x_t, kw)


def _without_walls(form: OperatorForm, blocks: list[Block], x_t: np.ndarray, kw: dict
                   ) -> Assembled:
    """A form without boundary-integral terms on blocks that include wall nodes: built on the
    volume blocks, the wall nodes given zero coefficients (the sum over the fluid alone)."""
    keep = [i for i, b in enumerate(blocks) if not b.surface]
    if "values" in kw:
        kw = kw | {"values": [kw["values"][i] for i in keep] + [kw["values"][-1]]}
    inner = form.build([blocks[i] for i in keep], x_t.shape[1], x_t, **kw)
    entries = []
    for row in inner.entries:
        out = []
        for e in row:
            coef = [np.zeros(b.pairs.n_pairs) for b in blocks]
            for i, c in zip(keep, e.coef):
                coef[i] = c
            out.append(Entry(coef, e.diag, e.const))
        entries.append(out)
    return Assembled(entries, blocks)


def _exact_gradient(field, x):
    return field.gradient(x)[:, 0, :]


def _exact_divergence(field, x):
    return field.divergence(x)[:, None]


for _form in ("standard", "difference", "symmetric", "corrected"):
    register_operator(OperatorForm("gradient", _form, "scalar", _gradient(_form), _exact_gradient,
                                   order=1, quantity="gradient", wall_terms=True))
    register_operator(OperatorForm("divergence", _form, "vector", _divergence(_form),
                                   _exact_divergence, order=1, quantity="divergence",
                                   wall_terms=True))
register_operator(OperatorForm("interpolation", "plain", "scalar", _interpolation,
                               lambda field, x: field.value(x), wall_terms=True))
register_operator(OperatorForm("laplacian", "morris", "scalar", _morris,
                               lambda field, x: field.laplacian(x), order=2, quantity="laplacian",
                               wall_terms=True))
register_operator(OperatorForm("laplacian", "cleary", "vector", _cleary,
                               lambda field, x: field.laplacian(x),
                               "equals lap u only for divergence-free fields "
                               "(its limit is lap u + 2 grad div u)", order=2,
                               quantity="laplacian"))


from . import laplacians, mps  # noqa: E402,F401  (their forms register at import)
