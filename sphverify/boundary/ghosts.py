"""Mirror ghost particles with an extension rule (Macia et al. 2011, PTP 125:1091, section 3).

Ghosts are the reflections of the fluid particles across the wall within one support radius, with
the fluid particle's volume. With g the boundary value at the foot of the reflected point and d its
distance from the wall, the extended field is, per reflection:

  constant       u_g = g
  symmetric      u_g = u_i                 (boundary = "dirichlet": the homogeneous-Neumann mirror)
                 u_g = u_i + 2 d du/dn     (boundary = "neumann": the Neumann-corrected mirror)
  antisymmetric  u_g = 2 g - u_i

A corner ghost applies the rule once per wall, each time to the value and position it reflects,
with g the extended field at the foot (see ``boundary._chain``). With neumann data, a corner
ghost's du/dn is taken at the foot mapped back onto the boundary (exact for flat walls in the
normal direction, an O(d) approximation of the extended field's derivative otherwise).
"""

from __future__ import annotations

from . import Treatment, register_treatment


def _constant(face, pre, a, b, g, dn):
    return g, b * 0.0


def _symmetric(face, pre, a, b, g, dn):
    if dn is None:
        return a, b
    return a + 2.0 * face.distance(pre)[:, None] * dn, b


def _antisymmetric(face, pre, a, b, g, dn):
    return 2.0 * g - a, -b


for _name, _rule, _text in (
        ("ghost-constant", _constant, "mirror ghosts carrying the wall value g"),
        ("ghost-symmetric", _symmetric, "mirror ghosts carrying u_i (+ 2 d du/dn with neumann)"),
        ("ghost-antisymmetric", _antisymmetric, "mirror ghosts carrying 2 g - u_i")):
    register_treatment(Treatment(_name, _text, ghosts=True, rule=_rule))
