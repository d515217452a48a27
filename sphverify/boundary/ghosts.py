"""Mirror ghost particles with an extension rule (Macia et al. 2011, PTP 125:1091, section 3).

Ghosts are the reflections of the fluid particles across the wall within one support radius, with
the fluid particle's volume. With g the boundary value at the foot of the reflected point and d its
distance from the wall, the extended field is, per reflection:

  constant       u_g = g
  symmetric      u_g = u_i                 (boundary = "dirichlet": the homogeneous-Neumann mirror)
                 u_g = u_i + 2 d du/dn     (boundary = "neumann": the Neumann-corrected mirror)
  antisymmetric  u_g = 2 g - u_i

A corner ghost applies the rule once per wall, each time to the value and position it reflects.
"""

from __future__ import annotations

from . import Treatment, register_treatment


def _constant(face, pre, a, b, data):
    return data.value(face.foot(pre)), b * 0.0


def _symmetric(face, pre, a, b, data):
    if not data.neumann:
        return a, b
    normal = face.normal(len(pre), pre.shape[1])
    d = face.distance(pre)[:, None]
    return a + 2.0 * d * data.dn(face.foot(pre), normal), b


def _antisymmetric(face, pre, a, b, data):
    return 2.0 * data.value(face.foot(pre)) - a, -b


for _name, _rule, _text in (
        ("ghost-constant", _constant, "mirror ghosts carrying the wall value g"),
        ("ghost-symmetric", _symmetric, "mirror ghosts carrying u_i (+ 2 d du/dn with neumann)"),
        ("ghost-antisymmetric", _antisymmetric, "mirror ghosts carrying 2 g - u_i")):
    register_treatment(Treatment(_name, _text, ghosts=True, rule=_rule))
