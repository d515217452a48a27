"""Domains: inside test, distance to the walls, and the flat faces that walls and images use.

Every domain has ``dim``, a bounding box ``lo``/``hi``, ``periodic`` flags, ``contains(x)`` and
``wall_distance(x)`` (distance to the true boundary, which defines the boundary band).
Axis-aligned boxes (``interval``, ``rectangle``, ``box``) also have flat ``faces`` — each axis
walled or periodic, a face the plane ``x[axis] = position`` with outward normal
``side * e_axis`` — which the mirror
ghosts and periodic images use. Discs/balls, annuli and polygons (the L-shape) have walls but no
faces: treatments that need ghosts are not available on them yet.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Face", "Box", "Ball", "Annulus", "Polygon", "LSHAPE", "MeshDomain", "make_domain"]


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

    def contains(self, x: np.ndarray) -> np.ndarray:
        """Even-odd rule (points on an edge count as inside through the distance test)."""
        a, b = self._edges()
        inside = np.zeros(len(x), bool)
        for p, q in zip(a, b):
            crosses = (p[1] > x[:, 1]) != (q[1] > x[:, 1])
            with np.errstate(divide="ignore", invalid="ignore"):
                xs = p[0] + (x[:, 1] - p[1]) * (q[0] - p[0]) / (q[1] - p[1])
            inside ^= crosses & (x[:, 0] < xs)
        return inside | (self.wall_distance(x, signed=False) < 1e-12)

    def wall_distance(self, x: np.ndarray, signed: bool = True) -> np.ndarray:
        """Distance to the nearest edge."""
        a, b = self._edges()
        d = np.full(len(x), np.inf)
        for p, q in zip(a, b):
            e = q - p
            t = np.clip(((x - p) @ e) / (e @ e), 0.0, 1.0)
            d = np.minimum(d, np.linalg.norm(x - (p + t[:, None] * e), axis=1))
        return d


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

    def contains(self, x: np.ndarray) -> np.ndarray:
        from .pointeval import locate

        return ~locate(self.mesh, x).outside

    def wall_distance(self, x: np.ndarray) -> np.ndarray:
        if self.dim != 2:
            return self._tree.query(x)[0]
        k = min(8, len(self._a))
        _, idx = self._tree.query(x, k=k)
        idx = idx.reshape(len(x), k)
        a, e = self._a[idx], self._b[idx] - self._a[idx]                    # (n, k, 2)
        t = np.clip(np.einsum("nkd,nkd->nk", x[:, None] - a, e)
                    / np.einsum("nkd,nkd->nk", e, e), 0.0, 1.0)
        return np.linalg.norm(x[:, None] - (a + t[..., None] * e), axis=2).min(axis=1)


def make_domain(domain: dict):
    """The geometry object of a scene's validated ``[domain]`` table."""
    kind = domain["kind"]
    if kind in ("interval", "rectangle", "box"):
        return Box(tuple(domain["lo"]), tuple(domain["hi"]), tuple(domain["periodic"]))
    if kind in ("disc", "ball"):
        return Ball(tuple(domain["center"]), domain["radius"])
    if kind == "annulus":
        return Annulus(tuple(domain["center"]), domain["inner"], domain["outer"])
    if kind == "lshape":
        return LSHAPE
    from .fem import build_mesh

    return MeshDomain(build_mesh(domain))
