"""Mirror ghost particles with an extension rule (Macia et al. 2011, PTP 125:1091, section 3).

Ghosts are the reflections of the fluid particles across the walls within one support radius,
with the fluid particle's volume (times the reflection's volume factor on a curved wall): across
the faces of a box, through the closest point of a circle or sphere, across the edges of a
polygon and, at its convex corners, across both edges; outside a re-entrant corner each edge
fills the part nearer to it (``boundary.images``). Their values follow one rule of
``boundary.mirror``, wall by wall:

  ghost-constant       u_g = g
  ghost-symmetric      u_g = u_i (Dirichlet data), u_i + 2 d du/dn (Neumann data)
  ghost-antisymmetric  u_g = 2 g - u_i
  ghost-condition      the wall's own condition (``[field] boundary``): Dirichlet and no-slip
                       2 g - u_i, Neumann u_i + 2 d du/dn, Robin the Robin mirror, free-slip
                       the normal component odd and the tangential ones even
"""

from __future__ import annotations

from . import Treatment, register_treatment
from . import mirror as _mirror


def _values(rule):
    def values(ctx, part, field, conditions):
        return _mirror.extension(rule, ctx.images, len(ctx.y), ctx.domain, field, conditions)
    return values


for _name, _rule, _text in (
        ("ghost-constant", _mirror.constant, "mirror ghosts carrying the wall value g"),
        ("ghost-symmetric", _mirror.symmetric,
         "mirror ghosts carrying u_i (+ 2 d du/dn with neumann)"),
        ("ghost-antisymmetric", _mirror.antisymmetric, "mirror ghosts carrying 2 g - u_i"),
        ("ghost-condition", _mirror.condition,
         "mirror ghosts carrying the wall's condition: dirichlet/no-slip 2 g - u_i, neumann "
         "u_i + 2 d du/dn, robin the Robin mirror, free-slip normal odd and tangential even")):
    register_treatment(Treatment(_name, _text, sources=("mirror",), values=_values(_rule)))
