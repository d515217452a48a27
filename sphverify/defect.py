"""The discretisation floor a lattice sum predicts: an operator's defect on the field's own Taylor
polynomials (docs/theory.md §3.8).

Where a target's support holds no wall (the interior), the continuous operators are exact on low
polynomials: interpolation on linear fields, the gradients, divergences and Laplacians on
quadratics (docs/theory.md §2: their smoothing errors begin with higher derivatives). The particle
sums are not. Applied at x_i to the field's Taylor polynomial there,

    T_i(y) = u_i + grad u_i . (y - x_i) [+ (1/2) (y - x_i)^T H_i (y - x_i)],

an operator with per-pair coefficients c_ij and self term d_i gives

    op(T_i)(x_i) - exact(u)(x_i) = (M0_i - E0) u_i + (M1_i - E1) . grad u_i
                                   + (1/2) (M2_i - E2) : H_i,

with the moments M0 = sum_j c_ij + d_i, M1 = sum_j c_ij (y_j - x_i), M2 = sum_j c_ij
(y_j - x_i)(y_j - x_i)^T of the operator's own coefficients (every block), and E the exact
operator's. Its term D of the operator's own order is the particle sum's moment defect times the
field's derivatives: on a fixed ratio h/eps it does not change with h, so D is the floor the
error tends to (Quinlan,
Basa & Lastiwka 2006); on a disordered set it is that set's floor. It needs no second run, so it
is evidence for a flat interior case where a twice-h/eps companion is out of reach (3-D), and a
check that a "consistent" interior sequence is not already at its floor.
"""

from __future__ import annotations

import numpy as np

from .operators import Assembled

__all__ = ["taylor_defect"]


def _moments(op: Assembled, dim: int, order: int) -> list[list[np.ndarray]]:
    """Per entry (a, c) the moment of degree ``order`` over every block: M0 (n,) with the self
    term, M1 (n, d) or M2 (n, d, d), the blocks added in turn."""
    out = []
    for row in op.entries:
        cells = []
        for e in row:
            m = e.diag.copy() if order == 0 else np.zeros((len(e.diag),) + (dim,) * order)
            for b, coef in zip(op.blocks, e.coef):
                m += b.rowsum(coef) if order == 0 else b.moments(coef, order)
            cells.append(m)
        out.append(cells)
    return out


def taylor_defect(op: Assembled, field, x: np.ndarray, exact: np.ndarray, order: int,
                  mask: np.ndarray) -> np.ndarray:
    """|D_i| at the targets ``mask`` selects (nan elsewhere) for an operator of differential
    order ``order`` (0, 1, 2) with targets ``x`` and exact values ``exact`` (n, n_out).

    Of the terms of D only the one of degree ``order`` is a floor at a fixed ratio h/eps: the
    coefficients of an order-k operator scale like h^-k, so the degree-n term of D scales like
    h^(n-k) -- lower degrees grow as h falls (the divergence of the standard gradient on a
    disordered set, which this does not report), higher ones vanish. So D is (M0 u) - exact for
    interpolation, (M1 . grad u) - exact for gradients and divergences, ((1/2) M2 : H) - exact for
    Laplacians (which needs ``field.hessian``). Only meaningful where the targets' supports hold
    fluid and periodic images alone (their source values are the field itself there)."""
    dim = x.shape[1]
    if order == 0:
        data = field.value(x)
    elif order == 1:
        data = field.gradient(x)
    else:
        data = field.hessian(x)
    got = np.zeros_like(exact, dtype=float)
    for a, cells in enumerate(_moments(op, dim, order)):
        for c, m in enumerate(cells):
            if order == 0:
                got[:, a] += m * data[:, c]
            elif order == 1:
                got[:, a] += np.einsum("ik,ik->i", m, data[:, c, :])
            else:
                got[:, a] += 0.5 * np.einsum("ikl,ikl->i", m, data[:, c])
    out = np.full(len(x), np.nan)
    out[mask] = np.linalg.norm((got - exact)[mask], axis=1)
    return out
