"""Image particles: periodic copies and mirror ghosts across walls.

Box: for every fluid particle closer than ``radius`` to a face, an image is made by translating
across a periodic face (x -> x - side L e_axis) or reflecting across a wall; near an edge or
corner, by composing one such map per axis (corner ghosts of a rectangle or box: reflect across
both walls). Curved walls and polygons (``mirror_images``): every particle within ``radius`` of a
wall is reflected through its closest point on that wall (y = 2 foot - x, the image's volume the
source's times the reflection's volume factor, ``geometry.Sphere.jacobian``); at a convex corner
of a polygon across both edges; an image is kept where it lies outside the domain and belongs to
the mirror that made it (``domain.owner``: outside a re-entrant corner, the nearer edge).
Each image keeps its source particle and the chain of mirrors that made it, so that an extension
rule can give its value as an affine function a + b u_source of the source's value.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from ..geometry import Box, Face

__all__ = ["ImageGroup", "Images", "make_images", "mirror_images", "images"]


@dataclass(frozen=True)
class ImageGroup:
    """Images made by one chain of faces: rows ``start:stop`` of the image set.

    ``pre[k]`` holds the positions before the k-th face of ``faces`` was applied.
    """

    faces: tuple[Face, ...]
    start: int
    stop: int
    pre: tuple[np.ndarray, ...]

    @property
    def has_wall(self) -> bool:
        return any(not f.periodic for f in self.faces)


@dataclass(frozen=True)
class Images:
    """Image positions ``y`` (m, d), their source fluid particle ``source`` and volume."""

    y: np.ndarray
    source: np.ndarray
    volume: np.ndarray
    groups: tuple[ImageGroup, ...]

    @property
    def n(self) -> int:
        return len(self.y)

    def subset(self, keep: np.ndarray) -> "Images":
        """The images where ``keep`` (a mask) holds, in their order, each group cut alike."""
        groups, start = [], 0
        for g in self.groups:
            k = keep[g.start:g.stop]
            n = int(k.sum())
            groups.append(ImageGroup(g.faces, start, start + n, tuple(p[k] for p in g.pre)))
            start += n
        return Images(self.y[keep], self.source[keep], self.volume[keep], tuple(groups))

    def wall_mask(self) -> np.ndarray:
        """True for images made by at least one wall reflection (the ghosts)."""
        mask = np.zeros(self.n, bool)
        for g in self.groups:
            mask[g.start:g.stop] = g.has_wall
        return mask


def _apply(face: Face, x: np.ndarray, length: float) -> np.ndarray:
    if not face.periodic:
        return face.reflect(x)
    y = x.copy()
    y[:, face.axis] -= face.side * length
    return y


def make_images(box: Box, x: np.ndarray, volume: np.ndarray, radius: float,
                walls: bool) -> Images:
    """Images of the fluid particles ``x`` within ``radius`` of a face; wall ghosts if ``walls``."""
    usable = [[f for f in box.faces if f.axis == k and (f.periodic or walls)]
              for k in range(box.dim)]
    ys, sources, groups, start = [], [], [], 0
    for combo in itertools.product(*[[None, *fs] for fs in usable]):
        faces = tuple(f for f in combo if f is not None)
        if not faces:
            continue
        near = np.ones(len(x), bool)
        for f in faces:
            near &= f.distance(x) < radius
        idx = np.flatnonzero(near)
        pos, pre = x[idx], []
        for f in faces:
            pre.append(pos)
            pos = _apply(f, pos, box.lengths[f.axis])
        ys.append(pos)
        sources.append(idx)
        groups.append(ImageGroup(faces, start, start + len(idx), tuple(pre)))
        start += len(idx)
    y = np.concatenate(ys) if ys else np.zeros((0, box.dim))
    src = np.concatenate(sources) if sources else np.zeros(0, np.int64)
    return Images(y, src, volume[src], tuple(groups))


def mirror_images(domain, x: np.ndarray, volume: np.ndarray, radius: float) -> Images:
    """The mirror ghosts of a domain with curved or polygonal walls (module docstring)."""
    mirrors = domain.mirrors()
    chains = [(k, (w,)) for k, w in enumerate(mirrors.walls)]
    chains += [(len(mirrors.walls) + c, tuple(mirrors.walls[i] for i in pair))
               for c, pair in enumerate(mirrors.corners)]
    ys, sources, vols, groups, start = [], [], [], [], 0
    for label, chain in chains:
        near = np.ones(len(x), bool)
        for m in chain:
            d = m.distance(x)
            near &= (d >= 0.0) & (d < radius)
        idx = np.flatnonzero(near)
        pos, pre, factor = x[idx], [], np.ones(len(idx))
        for m in chain:
            pre.append(pos)
            factor = factor * m.jacobian(pos)
            pos = m.reflect(pos)
        keep = domain.owner(pos) == label
        idx, pos, factor = idx[keep], pos[keep], factor[keep]
        pre = [p[keep] for p in pre]
        ys.append(pos)
        sources.append(idx)
        vols.append(volume[idx] * factor)
        groups.append(ImageGroup(chain, start, start + len(idx), tuple(pre)))
        start += len(idx)
    y = np.concatenate(ys) if ys else np.zeros((0, domain.dim))
    src = np.concatenate(sources).astype(np.int64) if sources else np.zeros(0, np.int64)
    vol = np.concatenate(vols) if vols else np.zeros(0)
    return Images(y, src, vol, tuple(groups))


def images(domain, x: np.ndarray, volume: np.ndarray, radius: float, walls: bool) -> Images:
    """The images of any domain: a box's periodic copies (and its mirror ghosts if ``walls``),
    or the mirror ghosts of a curved or polygonal domain."""
    if isinstance(domain, Box):
        return make_images(domain, x, volume, radius, walls)
    return mirror_images(domain, x, volume, radius)
