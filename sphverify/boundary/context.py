"""The context a treatment is built in: one level's particles, kernel and domain, and the shared
parts that treatments sum over, each made once per level and only when a treatment asks for it.

Parts (``Context.part``):

  "images"    periodic copies and, when a treatment of the scene uses them, the mirror ghosts
              within some target's support (``images.images``), with their block of pairs;
  "layer"     a fixed layer of dummy particles outside the walls (``particles.layer``: the
              particles' grid continued; at the continuous level its quadrature nodes) within
              some target's support, each with its foot on the wall, outward normal, depth and
              wall name, and its block;
  "wall"      the per-target boundary quadrature (``walls.wall_nodes``) and its block;
  "targets"   each target's foot on the walls, outward normal and wall distance;
  "gamma"     the exact Shepard factor at the targets (``walls.exact_gamma``).

Nothing here knows the study: ``study.prepare`` builds a Context, treatments read it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .. import operators, particles
from ..geometry import Box
from ..window import inside, on_axis
from .images import Images, images
from .walls import WallNodes, exact_gamma, wall_nodes

__all__ = ["Context", "Layer", "outside_frame"]


@dataclass(frozen=True)
class Layer:
    """Dummy particles: positions, volumes, and per particle the closest boundary point, the
    outward unit normal there (pointing at the particle), the depth and the wall's name."""

    y: np.ndarray
    volume: np.ndarray
    foot: np.ndarray
    normal: np.ndarray
    depth: np.ndarray
    wall: np.ndarray

    @property
    def n(self) -> int:
        return len(self.y)


def outside_frame(domain, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                  np.ndarray]:
    """(foot, outward normal, depth, wall name) of points outside the domain: the closest
    boundary point (a box: the point clipped onto it along the walled axes; beyond an edge or a
    corner, the edge or corner itself)."""
    if isinstance(domain, Box):
        walled = ~np.asarray(domain.periodic)
        foot = y.copy()
        foot[:, walled] = np.clip(y[:, walled], np.asarray(domain.lo)[walled],
                                  np.asarray(domain.hi)[walled])
        excess = np.abs(y - foot)
        axis = np.argmax(excess, axis=1)
        side = np.sign((y - foot)[np.arange(len(y)), axis])
        faces = np.array([f"{c}{s}" for c in "xyz" for s in "-+"], dtype=object)
        names = faces[2 * axis + (side >= 0)]
    else:
        foot = domain.closest_point(y)[0]
        walls = domain.mirrors().walls
        own = np.asarray(domain.owner(y))
        known = (own >= 0) & (own < len(walls))
        names = np.array([w.name for w in walls] + ["corner"], dtype=object)[
            np.where(known, own, len(walls))]
    gap = y - foot
    depth = np.linalg.norm(gap, axis=1)
    return foot, gap / np.maximum(depth, 1e-300)[:, None], depth, names


@dataclass
class Context:
    """One level of one task (see the module docstring). ``y``/``source_volume`` are the
    sources that stand for the fluid: the particles, or the quadrature nodes of the continuous
    level (``gauss`` points per cell of width ``cell``)."""

    domain: object
    kernel: object
    h: float
    eps: float
    x: np.ndarray
    volume: np.ndarray
    y: np.ndarray
    source_volume: np.ndarray
    radius: float
    fluid: operators.Block
    band: np.ndarray
    seconds: float = 0.0
    gauss: int | None = None
    cell: float | None = None
    mirror_ghosts: bool = False
    lattice: str = "cartesian"
    params: dict = field(default_factory=dict)      # what operator forms need (operators.assemble)
    window: tuple | None = None     # the targets' box: dummies beyond a support of it are left out
    parts: dict = field(default_factory=dict, repr=False)

    def part(self, name: str, build: Callable):
        """The shared part ``name``, built by ``build()`` on first use."""
        if name not in self.parts:
            self.parts[name] = build()
        return self.parts[name]

    def block(self, y: np.ndarray, volume: np.ndarray) -> operators.Block:
        """The pairs between the targets and the sources ``y`` within the support."""
        return operators.block(self.x, y, volume, self.kernel, self.h)

    # --- the parts ---------------------------------------------------------------------
    @property
    def has_images(self) -> bool:
        return self.mirror_ghosts or any(self.domain.periodic)

    def image_part(self) -> tuple[Images, operators.Block] | None:
        """(images, their block), or None when the level has no images."""
        if not self.has_images:
            return None

        def build():
            img = images(self.domain, self.y, self.source_volume, self.radius,
                         walls=self.mirror_ghosts)
            blk = self.block(img.y, img.volume)
            # a mirror ghost within no target's support gives nothing; the periodic copies
            # stay (a dummy's interpolation reaches the fluid through them, boundary/dummy.py)
            keep = ~img.wall_mask()
            keep[blk.pairs.indices] = True
            if keep.all():
                return img, blk
            return img.subset(keep), blk.kept(keep)
        return self.part("images", build)

    @property
    def images(self) -> Images | None:
        p = self.image_part()
        return None if p is None else p[0]

    @property
    def image_block(self) -> operators.Block | None:
        p = self.image_part()
        return None if p is None else p[1]

    def layer(self) -> tuple[Layer, operators.Block]:
        """The dummy layer (one support radius deep) and its block."""
        def build():
            spacing = self.cell if self.gauss is not None else self.eps
            near = None if self.window is None else (
                lambda c, k, slack: on_axis(c, k, self.window, self.domain, self.radius + slack))
            ps = particles.layer(self.domain, spacing, self.radius, self.gauss,
                                 "polar" if self.lattice == "polar" else "cartesian", near)
            if self.window is not None:     # no target within a support: nothing to give
                keep = inside(ps.x, self.window, self.domain, self.radius)
                ps = particles.ParticleSet(ps.x[keep], ps.volume[keep], ps.spacing)
            blk = self.block(ps.x, ps.volume)
            paired = np.zeros(len(ps.x), bool)     # a dummy within no target's support
            paired[blk.pairs.indices] = True       # gives nothing: its value is not made
            if not paired.all():
                ps = particles.ParticleSet(ps.x[paired], ps.volume[paired], ps.spacing)
                blk = blk.kept(paired)
            foot, normal, depth, names = outside_frame(self.domain, ps.x)
            return Layer(ps.x, ps.volume, foot, normal, depth, names), blk
        return self.part("layer", build)

    def wall(self) -> tuple[WallNodes, operators.Block]:
        """The per-target boundary quadrature and its block (channel "value"; ``wall_blocks``
        gives both channels with the walls' data kinds)."""
        def build():
            nodes = wall_nodes(self.domain, self.x, self.kernel, self.h)
            blk = operators.make_block(self.x, nodes.y, nodes.area, nodes.pairs, self.kernel,
                                       self.h)
            return nodes, blk
        return self.part("wall", build)

    def targets(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(foot, outward normal, wall distance) of every target."""
        def build():
            foot, normal = self.domain.closest_point(self.x)
            return foot, normal, self.domain.wall_distance(self.x)
        return self.part("targets", build)

    def gamma(self) -> np.ndarray:
        """The exact Shepard factor int_Omega W_h(x_i - y) dy at every target."""
        return self.part("gamma", lambda: exact_gamma(self.domain, self.x, self.kernel, self.h))
