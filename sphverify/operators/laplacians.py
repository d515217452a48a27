"""SPH Laplacians beyond Morris and Cleary (docs/theory.md §2; notation of ``operators``:
z = x_j - x_i = -dx, V_j K_ij = -f_ij >= 0, G_i the Bonet-Lok corrected gradient).

  espanol-revenga   (vector) sum_j V_j K_ij [A (u_j - u_i) + B e (e . (u_j - u_i))], e = z/r,
                    A = 5/3, B = (d + 2)/3: the viscous term of Espanol & Revenga 2003 (PRE 67,
                    026705) with eta = 1, zeta = 0, whose continuum limit is
                    lap u + (1/3) grad div u (2 int K (u_j - u_i) = lap u and
                    2 int K e (e . (u_j - u_i)) = (lap u + 2 grad div u)/(d + 2))
  schwaiger         (scalar, after Schwaiger 2008, IJNME 75:647) the Brookshaw sum with the
                    first-order term taken out by the corrected gradient and normalised by the
                    trace of the discrete second moment:
                    2 sum V_j K_ij (u_j - u_i - z . G_i) / D_i, D_i = (1/d) sum V_j K_ij |z|^2
                    (exact for quadratic fields where that moment is isotropic: a lattice's
                    interior)
  fatehi-manzari    (scalar, Fatehi & Manzari 2011, CAMWA 61:482) B_i : sum_j 2 V_j K_ij z (x) z
                    (u_j - u_i - z . G_i) / r^2 with the symmetric B_i that makes it exact for
                    every quadratic field on the particle set at hand (near a wall, on jittered
                    particles): first-order consistent discretely
"""

from __future__ import annotations

import numpy as np

from .assembled import Assembled, Entry
from .forms import OperatorForm, _entry, _grad_entries, register_operator

__all__: list[str] = []

_A = 5.0 / 3.0


def _espanol_revenga(blocks, dim, x_t):
    B = (dim + 2) / 3.0

    def coef(b, a, c):
        r2 = np.einsum("ij,ij->i", b.dx, b.dx)
        angular = B * b.dx[:, a] * b.dx[:, c] / np.where(r2 > 0, r2, 1.0)
        return -b.f * ((_A if a == c else 0.0) + angular)
    return Assembled([[_entry(blocks, lambda b, a=a, c=c: coef(b, a, c), -1.0)
                       for c in range(dim)] for a in range(dim)], blocks)


def _minus_first_order(blocks, dim, x_t, weight):
    """sum_j c_ij (u_j - u_i - z . G_i) with c_ij = weight(block) per pair: the Brookshaw-type
    sum with the corrected gradient's first-order term removed."""
    grad = _grad_entries(blocks, dim, "corrected", x_t)
    cs = [weight(b) for b in blocks]
    m = np.zeros((blocks[0].n_targets, dim))          # sum_j c_ij z_j
    for b, c in zip(blocks, cs):
        for a in range(dim):
            m[:, a] -= b.rowsum(c * b.dx[:, a])
    coef = [c - sum(m[b.pairs.rows, a] * g.coef[ib] for a, g in enumerate(grad))
            for ib, (b, c) in enumerate(zip(blocks, cs))]
    diag = -sum(b.rowsum(c) for b, c in zip(blocks, cs)) - sum(
        m[:, a] * g.diag for a, g in enumerate(grad))
    return Assembled([[Entry(coef, diag)]], blocks)


def _second_moment(blocks, dim):
    """sum_j V_j K_ij z (x) z / r^2 (n, d, d) and sum_j V_j K_ij |z|^2 (n,)."""
    n = blocks[0].n_targets
    T, S = np.zeros((n, dim, dim)), np.zeros(n)
    for b in blocks:
        r2 = np.einsum("ij,ij->i", b.dx, b.dx)
        S -= b.rowsum(b.f * r2)
        for a in range(dim):
            for c in range(dim):
                T[:, a, c] -= b.rowsum(b.f * b.dx[:, a] * b.dx[:, c] / np.where(r2 > 0, r2, 1.0))
    return T, S


def _schwaiger(blocks, dim, x_t):
    D = _second_moment(blocks, dim)[1] / dim
    return _minus_first_order(blocks, dim, x_t, lambda b: -2.0 * b.f / D[b.pairs.rows])


def _sym_basis(dim: int) -> list[np.ndarray]:
    out = []
    for a in range(dim):
        for c in range(a, dim):
            E = np.zeros((dim, dim))
            E[a, c] = E[c, a] = 1.0
            out.append(E)
    return out


def _fatehi_manzari(blocks, dim, x_t):
    """B_i from the quadratic fields q_E = z.E.z/2 about each target: the unit response
    u_j - u_i - z . G_i(q_E) is z.E.z/2 - z . G_i(q_E) (the corrected gradient errs by
    L_i sum V_j grad W q_E(z_j) on a quadratic), and B_i : T_i(q_E) = tr E for every symmetric E
    fixes the symmetric B_i."""
    basis = _sym_basis(dim)
    n = blocks[0].n_targets
    grad = _grad_entries(blocks, dim, "corrected", x_t)
    responses = []       # per basis E: T_i(q_E) (n, d, d)
    for E in basis:
        q = [0.5 * np.einsum("ia,ab,ib->i", b.dx, E, b.dx) for b in blocks]     # q_E(z), z = -dx
        G = np.stack([sum(b.rowsum(g.coef[ib] * q[ib]) for ib, b in enumerate(blocks))
                      for g in grad], axis=1)
        T = np.zeros((n, dim, dim))
        for b, qb in zip(blocks, q):
            r2 = np.einsum("ij,ij->i", b.dx, b.dx)
            resid = qb + np.einsum("ia,ia->i", b.dx, G[b.pairs.rows])          # q - z . G
            for a in range(dim):
                for c in range(dim):
                    T[:, a, c] -= b.rowsum(2.0 * b.f * b.dx[:, a] * b.dx[:, c] * resid
                                           / np.where(r2 > 0, r2, 1.0))
        responses.append(T)
    A = np.stack([np.stack([np.einsum("iac,ac->i", T, S) for S in basis], axis=1)
                  for T in responses], axis=1)                                 # (n, E, S)
    rhs = np.array([np.trace(E) for E in basis])
    coeffs = np.linalg.solve(A, np.broadcast_to(rhs, (n, len(basis)))[..., None])[..., 0]
    Bhat = np.einsum("il,lac->iac", coeffs, np.stack(basis))

    def weight(b):
        r2 = np.einsum("ij,ij->i", b.dx, b.dx)
        return -2.0 * b.f * np.einsum("ia,iac,ic->i", b.dx, Bhat[b.pairs.rows], b.dx) / np.where(
            r2 > 0, r2, 1.0)
    return _minus_first_order(blocks, dim, x_t, weight)


def _exact_laplacian(field, x):
    return field.laplacian(x)


def _exact_espanol_revenga(field, x):
    """lap u + (1/3) grad div u, from the field's second derivatives."""
    H = field.hessian(x)                                  # [i, c, k, l]
    grad_div = np.einsum("icca->ia", H)
    return field.laplacian(x) + grad_div / 3.0


register_operator(OperatorForm("laplacian", "espanol-revenga", "vector", _espanol_revenga,
                               _exact_espanol_revenga, "its limit is lap u + (1/3) grad div u "
                               "(eta = 1, zeta = 0)", order=2, quantity="laplacian",
                               by_family=False))
register_operator(OperatorForm("laplacian", "schwaiger", "scalar", _schwaiger, _exact_laplacian,
                               "Brookshaw minus the corrected first-order term, trace-normalised",
                               order=2, quantity="laplacian", by_family=False))
register_operator(OperatorForm("laplacian", "fatehi-manzari", "scalar", _fatehi_manzari,
                               _exact_laplacian, "exact for quadratics on any particle set",
                               order=2, quantity="laplacian", by_family=False))
