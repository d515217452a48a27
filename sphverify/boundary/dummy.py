"""Fixed dummy particles outside the walls whose values are interpolated from the fluid
(Adami, Hu & Adams 2012, JCP 231:7057; Marrone et al. 2011, CMAME 200:1526).

The dummies are a fixed layer one support radius deep (``particles.layer``: the particles' grid
continued across the walls; at the continuous level, its quadrature nodes). Each has a foot on
the wall, an outward normal n and a depth d (``context.outside_frame``). With g the field's wall
value and du/dn its flux at the foot:

  adami2012     the Shepard average of the fluid around the dummy,
                u~(x_g) = sum_f V_f u_f W_gf / sum_f V_f W_gf (Adami 2012, eq. 22), then
                velocity-like data (Dirichlet, no-slip)  u_g = 2 g - u~,
                free-slip                                the normal component 2 g_n - u~_n,
                                                         the tangential ones u~_t,
                pressure-like data (Neumann, Robin)      u_g = u~ + (g - a) . sum_f r_gf W / sum W
                                                         with the body force and acceleration
                                                         zero here: u_g = u~ (eq. 27)
  marrone2011   the first-order-consistent (linear MLS) interpolation of the fluid at the
                dummy's mirror point x_m = foot - d n, then the wall's mirror rule
                (``boundary.mirror.condition``): Dirichlet and no-slip 2 g - u(x_m), Neumann
                u(x_m) + 2 d du/dn, Robin and free-slip as there. The MLS weights are
                psi_f = V_f W_mf p_f^T M^-1 e_0, p_f = (1, x_f - x_m), M = sum_f V_f W_mf p_f p_f^T,
                exact for linear fields on any particle set (Liu & Liu 2006).

The fluid around a dummy includes the periodic images of the fluid; a dummy past a periodic face
takes the value of its periodic twin. docs/theory.md §4.8: Adami's value sits at a kernel-mean
point inside the fluid, an O(h) jump (m* = 1); Marrone's one-sided MLS carries h^2 u'' (m* = 2).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .. import operators
from ..geometry import Box
from . import Treatment, register_treatment
from .mirror import antisymmetric, condition
from .values import ValueMap

__all__ = ["shepard_weights", "mls_weights"]


class _Frame:
    """The wall as a dummy sees it: the foot, the normal and the depth of every dummy, in the
    interface of a mirror (``boundary.mirror``'s rules)."""

    def __init__(self, normal: np.ndarray, depth: np.ndarray):
        self._normal, self._depth = normal, depth

    def distance(self, pre: np.ndarray) -> np.ndarray:
        return self._depth

    def normal_at(self, pre: np.ndarray) -> np.ndarray:
        return self._normal


def _neighbourhood(ctx) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(positions, volumes, fluid index) of the fluid and its periodic images."""
    n = len(ctx.y)
    if not any(ctx.domain.periodic):
        return ctx.y, ctx.source_volume, np.arange(n)
    img = ctx.images
    periodic = ~img.wall_mask()
    return (np.concatenate([ctx.y, img.y[periodic]]),
            np.concatenate([ctx.source_volume, img.volume[periodic]]),
            np.concatenate([np.arange(n), img.source[periodic]]))


def _wrap(domain, z: np.ndarray) -> np.ndarray:
    """Points moved into a box along its periodic axes (a dummy past a periodic face)."""
    if not isinstance(domain, Box) or not any(domain.periodic):
        return z
    out = z.copy()
    lo, L = np.asarray(domain.lo), domain.lengths
    for k in np.flatnonzero(domain.periodic):
        out[:, k] = lo[k] + np.mod(z[:, k] - lo[k], L[k])
    return out


CHUNK_PAIRS = 1 << 22    # the pairs of one chunk of points whose interpolation is built at once


def _interpolation(ctx, z: np.ndarray, weights) -> sp.csr_matrix:
    """(m, n) sparse: the fluid's interpolation at the points ``z``, ``weights(block)`` giving
    its weight on each pair of the block between some of the points and the fluid (periodic
    images included). Built a chunk of points at a time, each chunk's block freed before the
    next: at the continuous level these are ~(support / cell)^d times the fluid block's pairs
    (the budget's ``_layer_pairs``), and the block holds ~100 bytes a pair against the CSR
    matrix's 12. Every row is its own: the chunks change no bit of the matrix."""
    pos, vol, index = _neighbourhood(ctx)
    z = _wrap(ctx.domain, z)
    pieces, start, step = [], 0, 4096
    while start < len(z) or not pieces:
        part = z[start:start + step]
        b = operators.block(part, pos, vol, ctx.kernel, ctx.h)
        piece = sp.csr_matrix((weights(b), index[b.pairs.indices], b.pairs.indptr),
                              shape=(len(part), len(ctx.y)))
        piece.sum_duplicates()        # a fluid particle and its periodic image: one entry
        pieces.append(piece)
        start += len(part)
        step = max(1, int(CHUNK_PAIRS * len(part) / max(b.pairs.n_pairs, 1)))
        del b
    if len(pieces) == 1:
        return pieces[0]
    offsets = np.cumsum([0] + [p.nnz for p in pieces[:-1]])
    indptr = np.concatenate([[0]] + [p.indptr[1:] + o for p, o in zip(pieces, offsets)])
    return sp.csr_matrix((np.concatenate([p.data for p in pieces]),
                          np.concatenate([p.indices for p in pieces]), indptr),
                         shape=(len(z), len(ctx.y)))


def _shepard(b: operators.Block) -> np.ndarray:
    return b.w / b.rowsum(b.w)[b.pairs.rows]


def _mls(b: operators.Block) -> np.ndarray:
    """psi_f = w_f p_f^T M^-1 e_0 with p_f = (1, x_f - z) = (1, -dx): the first row of M^-1,
    c, gives psi_f = w_f (c_0 - sum_k dx_k c_k), summed in that order per pair."""
    rows, d = b.pairs.rows, b.dx.shape[1]
    m = len(b.pairs.indptr) - 1
    M = np.empty((m, d + 1, d + 1))           # sum_f w p p^T, by the blocks' compiled moments
    M[:, 0, 0] = b.rowsum(b.w)
    M[:, 0, 1:] = M[:, 1:, 0] = b.moments(b.w, 1)
    M[:, 1:, 1:] = b.moments(b.w, 2, full=True)
    first = np.linalg.solve(M, np.broadcast_to(np.eye(d + 1)[0], (m, d + 1))[..., None])[..., 0]
    psi = first[rows, 0]
    for k in range(d):
        psi -= b.dx[:, k] * first[rows, k + 1]
    return b.w * psi


def shepard_weights(ctx, z: np.ndarray) -> sp.csr_matrix:
    """(m, n) sparse: the Shepard average of the fluid values at the points ``z``."""
    return _interpolation(ctx, z, _shepard)


def mls_weights(ctx, z: np.ndarray) -> sp.csr_matrix:
    """(m, n) sparse: the linear moving-least-squares interpolation of the fluid at ``z``."""
    return _interpolation(ctx, z, _mls)


def _rule_map(lay, S: sp.csr_matrix, rule, field, conditions) -> ValueMap:
    """u_g = alpha_g (S u)_g + beta_g: ``rule`` applied at each dummy's foot to the
    interpolated value (its position ``pre`` in the rule is the dummy's mirror point)."""
    vector = field.n_components > 1
    kinds = conditions.kinds(lay.wall, vector)
    m, ncomp = lay.n, field.n_components
    scalar, beta = np.ones(m), np.zeros((m, ncomp))
    matrix, mixes = np.zeros((m, ncomp, ncomp)), np.zeros(m, bool)
    g = field.value(lay.foot)
    mirror = lay.foot - lay.depth[:, None] * lay.normal
    for kind in sorted(set(kinds)):
        sel = np.flatnonzero(kinds == kind)
        frame = _Frame(lay.normal[sel], lay.depth[sel])
        dn = field.normal_derivative(lay.foot[sel], lay.normal[sel])
        a, beta[sel] = rule(frame, mirror[sel], g[sel], dn, kind, conditions)
        if a.ndim == 1:
            scalar[sel] = a
        else:
            matrix[sel], mixes[sel] = a, True
    if not mixes.any():
        return ValueMap(sp.diags(scalar) @ S, beta)
    full = np.where(mixes[:, None, None], matrix, scalar[:, None, None] * np.eye(ncomp))
    blocks = [[sp.diags(full[:, co, ci]) @ S for ci in range(ncomp)] for co in range(ncomp)]
    return ValueMap(sp.bmat(blocks, format="csr"), beta)


def _adami_rule(wall, pre, g, dn, kind, conditions):
    """Adami 2012: 2 g - u~ for given values (velocity), the normal component so on a free-slip
    wall, u~ itself for pressure-like data (no body force)."""
    if kind in ("dirichlet", "no-slip"):
        return antisymmetric(wall, pre, g, dn, kind, conditions)
    if kind == "free-slip":
        return condition(wall, pre, g, dn, kind, conditions)
    return np.ones(len(pre)), np.zeros_like(g)


def _adami(ctx, part, field, conditions):
    lay = ctx.layer()[0]
    return _rule_map(lay, shepard_weights(ctx, lay.y), _adami_rule, field, conditions)


def _marrone(ctx, part, field, conditions):
    lay = ctx.layer()[0]
    mirror = lay.foot - lay.depth[:, None] * lay.normal
    return _rule_map(lay, mls_weights(ctx, mirror), condition, field, conditions)


register_treatment(Treatment(
    "adami2012", "Adami et al. 2012: dummy layer, Shepard-averaged values; 2 v_w - v~ for given "
    "values, p~ for pressure-like data (no body force)", sources=("layer",), values=_adami))
register_treatment(Treatment(
    "marrone2011", "Marrone et al. 2011: fixed ghosts, linear MLS value at the mirror point, "
    "then the wall's mirror rule", sources=("layer",), values=_marrone))
