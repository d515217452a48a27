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

from ..geometry import Box, Face
from .images import Images

__all__ = ["Treatment", "TREATMENTS", "register_treatment", "get_treatment", "extension"]


# rule(face, pre, a, b, g, dn) -> (a, b): the affine value map a + b u_source after reflecting
# the points ``pre`` across ``face``, given the boundary value g (m, ncomp) at their feet and the
# outward normal derivative dn there (None unless boundary = "neumann").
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


def _move(face: Face, x: np.ndarray, length: float, inverse: bool = False) -> np.ndarray:
    """Reflect across a wall, or translate across a periodic face (backwards if ``inverse``)."""
    if not face.periodic:
        return face.reflect(x)
    y = x.copy()
    y[:, face.axis] -= (-1.0 if inverse else 1.0) * face.side * length
    return y


def _chain(t: Treatment, faces: tuple[Face, ...], pre: list[np.ndarray], box: Box, field,
           neumann: bool) -> tuple[np.ndarray, np.ndarray]:
    """(a, b) with  u_image = a + b u(pre[0]): the extended field after ``faces``.

    ``pre[k]`` is the position before face k. The boundary value g a rule needs at the foot of
    ``pre[k]`` on face k is the *extended* field there: the foot is mapped back through the earlier
    faces onto the boundary and the earlier rules are applied to it (so a corner ghost of the
    antisymmetric rule is the doubly odd extension, 4 u(0,0) - 2 u(x,0) - 2 u(0,y) + u(x,y)).
    """
    a = np.zeros((len(pre[0]), field.n_components))
    b = np.ones(len(pre[0]))
    for k, (face, x) in enumerate(zip(faces, pre)):
        if face.periodic:
            continue
        back = face.foot(x)
        for f in reversed(faces[:k]):
            back = _move(f, back, box.lengths[f.axis], inverse=True)
        back = np.clip(back, box.lo, box.hi)            # on the boundary, up to round-off
        route = [back]
        for f in faces[:k]:
            route.append(_move(f, route[-1], box.lengths[f.axis]))
        ga, gb = _chain(t, faces[:k], route, box, field, neumann)
        g = ga + gb[:, None] * field.value(back)
        dn = field.normal_derivative(back, face.normal(len(x), x.shape[1])) if neumann else None
        a, b = t.rule(face, x, a, b, g, dn)
    return a, b


def extension(t: Treatment, images: Images, n_fluid: int, box: Box, field, neumann: bool):
    """The map from fluid values to image values, u_img = P u + a.

    Periodic images copy their source (P = 1, a = 0); ghosts follow ``t.rule`` face by face
    (a treatment without a rule leaves its ghosts unused: they are masked out of its sums).
    Returns (P, a): P (m, n_fluid) sparse, the same for every component, and a (m, ncomp).
    """
    m = images.n
    a = np.zeros((m, field.n_components))
    b = np.ones(m)
    if t.rule is not None:
        for g in images.groups:
            if g.has_wall:
                a[g.start:g.stop], b[g.start:g.stop] = _chain(t, g.faces, list(g.pre), box,
                                                              field, neumann)
    return sp.csr_matrix((b, (np.arange(m), images.source)), shape=(m, n_fluid)), a


from . import ghosts, truncation  # noqa: E402,F401  (registration at import)
