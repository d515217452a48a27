"""A scene's window: the operators evaluated at the particles inside an axis-aligned box alone
(``[study] window = [[lo, hi], ...]``, one pair per axis), and the sources those targets reach.

The box is fixed in length units, or scaled with each level's smoothing length about a point
(``window = {origin = [x0, ...], h = [[lo, hi], ...]}``: x0 + lo h <= x <= x0 + hi h). A scaled
window about a corner keeps the targets at the same scaled positions (x - x0)/h at every level
of a fixed ratio h/eps whose lattice the corner aligns, so the band's L-infinity error there is
h^p times one function of the scaled position and the field's derivatives at the corner, and the
fitted order is that of the corner alone. A box fixed in length units holds more supports at
every finer level: its band error is a maximum over a region whose scaled shape changes, which
may be drawn from the corner at one level and from the flat walls or the window's far edge at
the next (docs/theory.md §4.24).

A wall's behaviour near a corner, on one stretch of a curved wall, or along one column of a
channel whose field varies slowly along it, is measured at the targets there; the rest of the
domain only costs. The window keeps the targets inside the box (the band's of them with
``targets = "band"``) and of the sources only those the targets can reach. Every sum is over
the pairs within one support radius r of a target, so a source farther from every target
changes nothing, and the values at the targets are those of the whole domain's run, bit for bit
(the kept sources keep their order; ``tests/test_window.py``). A fluid source reaches a target

  directly or through a periodic image     within r,
  through a mirror image y' of y           within 3 r: |x - y| <= |x - y'| + |y' - y| <= r + 2 r,
                                           the image's depth beyond the wall being below r,
  through a dummy's Shepard value (Adami)  within 2 r: the dummy within r of the target, the
                                           fluid within r of the dummy,
  through a dummy's mirror point (Marrone) within 4 r: the dummy within r, its mirror point 2 d
                                           <= 2 r from it, the fluid within r of that point,

so the sources kept are the fluid within REACH = 4 supports of the box on every axis, and the
dummies within one support (distances along a periodic axis wrap around it). A user's treatment
may reach farther than the package's own: with one in the scene no source is dropped
(``prune``), and the window only chooses the targets.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["REACH", "Window", "inside", "on_axis", "overlap", "widened", "near_walls", "prune"]

REACH = 4.0      # supports: how far from a target the package's treatments draw the fluid


@dataclass(frozen=True)
class Window:
    """A scene's window: ``bounds`` one (lo, hi) per axis, in length units (``origin`` None) or
    in units of the level's h about ``origin``."""

    bounds: tuple[tuple[float, float], ...]
    origin: tuple[float, ...] | None = None

    def at(self, h: float) -> tuple[tuple[float, float], ...]:
        """The box of the level with smoothing length ``h``."""
        if self.origin is None:
            return self.bounds
        return tuple((x0 + lo * h, x0 + hi * h) for x0, (lo, hi) in zip(self.origin, self.bounds))


def inside(x: np.ndarray, window, domain, margin: float = 0.0) -> np.ndarray:
    """Points ``x`` (n, d) within ``margin`` of the box ``window`` on every axis, the distance
    along a periodic axis of the domain taken around it (the nearest periodic copy)."""
    keep = np.ones(len(x), bool)
    for k in range(len(window)):
        keep &= on_axis(x[:, k], k, window, domain, margin)
    return keep


def on_axis(c: np.ndarray, k: int, window, domain, margin: float = 0.0) -> np.ndarray:
    """Coordinates ``c`` along axis ``k`` within ``margin`` of the window's [lo, hi] there
    (:func:`inside` is this on every axis: a grid's nodes can be chosen axis by axis)."""
    lo, hi = window[k]
    shifts = [0.0]
    if getattr(domain, "periodic", (False,) * len(window))[k]:
        length = domain.hi[k] - domain.lo[k]
        shifts = [-length, 0.0, length]
    gap = np.min([np.maximum(np.maximum(lo - (c + s), (c + s) - hi), 0.0) for s in shifts],
                 axis=0)
    return gap <= margin


def overlap(a, b) -> float:
    """The volume of the intersection of two boxes, each one (lo, hi) per axis."""
    return float(np.prod([max(0.0, min(ah, bh) - max(al, bl)) for (al, ah), (bl, bh) in zip(a, b)]))


def widened(box, margin, axes=None) -> list[tuple[float, float]]:
    """``box`` widened by ``margin`` on every side of the axes ``axes`` (every axis: None)."""
    return [(lo - margin, hi + margin) if axes is None or axes[k] else (lo, hi)
            for k, (lo, hi) in enumerate(box)]


def near_walls(domain, depth: float, region, outside: bool) -> float:
    """An upper bound of the volume within ``depth`` of the walls inside the box ``region``,
    on the walls' outer side (``outside``: where a dummy layer lies) or inner side (the band):
    a box's exactly (its walled axes widened by ``depth`` less the box, or the box less the box
    shrunk by ``depth``); a polygon's, a strip ``depth`` wide along the part of each edge inside
    the region widened by ``depth``, and a disc about each vertex there; a circle's,
    ``depth`` (1 + depth / R) along the arc inside the widened region (its length from 4096
    points); any other domain, the region within its bounding box widened by ``depth``."""
    from .geometry import Annulus, Ball, Box, Polygon

    bounds = list(zip(domain.lo, domain.hi))
    if isinstance(domain, Box):
        walled = [not p for p in domain.periodic]
        if outside:
            return overlap(region, widened(bounds, depth, walled)) - overlap(region, bounds)
        deep = [(lo + depth, hi - depth) if w else (lo, hi) for (lo, hi), w in zip(bounds, walled)]
        return overlap(region, bounds) - overlap(region, deep)
    reach = np.array(widened(region, depth))
    if isinstance(domain, Polygon):
        a, b = domain._edges()
        t = np.linspace(0.0, 1.0, 4097)[:, None, None]
        p = a[None] + t * (b - a)[None]                       # 4097 points on every edge
        held = ((p >= reach[:, 0]) & (p <= reach[:, 1])).all(axis=2).mean(axis=0)
        length = float((held * np.linalg.norm(b - a, axis=1)).sum())
        corners = ((a >= reach[:, 0]) & (a <= reach[:, 1])).all(axis=1).sum()
        return depth * length + corners * np.pi * depth**2
    if isinstance(domain, (Ball, Annulus)) and domain.dim == 2:
        radii = [domain.radius] if isinstance(domain, Ball) else [domain.inner, domain.outer]
        theta = np.linspace(0.0, 2.0 * np.pi, 4096, endpoint=False)
        total = 0.0
        for r in radii:
            p = np.asarray(domain.center) + r * np.stack([np.cos(theta), np.sin(theta)], axis=1)
            held = ((p >= reach[:, 0]) & (p <= reach[:, 1])).all(axis=1).mean()
            total += depth * (1.0 + depth / r) * 2.0 * np.pi * r * held
        return float(total)
    return overlap(region, widened(bounds, depth))


def prune(treatments) -> bool:
    """Whether the sources may be cut to the window's reach: when every treatment of the scene
    is the package's own (a user's may draw its values from farther than REACH supports)."""
    from . import plugins

    return all(plugins.builtin("treatment", t) for t in treatments)
