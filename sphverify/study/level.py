"""One level of a scene: its particles, the source sets its treatments sum over, one neighbour
search per set; the scene's fields and FEM reference.

``prepare`` builds only what the scene's treatments name (no ghosts without a ghost treatment, no
dummy layer, no wall quadrature unless asked); with ``gauss`` the sources are the Gauss nodes of the
continuous formulation instead of the particles. ``task_scene`` and ``task_fields`` give a task's
scene and fields made once per worker process (every task of a scene carries the same dict).
"""

from __future__ import annotations

import json
import time

import numpy as np

from .. import boundary, operators, window
from ..fields import AnalyticField
from ..geometry import make_domain
from ..kernels import get_kernel
from ..particles import ParticleSet, fill, quadrature
from ..scene import Scene, scene_from_dict

Setup = boundary.Context     # what a level shares between treatments and operators


def has_interior(scene: Scene, kernel_name: str) -> bool:
    """Whether some level of ``scene`` has a particle at least one support radius from every
    wall -- an interior region (the complement of :func:`prepare`'s band) -- among its targets
    (inside the scene's window). A channel thinner than two supports, or a disc of radius
    below one, has none: its cases have no interior rows."""
    domain = make_domain(scene.domain)
    kernel = get_kernel(kernel_name)
    for level in sorted(scene.levels, key=lambda lv: lv.h):     # the smallest support first
        parts = fill(domain, level.eps, scene.lattice, scene.jitter, scene.seed)
        deep = domain.wall_distance(parts.x) >= kernel.support(level.h)
        if (deep & targets(scene, domain, parts.x, level.h)).any():
            return True
    return False


def prepare(scene: Scene, kernel_name: str, h: float, eps: float,
            gauss: int | None = None, quad: int | None = None,
            band_only: bool = False) -> Setup:
    """Particles, the parts the scene's treatments sum over (only those: images, a dummy layer,
    a boundary quadrature) and one neighbour search per particle set.

    With ``gauss`` (points per cell and axis) the sources are Gauss nodes instead of the
    particles: the continuous formulation, evaluated at the same particles (``quadrature_cells``,
    with ``quad`` cells per h, default the scene's). ``band_only``: the operators are evaluated
    at the band particles alone (the sources are all the particles; of the Gauss nodes, those
    within two supports of a wall, the ones the band's supports reach). The scene's window
    keeps the targets inside it, and of the sources and dummies those they reach
    (sphverify.window).
    """
    t0 = time.perf_counter()
    domain = make_domain(scene.domain)
    kernel = get_kernel(kernel_name)
    parts = fill(domain, eps, scene.lattice, scene.jitter, scene.seed)
    radius = kernel.support(h)
    box = None if scene.window is None else scene.window.at(h)
    pruned = box is not None and window.prune(scene.treatments)

    def reach(c, k, slack=0.0):     # the sources' coordinates the window's targets reach
        return window.on_axis(c, k, box, domain, window.REACH * radius + slack)

    cell = None if gauss is None else quadrature_cells(parts, h, quad or scene.quadrature)
    src = parts if gauss is None else quadrature(domain, cell, gauss, reach if pruned else None)
    band = domain.wall_distance(parts.x) < radius
    chosen = targets(scene, domain, parts.x, h, band if band_only else None)
    x, volume = (parts.x, parts.volume) if chosen.all() else (parts.x[chosen],
                                                               parts.volume[chosen])
    band = band[chosen]
    near = np.ones(len(src.x), bool)         # the sources the targets reach, in order
    if band_only and gauss is not None:
        near &= domain.wall_distance(src.x) < 2.0 * radius
    if pruned:
        near &= window.inside(src.x, box, domain, window.REACH * radius)
    if not near.all():
        src = ParticleSet(src.x[near], src.volume[near], src.spacing)
    needs = {k for t in scene.treatments for k in boundary.get_treatment(t).sources}
    fluid = operators.block(x, src.x, src.volume, kernel, h)
    s = Setup(domain, kernel, h, parts.eps, x, volume, src.x, src.volume, radius, fluid, band,
              gauss=gauss, cell=cell, mirror_ghosts="mirror" in needs, lattice=scene.lattice,
              params={"spacing": parts.eps, "mps_re": scene.mps_re},
              window=box if pruned else None)
    s.image_part()
    if "layer" in needs:
        s.layer()
    if "wall" in needs:
        s.wall()
    s.seconds = time.perf_counter() - t0
    return s


def targets(scene: Scene, domain, x: np.ndarray, h: float, band: np.ndarray | None = None
            ) -> np.ndarray:
    """Which particles the operators are evaluated at: all, or the ``band`` mask's, and of
    those the ones inside the scene's window at the level of ``h`` (sphverify.window)."""
    chosen = np.ones(len(x), bool) if band is None else band.copy()
    if scene.window is not None:
        chosen &= window.inside(x, scene.window.at(h), domain)
    return chosen


def quadrature_cells(parts, h: float, per_h: int) -> float:
    """Cell width of the continuous formulation's quadrature: about h / per_h, and eps / (2m) so
    that every cell-centred particle x_i, and x_i +- k h (the kernel's breakpoints and support
    edge, for h/eps rational enough), fall on cell boundaries, as do the walls. Each cell then
    holds a smooth piece of the integrand in 1-D and Gauss quadrature converges fast."""
    eps = parts.spacing[0]
    ratio = h / eps
    m0 = max(1, round(per_h / (2 * ratio)))
    aligned = [m for m in range(m0, 4 * m0 + 1) if abs(2 * m * ratio - round(2 * m * ratio)) < 1e-9]
    return eps / (2 * (aligned[0] if aligned else m0))


def reference(scene: Scene):
    """The scene's FEM reference (solved once, then read from the cache), or None."""
    if scene.field["kind"] == "analytic":
        return None
    from ..references.fem import ReferenceProblem, solve_reference

    return solve_reference(ReferenceProblem.from_dict(scene.field["problem"]))


def fields(scene: Scene) -> dict:
    """The fields the operators act on: "scalar" (u; Stokes: the pressure) and "vector"."""
    f = scene.field
    ref = reference(scene)
    if ref is not None:
        return {"scalar": ref.pressure, "vector": ref} if ref.is_vector else {"scalar": ref}
    out = {}
    if "u" in f:
        out["scalar"] = AnalyticField.from_text(f["u"], scene.dim)
    if "v" in f:
        out["vector"] = AnalyticField.from_text(f["v"], scene.dim)
    return out


PARSED_KEPT = 8
_PARSED: dict[str, dict] = {}   # a task's scene dict, as JSON -> its Scene and fields


def _parsed(scene_dict: dict) -> dict:
    key = json.dumps(scene_dict, default=str)
    if key not in _PARSED:
        if len(_PARSED) >= PARSED_KEPT:
            _PARSED.pop(next(iter(_PARSED)))
        _PARSED[key] = {"scene": scene_from_dict(scene_dict)}
    return _PARSED[key]


def task_scene(scene_dict: dict) -> Scene:
    """The scene of a task's dict, validated once per process: validating parses and compiles
    the field's expressions (0.1-0.2 s), and every task of a scene carries the same dict."""
    return _parsed(scene_dict)["scene"]


def task_fields(scene_dict: dict) -> dict:
    """:func:`fields` of a task's scene, made once per process (an analytic field's compiled
    expressions, a FEM reference read from the cache: its point locations are cached by the
    points' content, so tasks sharing it find the same values)."""
    memo = _parsed(scene_dict)
    if "fields" not in memo:
        memo["fields"] = fields(memo["scene"])
    return memo["fields"]
