"""The values of mirror ghosts: an extension rule applied once per wall a ghost was reflected
across (Macia et al. 2011, PTP 125:1091, section 3).

A rule maps the value the ghost had before a reflection (its source's, or the value after the
earlier walls) to the value after it: v -> alpha v + beta, given the wall, the positions before
the reflection (``pre``; ``d`` their distance from the wall), the extended field's value g and
outward normal derivative dn at their foot, and the wall's kind of data (``conditions``). With u_m
the wall value and d the ghost's distance:

  constant       u_g = g
  symmetric      u_g = u_i                 (walls with Dirichlet data: the homogeneous-Neumann
                                            mirror)
                 u_g = u_i + 2 d du/dn     (walls with Neumann data: the Neumann-corrected mirror)
  antisymmetric  u_g = 2 g - u_i
  condition      the wall's own condition: Dirichlet and no-slip 2 g - u_i (every component odd
                 about its wall value); Neumann u_i + 2 d du/dn; Robin a u + b du/dn = g_R with
                 the wall value taken as the mean (u_i + u_g)/2 across the wall,
                 u_g = [(1 - a d/b) u_i + 2 d g_R/b] / (1 + a d/b); free-slip (vector fields, in
                 the wall's frame) u_g = u_i - 2 (u_i . n) n + 2 (g . n) n: the normal component
                 odd about its wall value, the tangential ones even.

A corner ghost applies the rule wall by wall, each time to the value and position it reflects,
with g and dn those of the *extended* field at the foot (:func:`extension`): the foot is mapped
back through the earlier walls and their rules are applied to it, and dn is the normal
derivative of that extended field (docs/theory.md §4.12: the antisymmetric corner ghost is then
the doubly odd extension 4 u(0,0) - 2 u(x,0) - 2 u(0,y) + u(x,y), the Neumann one the C^2 double
extension with its 4ab u_xy term).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from ..geometry import Box
from .conditions import Conditions
from .images import Images
from .values import ValueMap, mixing

__all__ = ["Rule", "constant", "symmetric", "antisymmetric", "condition", "extension",
           "extended", "NEEDS_FLUX"]

# rule(wall, pre, g, dn, kind) -> (alpha, beta): alpha (m,) or (m, c, c), beta (m, c)
Rule = Callable

NEEDS_FLUX = ("neumann", "robin")


def constant(wall, pre, g, dn, kind, conditions):
    return np.zeros(len(pre)), g


def symmetric(wall, pre, g, dn, kind, conditions):
    if kind != "neumann":
        return np.ones(len(pre)), np.zeros_like(g)
    return np.ones(len(pre)), 2.0 * wall.distance(pre)[:, None] * dn


def antisymmetric(wall, pre, g, dn, kind, conditions):
    return -np.ones(len(pre)), 2.0 * g


def _robin(wall, pre, g, dn, conditions):
    a, b = conditions.robin
    d = wall.distance(pre)[:, None]
    data = a * g + b * dn
    ratio = a * d / b
    return ((1.0 - ratio) / (1.0 + ratio))[:, 0], (2.0 * d * data / b) / (1.0 + ratio)


def _free_slip(wall, pre, g):
    n = wall.normal_at(pre)
    m, c = g.shape
    alpha = np.eye(c)[None] - 2.0 * n[:, :, None] * n[:, None, :]
    return alpha, 2.0 * np.einsum("ic,ic->i", g, n)[:, None] * n


def condition(wall, pre, g, dn, kind, conditions):
    if kind in ("dirichlet", "no-slip"):
        return antisymmetric(wall, pre, g, dn, kind, conditions)
    if kind == "neumann":
        return symmetric(wall, pre, g, dn, kind, conditions)
    if kind == "robin":
        return _robin(wall, pre, g, dn, conditions)
    return _free_slip(wall, pre, g)


def _move(wall, x: np.ndarray, domain, inverse: bool = False) -> np.ndarray:
    """Reflect across a wall (its own inverse), or translate across a periodic face."""
    if not wall.periodic:
        return wall.reflect(x)
    y = x.copy()
    y[:, wall.axis] -= (-1.0 if inverse else 1.0) * wall.side * domain.lengths[wall.axis]
    return y


def _compose(alpha, beta, a, B):
    """(alpha a + beta, alpha B) for alpha a scalar or a matrix per ghost."""
    if alpha.ndim == 1:
        return alpha[:, None] * a + beta, alpha * B if B.ndim == 1 else alpha[:, None, None] * B
    B = np.broadcast_to(B[:, None, None] * np.eye(a.shape[1]), alpha.shape) if B.ndim == 1 else B
    return np.einsum("icd,id->ic", alpha, a) + beta, np.einsum("icd,ide->ice", alpha, B)


def _back(walls, x: np.ndarray, domain) -> tuple[np.ndarray, list[np.ndarray]]:
    """A point beyond ``walls`` mapped back onto its source, and its route (the positions
    before each wall)."""
    back = x
    for f in reversed(walls):
        back = _move(f, back, domain, inverse=True)
    if isinstance(domain, Box):
        back = np.clip(back, domain.lo, domain.hi)    # on the boundary, up to round-off
    route = [back]
    for f in walls[:-1]:
        route.append(_move(f, route[-1], domain))
    return back, route


def extended(rule: Rule, walls: tuple, x: np.ndarray, domain, field,
             conditions: Conditions) -> np.ndarray:
    """The extended field beyond ``walls`` at the points ``x`` (m, ncomp)."""
    if not walls:
        return field.value(x)
    back, route = _back(walls, x, domain)
    a, B = _chain(rule, walls, route, domain, field, conditions)
    u = field.value(back)
    return a + (B[:, None] * u if B.ndim == 1 else np.einsum("icd,id->ic", B, u))


def _dn(rule: Rule, walls: tuple, foot: np.ndarray, normal: np.ndarray, scale: float, domain,
        field, conditions: Conditions) -> np.ndarray:
    """Outward normal derivative at ``foot`` of the field extended across ``walls``: the field's
    own without earlier walls, else the fourth-order one-sided difference of the extended field
    along the normal, (25 e0 - 48 e1 + 36 e2 - 16 e3 + 3 e4) / (12 delta) with e_k its value
    k delta inside, delta = 1e-3 ``scale`` (its error ~ delta^4 u^(5) / 5 and
    ~ 10 eps_mach u / delta, both ~1e-12 of the field's scale)."""
    if not walls:
        return field.normal_derivative(foot, normal)
    delta = 1e-3 * scale
    e = [extended(rule, walls, foot - k * delta * normal, domain, field, conditions)
         for k in range(5)]
    return (25.0 * e[0] - 48.0 * e[1] + 36.0 * e[2] - 16.0 * e[3] + 3.0 * e[4]) / (12.0 * delta)


def _chain(rule: Rule, walls: tuple, pre: list[np.ndarray], domain, field,
           conditions: Conditions) -> tuple[np.ndarray, np.ndarray]:
    """(a, B) with u_image = a + B u(pre[0]): the extended field after ``walls``;
    ``pre[k]`` is the position before wall k."""
    ncomp = field.n_components
    a = np.zeros((len(pre[0]), ncomp))
    B = np.ones(len(pre[0]))
    vector = field.n_components > 1
    for k, (wall, x) in enumerate(zip(walls, pre)):
        if wall.periodic:
            continue
        kind = conditions.kind(wall.name, vector)
        foot = wall.foot(x)
        earlier = walls[:k]
        g = extended(rule, earlier, foot, domain, field, conditions)
        dn = None
        if kind in NEEDS_FLUX:
            scale = float(np.max(np.asarray(domain.hi) - np.asarray(domain.lo)))
            dn = _dn(rule, earlier, foot, wall.normal_at(x), scale, domain, field, conditions)
        alpha, beta = rule(wall, x, g, dn, kind, conditions)
        a, B = _compose(alpha, beta, a, B)
    return a, B


def extension(rule: Rule | None, images: Images, n_fluid: int, domain, field,
              conditions: Conditions) -> ValueMap:
    """The map from fluid values to image values, u_img = P u + a.

    Periodic images copy their source (P = 1, a = 0); ghosts follow ``rule`` wall by wall (a
    treatment without a rule leaves its ghosts unused: they are masked out of its sums)."""
    m, ncomp = images.n, field.n_components
    a = np.zeros((m, ncomp))
    B = np.ones(m)
    if rule is not None:
        parts = []
        for g in images.groups:
            if g.has_wall:
                ga, gB = _chain(rule, g.faces, list(g.pre), domain, field, conditions)
                a[g.start:g.stop] = ga
                parts.append((g.start, g.stop, gB))
        if any(p[2].ndim > 1 for p in parts):
            B = np.broadcast_to(np.eye(ncomp), (m, ncomp, ncomp)).copy()
            for start, stop, gB in parts:
                B[start:stop] = gB if gB.ndim > 1 else gB[:, None, None] * np.eye(ncomp)
        else:
            for start, stop, gB in parts:
                B[start:stop] = gB
    return mixing(images.source, B, a, n_fluid)
