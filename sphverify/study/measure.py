"""One task's measurement: the error columns of every treatment x operator of one (scene, kernel,
level), a pure function of the task (``run_task``), with its round-off level, the reference's error
as the measurement sees it, the lattice defect, the extension's deviation and the timings.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .. import __version__, boundary, geometry, neighbors, operators, plugins
from ..boundary import smoothness
from ..boundary.values import as_maps, settle
from ..defect import taylor_defect
from ..fields import AnalyticField, NonFiniteError, require_finite
from ..paths import one_line, slug
from ..provenance import code_hash, scene_hash
from ..scene import Scene
from .closure import assemble, evaluate
from .level import Setup, prepare, task_fields, task_scene


def run_task(task: dict) -> list[dict]:
    """Errors of every treatment x operator of one (scene, kernel, level): a pure function.

    Optional keys: ``eps_factor`` (the particle spacing of the level times this: a companion
    measurement at the same h), ``treatments`` and ``operators`` (subsets of the scene's, as
    ``"operator/variant"``), ``cases`` (of those, just these [treatment, "operator/variant"]
    pairs: a companion's), ``quadrature`` (cells per h of the continuous level),
    ``band_only`` (evaluate at the band particles alone, as the scene's ``targets = "band"``
    does: the interior and "all" norms are then nan), ``role`` (``"main"``,
    ``"companion"`` or ``"map"``, copied to every row; the evaluation of a main row is timed
    as the median of repeats, that of a companion or a map cell, evidence for a verdict and
    never a point of the work-precision figures or the cost table, by its one call),
    ``plugins`` (module names to import first: :mod:`sphverify.plugins`).
    """
    plugins.load(task.get("plugins", ()))
    scene = task_scene(task["scene"])
    level = scene.levels[task["resolution"]]
    continuous = task["level"] == "continuous"
    eps = level.eps * task.get("eps_factor", 1.0)
    band_only = task.get("band_only", False) or scene.targets == "band"
    where = {"quad": task.get("quadrature"), "band_only": band_only}
    s = prepare(scene, task["kernel"], level.h, eps, 5 if continuous else None, **where)
    coarse = prepare(scene, task["kernel"], level.h, eps, 3, **where) if continuous else None
    flds = task_fields(task["scene"])
    conditions = boundary.Conditions.of(scene.field)
    n = len(s.x)
    regions = {"band": s.band, "interior": ~s.band, "all": np.full(n, not band_only)}
    setups = [s] if coarse is None else [s, coarse]
    wanted = task.get("operators")
    ops = [(o, v) for o, v in scene.operators if wanted is None or f"{o}/{v}" in wanted]
    provenance = {"version": __version__, "code": code_hash(),
                  "scene_hash": scene_hash(task["scene"]), "role": task.get("role", "main")}
    rows, shared = [], [({}, {}) for _ in setups]
    known = [{} for _ in setups]     # per setup: each field's values at its sources and targets
    repeats = 3 if provenance["role"] == "main" else 1    # timed calls of each evaluation
    names = task.get("treatments") or scene.treatments
    cases = None if task.get("cases") is None else {tuple(c) for c in task["cases"]}
    maps = {t: [{} for _ in setups] for t in names}
    extensions = {}                  # (treatment, acts_on) -> the extension's deviation columns
    arrays = {t: {"band": s.band.astype(float)} for t in names}
    for opname, variant in ops:      # operators outer: one form's assembled tables at a time
        form = operators.get_operator(opname, variant)
        for tname in names:
            if cases is not None and (tname, f"{opname}/{variant}") not in cases:
                continue
            row = {"scene": scene.name, "dim": scene.dim, "kernel": task["kernel"],
                   "operator": opname, "variant": variant, "treatment": tname,
                   "level": task["level"], "path": scene.path, "h": level.h, "eps": s.eps,
                   "n_particles": n, "n_band": int(s.band.sum())}
            treatment = boundary.get_treatment(tname)
            try:
                row.update(_measure(form, treatment, setups, flds[form.acts_on], conditions,
                                    regions, shared, maps[tname], arrays[tname], known,
                                    repeats))
                if (tname, form.acts_on) not in extensions:
                    extensions[(tname, form.acts_on)] = _extension(
                        treatment, s, flds[form.acts_on], conditions,
                        maps[tname][0].get(form.acts_on), known[0])
                row.update(extensions[(tname, form.acts_on)])
            except (np.linalg.LinAlgError, NonFiniteError) as e:   # singular moments, NaN
                row.update({c: float("nan") for c in _MEASURED} | {"status": f"failed: {e}"})
            except Exception as e:     # noqa: BLE001 -- a plugin's own code fails its rows
                if not _users(treatment, form):
                    raise
                row.update({c: float("nan") for c in _MEASURED} | {
                    "status": one_line(f"failed: {type(e).__name__} in a plugin's code: {e}")})
            row["abscissa"] = row["eps"] if scene.abscissa == "eps" else level.h
            rows.append(row | provenance)
        for _, assembled in shared:  # no later form uses this one's tables: free them
            assembled.clear()
    if task.get("vtu"):
        for tname in names:
            _write_vtu(task, scene, tname, s.x, arrays[tname])
    return rows


def _users(*entries) -> bool:
    """Whether a registry entry (a treatment, an operator form) carries a user's code: a
    function of a module outside the package. What such code raises fails its rows, with the
    exception in their status (one line, as a NaN does), and the run goes on; an exception in
    the package's own code is a bug, and is raised."""
    def module(v) -> str:
        return getattr(getattr(v, "func", v), "__module__", None) or ""   # a partial: its func

    return any(callable(v) and not module(v).startswith("sphverify")
               for e in entries for v in vars(e).values())


TIMINGS = ("setup_s", "assembly_s", "eval_s", "time_s")   # wall times: not reproducible
EXTENSION = ("ext_dev", "ext_dev_t", "ext_scale", "ext_dev_mean", "ext_dev_mean_t")
_MEASURED = [f"{q}_{norm}_{region}" for q in ("err", "rel", "roundoff")
             for norm in ("linf", "l2") for region in ("band", "interior", "all")] + [
    "ref_err_band", "ref_err_interior", "ref_err_all", "ref_err", "defect_linf_interior",
    "defect_l2_interior", "n_outside", *EXTENSION, *TIMINGS]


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
        carried = evaluate(op, boundary.value_maps(treatment, s, err, conditions), err.value(s.y),
                           err.value(s.x))
        e = e + field.ref_err(s.x, quantity) + np.linalg.norm(carried, axis=1)
    return {f"ref_err_{r}": float(e[m].max()) if m.any() else float("nan")
            for r, m in regions.items()}


def _norms(err: np.ndarray, volume: np.ndarray, mask: np.ndarray) -> tuple[float, float]:
    if not mask.any():
        return float("nan"), float("nan")
    e = err[mask]
    return float(e.max()), float(np.sqrt(np.sum(volume[mask] * e**2)))


def _extension(treatment: boundary.Treatment, s: Setup, field, conditions: boundary.Conditions,
               maps, known: dict) -> dict:
    """The columns ext_dev, ext_dev_t (max |u_g - u(y_g)| over the pairs of a band target and
    a source beyond the walls: the scalar or normal component, the tangential ones), ext_scale
    (max |u|), ext_dev_mean and ext_dev_mean_t (the largest kernel-weighted mean of the
    scalar or normal deviation, and of the tangential one, over a band target's sources) of
    ``treatment`` at this level
    (``boundary.smoothness.deviation``).
    ``maps``: the treatment's value maps for ``field``. The continuation u(y_g) needs a field
    that evaluates anywhere: an analytic field, or a FEM reference's ``exact`` solution (with
    value maps of its own); else nan. ``known``: the setup's memo of field values
    (:func:`_values`)."""
    smooth = field if isinstance(field, AnalyticField) else getattr(field, "exact", None)
    if not treatment.ghosts or not isinstance(smooth, AnalyticField):
        return dict.fromkeys(EXTENSION, float("nan"))
    if smooth is not field or maps is None:
        maps = boundary.value_maps(treatment, s, smooth, conditions)
    return dict(zip(EXTENSION, smoothness.deviation(s, treatment, as_maps(maps), smooth,
                                                    _values(smooth, s, known))))


def _operator(form, treatment, s: Setup, field, conditions: boundary.Conditions,
              shared: tuple[dict, dict], maps: dict):
    """One form's operator under one treatment on ``s``: (operator -- its pair-dependent values
    not folded in (``settle``) --, the treatment's value maps for the form's quantity, assembly
    seconds). ``shared`` = (blocks, operators) is kept across the treatments that close the
    support alike (assembled once, timed once, the time charged to each), with a memo of what
    their cases compute alike from the operator alone; ``maps`` (the extension maps) belongs
    to the treatment."""
    t0 = time.perf_counter()
    blocks, ops = shared
    closing = treatment.closing + ((conditions.scalar, tuple(sorted(conditions.walls.items())))
                                   if "wall" in treatment.sources else ())
    if closing not in blocks:
        blocks[closing] = boundary.source_blocks(treatment, s, conditions)
    key = closing
    if "values" in form.params:     # a form that depends on the values: this treatment's own
        if form.acts_on not in maps:
            maps[form.acts_on] = boundary.value_maps(treatment, s, field, conditions)
        key = closing + (treatment.name,)
    if (key, form) not in ops:       # stored: every case reads its coefficients >= 5 times
        ops[(key, form)] = (assemble(form, s, blocks[closing], maps.get(form.acts_on),
                                     field).stored(), time.perf_counter() - t0, {})
    op, t_assemble, memo = ops[(key, form)]
    if form.acts_on not in maps:
        maps[form.acts_on] = boundary.value_maps(treatment, s, field, conditions)
    return op, maps[form.acts_on], t_assemble, memo


def _measure(form, treatment, setups: list[Setup], field, conditions: boundary.Conditions,
             regions: dict, shared: list[tuple[dict, dict]], maps: list[dict],
             arrays: dict, known: list[dict], repeats: int = 3) -> dict:
    """The error columns of one operator form under one treatment. ``setups`` is the particle
    setup, and for the continuous level also the 3-point quadrature whose difference from the
    5-point one estimates the quadrature error; ``shared``, ``maps`` and ``known`` (the
    field's values at a setup's sources and targets: :func:`_values`) hold one cache each;
    ``repeats``: the most timed calls of the evaluation (:func:`median_seconds`)."""
    s = setups[0]
    op, vmaps, t_assemble, memo = _operator(form, treatment, s, field, conditions, shared[0],
                                            maps[0])
    u_src, u_own = _values(field, s, known[0])
    vmaps = as_maps(vmaps)
    settled = settle(op, vmaps)
    values = []                 # the values are those of the timed calls (closure.evaluate's)
    t_eval = median_seconds(lambda: values.append(
        settled.apply([m.apply(u_src) for m in vmaps], u_own)), repeats)
    got = values[0]
    quad_err = None
    if len(setups) > 1:
        c = setups[1]
        op2, maps2, _, _ = _operator(form, treatment, c, field, conditions, shared[1], maps[1])
        got2 = evaluate(op2, maps2, *_values(field, c, known[1]))
        quad_err = np.linalg.norm(got - got2, axis=1)
    exact = form.exact(field, s.x).reshape(len(s.x), -1)
    err = np.linalg.norm(got - exact, axis=1)
    name = f"{form.operator}-{form.variant}"
    require_finite(err, s.x, f"the error of {form.operator}/{form.variant}")
    arrays[name], arrays[f"error {name}"] = got, err
    length = float(np.max(np.asarray(s.domain.hi) - np.asarray(s.domain.lo)))
    scale = form.scale(field, s.x, exact, length)
    memo = memo if settled is op else None  # pair values folded in: this treatment's own
    roundoff = _roundoff(settled, vmaps, u_src, u_own, length / s.radius, memo)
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
        # the defect reads the coefficients alone: one per operator, whatever the values
        defect = None if memo is None else memo.get("defect")
        if defect is None:
            defect = taylor_defect(settled, field, s.x, exact, form.order, regions["interior"])
            if memo is not None:
                memo["defect"] = defect
        out["defect_linf_interior"], out["defect_l2_interior"] = _norms(
            defect, s.volume, regions["interior"])
    return out | {"ref_err": out["ref_err_all"], "n_outside": getattr(field, "n_outside_last", 0),
                  "setup_s": s.seconds, "assembly_s": t_assemble, "eval_s": t_eval,
                  "time_s": s.seconds + t_assemble + t_eval, "status": "ok"}


def _values(field, s: Setup, memo: dict) -> tuple[np.ndarray, np.ndarray]:
    """(u at the sources s.y, u at the targets s.x) of ``field``, evaluated once per setup
    (``memo``, keyed by the field, which the task holds) for all the rows that read them."""
    if id(field) not in memo:
        memo[id(field)] = (field.value(s.y), field.value(s.x))
    return memo[id(field)]


def median_seconds(fn, repeats: int = 3, budget: float = 0.25) -> float:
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
              reach: float, memo: dict | None = None) -> np.ndarray:
    """Per particle, the error that floating-point rounding alone can make in the operator:

        4 sqrt(N) eps_mach (1 + L/R) (sum_j |c_ij| |u_j| + |d_i| |u_i|),

    N the mean number of terms per row, L the domain size and R the support radius
    (``reach`` = L/R). Rounding a sum of N terms errs by about sqrt(N) eps_mach sum |terms|
    (Higham 2002, Accuracy and Stability of Numerical Algorithms, ch. 4), and every position
    carries eps_mach L, which moves a coefficient of a kernel of width ~R by eps_mach L/R of
    itself. An error at or below this level says nothing about the operator's order.
    ``memo``: the operator's (``Assembled.bound``).
    """
    sources = [np.abs(m.apply(u_src)).max(axis=1) for m in maps]
    size = op.bound(sources, np.abs(u_own).max(axis=1), memo)
    terms = sum(b.pairs.n_pairs for b in op.blocks) / max(1, op.blocks[0].n_targets)
    return 4.0 * np.sqrt(max(terms, 1.0)) * np.finfo(float).eps * (1.0 + reach) * size


def warm_up(reverse: bool = False) -> None:
    """Load every compiled loop that may run in this process once (or compile it), so that no
    case's time_s carries the one-off cost of loading or compiling numba's machine code;
    ``reverse``: in the opposite order (``jit.ordered``: a second worker warming up at once)."""
    for module in ([operators, neighbors] if reverse else [neighbors, operators]):
        module.warm_up(reverse)
    geometry.warm_up()


def _one_thread(reverse: bool = False) -> None:
    """Process-pool workers run numba on one thread each (the pool is the parallelism), and
    warm up before their first case, every other worker in reverse order."""
    import numba

    numba.set_num_threads(1)
    warm_up(reverse)


def _write_vtu(task: dict, scene: Scene, treatment: str, x: np.ndarray, arrays: dict) -> None:
    """The particles of one (kernel, level, treatment) with every operator's value and error."""
    from ..references.pointeval import write_particles_vtu

    folder = Path(task["vtu"])
    folder.mkdir(parents=True, exist_ok=True)
    name = slug(f"{scene.name}_{task['kernel']}_{task['level']}{task['resolution']}_"
                f"{treatment}") + ".vtu"
    write_particles_vtu(folder / name, x, arrays)
