"""MPS operators (Koshizuka & Oka 1996, Nucl. Sci. Eng. 123:421) as variants of the operator
families, and the MPS -> SPH dictionary (docs/theory.md §8; Souto-Iglesias et al. 2013).

With l0 the particle spacing of the level, w(r) = re/r - 1 for 0 < r < re (the weight of
Koshizuka & Oka; re = ``mps_re`` x l0, by default 2.1 l0 for the number density, gradient and
divergence, 3.1 l0 for the Laplacian), z = x_j - x_i and the counts weighted by V_j / l0^d (1 on
the particles of a lattice; the quadrature weights at the continuous level):

  interpolation/mps   (1/n0) sum_(j != i) u_j w(r_ij)          (the number density n_i/n0 for u = 1)
  gradient/mps        (d/n0) sum (u_j - u_i) z w / r^2
  gradient/mps-min    (d/n0) sum (u_j - min_j u_j) z w / r^2    (Koshizuka's stabilised form: the
                      minimum over the target and its neighbours within re, taken on the values
                      the operator is applied to)
  divergence/mps      (d/n0) sum (u_j - u_i) . z w / r^2
  laplacian/mps       (2d/(lambda n0)) sum (u_j - u_i) w

n0 = sum_(j != 0) w(|j| l0) and lambda = sum |j|^2 w / sum w over the ideal cartesian lattice
Z^d l0, each with the operator's own re (``ideal_lattice``). The dictionary: MPS is SPH with two
kernels (``dictionary_kernel``), pair by pair with V = l0^d,

  gradient  = int w / (n0 l0^d) x SPH difference gradient with W_g = (d / int w) int_r^re w/s ds,
  Laplacian = int w r^2 / (lambda n0 l0^d) x Morris with W_L = (d / int w r^2) int_r^re s w ds.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from ..kernels import Kernel
from .assembled import Assembled, Entry
from .forms import OperatorForm, _exact_divergence, _exact_gradient, register_operator

__all__ = ["ideal_lattice", "weight", "dictionary_kernel", "DEFAULT_RE"]

DEFAULT_RE = (2.1, 3.1)


def weight(r: np.ndarray, re: float) -> np.ndarray:
    """Koshizuka's w(r) = re/r - 1 for 0 < r < re, else 0."""
    r = np.asarray(r, float)
    return np.where((r > 0) & (r < re), re / np.where(r > 0, r, 1.0) - 1.0, 0.0)


@lru_cache(maxsize=None)
def ideal_lattice(dim: int, re: float) -> tuple[float, float]:
    """(n0, lambda / l0^2) on the cartesian lattice of spacing 1 with radius ``re`` (in l0)."""
    k = int(np.ceil(re))
    axes = np.meshgrid(*[np.arange(-k, k + 1)] * dim, indexing="ij")
    r = np.sqrt(sum(a.astype(float) ** 2 for a in axes)).ravel()
    w = weight(r, re)
    return float(w.sum()), float((r**2 * w).sum() / w.sum())


def dictionary_kernel(kind: str, dim: int) -> Kernel:
    """The SPH kernel MPS is equivalent to (module docstring), as a Kernel of support h = re:
    ``kind`` "gradient" (W_g, 2-D and 3-D: int w diverges in 1-D) or "laplacian" (W_L)."""
    if kind == "gradient":
        if dim == 1:
            raise ValueError("the MPS gradient has no SPH kernel in 1-D (int w diverges)")
        norm = {2: 2.0 / math.pi, 3: 9.0 / (2.0 * math.pi)}

        def w(q):
            q = np.asarray(q, float)
            qq = np.where(q > 0, q, 1.0)
            return np.where(q < 1.0, np.where(q > 0, 1.0 / qq - 1.0 + np.log(qq), np.inf), 0.0)

        def dw(q):
            q = np.asarray(q, float)
            qq = np.where(q > 0, q, 1.0)
            return np.where(q < 1.0, -1.0 / qq**2 + 1.0 / qq, 0.0)
        return Kernel("mps-gradient", 1.0, w, dw, norm, smoothness=-1,
                      formula="(d / int w) int_r^re w/s ds")
    norm = {1: 1.5, 2: 6.0 / math.pi, 3: 15.0 / (2.0 * math.pi)}

    def wl(q):
        q = np.asarray(q, float)
        return np.where(q < 1.0, (1.0 - q) ** 2, 0.0)

    def dwl(q):
        q = np.asarray(q, float)
        return np.where(q < 1.0, -2.0 * (1.0 - q), 0.0)
    return Kernel("mps-laplacian", 1.0, wl, dwl, norm, smoothness=0,
                  formula="(d / int w r^2) int_r^re s w ds")


def _pair_weight(b, re_l0: float, spacing: float) -> np.ndarray:
    """(V_j / l0^d) w(r_ij) on a block's pairs (0 on wall nodes)."""
    if b.surface:
        return np.zeros(b.pairs.n_pairs)
    dim = b.dx.shape[1]
    r = np.sqrt(np.einsum("ij,ij->i", b.dx, b.dx))
    return b.volume[b.pairs.indices] / spacing**dim * weight(r, re_l0 * spacing)


def _entry(blocks, coef, self_sign: float) -> Entry:
    cs = [coef(b) for b in blocks]
    diag = self_sign * sum(b.rowsum(c) for b, c in zip(blocks, cs)) if self_sign else \
        np.zeros(blocks[0].n_targets)
    return Entry(cs, diag)


def _interpolation(blocks, dim, x_t, spacing, mps_re):
    n0 = ideal_lattice(dim, mps_re[0])[0]
    return Assembled([[_entry(blocks, lambda b: _pair_weight(b, mps_re[0], spacing) / n0,
                              0.0)]], blocks)


def _gradient_parts(blocks, dim, spacing, re_l0):
    """Component k: (d/n0) sum (u_j - u_i) z_k w / r^2, z = x_j - x_i = -dx."""
    n0 = ideal_lattice(dim, re_l0)[0]

    def coef(b, k):
        if b.surface:
            return np.zeros(b.pairs.n_pairs)
        r2 = np.einsum("ij,ij->i", b.dx, b.dx)
        return -dim / n0 * _pair_weight(b, re_l0, spacing) * b.dx[:, k] / np.where(r2 > 0, r2, 1)
    return [_entry(blocks, lambda b, k=k: coef(b, k), -1.0) for k in range(dim)]


def _gradient(blocks, dim, x_t, spacing, mps_re):
    return Assembled([[e] for e in _gradient_parts(blocks, dim, spacing, mps_re[0])], blocks)


def _divergence(blocks, dim, x_t, spacing, mps_re):
    return Assembled([_gradient_parts(blocks, dim, spacing, mps_re[0])], blocks)


def _gradient_min(blocks, dim, x_t, spacing, mps_re, values):
    """(d/n0) sum (u_j - u_min) z w / r^2: the coefficients of the consistent form, with the
    row sum moved from the target onto the neighbour of smallest value (within re, the target
    included), chosen on ``values`` (per block, the source values; the target's own last)."""
    parts = _gradient_parts(blocks, dim, spacing, mps_re[0])
    best = values[-1][:, 0].copy()
    n = blocks[0].n_targets
    best_block, best_pair = np.full(n, -1), np.full(n, -1)
    reach = mps_re[0] * spacing
    for ib, (b, u) in enumerate(zip(blocks, values[:-1])):
        if b.surface:
            continue
        r = np.sqrt(np.einsum("ij,ij->i", b.dx, b.dx))
        cand = np.where(r < reach, u[b.pairs.indices, 0], np.inf)
        rows = b.pairs.rows
        order = np.lexsort((cand, rows))
        first = np.ones(len(order), bool)
        first[1:] = rows[order][1:] != rows[order][:-1]
        k = order[first]
        better = cand[k] < best[rows[k]]
        best[rows[k][better]] = cand[k][better]
        best_block[rows[k][better]], best_pair[rows[k][better]] = ib, k[better]
    moved = best_block >= 0
    out = []
    for e in parts:
        total = -e.diag                              # sum_j c_ij (the diag is -sum c)
        coef = [c.copy() for c in e.coef]
        diag = np.where(moved, 0.0, e.diag)
        for ib in set(best_block[moved].tolist()):
            sel = moved & (best_block == ib)
            np.add.at(coef[ib], best_pair[sel], -total[sel])
        out.append([Entry(coef, diag)])
    return Assembled(out, blocks)


def _laplacian(blocks, dim, x_t, spacing, mps_re):
    n0, lam = ideal_lattice(dim, mps_re[1])
    factor = 2.0 * dim / (lam * spacing**2 * n0)
    return Assembled([[_entry(blocks, lambda b: factor * _pair_weight(b, mps_re[1], spacing),
                              -1.0)]], blocks)


_MPS = {"params": ("spacing", "mps_re"), "renormalisable": False, "by_family": False}
register_operator(OperatorForm("interpolation", "mps", "scalar", _interpolation,
                               lambda field, x: field.value(x), "MPS number-density average",
                               radial=True, **_MPS))
register_operator(OperatorForm("gradient", "mps", "scalar", _gradient, _exact_gradient,
                               "MPS, consistent p_i", order=1, quantity="gradient", **_MPS))
register_operator(OperatorForm("gradient", "mps-min", "scalar", _gradient_min, _exact_gradient,
                               "MPS, Koshizuka's min_j p_j", order=1, quantity="gradient",
                               params=("spacing", "mps_re", "values"), renormalisable=False,
                               by_family=False))
register_operator(OperatorForm("divergence", "mps", "vector", _divergence, _exact_divergence,
                               "MPS", order=1, quantity="divergence", **_MPS))
register_operator(OperatorForm("laplacian", "mps", "scalar", _laplacian,
                               lambda field, x: field.laplacian(x), "MPS", order=2,
                               quantity="laplacian", radial=True, **_MPS))
