"""Expand a scene into tasks and run them: the errors of every treatment x operator per level.

A task is one (scene, kernel, resolution, level): a plain dict, so it can go to any
``concurrent.futures.Executor`` (a process pool, or a Dask ``Client.get_executor()``). Within a
task the particles, the images and the neighbour search are made once and shared by every
treatment and operator; nothing a scene does not ask for is built (no ghosts without a ghost
treatment, no operator that is not listed).
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import os
import signal
import threading
import time
from concurrent.futures import FIRST_COMPLETED, Executor, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from dataclasses import field as default
from pathlib import Path

import numpy as np
import pandas as pd
import scipy.sparse as sp

from . import (
    __version__,
    analysis,
    boundary,
    budget,
    cachedir,
    neighbors,
    operators,
    plugins,
    taskcache,
    twoscale,
)
from .boundary import smoothness
from .boundary.values import as_maps, settle
from .defect import taylor_defect
from .fields import AnalyticField, NonFiniteError, require_finite
from .geometry import make_domain
from .kernels import get_kernel
from .particles import fill, quadrature
from .paths import slug, sweep
from .provenance import code_hash, scene_hash
from .scene import Scene, check_distinct, scene_from_dict

__all__ = ["Study", "RunError", "tasks", "run_task", "preflight", "run", "REGIONS", "NORMS"]

REGIONS = analysis.REGIONS
NORMS = analysis.NORMS


class RunError(RuntimeError):
    """A run that could not finish (a worker process died); one line."""


@dataclass
class Study:
    """What a run gives: one row per case and level, and one per case, region and norm; for
    scenes that ask (``[study] stability``), one per operator spectrum and per heat run."""

    scene_names: list[str]
    results: pd.DataFrame
    orders: pd.DataFrame
    n_tasks: int = 0       # the tasks of the run, all rounds
    reused: int = 0        # of which taken from the task cache
    stability: pd.DataFrame = default(default_factory=pd.DataFrame)
    heat: pd.DataFrame = default(default_factory=pd.DataFrame)


def tasks(scene: Scene, vtu: str | None = None) -> list[dict]:
    """One serialisable task per kernel, resolution and level (discrete sums, or the continuous
    formulation by quadrature); ``vtu``: a folder for particle files."""
    return [{"scene": scene.to_dict(), "kernel": k, "resolution": i, "level": lv, "vtu": vtu}
            for lv in scene.formulations for k in scene.kernels
            for i in range(len(scene.levels))]


Setup = boundary.Context     # what a level shares between treatments and operators


def has_interior(scene: Scene, kernel_name: str) -> bool:
    """Whether some level of ``scene`` has a particle at least one support radius from every
    wall -- an interior region (the complement of :func:`prepare`'s band). A channel thinner
    than two supports, or a disc of radius below one, has none: its cases have no interior
    rows."""
    domain = make_domain(scene.domain)
    kernel = get_kernel(kernel_name)
    for level in sorted(scene.levels, key=lambda lv: lv.h):     # the smallest support first
        parts = fill(domain, level.eps, scene.lattice, scene.jitter, scene.seed)
        if (domain.wall_distance(parts.x) >= kernel.support(level.h)).any():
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
    at the band particles alone (the sources are all of them).
    """
    t0 = time.perf_counter()
    domain = make_domain(scene.domain)
    kernel = get_kernel(kernel_name)
    parts = fill(domain, eps, scene.lattice, scene.jitter, scene.seed)
    cell = None if gauss is None else quadrature_cells(parts, h, quad or scene.quadrature)
    src = parts if gauss is None else quadrature(domain, cell, gauss)
    radius = kernel.support(h)
    band = domain.wall_distance(parts.x) < radius
    x, volume = (parts.x[band], parts.volume[band]) if band_only else (parts.x, parts.volume)
    band = band[band] if band_only else band
    needs = {k for t in scene.treatments for k in boundary.get_treatment(t).sources}
    fluid = operators.block(x, src.x, src.volume, kernel, h)
    s = Setup(domain, kernel, h, parts.eps, x, volume, src.x, src.volume, radius, fluid, band,
              gauss=gauss, cell=cell, mirror_ghosts="mirror" in needs, lattice=scene.lattice,
              params={"spacing": parts.eps, "mps_re": scene.mps_re})
    s.image_part()
    if "layer" in needs:
        s.layer()
    if "wall" in needs:
        s.wall()
    s.seconds = time.perf_counter() - t0
    return s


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
    from .references.fem import ReferenceProblem, solve_reference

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


_PARSED: dict[str, dict] = {}   # a task's scene dict, as JSON -> its Scene and fields
PARSED_KEPT = 8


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


def _ref_errors(field, s: Setup, op: operators.Assembled, treatment: boundary.Treatment,
                conditions: boundary.Conditions, quantity: str, regions: dict,
                extra: np.ndarray | None = None) -> dict:
    """The reference's error as the SPH measurement sees it, per region (L-infinity).

    Two parts: the reference's own error estimate of the exact operator value (``quantity``),
    and the effect of the error of the input values it hands the particles, |op(e)|: the
    operator, with the treatment's value maps, applied to the reference's estimated signed error
    e (``FEMField.error_field``). A derivative operator multiplies a rough value error by
    ~ 1/h or 1/h^2 but a smooth one by its derivatives only; op(e) is what the measurement
    actually inherits. 0 for analytic fields; ``extra`` (the quadrature error of the continuous
    level) is added.
    """
    e = np.zeros(len(s.x)) if extra is None else extra
    if hasattr(field, "error_field"):
        err = field.error_field()
        carried = evaluate(op, value_maps(treatment, s, err, conditions), err.value(s.y),
                           err.value(s.x))
        e = e + field.ref_err(s.x, quantity) + np.linalg.norm(carried, axis=1)
    return {f"ref_err_{r}": float(e[m].max()) if m.any() else float("nan")
            for r, m in regions.items()}


def source_blocks(treatment: boundary.Treatment, s: Setup,
                  conditions: boundary.Conditions | bool = False) -> list[operators.Block]:
    """The blocks a treatment sums over (``boundary.source_blocks``): the fluid, the periodic
    images, and its ghosts, dummy layer or wall nodes if any; every row divided by gamma_i when
    it renormalises. Treatments that close the support alike share these blocks (and so the
    assembled operators)."""
    return boundary.source_blocks(treatment, s, conditions)


def value_maps(treatment: boundary.Treatment, s: Setup, field,
               conditions: boundary.Conditions | bool = False):
    """The affine maps u_b = P_b u + a_b from the fluid values onto each block's sources
    (``boundary.value_maps``); ``conditions``: the walls' kinds of data (True: Neumann data on
    every wall)."""
    return boundary.value_maps(treatment, s, field, conditions)


def closure(treatment: boundary.Treatment, s: Setup, field,
            conditions: boundary.Conditions | bool = False):
    """(blocks, maps): the source blocks a treatment sums over and the affine value maps
    u_b = P_b u + a_b onto them -- with ``operators.assemble`` and :func:`affine`, the
    treatment's operator on the fluid unknowns, M u + c."""
    return boundary.closure(treatment, s, field, conditions)


def assemble(form: operators.OperatorForm, s: Setup, blocks: list[operators.Block], maps=None,
             field=None) -> operators.Assembled:
    """``form`` on ``blocks`` at the level ``s``: what the form needs beyond the pairs comes from
    the level (``s.params``: the spacing, the MPS radii) and, for a form that depends on the
    values it is applied to (``"values"`` in ``form.params``: Koshizuka's min), from ``field``
    through the treatment's ``maps``."""
    params = dict(s.params)
    if "values" in form.params:
        params["values"] = [m.apply(field.value(s.y)) for m in as_maps(maps)] + [
            field.value(s.x)]
    return operators.assemble(form, blocks, s.x, **params)


def evaluate(op: operators.Assembled, maps, u: np.ndarray, own: np.ndarray | None = None
             ) -> np.ndarray:
    """The operator's values (n, n_out) for source values u (m, ncomp) — u_b = P_b u + a_b on each
    block, pair-dependent values folded in — and the targets' own values ``own`` (the same u
    when the sources are the particles). ``maps``: ValueMaps, or (P, a) pairs."""
    maps = as_maps(maps)
    op = settle(op, maps)
    return op.apply([m.apply(u) for m in maps], u if own is None else own)


def affine(op: operators.Assembled, maps) -> tuple[sp.csr_matrix, np.ndarray]:
    """M = sum_b R_b P_b + S and c = sum_b R_b a_b (+ the pair-dependent constants): the
    operator on the fluid unknowns, component-major; the same coefficients as ``evaluate``, as
    a matrix (for stability)."""
    maps = as_maps(maps)
    op = settle(op, maps)
    R, S = op.matrices()
    ncomp = op.n_in
    M = S + sum(Rb @ m.full(ncomp) for Rb, m in zip(R, maps))
    c = sum(Rb @ m.a.T.ravel() for Rb, m in zip(R, maps)) + op.constant()
    return M.tocsr(), c


def _norms(err: np.ndarray, volume: np.ndarray, mask: np.ndarray) -> tuple[float, float]:
    if not mask.any():
        return float("nan"), float("nan")
    e = err[mask]
    return float(e.max()), float(np.sqrt(np.sum(volume[mask] * e**2)))


def run_task(task: dict) -> list[dict]:
    """Errors of every treatment x operator of one (scene, kernel, level): a pure function.

    Optional keys: ``eps_factor`` (the particle spacing of the level times this: a companion
    measurement at the same h), ``treatments`` and ``operators`` (subsets of the scene's, as
    ``"operator/variant"``), ``quadrature`` (cells per h of the continuous level),
    ``band_only`` (evaluate at the band particles alone), ``role`` (``"main"``,
    ``"companion"`` or ``"map"``, copied to every row), ``plugins`` (module names to import
    first: :mod:`sphverify.plugins`).
    """
    plugins.load(task.get("plugins", ()))
    scene = task_scene(task["scene"])
    level = scene.levels[task["resolution"]]
    continuous = task["level"] == "continuous"
    eps = level.eps * task.get("eps_factor", 1.0)
    where = {"quad": task.get("quadrature"), "band_only": task.get("band_only", False)}
    s = prepare(scene, task["kernel"], level.h, eps, 5 if continuous else None, **where)
    coarse = prepare(scene, task["kernel"], level.h, eps, 3, **where) if continuous else None
    flds = task_fields(task["scene"])
    conditions = boundary.Conditions.of(scene.field)
    n = len(s.x)
    regions = {"band": s.band, "interior": ~s.band, "all": np.ones(n, bool)}
    setups = [s] if coarse is None else [s, coarse]
    wanted = task.get("operators")
    ops = [(o, v) for o, v in scene.operators if wanted is None or f"{o}/{v}" in wanted]
    provenance = {"version": __version__, "code": code_hash(),
                  "scene_hash": scene_hash(task["scene"]), "role": task.get("role", "main")}
    rows, shared = [], [({}, {}) for _ in setups]
    names = task.get("treatments") or scene.treatments
    maps = {t: [{} for _ in setups] for t in names}
    extensions = {}                  # (treatment, acts_on) -> the extension's deviation columns
    arrays = {t: {"band": s.band.astype(float)} for t in names}
    for opname, variant in ops:      # operators outer: one form's assembled tables at a time
        form = operators.get_operator(opname, variant)
        for tname in names:
            row = {"scene": scene.name, "dim": scene.dim, "kernel": task["kernel"],
                   "operator": opname, "variant": variant, "treatment": tname,
                   "level": task["level"], "path": scene.path, "h": level.h, "eps": s.eps,
                   "n_particles": n, "n_band": int(s.band.sum())}
            treatment = boundary.get_treatment(tname)
            try:
                row.update(_measure(form, treatment, setups, flds[form.acts_on], conditions,
                                    regions, shared, maps[tname], arrays[tname]))
                if (tname, form.acts_on) not in extensions:
                    extensions[(tname, form.acts_on)] = _extension(
                        treatment, s, flds[form.acts_on], conditions,
                        maps[tname][0].get(form.acts_on))
                row.update(extensions[(tname, form.acts_on)])
            except (np.linalg.LinAlgError, NonFiniteError) as e:   # singular moments, NaN
                row.update({c: float("nan") for c in _MEASURED} | {"status": f"failed: {e}"})
            row["abscissa"] = row["eps"] if scene.abscissa == "eps" else level.h
            rows.append(row | provenance)
        for _, assembled in shared:  # no later form uses this one's tables: free them
            assembled.clear()
    if task.get("vtu"):
        for tname in names:
            _write_vtu(task, scene, tname, s.x, arrays[tname])
    return rows


TIMINGS = ("setup_s", "assembly_s", "eval_s", "time_s")   # wall times: not reproducible
_MEASURED = [f"{q}_{norm}_{region}" for q in ("err", "rel", "roundoff")
             for norm in ("linf", "l2") for region in ("band", "interior", "all")] + [
    "ref_err_band", "ref_err_interior", "ref_err_all", "ref_err", "defect_linf_interior",
    "defect_l2_interior", "n_outside", "ext_dev", "ext_dev_t", "ext_scale", *TIMINGS]


def _extension(treatment: boundary.Treatment, s: Setup, field, conditions: boundary.Conditions,
               maps) -> dict:
    """The columns ext_dev, ext_dev_t (max |u_g - u(y_g)| over the pairs of a band target and
    a source beyond the walls: the scalar or normal component, the tangential ones) and
    ext_scale (max |u|) of ``treatment`` at this level (``boundary.smoothness.deviation``).
    ``maps``: the treatment's value maps for ``field``. The continuation u(y_g) needs a field
    that evaluates anywhere: an analytic field, or a FEM reference's ``exact`` solution (with
    value maps of its own); else nan."""
    smooth = field if isinstance(field, AnalyticField) else getattr(field, "exact", None)
    if not treatment.ghosts or not isinstance(smooth, AnalyticField):
        return {"ext_dev": float("nan"), "ext_dev_t": float("nan"), "ext_scale": float("nan")}
    if smooth is not field or maps is None:
        maps = value_maps(treatment, s, smooth, conditions)
    dev, dev_t, scale = smoothness.deviation(s, treatment, as_maps(maps), smooth)
    return {"ext_dev": dev, "ext_dev_t": dev_t, "ext_scale": scale}


def _values(form, treatment, s: Setup, field, conditions: boundary.Conditions,
            shared: tuple[dict, dict], maps: dict):
    """One form's values under one treatment on ``s``: (values, operator -- its pair-dependent
    values not folded in (``settle``) -- assembly seconds, evaluation seconds). ``shared`` =
    (blocks, operators) is kept across the treatments that close the support alike (assembled
    once, timed once, the time charged to each); ``maps`` (the extension maps) belongs to the
    treatment."""
    t0 = time.perf_counter()
    blocks, ops = shared
    closing = treatment.closing + ((conditions.scalar, tuple(sorted(conditions.walls.items())))
                                   if "wall" in treatment.sources else ())
    if closing not in blocks:
        blocks[closing] = source_blocks(treatment, s, conditions)
    key = closing
    if "values" in form.params:     # a form that depends on the values: this treatment's own
        if form.acts_on not in maps:
            maps[form.acts_on] = value_maps(treatment, s, field, conditions)
        key = closing + (treatment.name,)
    if (key, form) not in ops:
        ops[(key, form)] = (assemble(form, s, blocks[closing], maps.get(form.acts_on), field),
                            time.perf_counter() - t0)
    op, t_assemble = ops[(key, form)]
    t1 = time.perf_counter()
    if form.acts_on not in maps:
        maps[form.acts_on] = value_maps(treatment, s, field, conditions)
    got = evaluate(op, maps[form.acts_on], field.value(s.y), field.value(s.x))
    return got, op, t_assemble, time.perf_counter() - t1


def _measure(form, treatment, setups: list[Setup], field, conditions: boundary.Conditions,
             regions: dict, shared: list[tuple[dict, dict]], maps: list[dict],
             arrays: dict) -> dict:
    """The error columns of one operator form under one treatment. ``setups`` is the particle
    setup, and for the continuous level also the 3-point quadrature whose difference from the
    5-point one estimates the quadrature error; ``shared`` and ``maps`` hold one cache each."""
    s = setups[0]
    got, op, t_assemble, t_eval = _values(form, treatment, s, field, conditions, shared[0],
                                          maps[0])
    quad_err = None
    if len(setups) > 1:
        got2 = _values(form, treatment, setups[1], field, conditions, shared[1], maps[1])[0]
        quad_err = np.linalg.norm(got - got2, axis=1)
    u_src, u_own = field.value(s.y), field.value(s.x)
    vmaps = as_maps(maps[0][form.acts_on])
    settled = settle(op, vmaps)
    t_eval = median_seconds(lambda: settled.apply([m.apply(u_src) for m in vmaps], u_own))
    exact = form.exact(field, s.x).reshape(len(s.x), -1)
    err = np.linalg.norm(got - exact, axis=1)
    name = f"{form.operator}-{form.variant}"
    require_finite(err, s.x, f"the error of {form.operator}/{form.variant}")
    arrays[name], arrays[f"error {name}"] = got, err
    length = float(np.max(np.asarray(s.domain.hi) - np.asarray(s.domain.lo)))
    scale = form.scale(field, s.x, exact, length)
    roundoff = _roundoff(settled, vmaps, u_src, u_own, length / s.radius)
    out = {}
    for region, mask in regions.items():
        linf, l2 = _norms(err, s.volume, mask)
        out[f"err_linf_{region}"], out[f"err_l2_{region}"] = linf, l2
        out[f"rel_linf_{region}"], out[f"rel_l2_{region}"] = linf / scale, l2 / scale
        ro_linf, ro_l2 = _norms(roundoff, s.volume, mask)
        out[f"roundoff_linf_{region}"], out[f"roundoff_l2_{region}"] = ro_linf, ro_l2
    out.update(_ref_errors(field, s, op, treatment, conditions, form.quantity, regions,
                           quad_err))
    out["defect_linf_interior"] = out["defect_l2_interior"] = float("nan")
    if len(setups) == 1 and (form.order < 2 or hasattr(field, "hessian")):
        defect = taylor_defect(settled, field, s.x, exact, form.order, regions["interior"])
        out["defect_linf_interior"], out["defect_l2_interior"] = _norms(
            defect, s.volume, regions["interior"])
    return out | {"ref_err": out["ref_err_all"], "n_outside": getattr(field, "n_outside_last", 0),
                  "setup_s": s.seconds, "assembly_s": t_assemble, "eval_s": t_eval,
                  "time_s": s.seconds + t_assemble + t_eval, "status": "ok"}


def median_seconds(fn, repeats: int = 5, budget: float = 0.5) -> float:
    """The median wall time of ``fn()`` over up to ``repeats`` calls, made while they have
    taken less than ``budget`` seconds together (at least one). The compiled loops are loaded
    before the first case (:func:`warm_up`), so no call carries their compilation; the median
    leaves out what else a single call may meet (a cold cache, a busy machine)."""
    times: list[float] = []
    while not times or (len(times) < repeats and sum(times) < budget):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _roundoff(op: operators.Assembled, maps, u_src: np.ndarray, u_own: np.ndarray,
              reach: float) -> np.ndarray:
    """Per particle, the error that floating-point rounding alone can make in the operator:

        4 sqrt(N) eps_mach (1 + L/R) (sum_j |c_ij| |u_j| + |d_i| |u_i|),

    N the mean number of terms per row, L the domain size and R the support radius
    (``reach`` = L/R). Rounding a sum of N terms errs by about sqrt(N) eps_mach sum |terms|
    (Higham 2002, Accuracy and Stability of Numerical Algorithms, ch. 4), and every position
    carries eps_mach L, which moves a coefficient of a kernel of width ~R by eps_mach L/R of
    itself. An error at or below this level says nothing about the operator's order.
    """
    sources = [np.abs(m.apply(u_src)).max(axis=1) for m in maps]
    size = op.bound(sources, np.abs(u_own).max(axis=1))
    terms = sum(b.pairs.n_pairs for b in op.blocks) / max(1, op.blocks[0].n_targets)
    return 4.0 * np.sqrt(max(terms, 1.0)) * np.finfo(float).eps * (1.0 + reach) * size


def warm_up() -> None:
    """Load every compiled loop once, so that no case's time_s carries the one-off cost of
    loading (or compiling) numba's machine code."""
    neighbors.warm_up()
    operators.warm_up()


def _one_thread() -> None:
    """Process-pool workers run numba on one thread each (the pool is the parallelism), and
    warm up before their first case."""
    import numba

    numba.set_num_threads(1)
    warm_up()


def _write_vtu(task: dict, scene: Scene, treatment: str, x: np.ndarray, arrays: dict) -> None:
    """The particles of one (kernel, level, treatment) with every operator's value and error."""
    from .references.pointeval import write_particles_vtu

    folder = Path(task["vtu"])
    folder.mkdir(parents=True, exist_ok=True)
    name = slug(f"{scene.name}_{task['kernel']}_{task['level']}{task['resolution']}_"
                f"{treatment}") + ".vtu"
    write_particles_vtu(folder / name, x, arrays)


COMPANION_PAIRS = 1.2e7  # the largest companion measurement the study makes on its own


def companion_tasks(scenes: list[Scene], results: pd.DataFrame,
                    orders: pd.DataFrame) -> list[dict]:
    """The companion measurements that flat cases need (``docs/verdicts.md``): per scene and
    kernel with a flat discrete case that has no continuous level to compare with, one task at
    the finest level whose repeat at twice h/eps stays within :data:`COMPANION_PAIRS` pairs
    (a flat error is at its floor on every level; the floor part of the companion's error is
    taken as E_c - (E - F) where a level is not at it), for just the treatments and operators of
    those cases."""
    need = orders[(orders.verdict == "flat") & (orders.level == "discrete")
                  & (orders.path != "fixed-h")
                  & orders.evidence.str.contains("no companion", regex=False)]
    by_name = {sc.name: sc for sc in scenes}
    out = []
    for (name, kernel), cases in need.groupby(["scene", "kernel"], sort=True):
        sc = by_name[name]
        radius = get_kernel(kernel).support
        ball = {1: 2.0, 2: np.pi, 3: 4.0 * np.pi / 3.0}[sc.dim]
        counts = results[(results.scene == name) & (results.kernel == kernel)
                         & (results.role == "main")].groupby("h").n_particles.max()
        chosen = None     # the finest level whose companion is affordable
        for i in range(len(sc.levels) - 1, -1, -1):
            lv = sc.levels[i]
            n = counts.get(lv.h, 0) * 2**sc.dim
            if n * ball * (2.0 * radius(lv.h) / lv.eps) ** sc.dim <= COMPANION_PAIRS:
                chosen = i
                break
        if chosen is None:
            continue
        out.append({"scene": sc.to_dict(), "kernel": kernel, "resolution": chosen,
                    "level": "discrete", "vtu": None, "eps_factor": 0.5, "role": "companion",
                    "treatments": sorted(set(cases.treatment)),
                    "operators": sorted({f"{o}/{v}" for o, v in zip(cases.operator,
                                                                    cases.variant)})})
    return out


def _watch_parent(parent: int, vtu: str | None) -> None:
    """A worker's watch: exit as soon as the process that started it is gone (killed with -9,
    it can shut nothing down), instead of computing on for nobody; first remove the temporary
    folders of dead runs beside the VTU folder (paths.sweep: the parent's staging folder)."""
    while os.getppid() == parent:
        time.sleep(0.5)
    if vtu is not None:
        sweep(Path(vtu).resolve().parent)
    os._exit(1)


def _worker_start(parent: int, vtu: str | None) -> None:
    threading.Thread(target=_watch_parent, args=(parent, vtu), daemon=True).start()
    _one_thread()


@contextlib.contextmanager
def _sigint_ignored():
    """Ctrl-C ignored while the workers are started, so that they inherit it ignored: Ctrl-C
    reaches every process of the terminal's group, and only the parent is to handle it."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.SIG_DFL if previous is None else previous)


def _stop(pool: ProcessPoolExecutor) -> None:
    """Cancel the cases not started and end the workers now (a running case is abandoned).
    ProcessPoolExecutor has no public handle on its workers before Python 3.14
    (``terminate_workers``); its process table is the one there is."""
    workers = list((pool._processes or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in workers:
        p.terminate()
    for p in workers:
        p.join()


def preflight(scenes: list[Scene], executor: str | Executor = "serial",
              max_memory: int | None = None) -> int:
    """What a run checks before anything runs — distinct scene names, every task within
    ``max_memory`` bytes (default: budget.default_max_memory()) — each refusal one SceneError
    line; returns how many tasks may run at once."""
    check_distinct(scenes)
    limit = budget.default_max_memory() if max_memory is None else max_memory
    cores = (os.cpu_count() or 1) if executor == "processes" else 1
    return budget.fit_workers(scenes, cores, limit)


class _Deferred:
    """A serial run's future: the task runs here when its result is first asked for."""

    def __init__(self, task: dict):
        self._task, self._result = task, None

    def result(self):
        if self._task is not None:
            self._result, self._task = _run_one(self._task), None
        return self._result


def _gathered(futures: list, done) -> list:
    """The results of ``futures`` in their order; ``done(i, result)`` as each one finishes (so
    that a finished task is kept at once); a serial run's (:class:`_Deferred`) one by one."""
    out: list = [None] * len(futures)
    if all(isinstance(f, _Deferred) for f in futures):
        for i, f in enumerate(futures):
            out[i] = f.result()
            done(i, out[i])
        return out
    index = {f: i for i, f in enumerate(futures)}
    pending = set(futures)
    while pending:
        finished, pending = wait(pending, return_when=FIRST_COMPLETED)
        for f in sorted(finished, key=index.__getitem__):
            out[index[f]] = f.result()
            done(index[f], out[index[f]])
    return out


def _work(scene: Scene, task: dict, volume: float) -> float:
    """A measurement task's cost, relative: its neighbour pairs -- the targets at its spacing in
    the bounding box's ``volume``, the sources at the particles' or the Gauss nodes' density
    within a support -- times its cases. A round lasts at least as long as its longest task, so
    the longest start first."""
    d = scene.dim
    level = scene.levels[task["resolution"]]
    eps = level.eps * task.get("eps_factor", 1.0)
    per_h = task.get("quadrature") or scene.quadrature
    density = eps**-d if task["level"] == "discrete" else (5**d + 3**d) * (per_h / level.h)**d
    cases = (len(task.get("treatments") or scene.treatments)
             * len(task.get("operators") or scene.operators))
    return volume / eps**d * get_kernel(task["kernel"]).support(level.h)**d * density * cases


def _problems(scenes: list[Scene]) -> list[dict]:
    """The FEM problems of the scenes, each once: their reference fields and heat problems."""
    found = {}
    for sc in scenes:
        for problem in (sc.field.get("problem"), sc.heat):
            if problem is not None:
                found.setdefault(json.dumps(problem, sort_keys=True, default=str), problem)
    return list(found.values())


class _Spectra:
    """The operator spectra and heat runs of the scenes that ask (``[study] stability``): one
    task per kernel and level, submitted before the measurement rounds (they need none of them,
    and one of them can be the longest task of a run), taken at the end. A finished task's rows
    are kept in the task cache like a measurement's, tagged by their table."""

    def __init__(self, scenes: list[Scene], cache: Path | None, version):
        from . import stability  # it imports this module

        names = plugins.given()
        self.scenes = {sc.name: sc for sc in scenes}
        self.todo = [t | {"kind": "stability", "plugins": names}
                     for sc in scenes for t in stability.tasks(sc)]
        self.cache = cache
        self.keys = [None if cache is None else
                     taskcache.key(self.scenes[t["scene"]["name"]], t, version) for t in self.todo]
        self.rows = [None if k is None else taskcache.load(cache, k) for k in self.keys]
        self.missing = [i for i, r in enumerate(self.rows) if r is None]
        self.futures = {}

    def start(self, submit) -> None:
        """Give the tasks not in the cache to the executor, the largest first."""
        order = sorted(self.missing, key=self._size, reverse=True)
        self.futures = {i: submit(self.todo[i]) for i in order}

    def _scene(self, i: int) -> Scene:
        return self.scenes[self.todo[i]["scene"]["name"]]

    def _size(self, i: int) -> float:
        """The particles of a task's level, relative: the largest spectrum first."""
        sc = self._scene(i)
        return sc.levels[self.todo[i]["resolution"]].eps ** -sc.dim

    def tables(self) -> tuple[pd.DataFrame, pd.DataFrame]:
        """The (stability, heat) tables, in task order."""
        from . import stability

        def kept(j: int, got) -> None:
            i = self.missing[j]
            if self.keys[i] is not None:
                taskcache.store(self.cache, self.keys[i],
                                [r | {"table": "spectrum"} for r in got[0]]
                                + [r | {"table": "heat"} for r in got[1]])

        done = _gathered([self.futures[i] for i in self.missing], kept)
        out = []
        for i, rows in enumerate(self.rows):
            if rows is None:
                out.append(done[self.missing.index(i)])
                continue
            name = {"scene": self._scene(i).name}      # reused for a renamed scene
            out.append(tuple([{k: v for k, v in r.items() if k != "table"} | name
                              for r in rows if r["table"] == table]
                             for table in ("spectrum", "heat")))
        return stability.tables(out)


def _run_one(task: dict):
    """What a worker runs: a stability task (``"kind": "stability"``: sphverify.stability's
    spectra and heat runs of one level), a FEM reference to solve into the cache (``"kind":
    "reference"``, its ``problem``) or a measurement task (:func:`run_task`)."""
    if task.get("kind") == "reference":
        from .references.fem import ReferenceProblem, solve_reference

        solve_reference(ReferenceProblem.from_dict(task["problem"]))
        return None
    if task.get("kind") == "stability":
        from . import stability  # it imports this module

        plugins.load(task.get("plugins", ()))
        return stability.run_task(task)
    return run_task(task)


def _executor_of(executor):
    """A ``distributed.Client`` stands for its executor (``Client.get_executor()``), once the
    plugin modules given to this process are on its workers."""
    if not isinstance(executor, (str, Executor)) and hasattr(executor, "get_executor"):
        from .executors import share_plugins

        share_plugins(executor)
        return executor.get_executor()
    return executor


@contextlib.contextmanager
def _mapper(executor: str | Executor, workers: int, vtu: str | None):
    """A function task -> its future on ``executor`` (:func:`_gathered` takes the results; a
    serial run's tasks run there, one by one). A process pool lives for the block (the study
    maps its rounds on it) and never outlives the run: on every way out -- an error, Ctrl-C,
    SIGTERM made an exception by the command line -- it is stopped before the exception goes on,
    and each worker exits by itself when its parent is gone. A worker that dies (killed, out of
    memory) is a RunError."""
    if executor == "serial":
        warm_up()
        yield _Deferred
        return
    if executor != "processes":
        yield lambda task: executor.submit(_run_one, task)
        return
    # spawn, not fork: a forked child of a process that ran numba's OpenMP code aborts
    pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_worker_start, initargs=(os.getpid(), vtu))

    def submit(task: dict):
        with _sigint_ignored():
            return pool.submit(_run_one, task)

    try:
        yield submit
    except BrokenProcessPool:
        _stop(pool)
        raise RunError("a worker process died (killed, or out of memory): no results") from None
    except BaseException:
        _stop(pool)
        raise
    pool.shutdown()


class _Sweep:
    """The rounds of one run: each task's rows taken from the task cache when they are there,
    computed otherwise (the longest first) and kept as soon as they are finished; progress
    reported as tasks end."""

    def __init__(self, scenes: list[Scene], submit, cache: Path | None, progress):
        self.scenes = {sc.name: sc for sc in scenes}
        self.submit, self.cache, self.progress = submit, cache, progress
        self.volumes = {sc.name: float(np.prod(np.subtract(geo.hi, geo.lo)))
                        for sc in scenes for geo in [make_domain(sc.domain)]}
        self.version = (taskcache.code_version(code_hash(), plugins.hashes())
                        if cache is not None else None)
        self.total = self.done = self.reused = 0

    def label(self, task: dict) -> str:
        """A task as a progress line names it: scene, kernel, level, h (and role if not main)."""
        sc = self.scenes[task["scene"]["name"]]
        role = task.get("role", "main")
        return (f"{sc.name} {task['kernel']} {task['level']} h={sc.levels[task['resolution']].h:g}"
                + ("" if role == "main" else f" ({role})"))

    def cached(self, task: dict) -> bool:
        """Whether the rows of ``task`` are in the task cache."""
        k = self._key(task)
        return k is not None and taskcache.has(self.cache, k)

    def _key(self, task: dict) -> str | None:
        if self.cache is None or task.get("vtu"):
            return None
        return taskcache.key(self.scenes[task["scene"]["name"]], task, self.version)

    def _relabel(self, rows: list[dict], task: dict) -> list[dict]:
        """Rows reused for a scene whose name or description changed carry its current ones."""
        sc = self.scenes[task["scene"]["name"]]
        current = {"scene": sc.name, "scene_hash": scene_hash(task["scene"])}
        return [r | current for r in rows]

    def __call__(self, todo: list[dict]) -> pd.DataFrame:
        names = plugins.given()
        todo = [t | {"plugins": names} for t in todo] if names else todo
        keys = [self._key(t) for t in todo]
        rows: list[list[dict] | None] = [None] * len(todo)
        for i, k in enumerate(keys):
            hit = taskcache.load(self.cache, k) if k is not None else None
            if hit is not None:
                rows[i] = self._relabel(hit, todo[i])
        missing = [i for i, r in enumerate(rows) if r is None]
        self.reused += len(todo) - len(missing)
        self.total += len(todo)
        self.done += len(todo) - len(missing)
        labels = [self.label(todo[i]) for i in missing]
        left = set(range(len(missing)))
        self._report(labels[0] if labels else "")

        def finished(j: int, got: list[dict]) -> None:
            i = missing[j]
            if keys[i] is not None:
                taskcache.store(self.cache, keys[i], got)
            self.done += 1
            left.discard(j)
            self._report(labels[min(left)] if left else "")

        work = {i: _work(self.scenes[todo[i]["scene"]["name"]], todo[i],
                         self.volumes[todo[i]["scene"]["name"]]) for i in missing}
        futures = {i: self.submit(todo[i]) for i in sorted(missing, key=work.get, reverse=True)}
        for i, got in zip(missing, _gathered([futures[i] for i in missing], finished)):
            rows[i] = got
        return pd.DataFrame([r for task_rows in rows for r in task_rows])

    def _report(self, at_hand: str) -> None:
        if self.progress is not None:
            self.progress(self.done, self.total, at_hand)


def run(scene: Scene | list[Scene], executor: str | Executor = "serial",
        vtu: str | None = None, max_memory: int | None = None,
        cache: str | Path | bool | None = None, progress=None) -> Study:
    """Run one or more scenes: ``executor`` is "serial", "processes", any Executor or a
    ``distributed.Client`` (its ``get_executor()``); ``vtu``, a folder, also writes the
    particles with their operator values and errors (ParaView).

    ``cache``: True (the user's cache folder, :func:`sphverify.cachedir.tasks`) or a folder
    keeps each finished task's rows there and reuses them (:mod:`sphverify.taskcache`), so a
    killed sweep resumes where it stopped; None (the default) computes everything. Kernels,
    operators and treatments registered in Python rather than by a plugin module are not part
    of the cache key: use no cache while changing them. ``progress(done, total, at_hand)`` is
    called as tasks finish (``at_hand``: the first task not finished).

    Nothing runs unless ``preflight`` passes; the process pool runs no more tasks at once than
    fit in ``max_memory`` together. The FEM references are solved first, each once; the cases
    of every scene are measured next, the longest task first; the flat ones that need a
    companion measurement to be told apart (a discretisation floor from an inconsistency) get
    it in a second round, the two-scale maps in a third, and the verdicts are given on
    everything. The operator spectra (and heat runs) of the scenes that ask for them
    (sphverify.stability) depend on none of this: they are given to the workers right behind
    the references, and taken at the end."""
    scenes = scene if isinstance(scene, list) else [scene]
    executor = _executor_of(executor)
    workers = preflight(scenes, executor, max_memory)
    folder = cachedir.tasks() if cache is True else Path(cache) if cache else None
    todo = [t for sc in scenes for t in tasks(sc, vtu)]
    with _mapper(executor, min(workers, len(todo)), vtu) as submit:
        sweep_ = _Sweep(scenes, submit, folder, progress)
        spectra = _Spectra(scenes, folder, sweep_.version)
        # each FEM reference that a task to compute reads is solved once, on the workers, before
        # the tasks; the spectra go in behind them and fill the workers meanwhile
        busy = {t["scene"]["name"] for t in todo if not sweep_.cached(t)} | {
            spectra.todo[i]["scene"]["name"] for i in spectra.missing}
        solving = [submit({"kind": "reference", "problem": p})
                   for p in _problems([sc for sc in scenes if sc.name in busy])]
        spectra.start(submit)
        _gathered(solving, lambda i, result: None)
        results = sweep_(todo)
        orders = analysis.orders_table(results)
        extra = companion_tasks(scenes, results, orders)
        if extra:
            results = pd.concat([results, sweep_(extra)], ignore_index=True)
            orders = analysis.orders_table(results)
        cells = [t for sc in scenes if sc.two_scale
                 for t in twoscale.map_tasks(sc, results, orders,
                                             get_kernel(sc.kernels[0]).support)]
        if cells:
            results = pd.concat([results, sweep_(cells)], ignore_index=True)
        spectra, heat = spectra.tables()
    provenance = results.groupby("scene")[["scene_hash", "code"]].first()
    orders = orders.join(provenance, on="scene")
    return Study([sc.name for sc in scenes], results, orders, sweep_.total, sweep_.reused,
                 spectra, heat)
