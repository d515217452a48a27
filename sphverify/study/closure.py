"""A treatment's operator on a level, from its closure (``boundary.closure``: the source blocks it
sums over and the affine value maps onto them): assembled with what the level supplies, evaluated,
and as the matrix M u + c (for stability).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .. import operators
from ..boundary.values import as_maps, settle
from .level import Setup


def assemble(form: operators.OperatorForm, s: Setup, blocks: list[operators.Block], maps=None,
             field=None) -> operators.Assembled:
    """``form`` on ``blocks`` at the level ``s``: what the form needs beyond the pairs comes from
    the level (``s.params``: the spacing, the MPS radii) and, for a form that depends on the
    values it is applied to (``"values"`` in ``form.params``: Koshizuka's min), from ``field``
    through the treatment's ``maps``."""
    params = dict(s.params)
    if "values" in form.params:
        params["values"] = [m.apply(field.value(s.y)) for m in as_maps(maps)] + [
            field.value(s.x)]
    return operators.assemble(form, blocks, s.x, **params)


def evaluate(op: operators.Assembled, maps, u: np.ndarray, own: np.ndarray | None = None
             ) -> np.ndarray:
    """The operator's values (n, n_out) for source values u (m, ncomp) — u_b = P_b u + a_b on each
    block, pair-dependent values folded in — and the targets' own values ``own`` (the same u
    when the sources are the particles). ``maps``: ValueMaps, or (P, a) pairs."""
    maps = as_maps(maps)
    op = settle(op, maps)
    return op.apply([m.apply(u) for m in maps], u if own is None else own)


def affine(op: operators.Assembled, maps) -> tuple[sp.csr_matrix, np.ndarray]:
    """M = sum_b R_b P_b + S and c = sum_b R_b a_b (+ the pair-dependent constants): the
    operator on the fluid unknowns, component-major; the same coefficients as ``evaluate``, as
    a matrix (for stability)."""
    maps = as_maps(maps)
    op = settle(op, maps)
    R, S = op.matrices()
    ncomp = op.n_in
    M = S + sum(Rb @ m.full(ncomp) for Rb, m in zip(R, maps))
    c = sum(Rb @ m.a.T.ravel() for Rb, m in zip(R, maps)) + op.constant()
    return M.tocsr(), c
