"""A treatment's operator on a level: the source blocks it sums over, the affine value maps onto
them, the operator assembled on the blocks, evaluated, and as the matrix M u + c (for stability).
Thin names over ``boundary`` and ``operators`` for what every measurement and the stability
analysis do the same way.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .. import boundary, operators
from ..boundary.values import as_maps, settle
from .level import Setup


def source_blocks(treatment: boundary.Treatment, s: Setup,
                  conditions: boundary.Conditions | bool = False) -> list[operators.Block]:
    """The blocks a treatment sums over (``boundary.source_blocks``): the fluid, the periodic
    images, and its ghosts, dummy layer or wall nodes if any; every row divided by gamma_i when
    it renormalises. Treatments that close the support alike share these blocks (and so the
    assembled operators)."""
    return boundary.source_blocks(treatment, s, conditions)


def value_maps(treatment: boundary.Treatment, s: Setup, field,
               conditions: boundary.Conditions | bool = False):
    """The affine maps u_b = P_b u + a_b from the fluid values onto each block's sources
    (``boundary.value_maps``); ``conditions``: the walls' kinds of data (True: Neumann data on
    every wall)."""
    return boundary.value_maps(treatment, s, field, conditions)


def closure(treatment: boundary.Treatment, s: Setup, field,
            conditions: boundary.Conditions | bool = False):
    """(blocks, maps): the source blocks a treatment sums over and the affine value maps
    u_b = P_b u + a_b onto them -- with ``operators.assemble`` and :func:`affine`, the
    treatment's operator on the fluid unknowns, M u + c."""
    return boundary.closure(treatment, s, field, conditions)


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
