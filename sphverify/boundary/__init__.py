"""Boundary treatments: how the kernel support is closed at a wall.

A treatment says which source sets the operator sums over and what values they carry:
the fluid always; periodic images always (they are the domain itself); mirror ghosts when the
treatment builds them, with values from an extension rule; and whether every row is renormalised
by the Shepard factor gamma_i = sum_j V_j W_ij over the fluid (Shepard 1968), which is the kernel
replacement W_ij -> W_ij / gamma_i (so a Bonet-Lok corrected operator is unchanged by it).

Register a treatment in one call: ``register_treatment(Treatment(...))``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.sparse as sp

from ..geometry import Box
from .images import Images

__all__ = ["Treatment", "TREATMENTS", "register_treatment", "get_treatment", "extension"]

# rule(face, pre_positions, a, b, data) -> (a, b): the affine value map after reflecting across
# ``face``; a (m, ncomp), b (m,). ``data`` gives boundary values: data.value(foot), data.dn(foot).
Rule = Callable


@dataclass(frozen=True)
class Treatment:
    """A boundary treatment.

    Attributes
    ----------
    name : registry name used in scenes.
    description : one line for ``sphverify list``.
    ghosts : builds mirror ghosts across walls (their values from ``rule``).
    shepard : renormalise every row by gamma_i.
    rule : the extension rule for ghost values (None without ghosts).
    needs_walls : False only for ``none``, the free-space control on a fully periodic domain.
    """

    name: str
    description: str
    ghosts: bool = False
    shepard: bool = False
    rule: Rule | None = None
    needs_walls: bool = True


TREATMENTS: dict[str, Treatment] = {}


def register_treatment(t: Treatment) -> Treatment:
    TREATMENTS[t.name] = t
    return t


def get_treatment(name: str) -> Treatment:
    try:
        return TREATMENTS[name]
    except KeyError:
        raise KeyError(
            f"unknown treatment '{name}' (valid: {', '.join(sorted(TREATMENTS))})") from None


@dataclass(frozen=True)
class BoundaryData:
    """Boundary values of the field: ``value(x)`` (m, ncomp) and outward ``dn(x, n)``."""

    box: Box
    field: object
    neumann: bool

    def value(self, foot: np.ndarray) -> np.ndarray:
        return self.field.value(self._clip(foot))

    def dn(self, foot: np.ndarray, normal: np.ndarray) -> np.ndarray:
        return self.field.normal_derivative(self._clip(foot), normal)

    def _clip(self, x):
        """Boundary data exists on the boundary only: corner ghosts take it at the nearest point."""
        return np.clip(x, self.box.lo, self.box.hi)


def extension(t: Treatment, images: Images, n_fluid: int, data: BoundaryData, ncomp: int):
    """The map from fluid values to image values, u_img = P u + a (component-major for vectors).

    Periodic images copy their source (P = 1, a = 0); ghosts follow ``t.rule`` face by face.
    Returns (P, a) with P of shape (ncomp m, ncomp n_fluid) and a of shape (ncomp m,).
    """
    m = images.n
    a = np.zeros((m, ncomp))
    b = np.ones(m)
    for g in images.groups:
        sl = slice(g.start, g.stop)
        ga, gb = a[sl], b[sl]
        for face, pre in zip(g.faces, g.pre):
            if not face.periodic and t.rule is not None:   # ghosts unused without a rule
                ga, gb = t.rule(face, pre, ga, gb, data)
        a[sl], b[sl] = ga, gb
    P = sp.csr_matrix((b, (np.arange(m), images.source)), shape=(m, n_fluid))
    return sp.kron(sp.identity(ncomp), P, format="csr"), a.T.ravel()


from . import ghosts, truncation  # noqa: E402,F401  (registration at import)
