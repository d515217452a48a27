"""Resource estimates of a run before it starts: particles, neighbour pairs and the memory a task
holds, against ``--max-memory``.

A task (one scene, kernel, resolution and level) holds its pair arrays for its whole life, so its
peak memory is, per neighbour pair (fluid and image sources together),

    bytes/pair = MARGIN * max(TRANSIENT[d], BASE[d] + 8 * (coefficient arrays kept + scratch)),

where the coefficient arrays kept are the entries of the largest operator form (n_out x n_in: 1 for
an interpolation, d for a gradient or divergence, d^2 for the Cleary Laplacian; a task holds one
form's tables at a time) times the number of distinct ways the treatments close the support
(``Treatment.closing``: plain sums, Shepard rows, mirror images, a dummy layer, wall nodes, each
renormalised or not: each has its own assembled operators), plus two per renormalised closing (its
rows' scaled copies of w and f), and scratch the most per-pair arrays a form's build holds beside
its entries (``OperatorForm.scratch``; d unless the form says: the Bonet-Lok corrected forms once
held their d uncorrected parts, which are products now (``operators.pairs.Product``), not stored;
the MPS and the Espanol-Revenga family still compute with stored tables). It is charged apart from
BASE since the products: that scratch is what moved the peak of the task in
``tests/test_hostile.py`` from 0.70 to 0.63 of the estimate. TRANSIENT is the peak of building one
block (distances, kernel values, slopes), and MARGIN = 1.25 covers the temporaries of building and
measuring a form (round-off level, reference error). Measured on the current code (the peak
resident memory of one task minus the memory before it) for a large task of ten 1-D, 2-D and 3-D
library scenes and the task of ``tests/test_hostile.py``, the peaks were 0.46-1.18 times the
formula without MARGIN (1.18: channel-2d; 1.16: catalogue-mps; 1.11: catalogue-1d, 14 treatments
closing the support in 8 ways, 5 renormalised; 0.91: catalogue-box3d; the low end is
catalogue-lshape, whose dummy layer is bounded by strips along its edges and discs at its
vertices). Not charged: a FEM reference's own arrays, 15-40 MB, which put the smallest tasks of the
FEM scenes above the estimate (poisson-lshape's coarsest: 52 MB against 15 MB). The lattice
defect's and the corrected forms' moments, once per-pair temporaries that this margin and BASE
covered, are compiled passes now; BASE lost the Shepard copies when they became their own term.
Counting the closings by (ghosts, Shepard) alone, as before, had estimated 105 MB for
catalogue-1d's 188 MB. The pairs are bounded per target by the support ball and by all the sources
there are -- the domain, widened on every axis that has images (periodic copies, or mirror ghosts
when a treatment uses them) by min(support, length) on each side -- so a support wider than the
domain is not counted as empty space; a ball cut by a wall without images counts whole, so the
estimate is up to twice the peak of a 3-D truncation-only task (on the safe side). The hole it
closes: ``h_over_eps = 3000`` with h = 0.25 on a unit interval had ~1.1e8 pairs, under an old limit
of 1.5e8 pairs that assumed ~67 bytes a pair; at 80-180 bytes a pair it needed 9-26 GB.

At the continuous level the sources are the quadrature's nodes, 5^d and 3^d per cell. At either
level a treatment whose dummy values are interpolated from the fluid (Adami's Shepard sums,
Marrone's MLS) adds that interpolation's pairs at every node of the layer (``_layer_pairs``),
about (support / cell)^d times the fluid block's in 2-D at the continuous level, at
CSR_BYTES a pair: the interpolation is built a chunk of dummies at a time
(``boundary.dummy.CHUNK_PAIRS`` pairs, one block's TRANSIENT bytes each), and what a treatment
keeps for the task is its value maps, CSR matrices of 12 bytes an entry, with one copy of one
map at a time while it is made (the chunks joined, the rule's row scaling; |P| for the round-off
level is a compiled pass, no copy), so the maps kept plus the largest map once bound the peak
(measured: 5.2 GB for the task of the L-shape's re-entrant corner at h = 0.0125, cells h/4,
with 2.0e8 pairs of Adami's and Marrone's maps; once ~125 bytes a pair, when an
interpolation's whole block was built at once); and the
boundary-integral family adds its wall quadrature's pairs (``_wall_pairs``), ~1e3 nodes for
every target near a wall in 3-D. Without those two, catalogue-box3d's coarsest task was
estimated at 125 MB against a measured peak of 1100 MB (of which Marrone's MLS moments, then
built from per-pair (d+1)^2 products, were 930 MB; by the compiled moments now, 507 MB); with
them, 1073 MB against 674 MB.
"""

from __future__ import annotations

import functools
import math
import os
import re
from dataclasses import dataclass, replace

from . import boundary, operators, window
from .boundary import dummy
from .domains import BOX_KINDS
from .fields import AnalyticField
from .geometry import Box, make_domain
from .kernels import KERNELS
from .scene import SceneError

__all__ = ["Estimate", "estimate", "estimates", "bytes_per_pair", "check", "parse_size",
           "default_max_memory", "limit"]

TRANSIENT = {1: 85.0, 2: 95.0, 3: 105.0}    # bytes per pair while a block is built
BASE = {1: 16.0, 2: 58.0, 3: 70.0}           # pair indices, x_ij, V W, V W'/r and the
                                             # temporaries of measuring (a renormalised
                                             # closing's copies of w, f and a form's scratch
                                             # are counted apart)
MARGIN = 1.25                                # building and measuring a form's temporaries
CSR_BYTES = 12.0                             # a value map's entry: float64 and int32 index
DEFAULT_MAX_MEMORY = 8 * 2**30                # all the workers of a run together
_BALL = {1: 2.0, 2: math.pi, 3: 4.0 * math.pi / 3.0}
_UNITS = {"": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}
MAX_SIZE = 2.0**60                             # an exbibyte: past any machine


@dataclass(frozen=True)
class Estimate:
    """One task's size: the scene key a refusal names, and what it holds."""

    key: str
    task: str
    particles: float
    pairs: float
    bytes: float


def parse_size(text: str) -> int:
    """'8G', '512M', '1.5T', '2GiB', '8e9' -> bytes (K, M, G, T are powers of 1024)."""
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?)\s*([KMGT]?)(?:i?B)?\s*",
                     str(text), re.IGNORECASE)
    if not m or float(m.group(1)) <= 0:
        raise ValueError(f"--max-memory: expected a size like 8G or 512M, got '{text}'")
    size = float(m.group(1)) * _UNITS[m.group(2).upper()]
    if not math.isfinite(size) or size > MAX_SIZE:      # 1e400 overflowed int()
        raise ValueError(f"--max-memory: {text} is more than any machine has (at most "
                         f"{MAX_SIZE / 2**50:g} PiB)")
    return int(size)


def limit(max_memory: float | None = None) -> float:
    """The run's memory limit in bytes: ``max_memory``, or :func:`default_max_memory`."""
    return default_max_memory() if max_memory is None else max_memory


def default_max_memory() -> int:
    """DEFAULT_MAX_MEMORY, or three quarters of the machine's physical memory if that is less:
    the same limit on every machine big enough, so that a scene is accepted alike everywhere
    (``--max-memory`` raises it for a run that means it)."""
    try:
        physical = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return DEFAULT_MAX_MEMORY
    return int(min(DEFAULT_MAX_MEMORY, 0.75 * physical))


@functools.lru_cache(maxsize=None)
def _entries(key: tuple[str, str], dim: int) -> int:
    """Scalar entries n_out x n_in of the form ``key`` (its exact value's width times its
    input's); kept per form and dimension, since a run's admission asks for every task."""
    form = operators.OPERATORS[key]
    vector = form.acts_on == "vector"
    probe = AnalyticField.from_text(["x"] * dim if vector else "x", dim)
    n_out = form.exact(probe, [[0.5] * dim]).reshape(1, -1).shape[1]
    return n_out * (dim if vector else 1)


def bytes_per_pair(dim: int, arrays: int, scratch: int | None = None) -> float:
    """Peak bytes per neighbour pair of a task that keeps ``arrays`` coefficient arrays and
    whose forms' builds hold ``scratch`` more (None: d)."""
    scratch = dim if scratch is None else scratch
    return MARGIN * max(TRANSIENT[dim], BASE[dim] + 8.0 * (arrays + scratch))


def _pairs(scene, geo, eps: float, radius: float, density: float, images: list[bool],
           band: bool, box=None) -> tuple[float, float]:
    """(targets, pairs): the particles at spacing ~eps (``band``: those of a layer of the
    support's depth, ``particles.layer_volume``; with a window's ``box``, at most those it holds),
    and their pairs with sources of ``density`` per unit volume inside the domain widened on
    the axes with ``images``."""
    from .particles import layer_volume

    dim, lo, hi = scene.dim, geo.lo, geo.hi
    lengths = [b - a for a, b in zip(lo, hi)]
    if scene.domain["kind"] in BOX_KINDS:
        n = math.prod(max(1, round(length / eps)) for length in lengths)
    else:
        n = math.prod(lengths) / eps**dim
    if band:
        n = min(n, layer_volume(geo, radius) / eps**dim)
    if box is not None:     # a particle per eps^d, the window one eps wider
        n = min(n, _in_window(box, geo, eps, radius if band else None) / eps**dim)
    reach = math.prod(length + (2 * min(radius, length) if img else 0.0)
                      for length, img in zip(lengths, images))
    return n, n * min(_BALL[dim] * radius**dim, reach) * density


def _layer_pairs(geo, radius: float, density: float, dim: int, box=None) -> float:
    """The pairs of the interpolation a dummy layer of ``density`` nodes per unit volume makes
    at its nodes (Adami's Shepard sums, Marrone's MLS: boundary/dummy.py), each over a whole
    support ball of sources of that density: an upper bound, since the wall cuts the ball. Over
    the layer's depth, on average 2/(3 pi) = 0.21 of a dummy's own disc lies inside the wall
    (Adami's Shepard sum) and 0.79 of its mirror point's (Marrone's MLS); measured on
    catalogue-2d-vector-continuous at h = 0.1, Adami's 5-point interpolation had 2.5e7 pairs
    against 8.0e7 estimated. At the continuous level the layer is the quadrature continued, and
    these pairs are ~(support / cell)^d times the fluid block's (measured on the annulus of
    docs/theory.md §4.19 at h = 0.2, cells h/2: 1.25e7 against 1.6e5, ~140 bytes a pair at the
    task's peak). With a window ``box``, the dummies within a support of it alone."""
    from .particles import layer_volume

    volume = layer_volume(geo, radius)
    if box is not None:       # the dummies within a support of the window
        volume = min(volume, window.near_walls(geo, radius, window.widened(box, radius), True))
    return volume * density * _BALL[dim] * radius**dim * density


def _in_window(box, geo, eps: float, band: float | None) -> float:
    """The volume in which the window's ``box`` holds particles (widened by eps/2: a lattice
    site on its edge), within the domain's bounding box, and with ``band`` (the support)
    within that depth of a wall (``window.near_walls``)."""
    box = window.widened(box, 0.5 * eps)
    held = window.overlap(box, list(zip(geo.lo, geo.hi)))
    return held if band is None else min(held, window.near_walls(geo, band, box, False))


def _wall_pairs(geo, n: float, lv, kernel, radius: float, dim: int) -> float:
    """The pairs of the wall quadrature (boundary/walls.py) of the boundary-integral family: a
    value and a flux node block, each with ``walls.nodes_per_target`` nodes for every target
    within the support of a wall (at most the particles of a layer of the support's depth, on
    each wall: ``particles.layer_volume``), no target nearer a wall than a quarter spacing.
    In 3-D these are ~1e3 nodes a target: measured on catalogue-box3d at h = 0.072 (2500
    targets), 1.2e6 pairs in each block beside 2.2e6 particle pairs. In a box walled on more
    than one axis the targets within a support of an edge (4 per pair of walled axes, along the
    third: its length times the support's square) get the clipped rule on both faces."""
    from .boundary import walls
    from .particles import layer_volume

    near = min(n, layer_volume(geo, radius) / lv.eps**dim) if dim > 1 else 2.0
    nearest = 0.25 * lv.eps
    pairs = 2.0 * near * walls.nodes_per_target(dim, kernel, lv.h, nearest)
    if dim == 3 and isinstance(geo, Box):
        # the targets within the support of an edge see two faces cut by it (``clipped``)
        walled = [k for k in range(3) if not geo.periodic[k]]
        length = sum(4.0 * geo.lengths[k] for i in walled for j in walled if i < j
                     for k in range(3) if k not in (i, j))
        seen = max((sum(2 if geo.lengths[k] < 2.0 * radius else 1 for k in walled if k != a)
                    for a in walled), default=0)     # a face's edges one support can reach
        extra = (walls.nodes_per_target(dim, kernel, lv.h, nearest, seen)
                 - walls.nodes_per_target(dim, kernel, lv.h, nearest))
        pairs += 2.0 * 2.0 * min(n, length * radius**2 / lv.eps**3) * extra
    return pairs


def estimate(scene, task: dict) -> Estimate:
    """The size of one measurement task of ``scene`` (``study.tasks``, ``study.companion_tasks``,
    ``twoscale.map_tasks``): its kernel, resolution and level, and the optional keys that change
    it -- ``eps_factor`` (the spacing times this at the same h), ``quadrature`` (cells per h of
    the continuous level), ``band_only``, and the subsets ``treatments`` and ``operators``."""
    dim = scene.dim
    geo = make_domain(scene.domain)
    names = task.get("treatments") or scene.treatments
    ops = [k for k in scene.operators
           if not task.get("operators") or "/".join(k) in task["operators"]]
    treatments = [boundary.TREATMENTS[t] for t in names]
    closings = {t.closing for t in treatments}
    renormalised = {t.closing for t in treatments if t.renormalise is not None}
    ghosts = any(t.ghosts for t in treatments)
    periodic = scene.domain.get("periodic", [False] * dim)
    images = [bool(p) or ghosts for p in periodic]
    arrays = (len(closings) * max(_entries(k, dim) for k in ops)
              + 2 * len(renormalised))
    scratch = max(dim if operators.OPERATORS[k].scratch is None else operators.OPERATORS[k].scratch
                  for k in ops)
    per_pair = bytes_per_pair(dim, arrays, scratch)
    walled = any("wall" in t.sources for t in treatments)
    interpolated = sum(1 for t in treatments if "layer" in t.sources and t.values is not None)
    i, kernel, level = task["resolution"], task["kernel"], task["level"]
    lv = scene.levels[i]
    lv = replace(lv, eps=lv.eps * task.get("eps_factor", 1.0))
    radius = KERNELS[kernel].support(lv.h)
    band = scene.targets == "band" or task.get("band_only", False)
    box = None if scene.window is None else scene.window.at(lv.h)
    if level == "discrete":
        n, pairs = _pairs(scene, geo, lv.eps, radius, lv.eps**-dim, images, band, box)
        layer = interpolated * _layer_pairs(geo, radius, lv.eps**-dim, dim, box)
        key = f"discretization (level {i})"
    else:                     # 5-point and 3-point Gauss nodes, cells ~h/quadrature
        cell = _cell(scene, lv, geo, task.get("quadrature"))
        n, pairs, layer = 0.0, 0.0, 0.0
        for g in (5, 3):
            density = (g / cell) ** dim
            n, p = _pairs(scene, geo, lv.eps, radius, density, images, band, box)
            pairs += p
            layer += interpolated * _layer_pairs(geo, radius, density, dim, box)
        key = f"study.quadrature (continuous level {i})"
    if walled:
        pairs += _wall_pairs(geo, n, lv, KERNELS[kernel], radius, dim)
    chunk = TRANSIENT[dim] * min(layer, dummy.CHUNK_PAIRS)     # one chunk's block at a time
    name = f"kernel {kernel}, h = {lv.h:g}, eps = {lv.eps:g}, {level}"
    kept, largest = _maps(scene, ops)
    largest *= layer / max(interpolated, 1)          # one treatment's interpolation
    return Estimate(key, name, n, pairs + layer, pairs * per_pair + MARGIN * (
        CSR_BYTES * (layer * kept + largest) + chunk))


def _maps(scene, ops) -> tuple[int, int]:
    """(kept, largest): the entries a dummy treatment's value maps keep per pair of its
    interpolation -- one map per field the operators act on (a scalar's, a vector's: the same
    matrix for every component), a vector's dim^2 times as large where a free-slip wall mixes
    its components (component-major) -- and those of its largest map."""
    acts = {operators.OPERATORS[k].acts_on for k in ops}
    cond = boundary.Conditions.of(scene.field)
    vector = scene.dim**2 if "free-slip" in {cond.vector, *cond.vector_walls.values()} else 1
    sizes = ([1] if "scalar" in acts else []) + ([vector] if "vector" in acts else [])
    return sum(sizes), max(sizes, default=0)


def estimates(scene) -> list[Estimate]:
    """The size of every main task of ``scene`` (``study.tasks`` order)."""
    return [estimate(scene, {"kernel": k, "resolution": i, "level": level})
            for level in scene.formulations for k in scene.kernels
            for i in range(len(scene.levels))]


def _cell(scene, lv, geo, per_h: int | None = None) -> float:
    """The quadrature cell width the continuous level uses (study.quadrature_cells, ``per_h``
    cells per h: the scene's unless given): from the spacing of the particles (a box's first
    axis, the polar lattice's rings)."""
    from types import SimpleNamespace

    from .particles import first_spacing
    from .study import quadrature_cells

    spacing = first_spacing(geo, lv.eps, scene.lattice)
    return quadrature_cells(SimpleNamespace(spacing=(spacing,)), lv.h, per_h or scene.quadrature)


def check(scenes: list, max_memory: int) -> None:
    """SceneError (one line naming the scene, the key and the estimate) when one main task of
    ``scenes`` alone exceeds ``max_memory`` bytes; how many run at once is the run's
    admission's to decide (``study.admission``), task by task."""
    for scene in scenes:
        for e in estimates(scene):
            if e.bytes > max_memory:
                raise SceneError(
                    f"scene '{scene.name}': {e.key}: {e.task} needs ~{e.pairs:.2g} neighbour "
                    f"pairs, ~{_size(e.bytes)} for one task (--max-memory {_size(max_memory)}); "
                    "coarsen it, or raise --max-memory if the machine has it")


def _size(n: float) -> str:
    for unit in ("T", "G", "M", "K"):
        if n >= _UNITS[unit]:
            return f"{n / _UNITS[unit]:.3g} {unit}iB"
    return f"{n:.0f} B"
