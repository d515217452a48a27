"""Domains: inside test, distance to the walls, and the walls that mirror images reflect across.

Every domain has ``dim``, a bounding box ``lo``/``hi``, ``periodic`` flags, ``contains(x)``,
``wall_distance(x)`` (distance to the true boundary, which defines the boundary band) and
``closest_point(x)`` (the foot on the boundary and the outward normal there).

A *mirror* is one wall seen as a reflection: ``distance(x)`` (positive inside), ``foot(x)``,
``normal_at(x)`` (outward, at the foot), ``reflect(x)`` and ``jacobian(x)`` (the volume factor of
the reflection at x). Axis-aligned boxes (``interval``, ``rectangle``, ``box``) have flat
``faces`` — each axis walled or periodic, a face the plane ``x[axis] = position`` with outward
normal ``side * e_axis``; a ``Line`` is any flat wall (the edges of a polygon); a ``Sphere`` is a
circle or sphere wall (the disc, the ball, both walls of the annulus), reflected through the
closest boundary point: y = 2 foot(x) - x, with the volume factor ((R + s d)/(R - s d))^(d-1)
(s = +1 for a wall around the domain, -1 for a hole) so that the images fill the region outside
with the density of the particles they mirror. ``mirrors`` gives a domain's walls, and for a
polygon its convex corners (the pairs of edges whose double reflection fills the corner's
quadrant) and the owner rule that splits the region outside a re-entrant corner between its two
edges (``owner``: the nearest boundary segment).

The scene's ``[domain] kind`` names one of these through the registry of :mod:`sphverify.domains`
(``make_domain``), where a new kind, a plugin's too, is added.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

__all__ = ["Face", "Line", "Sphere", "Mirrors", "Box", "Ball", "Annulus", "Polygon", "LSHAPE",
           "MeshDomain", "make_domain"]


@dataclass(frozen=True)
class Face:
    """A flat face of a box: plane x[axis] = position, outward normal side * e_axis (side = +-1)."""

    axis: int
    side: int
    position: float
    periodic: bool

    def distance(self, x: np.ndarray) -> np.ndarray:
        """Distance of inside points ``x`` (n, d) from the face plane."""
        return self.side * (self.position - x[:, self.axis])

    def reflect(self, x: np.ndarray) -> np.ndarray:
        """Mirror image of ``x`` across the plane."""
        y = x.copy()
        y[:, self.axis] = 2.0 * self.position - x[:, self.axis]
        return y

    def foot(self, x: np.ndarray) -> np.ndarray:
        """Closest point of the plane to ``x``."""
        y = x.copy()
        y[:, self.axis] = self.position
        return y

    def normal(self, n: int, dim: int) -> np.ndarray:
        """Outward unit normal, repeated n times."""
        out = np.zeros((n, dim))
        out[:, self.axis] = self.side
        return out

    def normal_at(self, x: np.ndarray) -> np.ndarray:
        """Outward unit normal at the foot of every point of ``x``."""
        return self.normal(len(x), x.shape[1])

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """Volume factor of the reflection (1: a flat wall)."""
        return np.ones(len(x))

    @property
    def name(self) -> str:
        """'x-', 'x+', 'y-', ...: the wall's name in a scene's per-wall ``boundary`` table."""
        return "xyz"[self.axis] + ("-" if self.side < 0 else "+")


@dataclass(frozen=True)
class Line:
    """A flat wall: the plane through ``point`` with outward unit ``normal`` (a polygon's edge)."""

    point: tuple[float, ...]
    outward: tuple[float, ...]
    name: str = "wall"
    periodic = False

    def distance(self, x: np.ndarray) -> np.ndarray:
        return (np.asarray(self.point) - x) @ np.asarray(self.outward)

    def foot(self, x: np.ndarray) -> np.ndarray:
        return x + self.distance(x)[:, None] * np.asarray(self.outward)

    def reflect(self, x: np.ndarray) -> np.ndarray:
        return x + 2.0 * self.distance(x)[:, None] * np.asarray(self.outward)

    def normal_at(self, x: np.ndarray) -> np.ndarray:
        return np.broadcast_to(np.asarray(self.outward, float), x.shape).copy()

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        return np.ones(len(x))


@dataclass(frozen=True)
class Sphere:
    """A circle (2-D) or sphere (3-D) wall |x - center| = radius; ``sign`` +1 when the domain is
    inside it, -1 when it is a hole (the inner wall of an annulus)."""

    center: tuple[float, ...]
    radius: float
    sign: int = 1
    name: str = "wall"
    periodic = False

    def _radial(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d = x - np.asarray(self.center)
        r = np.linalg.norm(d, axis=1)
        unit = np.where(r[:, None] > 0, d / np.where(r > 0, r, 1.0)[:, None],
                        np.eye(x.shape[1])[0])
        return r, unit

    def distance(self, x: np.ndarray) -> np.ndarray:
        return self.sign * (self.radius - self._radial(x)[0])

    def foot(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(self.center) + self.radius * self._radial(x)[1]

    def reflect(self, x: np.ndarray) -> np.ndarray:
        return 2.0 * self.foot(x) - x

    def normal_at(self, x: np.ndarray) -> np.ndarray:
        return self.sign * self._radial(x)[1]

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """((R + s d)/(R - s d))^(dim - 1): the reflection x -> 2 foot - x maps the shell at
        depth d inside onto the shell at d outside, whose area is larger (s = +1) or smaller."""
        d = self.distance(x) * self.sign
        return ((self.radius + d) / (self.radius - d)) ** (x.shape[1] - 1)


@dataclass(frozen=True)
class Box:
    """The box [lo_0, hi_0] x ... in ``dim`` = len(lo) dimensions; ``periodic[k]`` per axis."""

    lo: tuple[float, ...]
    hi: tuple[float, ...]
    periodic: tuple[bool, ...]

    @property
    def dim(self) -> int:
        return len(self.lo)

    @property
    def lengths(self) -> np.ndarray:
        return np.asarray(self.hi) - np.asarray(self.lo)

    @property
    def faces(self) -> tuple[Face, ...]:
        """All 2 d faces, low side first on each axis."""
        return tuple(
            Face(k, side, (self.lo if side < 0 else self.hi)[k], self.periodic[k])
            for k in range(self.dim) for side in (-1, 1)
        )

    @property
    def walls(self) -> tuple[Face, ...]:
        return tuple(f for f in self.faces if not f.periodic)

    def contains(self, x: np.ndarray) -> np.ndarray:
        return np.all((x >= np.asarray(self.lo)) & (x <= np.asarray(self.hi)), axis=1)

    def wall_distance(self, x: np.ndarray) -> np.ndarray:
        """Distance from each point to the nearest wall (inf where every axis is periodic)."""
        d = np.full(len(x), np.inf)
        for f in self.walls:
            d = np.minimum(d, f.distance(x))
        return d

    def closest_point(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(foot on the nearest wall, its outward unit normal) for every point."""
        walls = self.walls
        nearest = np.argmin(np.stack([f.distance(x) for f in walls]), axis=0)
        foot, normal = x.copy(), np.zeros_like(x)
        for i, f in enumerate(walls):
            m = nearest == i
            foot[m], normal[m] = f.foot(x[m]), f.normal(int(m.sum()), self.dim)
        return foot, normal


@dataclass(frozen=True)
class Ball:
    """The disc (2-D) or ball (3-D) |x - center| <= radius; its boundary is a curved wall."""

    center: tuple[float, ...]
    radius: float

    @property
    def dim(self) -> int:
        return len(self.center)

    @property
    def lo(self) -> tuple[float, ...]:
        return tuple(c - self.radius for c in self.center)

    @property
    def hi(self) -> tuple[float, ...]:
        return tuple(c + self.radius for c in self.center)

    @property
    def periodic(self) -> tuple[bool, ...]:
        return (False,) * self.dim

    def contains(self, x: np.ndarray) -> np.ndarray:
        return np.linalg.norm(x - np.asarray(self.center), axis=1) <= self.radius

    def wall_distance(self, x: np.ndarray) -> np.ndarray:
        """Distance to the circle / sphere (positive inside)."""
        return self.radius - np.linalg.norm(x - np.asarray(self.center), axis=1)

    def closest_point(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(closest boundary point, outward unit normal there) for every point."""
        d = x - np.asarray(self.center)
        r = np.linalg.norm(d, axis=1, keepdims=True)
        n = np.where(r > 0, d / np.where(r > 0, r, 1.0), np.eye(self.dim)[0])
        return np.asarray(self.center) + self.radius * n, n

    def mirrors(self) -> "Mirrors":
        return Mirrors((Sphere(self.center, self.radius, 1, "wall"),), ())

    def owner(self, y: np.ndarray) -> np.ndarray:
        """Which mirror an outside point belongs to (0), -1 inside."""
        return np.where(self.contains(y), -1, 0)


@dataclass(frozen=True)
class Annulus:
    """inner <= |x - center| <= outer in 2-D: two curved walls."""

    center: tuple[float, float]
    inner: float
    outer: float

    dim = 2

    @property
    def lo(self):
        return tuple(c - self.outer for c in self.center)

    @property
    def hi(self):
        return tuple(c + self.outer for c in self.center)

    @property
    def periodic(self):
        return (False, False)

    def contains(self, x):
        r = np.linalg.norm(x - np.asarray(self.center), axis=1)
        return (r >= self.inner) & (r <= self.outer)

    def wall_distance(self, x):
        r = np.linalg.norm(x - np.asarray(self.center), axis=1)
        return np.minimum(self.outer - r, r - self.inner)

    def closest_point(self, x):
        """(closest point on the nearer circle, outward unit normal of the domain there)."""
        d = x - np.asarray(self.center)
        r = np.linalg.norm(d, axis=1, keepdims=True)
        radial = d / np.where(r > 0, r, 1.0)
        outer = (self.outer - r) <= (r - self.inner)
        foot = np.asarray(self.center) + np.where(outer, self.outer, self.inner) * radial
        return foot, np.where(outer, radial, -radial)

    def mirrors(self) -> "Mirrors":
        return Mirrors((Sphere(self.center, self.outer, 1, "outer"),
                        Sphere(self.center, self.inner, -1, "inner")), ())

    def owner(self, y: np.ndarray) -> np.ndarray:
        """0 beyond the outer wall, 1 inside the hole, -1 in the domain."""
        r = np.linalg.norm(y - np.asarray(self.center), axis=1)
        return np.where(r > self.outer, 0, np.where(r < self.inner, 1, -1))


@dataclass(frozen=True)
class Polygon:
    """A 2-D polygon given by its vertices (counter-clockwise); its edges are flat walls."""

    vertices: tuple[tuple[float, float], ...]

    dim = 2

    @property
    def lo(self):
        return tuple(np.min(self.vertices, axis=0))

    @property
    def hi(self):
        return tuple(np.max(self.vertices, axis=0))

    @property
    def periodic(self):
        return (False, False)

    def _edges(self):
        v = np.asarray(self.vertices, float)
        return v, np.roll(v, -1, axis=0)

    def interior(self, x: np.ndarray) -> np.ndarray:
        """The even-odd rule alone (a point on an edge may fall either way)."""
        a, b = self._edges()
        inside = np.zeros(len(x), bool)
        for p, q in zip(a, b):
            crosses = (p[1] > x[:, 1]) != (q[1] > x[:, 1])
            with np.errstate(divide="ignore", invalid="ignore"):
                xs = p[0] + (x[:, 1] - p[1]) * (q[0] - p[0]) / (q[1] - p[1])
            inside ^= crosses & (x[:, 0] < xs)
        return inside

    def contains(self, x: np.ndarray) -> np.ndarray:
        """Even-odd rule (points on an edge count as inside through the distance test)."""
        return self.interior(x) | (self.wall_distance(x) < 1e-12)

    def wall_distance(self, x: np.ndarray) -> np.ndarray:
        """Distance to the nearest edge."""
        return np.linalg.norm(x - self.closest_point(x)[0], axis=1)

    def closest_point(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(closest point on the edges, outward unit normal of that edge; at a vertex, the
        normal of one of its two edges)."""
        a, b = self._edges()
        e = b - a
        outward = np.stack([e[:, 1], -e[:, 0]], axis=1) / np.linalg.norm(e, axis=1)[:, None]
        foot, j = nearest_on_segments(x, a, b)
        return foot, outward[j]

    def _outward(self) -> np.ndarray:
        a, b = self._edges()
        e = b - a
        return np.stack([e[:, 1], -e[:, 0]], axis=1) / np.linalg.norm(e, axis=1)[:, None]

    def _convex(self) -> list[int]:
        """The vertices k where the boundary turns left (interior angle < pi): edges k-1, k."""
        a, b = self._edges()
        e = b - a
        prev = np.roll(e, 1, axis=0)
        return [k for k in range(len(a)) if prev[k, 0] * e[k, 1] - prev[k, 1] * e[k, 0] > 0]

    def mirrors(self) -> "Mirrors":
        """One Line per edge ('e0', 'e1', ...: edge k runs from vertex k to k + 1) and the
        convex corners (k - 1, k) at vertex k."""
        a, _ = self._edges()
        out = self._outward()
        walls = tuple(Line(tuple(a[k]), tuple(out[k]), f"e{k}") for k in range(len(a)))
        n = len(a)
        return Mirrors(walls, tuple(((k - 1) % n, k) for k in self._convex()))

    def owner(self, y: np.ndarray) -> np.ndarray:
        """For an outside point: the edge of its nearest boundary point, or len(edges) + c when
        that point is the vertex of convex corner c (its quadrant is filled by the double
        reflection); -1 inside. Outside a re-entrant corner the nearest segment splits the
        region along the bisector between the two edges."""
        a, b = self._edges()
        foot, out = nearest_on_segments(y, a, b)
        scale = float(np.max(np.abs(a))) + 1.0
        for c, k in enumerate(self._convex()):
            at = np.linalg.norm(foot - a[k], axis=1) <= 1e-12 * scale
            out[at] = len(a) + c
        return np.where(self.contains(y), -1, out)


def nearest_on_segments(x: np.ndarray, a: np.ndarray, b: np.ndarray,
                        candidates: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """For points x (n, 2) and segments from a to b (m, 2): the closest point of the nearest
    segment (n, 2) and that segment's index (n,), among all m segments or, with
    ``candidates`` (n, k), among each point's k. The closest point of a segment is
    a + t (b - a), t = clip((x - a).(b - a) / |b - a|^2, 0, 1); the first nearest wins a tie.
    One compiled pass over the points (``_nearest``)."""
    x, a, b = (np.ascontiguousarray(v, dtype=float) for v in (x, a, b))
    shared = candidates is None
    idx = (np.arange(len(a))[None, :] if shared else np.asarray(candidates)).astype(np.int64)
    foot, which = np.empty((len(x), 2)), np.empty(len(x), np.int64)
    _nearest(x, a, b, np.ascontiguousarray(idx), shared, foot, which)
    return foot, which


@numba.njit(cache=True)
def _nearest(x, a, b, idx, shared, foot, which):          # pragma: no cover - compiled
    for i in range(x.shape[0]):
        row = 0 if shared else i
        best, best_d, best_nan = -1, np.inf, False
        for k in range(idx.shape[1]):
            s = idx[row, k]
            e0, e1 = b[s, 0] - a[s, 0], b[s, 1] - a[s, 1]
            t = ((x[i, 0] - a[s, 0]) * e0 + (x[i, 1] - a[s, 1]) * e1) / (e0 * e0 + e1 * e1)
            if t < 0.0:
                t = 0.0
            elif t > 1.0:
                t = 1.0
            p0, p1 = a[s, 0] + t * e0, a[s, 1] + t * e1
            d = np.sqrt((x[i, 0] - p0) ** 2 + (x[i, 1] - p1) ** 2)
            if best_nan:
                continue
            if d != d or d < best_d or best < 0:      # NaN wins as in numpy's argmin
                best, best_d, best_nan = k, d, d != d
                foot[i, 0], foot[i, 1] = p0, p1
        which[i] = idx[row, best]


def warm_up() -> None:
    """Load (or compile) the compiled nearest-segment pass once, so that no case's set-up time
    carries it."""
    nearest_on_segments(np.zeros((1, 2)), np.zeros((1, 2)), np.ones((1, 2)))


@dataclass(frozen=True)
class Mirrors:
    """A domain's walls as mirrors, and the corners whose quadrant the double reflection across
    two of them fills (pairs of indices into ``walls``)."""

    walls: tuple
    corners: tuple[tuple[int, int], ...]


LSHAPE = Polygon(((-1.0, -1.0), (0.0, -1.0), (0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (-1.0, 1.0)))


class MeshDomain:
    """A domain given by a simplex mesh file: inside = in some element; the walls are the
    boundary facets (2-D: exact distance to the boundary segments; 3-D: to the facet vertices
    and centroids, an over-estimate by at most the facet size)."""

    def __init__(self, mesh):
        from scipy.spatial import cKDTree

        self.mesh = mesh
        self.dim = mesh.dim()
        self.lo, self.hi = tuple(mesh.p.min(axis=1)), tuple(mesh.p.max(axis=1))
        self.periodic = (False,) * self.dim
        facets = mesh.facets[:, mesh.boundary_facets()]
        self._a = mesh.p[:, facets[0]].T
        self._b = mesh.p[:, facets[-1]].T
        pts = np.vstack([self._a, self._b, mesh.p[:, facets].mean(axis=1).T])
        self._tree = cKDTree(pts if self.dim != 2 else 0.5 * (self._a + self._b))
        if self.dim == 2:       # outward: away from the element on the inside of each facet
            e = self._b - self._a
            n = np.stack([e[:, 1], -e[:, 0]], axis=1) / np.linalg.norm(e, axis=1)[:, None]
            inside = mesh.p[:, mesh.t[:, mesh.f2t[0, mesh.boundary_facets()]]].mean(axis=1).T
            flip = np.einsum("ij,ij->i", n, 0.5 * (self._a + self._b) - inside) < 0
            self._normal = np.where(flip[:, None], -n, n)

    def contains(self, x: np.ndarray) -> np.ndarray:
        from .references.pointeval import locate

        return ~locate(self.mesh, x).outside

    def wall_distance(self, x: np.ndarray) -> np.ndarray:
        if self.dim != 2:
            return self._tree.query(x)[0]
        return np.linalg.norm(x - self.closest_point(x)[0], axis=1)

    def closest_point(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(closest point on the boundary segments, outward unit normal), 2-D meshes."""
        if self.dim != 2:
            raise NotImplementedError("closest points on 3-D mesh boundaries are not built yet")
        k = min(8, len(self._a))
        idx = self._tree.query(x, k=k)[1].reshape(len(x), k)
        foot, j = nearest_on_segments(x, self._a, self._b, idx)
        return foot, self._normal[j]


def make_domain(domain: dict):
    """The geometry object of a scene's validated ``[domain]`` table (its kind's ``build``:
    sphverify.domains)."""
    from .domains import get_domain, guarded

    return guarded(get_domain(domain["kind"]).build(domain), domain["kind"])
