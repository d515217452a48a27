"""Domains: inside test, distance to the walls, and the flat faces that walls and images use.

Issue scope: axis-aligned boxes in 1-3 D (``interval``, ``rectangle``, ``box``), each axis either
walled or periodic. A face is the plane ``x[axis] = position``, outward normal ``side * e_axis``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Face", "Box"]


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
