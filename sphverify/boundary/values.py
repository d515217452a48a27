"""Values on a treatment's sources: affine maps of the fluid values, so that every treatment is
linear in the unknowns and the matrix view M u + c stays exact.

A :class:`ValueMap` gives the values on one source set, u_b = P u + a: P (m, n) sparse when the
map is the same for every component of a vector field (a copy, a mirror rule), or component-major
(m ncomp, n ncomp) when it mixes them (a free-slip wall reflects the normal component only);
a (m, ncomp) carries the boundary data. A treatment whose ghost value depends on the *pair*
(Takeda: on the target as well as the ghost) adds :class:`PairValues`,

    u_ig = alpha_ig (P u + a)_g + beta_ig u_i + gamma_ig,

which :func:`settle` folds into an assembled operator: its pair coefficients times alpha, its
diagonal plus sum_g c_ig beta_ig, and a constant sum_g c_ig gamma_ig per row.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..operators import Assembled, Entry
from ..operators.pairs import absmatvec, dense

__all__ = ["ValueMap", "PairValues", "copy", "data", "mixing", "settle", "as_maps"]


@dataclass(frozen=True)
class PairValues:
    """u_ig = alpha (P u + a)_g + beta u_i + gamma on every pair (i, g) of one block:
    alpha, beta (npairs,), gamma (npairs, ncomp)."""

    alpha: np.ndarray
    beta: np.ndarray
    gamma: np.ndarray


@dataclass(frozen=True)
class ValueMap:
    """u_b = P u + a on one source set (see the module docstring); ``pair`` when the values
    depend on the target too."""

    P: sp.csr_matrix
    a: np.ndarray
    pair: PairValues | None = None

    @property
    def mixes(self) -> bool:
        """True when P is component-major (it couples the components of a vector field)."""
        return self.P.shape[0] != len(self.a)

    def apply(self, u: np.ndarray) -> np.ndarray:
        """The source values (m, ncomp) for fluid values u (n, ncomp)."""
        if not self.mixes:
            return self.P @ u + self.a
        m, c = self.a.shape
        return (self.P @ u.T.ravel()).reshape(c, m).T + self.a

    def full(self, ncomp: int) -> sp.csr_matrix:
        """P as a component-major (m ncomp, n ncomp) matrix."""
        return self.P if self.mixes else sp.kron(sp.identity(ncomp), self.P, format="csr")

    def carry(self, e: np.ndarray) -> np.ndarray:
        """|P| e per source (m,): how far the source values move for fluid-value errors e (n,)
        (the largest over the components when P mixes them). A compiled pass over P's entries,
        each row summed in its order as scipy's product of |P| would (no copy of P: a dummy
        layer's P at the continuous level is the largest array of its task)."""
        if not self.mixes:
            return absmatvec(self.P, e)
        m, c = self.a.shape
        return absmatvec(self.P, np.tile(e, c)).reshape(c, m).max(axis=0)


def as_maps(maps) -> list[ValueMap]:
    """Value maps given as ValueMaps or as (P, a) pairs (P the same for every component)."""
    return [m if isinstance(m, ValueMap) else ValueMap(*m) for m in maps]


def copy(n: int, ncomp: int) -> ValueMap:
    """The fluid's own values."""
    return ValueMap(sp.identity(n, format="csr"), np.zeros((n, ncomp)))


def data(values: np.ndarray, n: int) -> ValueMap:
    """Sources that carry given data (wall values, fluxes): P = 0, a = values."""
    return ValueMap(sp.csr_matrix((len(values), n)), values)


def mixing(source: np.ndarray, B: np.ndarray, a: np.ndarray, n: int) -> ValueMap:
    """u_g = B_g u_source(g) + a_g with B (m,) scalar per source, or (m, ncomp, ncomp) when the
    components mix (the map is then component-major)."""
    m = len(source)
    if B.ndim == 1:
        return ValueMap(sp.csr_matrix((B, (np.arange(m), source)), shape=(m, n)), a)
    c = B.shape[1]
    rows = (np.arange(c)[:, None, None] * m + np.arange(m)[None, None, :]).repeat(c, axis=1)
    cols = (np.arange(c)[None, :, None] * n + source[None, None, :]).repeat(c, axis=0)
    vals = np.transpose(B, (1, 2, 0))
    P = sp.csr_matrix((vals.ravel(), (rows.ravel(), cols.ravel())), shape=(m * c, n * c))
    P.eliminate_zeros()
    return ValueMap(P, a)


def settle(op: Assembled, maps: list[ValueMap]) -> Assembled:
    """The operator with every block's pair-dependent values folded in (unchanged without):
    for entry (output, component c) on a block with PairValues, coef -> coef alpha,
    diag += sum_g coef beta, const += sum_g coef gamma_c."""
    if all(m.pair is None for m in maps):
        return op
    entries = []
    for row in op.entries:
        new_row = []
        for c, e in enumerate(row):
            coef, diag, const = list(e.coef), e.diag.copy(), None
            for ib, (b, m) in enumerate(zip(op.blocks, maps)):
                if m.pair is None:
                    continue
                base = dense(e.coef[ib])
                coef[ib] = base * m.pair.alpha
                diag += b.rowsum(base * m.pair.beta)
                extra = b.rowsum(base * m.pair.gamma[:, c])
                const = extra if const is None else const + extra
            if e.const is not None:
                const = e.const if const is None else const + e.const
            new_row.append(Entry(coef, diag, const))
        entries.append(new_row)
    return Assembled(entries, op.blocks)
