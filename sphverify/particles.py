"""Particle sets filling a domain: cartesian (cell-centred), hexagonal (2-D) and jittered lattices.

Conventions (docs/theory.md §1.1): the ``cartesian`` lattice puts particles at the cell centres of
a grid of spacing eps aligned with the domain, so a flat wall is eps/2 from the first row, and each
particle's volume is its cell's. On each axis the spacing is L / round(L / eps), so that both walls
sit half a cell away; the spacing actually used is reported. The ``polar`` lattice (discs and
annuli) does the same for circles: rings dr/2 from the walls.

The continuous level's sources are Gauss quadratures whose cells end at the walls: cells aligned
with a box's axes, polar cells in a disc or an annulus (docs/theory.md §4.19), and their layers
continued across the walls.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import Annulus, Ball, Box, Polygon

__all__ = ["ParticleSet", "LATTICES", "fill", "first_spacing", "quadrature", "polar_quadrature",
           "layer", "layer_volume", "polar_layer", "polar"]


@dataclass(frozen=True)
class ParticleSet:
    """Positions ``x`` (n, d), volumes ``volume`` (n,), and the spacing used on each axis."""

    x: np.ndarray
    volume: np.ndarray
    spacing: tuple[float, ...]

    @property
    def n(self) -> int:
        return len(self.x)

    @property
    def eps(self) -> float:
        """The largest spacing used (the eps of the resolution path, after rounding to the box)."""
        return max(self.spacing)


def _cells(box: Box, eps: float) -> tuple[np.ndarray, np.ndarray]:
    counts = np.maximum(1, np.rint(box.lengths / eps)).astype(int)
    return counts, box.lengths / counts


def cartesian(box: Box, eps: float, jitter: float = 0.0, seed: int = 0) -> ParticleSet:
    """Cell centres of the grid of spacing ~eps; volume = the cell's."""
    counts, dx = _cells(box, eps)
    axes = [box.lo[k] + (np.arange(counts[k]) + 0.5) * dx[k] for k in range(box.dim)]
    x = np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], axis=1)
    return ParticleSet(x, np.full(len(x), float(np.prod(dx))), tuple(dx))


def hexagonal(box: Box, eps: float, jitter: float = 0.0, seed: int = 0) -> ParticleSet:
    """2-D hexagonal lattice: rows eps*sqrt(3)/2 apart, alternate rows shifted by half a spacing.

    Row spacing dy = Ly / round(Ly / (eps sqrt(3)/2)), in-row spacing dx = Lx / round(Lx / eps);
    even rows sit at x = (i + 1/4) dx, odd rows at (i + 3/4) dx, so each particle owns a dx x dy
    box and the volumes tile the domain exactly.
    """
    if box.dim != 2:
        raise ValueError("the hexagonal lattice is 2-D only")
    nx = max(1, round(box.lengths[0] / eps))
    ny = max(1, round(box.lengths[1] / (eps * np.sqrt(3.0) / 2.0)))
    dx, dy = box.lengths[0] / nx, box.lengths[1] / ny
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    x = box.lo[0] + (i + 0.25 + 0.5 * (j % 2)) * dx
    y = box.lo[1] + (j + 0.5) * dy
    pts = np.stack([x.ravel(), y.ravel()], axis=1)
    return ParticleSet(pts, np.full(len(pts), dx * dy), (dx, dy))


def jittered(box: Box, eps: float, jitter: float = 0.25, seed: int = 0) -> ParticleSet:
    """Cartesian lattice with each coordinate moved by U(-jitter, jitter) * spacing.

    With jitter < 1/2 every particle stays inside its own cell, so volumes stay the cell's.
    The generator is seeded by (seed, number of cells): the same scene gives the same set.
    """
    base = cartesian(box, eps)
    rng = np.random.default_rng([seed, base.n])
    dx = np.asarray(base.spacing)
    x = base.x + rng.uniform(-jitter, jitter, size=base.x.shape) * dx
    return ParticleSet(x, base.volume, base.spacing)


LATTICES = {"cartesian": cartesian, "hexagonal": hexagonal, "jittered": jittered}


def _rings(center, radii: np.ndarray, dr: float) -> ParticleSet:
    """Rings of particles at ``radii``: round(2 pi r / dr) equal arcs each (at least 3), the
    particle at each arc's middle, alternate rings turned by half an arc; volume r dtheta dr."""
    pts, vols = [], []
    for k, r in enumerate(radii):
        n = max(3, int(round(2.0 * np.pi * r / dr)))
        theta = (np.arange(n) + 0.5 * (k % 2)) * 2.0 * np.pi / n
        pts.append(np.asarray(center) + r * np.stack([np.cos(theta), np.sin(theta)], axis=1))
        vols.append(np.full(n, 2.0 * np.pi / n * r * dr))
    x = np.concatenate(pts) if pts else np.zeros((0, 2))
    return ParticleSet(x, np.concatenate(vols) if vols else np.zeros(0), (dr, dr))


def _ring_spacing(domain, eps: float) -> tuple[float, float, float]:
    """(inner, outer, dr): the radial extent of a disc or annulus and its ring spacing
    (width / round(width / eps), so that both walls sit half a spacing from the nearest ring)."""
    inner, outer = (0.0, domain.radius) if isinstance(domain, Ball) else (domain.inner,
                                                                        domain.outer)
    return inner, outer, (outer - inner) / max(1, round((outer - inner) / eps))


def polar(domain, eps: float) -> ParticleSet:
    """A disc or annulus filled with rings of particles conforming to its circles: rings at
    inner + (k + 1/2) dr, so that the walls sit dr/2 from the nearest ring as a box's walls sit
    eps/2 from a cartesian lattice, and the mirror images of the rings through a wall (with the
    reflection's volume factor) are the rings continued; volumes r dtheta dr sum to the area."""
    inner, outer, dr = _ring_spacing(domain, eps)
    k = np.arange(round((outer - inner) / dr))
    return _rings(domain.center, inner + (k + 0.5) * dr, dr)


def first_spacing(domain, eps: float, lattice: str = "cartesian") -> float:
    """``fill(domain, eps, lattice).spacing[0]`` without filling: a box's spacing along its
    first axis, the polar lattice's ring spacing, else eps itself."""
    if isinstance(domain, Box):
        return float(_cells(domain, eps)[1][0])
    if lattice == "polar":
        return _ring_spacing(domain, eps)[2]
    return eps


def fill(domain, eps: float, lattice: str = "cartesian", jitter: float = 0.0,
         seed: int = 0) -> ParticleSet:
    """Fill ``domain`` with particles of spacing ~eps on the named lattice.

    A box gets the lattice itself; any other domain the cartesian cells of spacing eps over its
    bounding box whose centre is inside, each of volume eps^d.
    """
    if isinstance(domain, Box):
        return LATTICES[lattice](domain, eps, jitter=jitter, seed=seed)
    if lattice == "polar":
        return polar(domain, eps)
    if lattice != "cartesian":
        raise ValueError(f"the {lattice} lattice needs a box domain")
    lo, hi = np.asarray(domain.lo), np.asarray(domain.hi)
    counts = np.ceil((hi - lo) / eps).astype(int)
    axes = [lo[k] + (np.arange(counts[k]) + 0.5) * eps for k in range(len(lo))]
    x = np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], axis=1)
    x = x[domain.contains(x)]
    return ParticleSet(x, np.full(len(x), eps ** len(lo)), (eps,) * len(lo))


def quadrature(domain, spacing: float, order: int = 3, near=None) -> ParticleSet:
    """Gauss-Legendre nodes and weights of ``order`` points per axis in each cell of a grid of
    ~``spacing`` aligned with the walls: the sources of the continuous formulation (the integral
    of the seed's "continuous SPH", evaluated by quadrature). A box gets cells aligned with its
    axes, a polygon with axis-parallel edges (the L-shape) the cells of its bounding box that it
    holds, a disc or an annulus polar cells (:func:`polar_quadrature`); either way the cells end
    exactly at the walls, so an integrand cut at a wall is integrated without a kink inside a
    cell.

    ``near(c, k, slack) -> mask``, for a box or a polygon: the coordinates ``c`` along axis
    ``k`` that are within ``slack`` of a node to keep (a scene's window: the nodes its targets
    reach, ``window.on_axis``); only the nodes of cells it may keep are built, the same numbers
    as without it (a box's nodes exactly those it keeps, axis by axis)."""
    if isinstance(domain, Polygon):
        return _rectilinear_quadrature(domain, spacing, order, near)
    if not isinstance(domain, Box):
        return polar_quadrature(domain, spacing, order)
    counts, dx = _cells(domain, spacing)
    g, gw = np.polynomial.legendre.leggauss(order)
    axes, weights = [], []
    for k in range(domain.dim):
        left = domain.lo[k] + np.arange(counts[k]) * dx[k]
        axes.append((left[:, None] + 0.5 * dx[k] * (g + 1.0)).ravel())
        weights.append(np.tile(0.5 * dx[k] * gw, counts[k]))
        if near is not None:
            kept = near(axes[-1], k, 0.0)
            axes[-1], weights[-1] = axes[-1][kept], weights[-1][kept]
    x = np.stack([a.ravel() for a in np.meshgrid(*axes, indexing="ij")], axis=1)
    w = np.prod(np.stack([a.ravel() for a in np.meshgrid(*weights, indexing="ij")]), axis=0)
    return ParticleSet(x, w, tuple(dx))


def _rectilinear_quadrature(domain, spacing: float, order: int, near=None) -> ParticleSet:
    """Gauss nodes in the cells of ~``spacing`` over the bounding box of a polygon whose edges
    are parallel to the axes, keeping the cells whose centre it holds: every vertex must fall on
    a cell corner, so that the cells tile the polygon exactly."""
    v = np.asarray(domain.vertices, float)
    lo, hi = v.min(axis=0), v.max(axis=0)
    if not np.all((v == np.roll(v, -1, axis=0)).any(axis=1)):
        raise ValueError("the continuous level's cells tile polygons with axis-parallel edges only")
    counts = np.maximum(1, np.rint((hi - lo) / spacing)).astype(int)
    dx = (hi - lo) / counts
    steps = (v - lo) / dx
    if np.abs(steps - np.rint(steps)).max() > 1e-9:
        raise ValueError(f"cells of {dx[0]:.4g} x {dx[1]:.4g} do not end at the polygon's "
                         "vertices")
    centres = [lo[k] + (np.arange(counts[k]) + 0.5) * dx[k] for k in range(2)]
    if near is not None:        # the cells that hold a node ``near`` keeps: a superset
        centres = [ck[near(ck, k, 0.5 * dx[k])] for k, ck in enumerate(centres)]
    c = np.stack([a.ravel() for a in np.meshgrid(*centres, indexing="ij")], axis=1)
    c = c[domain.interior(c)]
    g, gw = np.polynomial.legendre.leggauss(order)
    ga, gb = np.meshgrid(0.5 * g, 0.5 * g, indexing="ij")
    offsets = np.stack([ga.ravel() * dx[0], gb.ravel() * dx[1]], axis=1)
    x = (c[:, None, :] + offsets[None]).reshape(-1, 2)
    w = np.tile(np.outer(0.5 * gw * dx[0], 0.5 * gw * dx[1]).ravel(), len(c))
    return ParticleSet(x, w, tuple(dx))


MIN_SECTORS = 16    # angular cells of the polar quadrature's innermost rings (a disc's centre)


def _annular_cells(center, edges: np.ndarray, order: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights of the polar cells between the consecutive radii
    ``edges``: the ring [a, b] split into N = max(MIN_SECTORS, round(2 pi (a + b)/2 / (b - a)))
    equal sectors (cells about as wide along the ring as across it), ``order`` nodes per cell in
    r and in theta, weights r dr dtheta. The r rule carries the Jacobian r: a polynomial of degree
    p in (x, y) is r^(p+1) times a trigonometric polynomial of degree p in theta, integrated
    exactly in r for p <= 2 order - 2; over a whole ring the sectors' offsets are the N-th roots
    of unity, so every cos k theta, sin k theta with 0 < k < N sums to zero exactly."""
    g, gw = np.polynomial.legendre.leggauss(order)
    pts, wts = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        n = max(MIN_SECTORS, int(round(np.pi * (a + b) / (b - a))))
        r = a + 0.5 * (b - a) * (g + 1.0)
        dtheta = 2.0 * np.pi / n
        theta = (np.arange(n)[:, None] * dtheta + 0.5 * dtheta * (g + 1.0)).ravel()
        rr, tt = np.meshgrid(r, theta, indexing="ij")
        wr, wt = np.meshgrid(0.5 * (b - a) * gw * r, np.tile(0.5 * dtheta * gw, n),
                             indexing="ij")
        pts.append(np.asarray(center) + np.stack([rr.ravel() * np.cos(tt.ravel()),
                                                  rr.ravel() * np.sin(tt.ravel())], axis=1))
        wts.append((wr * wt).ravel())
    if not pts:
        return np.zeros((0, 2)), np.zeros(0)
    return np.concatenate(pts), np.concatenate(wts)


def polar_quadrature(domain, spacing: float, order: int = 3) -> ParticleSet:
    """The Gauss quadrature of a disc or an annulus (``order`` points per cell and axis): rings
    of radial width dr = width / round(width / spacing) from the inner wall (or the centre) to the
    outer one, so that both walls are cell edges (and, with ``spacing`` = dr_lattice / (2m), every
    ring of the ``polar`` lattice too), each split into sectors (:func:`_annular_cells`).

    A disc's innermost ring [0, dr] is a fan of MIN_SECTORS sectors with their apex at the centre
    -- the collapsed rule (Duffy 1982, SIAM J. Numer. Anal. 19:1260; docs/theory.md §4.19): the
    polar map of a rectangle is smooth, so a smooth integrand stays smooth in (r, theta), the
    Jacobian r is one more power of r for the Gauss rule in r, and no node sits at the centre,
    where the map degenerates."""
    if domain.dim != 2:
        raise ValueError("the polar quadrature is built for the 2-D disc and the annulus")
    inner, outer, dr = _ring_spacing(domain, spacing)
    edges = inner + dr * np.arange(round((outer - inner) / dr) + 1)
    edges[-1] = outer
    x, w = _annular_cells(domain.center, edges, order)
    return ParticleSet(x, w, (dr, dr))


def _grid_nodes(lo: np.ndarray, dx: np.ndarray, first: np.ndarray, last: np.ndarray,
                gauss: int | None, near=None) -> tuple[np.ndarray, np.ndarray]:
    """Cell centres (or ``gauss`` Gauss-Legendre nodes per axis and cell) of the cells
    first..last (inclusive, per axis) of the grid lo + i dx, with their volumes; with ``near``
    (as :func:`quadrature`'s) only the nodes whose coordinate on every axis it keeps, in the
    same order."""
    g, gw = (np.zeros(1), np.full(1, 2.0)) if gauss is None else np.polynomial.legendre.leggauss(
        gauss)
    axes, weights = [], []
    for k in range(len(lo)):
        left = lo[k] + np.arange(first[k], last[k] + 1) * dx[k]
        axes.append((left[:, None] + 0.5 * dx[k] * (g + 1.0)).ravel())
        weights.append(np.tile(0.5 * dx[k] * gw, last[k] - first[k] + 1))
        if near is not None:
            kept = near(axes[-1], k, 0.0)
            axes[-1], weights[-1] = axes[-1][kept], weights[-1][kept]
    x = np.stack([a.ravel() for a in np.meshgrid(*axes, indexing="ij")], axis=1)
    w = np.prod(np.stack([a.ravel() for a in np.meshgrid(*weights, indexing="ij")]), axis=0)
    return x, w


def layer(domain, eps: float, depth: float, gauss: int | None = None,
          lattice: str = "cartesian", near=None) -> ParticleSet:
    """A fixed layer of dummy particles outside the walls, ``depth`` deep: the cells of the
    particles' grid continued across every wall (a box: its cartesian grid of spacing
    L / round(L / eps), continued; any other domain: the cells of spacing eps that ``fill``
    uses) whose centre is outside the domain and closer than ``depth`` to it. Along a periodic
    axis the layer continues past the periodic faces (the layer's own periodic images). With
    ``gauss``, the Gauss nodes of those cells (``eps`` then the quadrature cell): the layer of
    the continuous formulation (a polygon's: the cells of its bounding box's grid that the
    quadrature tiles it with, continued). On the ``polar`` lattice, its rings continued across
    the walls. A disc's or an annulus's layer of the continuous formulation is its polar
    quadrature continued (:func:`polar_layer`), whatever the lattice of the particles.

    ``near`` (as :func:`quadrature`'s), for the grid's layers: only the nodes whose coordinate on
    every axis it keeps are built, the same numbers in the same order as the whole layer's."""
    if gauss is not None and not isinstance(domain, (Box, Polygon)):
        return polar_layer(domain, eps, depth, gauss)
    if lattice == "polar":
        inner, outer, dr = _ring_spacing(domain, eps)
        k = np.arange(int(np.ceil(depth / dr)))
        radii = np.concatenate([outer + (k + 0.5) * dr, inner - (k + 0.5) * dr])
        radii = radii[(radii > 0) & (np.abs(radii - np.clip(radii, inner, outer)) < depth)]
        return _rings(domain.center, np.sort(radii), dr)
    if isinstance(domain, Box):
        counts, dx = _cells(domain, eps)
        lo, hi = np.asarray(domain.lo, float), np.asarray(domain.hi, float)
    elif gauss is not None:     # a polygon's quadrature cells (_rectilinear_quadrature) continued
        lo, hi = np.asarray(domain.lo, float), np.asarray(domain.hi, float)
        counts = np.maximum(1, np.rint((hi - lo) / eps)).astype(int)
        dx = (hi - lo) / counts
    else:
        lo, hi = np.asarray(domain.lo, float), np.asarray(domain.hi, float)
        counts = np.ceil((hi - lo) / eps).astype(int)
        dx = np.full(len(lo), eps)
    k = np.ceil(depth / dx).astype(int) + 1
    x, w = _grid_nodes(lo, dx, -k, counts + k - 1, gauss, near)
    if isinstance(domain, Box):
        walled = ~np.asarray(domain.periodic)
        clipped = np.clip(x[:, walled], lo[walled], hi[walled])
        gap = np.linalg.norm(x[:, walled] - clipped, axis=1)
        keep = (gap > 0) & (gap < depth)
    else:
        gap = np.linalg.norm(x - domain.closest_point(x)[0], axis=1)
        keep = ~domain.contains(x) & (gap < depth)
    return ParticleSet(x[keep], w[keep], tuple(dx))


def polar_layer(domain, spacing: float, depth: float, order: int) -> ParticleSet:
    """The polar quadrature of a disc or an annulus (:func:`polar_quadrature`) continued across
    its walls, at least ``depth`` deep: the rings of cells of the same radial width beyond the
    outer wall and inside the inner one (down to the centre at most), each cell whole, so that
    the layer's cells, too, end exactly at the walls."""
    if domain.dim != 2:
        raise ValueError("the polar quadrature is built for the 2-D disc and the annulus")
    inner, outer, dr = _ring_spacing(domain, spacing)
    k = np.arange(int(np.ceil(depth / dr - 1e-9)) + 1)
    x, w = _annular_cells(domain.center, outer + k * dr, order)
    if inner > 0:
        edges = np.unique(np.clip(inner - k * dr, 0.0, inner))
        xi, wi = _annular_cells(domain.center, edges, order)
        x, w = np.concatenate([x, xi]), np.concatenate([w, wi])
    return ParticleSet(x, w, (dr, dr))


def layer_volume(domain, depth: float) -> float:
    """The volume of the region outside the walls closer than ``depth`` to them, which a dummy
    layer fills: a box's walled axes widened by ``depth`` less the box (with the corners), the
    shells beyond a ball's sphere and on both sides of an annulus's walls; a polygon, a strip of
    that depth along each edge and a disc of that radius about each vertex (an upper bound of the
    layer outside, and of the band inside); any other domain, its bounding box widened by
    ``depth`` (more than the layer: an upper bound)."""
    if isinstance(domain, Box):
        walled = ~np.asarray(domain.periodic)
        length = domain.lengths
        return float(np.prod(length + 2.0 * depth * walled) - np.prod(length))
    if isinstance(domain, (Ball, Annulus)):
        inner, outer = ((0.0, domain.radius) if isinstance(domain, Ball)
                        else (domain.inner, domain.outer))
        unit = {2: np.pi, 3: 4.0 * np.pi / 3.0}[domain.dim]
        return float(unit * ((outer + depth) ** domain.dim - outer ** domain.dim
                             + inner ** domain.dim - max(inner - depth, 0.0) ** domain.dim))
    if isinstance(domain, Polygon):    # a strip along each edge and a disc about each vertex
        v = np.asarray(domain.vertices, float)
        perimeter = float(np.linalg.norm(np.roll(v, -1, axis=0) - v, axis=1).sum())
        return perimeter * depth + len(v) * np.pi * depth**2
    return float(np.prod(np.asarray(domain.hi) - np.asarray(domain.lo) + 2.0 * depth))
