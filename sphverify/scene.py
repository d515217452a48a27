"""Scenes: the TOML description of one study, validated key by key.

Every problem is reported as one ``SceneError`` line naming the key path and, for names, the valid
choices — the command line turns it into exit code 2. The schema (README.md, "A scene"):

    name, dim, description?
    [domain]          kind = interval | rectangle | box (bounds, periodic? bool or one per axis)
                      | disc | ball (center, radius) | annulus (center, inner, outer) | lshape
                      | mesh (file, relative to the scene file) | a plugin's kind: the
                      registry of sphverify.domains (keys, walls, mesh of each kind)
    [field]           kind = "analytic": u = "expr" and/or v = ["expr", ...];
                      kind = "poisson" | "stokes" | "heat": the fem.ReferenceProblem keys;
                      boundary = "dirichlet" | "neumann" | "robin" or a table per wall name
                      (the data the ghost rules use), vector_boundary = "no-slip" |
                      "free-slip" | "neumann" (or per wall), robin_coefficients = [a, b]
    [discretization]  kernels, h, and one path: h_over_eps | eps_exponent (+ eps_coefficient) |
                      eps (a list, with a single h); lattice (cartesian | hexagonal | jittered |
                      polar: rings on a disc or annulus), jitter, seed; mps_re
    [study]           operators ("gradient": every variant, "gradient/difference": one),
                      treatments, levels = ["discrete", "continuous"]?, quadrature?,
                      two_scale?, stability? (["laplacian/morris", "divgrad/difference"]),
                      stability_h? (the levels of the spectra and heat runs, by h; all),
                      targets? ("all", or "band": evaluated at the band particles alone),
                      window? ([[lo, hi], ...] per axis: evaluated at the particles inside
                      that box alone; {origin = [x0, ...], h = [[lo, hi], ...]}: the box
                      x0 + [lo, hi] h of each level; sphverify.window),
                      heat? (a fem.ReferenceProblem heat table: exact in x and t, time, ...)
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import tomllib

from . import boundary, domains, operators, plugins
from .domains import BOX_KINDS, get_domain
from .fields import AnalyticField, FieldError
from .geometry import Box, make_domain
from .kernels import KERNELS
from .paths import PathError, is_name, one_line, read_bounded
from .tables import SceneError, check_keys, fail, floats, get
from .window import Window

__all__ = ["Scene", "Level", "SceneError", "load_scene", "scene_from_dict", "check_distinct"]

MAX_PARTICLES = 4_000_000   # per level; neighbour pairs and memory: budget.py
MAX_LEVELS = 32             # resolutions per scene
MIN_ACROSS = 4              # particles across the domain's narrowest width, at every level
MAX_SCENE_BYTES = 1_000_000
FIELD_KINDS = ("analytic", "poisson", "stokes", "heat")
BOUNDARY_KINDS = boundary.conditions.SCALAR_KINDS
VECTOR_KINDS = boundary.conditions.VECTOR_KINDS
CONDITION_KEYS = {"boundary", "vector_boundary", "robin_coefficients"}
LATTICES = ("cartesian", "hexagonal", "jittered", "polar")
CONTINUOUS_KINDS = (*BOX_KINDS, "disc", "annulus", "lshape")   # particles.quadrature


@dataclass(frozen=True)
class Level:
    """One resolution: smoothing length h and particle spacing eps."""

    h: float
    eps: float


@dataclass(frozen=True)
class Scene:
    """A validated scene. ``to_dict`` gives back a plain, serialisable dict."""

    name: str
    dim: int
    domain: dict
    field: dict
    kernels: tuple[str, ...]
    levels: tuple[Level, ...]
    path: str
    operators: tuple[tuple[str, str], ...]
    treatments: tuple[str, ...]
    formulations: tuple[str, ...] = ("discrete",)
    quadrature: int = 16
    two_scale: bool = False   # measure the two-scale map of the band (sphverify.twoscale)
    targets: str = "all"      # "band": the operators are evaluated at the band particles alone
    window: Window | None = None   # ... and inside this box alone (sphverify.window)
    stability: tuple[str, ...] = ()   # operator spectra: sphverify.stability
    stability_h: tuple[float, ...] = ()   # the levels (by h) of the spectra and heat runs; all
    heat: dict | None = None          # a heat problem to step (fem.ReferenceProblem.to_dict())
    mps_re: tuple[float, float] = (2.1, 3.1)   # MPS radii / l0: gradient-divergence, Laplacian
    lattice: str = "cartesian"
    jitter: float = 0.0
    seed: int = 0
    description: str = ""
    source: dict = field(default_factory=dict, compare=False, repr=False)

    def to_dict(self) -> dict:
        return self.source or asdict(self)

    @property
    def abscissa(self) -> str:
        """What the orders are fitted against: ``h``, or ``eps`` on a fixed-h path."""
        return "eps" if self.path == "fixed-h" else "h"


def _strip_volume(geo, depth: float, volume: float) -> float:
    """The volume within ``depth`` of a box's walls (the sources the band's targets reach);
    ``volume`` for any other domain (an upper bound)."""
    if not isinstance(geo, Box):
        return volume
    walled = ~np.asarray(geo.periodic)
    return volume - float(np.prod(np.maximum(geo.lengths - 2.0 * depth * walled, 0.0)))


def _distinct(items: list, path: str) -> None:
    """Refuse an entry given twice: it would count twice in every fit and table."""
    for i, v in enumerate(items):
        if v in items[:i]:
            fail(f"{path}[{i}]", f"{one_line(repr(v), 60)} is given twice")


FEM_KEYS = {"f", "dirichlet", "neumann", "robin", "exact", "velocity", "exact_velocity",
            "exact_pressure", "initial", "time", "dt", "theta", "degree", "mesh_size",
            "target_error", "max_dofs"}


def fem_domain(domain: dict) -> dict | None:
    """The scene's domain in the form of ``fem.ReferenceProblem`` (its kind's ``mesh``), or None
    when the kind has no mesh."""
    return get_domain(domain["kind"]).mesh(domain)


def _meshable(domain: dict, path: str, what: str) -> None:
    """Refuse a FEM reference on a domain kind that gives no mesh."""
    if fem_domain(domain) is None:
        fail(path, f"{what} is solved on a mesh of the domain, and the '{domain['kind']}' "
                   "domain kind gives none (its DomainKind.mesh is None)")


def _condition(t: dict, key: str, kinds, walls: list[str], default):
    """A condition key: one kind, or a table of kinds per wall name (``default`` for the rest)."""
    value = get(t, key, (str, dict), "field", default)
    if value is None or isinstance(value, str):
        if value is not None and value not in kinds:
            fail(f"field.{key}", f"unknown value '{value}' (valid: {', '.join(kinds)})")
        return value
    for name, v in value.items():
        if name != "default" and name not in walls:
            fail(f"field.{key}.{name}", f"no such wall (valid: default, {', '.join(walls)})")
        if v not in kinds:
            fail(f"field.{key}.{name}", f"unknown value {v!r} (valid: {', '.join(kinds)})")
    return dict(value)


def _conditions(t: dict, domain: dict, dim: int) -> dict:
    """The validated wall-condition keys of ``[field]`` (boundary.conditions)."""
    walls = get_domain(domain["kind"]).walls(domain)
    out = {"boundary": _condition(t, "boundary", BOUNDARY_KINDS, walls, "dirichlet")}
    vector = _condition(t, "vector_boundary", VECTOR_KINDS, walls, None)
    if vector is not None:
        out["vector_boundary"] = vector
    if "robin_coefficients" in t:
        ab = floats(get(t, "robin_coefficients", list, "field"), "field.robin_coefficients")
        if len(ab) != 2 or ab[1] == 0:
            fail("field.robin_coefficients",
                 f"expected [a, b] with b != 0 (a u + b du/dn = g), got {ab!r}")
        out["robin_coefficients"] = ab
    return out


def _field(t: dict, dim: int, domain: dict) -> dict:
    kind = get(t, "kind", str, "field", "analytic", choices=FIELD_KINDS)
    conditions = _conditions(t, domain, dim)
    if kind != "analytic":
        check_keys(t, {"kind"} | CONDITION_KEYS | FEM_KEYS, "field")
        from .references.fem import FEMError, ReferenceProblem, check_problem

        if any(domain.get("periodic", [])):
            fail("field.kind", f"a '{kind}' reference needs a domain without periodic axes")
        _meshable(domain, "field.kind", f"a '{kind}' reference")
        try:
            problem = ReferenceProblem(kind=kind, domain=fem_domain(domain),
                                       **{k: v for k, v in t.items() if k in FEM_KEYS})
            check_problem(problem)
        except (FEMError, FieldError, TypeError) as e:
            fail("field", str(e).splitlines()[0])
        return {"kind": kind, **conditions, "problem": problem.to_dict()}
    check_keys(t, {"kind", "u", "v"} | CONDITION_KEYS, "field")
    out = {"kind": kind, **conditions}
    if "u" not in t and "v" not in t:
        fail("field", "needs a scalar field u = \"...\" or a vector field v = [...]")
    for key in ("u", "v"):
        if key not in t:
            continue
        value = get(t, key, str if key == "u" else list, "field")
        if key == "v" and (len(value) != dim or not all(isinstance(s, str) for s in value)):
            fail("field.v", f"expected {dim} expression strings, got {value!r}")
        try:
            AnalyticField.from_text(value, dim)
        except FieldError as e:
            fail(f"field.{key}", str(e))
        out[key] = value
    return out


def _check_periodic(domain: dict, fld: dict, dim: int) -> None:
    """A periodic axis needs a field whose value and gradient repeat across it."""
    import numpy as np

    if not any(domain.get("periodic", [])):
        return
    lo, hi = np.array(domain["lo"]), np.array(domain["hi"])
    x = lo + (hi - lo) * np.random.default_rng(0).random((16, dim))
    for key in ("u", "v"):
        if key not in fld:
            continue
        f = AnalyticField.from_text(fld[key], dim)
        for k in (k for k in range(dim) if domain["periodic"][k]):
            a, b = x.copy(), x.copy()
            a[:, k], b[:, k] = lo[k], hi[k]
            for q in (f.value, f.gradient):
                qa, qb = q(a), q(b)
                if not np.allclose(qa, qb, rtol=1e-9, atol=1e-9 * (1 + np.abs(qa).max())):
                    fail(f"field.{key}", f"not periodic across axis {k} of the domain "
                                          f"[{lo[k]:g}, {hi[k]:g}] (value or gradient differ)")


def _check_extent(domain: dict, dim: int) -> None:
    """The domain's geometry is built (domains.checked_build) and its bounding box must have
    finite lengths ([-1e308, 1e308] overflows)."""
    if domain["kind"] != "mesh":
        geo = domains.checked_build(domain, dim)
        if not all(math.isfinite(b - a) for a, b in zip(geo.lo, geo.hi)):
            fail("domain", "its extent overflows double precision: use smaller coordinates")


def _probe_finite(domain: dict, fld: dict, dim: int) -> None:
    """An analytic field must be finite, with its derivatives, on the closed domain: values and
    gradients on a 9-point-per-axis grid of the bounding box that includes the walls (boundary
    data are taken there), second derivatives at the 8 midpoints per axis; points outside a
    curved domain are left out. (Mesh domains: checked where the study samples.)"""
    import numpy as np

    if fld["kind"] != "analytic" or domain["kind"] == "mesh":
        return
    geo = make_domain(domain)
    lo, hi = np.asarray(geo.lo, float), np.asarray(geo.hi, float)

    def grid(t: np.ndarray) -> np.ndarray:
        axes = np.meshgrid(*[lo[k] + (hi[k] - lo[k]) * t for k in range(dim)], indexing="ij")
        x = np.stack([a.ravel() for a in axes], axis=1)
        return x if domain["kind"] in BOX_KINDS else x[geo.contains(x)]

    nodes, mids = grid(np.linspace(0.0, 1.0, 9)), grid((np.arange(8) + 0.5) / 8)
    for key in ("u", "v"):
        if key in fld:
            f = AnalyticField.from_text(fld[key], dim)
            try:
                f.value(nodes), f.gradient(nodes), f.hessian(mids)
            except FieldError as e:
                fail(f"field.{key}", f"{e}: a field and its first and second derivatives must "
                                      "be finite on the closed domain")


def _counts(domain: dict, lattice: str, eps: float, lo, hi) -> tuple[int, ...]:
    """Particles per axis of a box at spacing ~eps, rounded as particles.fill rounds them."""
    rows = [eps] * len(lo) if lattice != "hexagonal" else [eps, eps * math.sqrt(3.0) / 2.0]
    return tuple(max(1, round((b - a) / e)) for a, b, e in zip(lo, hi, rows))


def _check_resolved(domain: dict, levels: list[Level], lattice: str, lo, hi) -> None:
    """Every level must put at least MIN_ACROSS particles across the domain's narrowest width
    (a domain smaller than one spacing holds one particle, and any operator is then 'exact'),
    and no two levels may be the same particles (a fixed-h path whose eps round alike)."""
    box = domain["kind"] in BOX_KINDS
    seen = {}
    for i, lv in enumerate(levels):
        for key, width in get_domain(domain["kind"]).widths(domain, lo, hi):
            across = round(width / lv.eps) if box else math.floor(width / lv.eps)
            if across < MIN_ACROSS:
                fail(f"discretization (level {i})",
                     f"eps = {lv.eps:g} leaves {across} particle(s) across {key} = {width:g} "
                     f"(at least {MIN_ACROSS}): refine eps or enlarge the domain")
        same = (lv.h, _counts(domain, lattice, lv.eps, lo, hi) if box else lv.eps)
        if same in seen:
            fail(f"discretization (level {i})",
                 f"the same particles as level {seen[same]} (eps = {lv.eps:g} rounds to the "
                 f"same lattice on this domain): drop one")
        seen[same] = i


def _check_nodes(domain: dict, geo, volume: float, levels: list[Level], kernels: list,
                 quad: int, targets: str, win: Window | None, treatments: list) -> None:
    """The continuous level's quadrature nodes (5 Gauss points per cell and axis, cells h/quad)
    at every level, at most MAX_PARTICLES * 4: over the domain, the strip the band's supports
    reach with ``targets = "band"``, or a box's or a polygon's cells within the window's reach
    (``particles.quadrature`` builds no others)."""
    from . import window

    dim = len(geo.lo)
    cut = win is not None and domain["kind"] in (*BOX_KINDS, "lshape") and window.prune(
        treatments)
    for lv in levels:
        support = max(KERNELS[k].support(lv.h) for k in kernels)
        nodes = volume if targets == "all" else _strip_volume(geo, 2.0 * support, volume)
        if cut:
            nodes = min(nodes, window.overlap(window.widened(win.at(lv.h),
                                                             window.REACH * support),
                                              list(zip(geo.lo, geo.hi))))
        n_nodes = nodes * (5 * quad / lv.h) ** dim
        if n_nodes > MAX_PARTICLES * 4:
            fail("study.quadrature", f"the continuous level at h = {lv.h:g} needs "
                                      f"~{n_nodes:.2g} quadrature nodes (limit "
                                      f"{MAX_PARTICLES * 4:.0e}): lower quadrature or "
                                      "coarsen h")


def _window(study: dict, domain: dict, dim: int, levels: list[Level], lattice: str,
            jitter: float, seed: int, kernels: list) -> Window | None:
    """``[study] window``: one [lo, hi] per axis (lo < hi, finite) in length units, or a table
    ``{origin = [x0, ...], h = [[lo, hi], ...]}`` (the box x0 + [lo, hi] h of each level); a
    box that holds a target at every level -- a band particle of the smallest support, when
    the domain has walls (a window inside the interior measures no wall; ``targets = "band"``
    keeps the band alone)."""
    if "window" not in study:
        return None
    from .particles import fill
    from .window import inside

    raw = get(study, "window", (list, dict), "study")
    key, origin = "study.window", None
    if isinstance(raw, dict):
        check_keys(raw, {"origin", "h"}, key)
        origin = tuple(floats(get(raw, "origin", list, key), f"{key}.origin"))
        if len(origin) != dim:
            fail(f"{key}.origin", f"expected {dim} coordinates, got {len(origin)}")
        key = f"{key}.h"
        raw = get(raw, "h", list, "study.window")
    if len(raw) != dim or not all(isinstance(p, list) and len(p) == 2 for p in raw):
        fail(key, f"expected one [lo, hi] per axis ({dim}), got {one_line(repr(raw), 60)}")
    win = Window(tuple(tuple(floats(p, f"{key}[{k}]")) for k, p in enumerate(raw)), origin)
    for k, (lo, hi) in enumerate(win.bounds):
        if not lo < hi:
            fail(f"{key}[{k}]", f"expected lo < hi, got [{lo:g}, {hi:g}]")
    geo = make_domain(domain)
    walls = not all(getattr(geo, "periodic", (False,)))
    support = min(KERNELS[k].support(1.0) for k in kernels)
    for i, lv in enumerate(levels):
        x = fill(geo, lv.eps, lattice, jitter, seed).x
        held = inside(x, win.at(lv.h), geo)
        if walls:
            held &= geo.wall_distance(x) < support * lv.h
        if not held.any():
            what = "band particle" if walls else "particle"
            fail("study.window", f"holds no {what} at level {i} (h = {lv.h:g}, eps = "
                                 f"{lv.eps:g}): widen it or move it to a wall")
    return win


def _stability(names: list) -> tuple[str, ...]:
    """``[study] stability``: the operators whose spectra are measured (sphverify.stability)."""
    from .stability import parse_target

    _distinct(names, "study.stability")
    for i, name in enumerate(names):
        if not isinstance(name, str):
            fail(f"study.stability[{i}]", f"expected a string, got {name!r}")
        try:
            parse_target(name)
        except KeyError as e:
            fail(f"study.stability[{i}]", e.args[0])
    return tuple(names)


def _stability_h(values: list, stability: tuple[str, ...], levels) -> tuple[float, ...]:
    """``[study] stability_h``: the levels, by their h, whose spectra and heat runs are computed
    (none given: every level). The orders want fine levels that a spectrum or a heat run need
    not pay for."""
    if values and not stability:
        fail("study.stability_h", "names the levels of the spectra: name one in study.stability")
    hs = [lv.h for lv in levels]
    out = []
    for i, v in enumerate(values):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            fail(f"study.stability_h[{i}]", f"expected a number, got {one_line(repr(v), 40)}")
        match = [h for h in hs if math.isclose(h, v, rel_tol=1e-9)]
        if not match:
            fail(f"study.stability_h[{i}]",
                 f"{v:g} is not an h of the scene (h = {', '.join(f'{h:g}' for h in hs)})")
        out.append(match[0])
    _distinct(out, "study.stability_h")
    return tuple(out)


def _heat(table: dict | None, stability: tuple[str, ...], domain: dict, dim: int,
          boundary_kind: str) -> dict | None:
    """``[study] heat``: the heat problem the scene's Laplacians step in time (sphverify.heat)."""
    if table is None:
        return None
    from .heat import problem_of
    from .references.fem import FEMError, check_problem

    if not any(s.startswith("laplacian/") for s in stability):
        fail("study.heat", "steps a Laplacian: name one in study.stability")
    if any(domain.get("periodic", [])):
        fail("study.heat", "its FEM reference needs a domain without periodic axes")
    _meshable(domain, "study.heat", "its FEM reference")
    check_keys(table, FEM_KEYS - {"velocity", "exact_velocity", "exact_pressure"},
               "study.heat")
    try:
        problem = problem_of(table, domain, dim, boundary_kind)
        check_problem(problem)
        return problem.to_dict()
    except (FEMError, FieldError, ValueError, TypeError) as e:
        fail("study.heat", str(e).splitlines()[0])


def _levels(t: dict) -> tuple[list[Level], str]:
    h = floats(get(t, "h", (list, int, float), "discretization"), "discretization.h")
    paths = [k for k in ("h_over_eps", "eps_exponent", "eps") if k in t]
    if len(paths) != 1:
        fail("discretization", "give exactly one refinement path: h_over_eps, "
                                "eps_exponent (with eps_coefficient), or eps (with a single h)")
    if any(v <= 0 for v in h):
        fail("discretization.h", "every h must be positive")
    _distinct(h, "discretization.h")
    if paths[0] == "h_over_eps":
        ratio = floats(get(t, "h_over_eps", (int, float), "discretization"),
                       "discretization.h_over_eps")[0]
        if ratio <= 0:
            fail("discretization.h_over_eps", f"must be positive, got {ratio:g}")
        levels, path = [Level(v, v / ratio) for v in h], f"h/eps={ratio:g}"
    elif paths[0] == "eps_exponent":
        p = floats(get(t, "eps_exponent", (int, float), "discretization"),
                   "discretization.eps_exponent")[0]
        c = floats(get(t, "eps_coefficient", (int, float), "discretization", 1.0),
                   "discretization.eps_coefficient")[0]
        levels, path = [Level(v, c * v**p) for v in h], f"eps={c:g}h^{p:g}"
    else:
        if len(h) != 1:
            fail("discretization.h", "a fixed-h path (eps = [...]) takes a single h")
        eps = floats(get(t, "eps", list, "discretization"), "discretization.eps")
        _distinct(eps, "discretization.eps")
        levels, path = [Level(h[0], e) for e in eps], "fixed-h"
    if len(levels) < 2:
        fail("discretization", "an order needs at least two resolutions")
    if len(levels) > MAX_LEVELS:
        fail("discretization", f"{len(levels)} resolutions (limit {MAX_LEVELS})")
    for i, lv in enumerate(levels):
        if lv.eps <= 0:
            fail(f"discretization (level {i})", "eps must be positive")
        if lv.h < lv.eps:
            fail(f"discretization (level {i})",
                 f"h = {lv.h:g} is smaller than the particle spacing eps = {lv.eps:g} allows "
                 f"(h/eps = {lv.h / lv.eps:.3g} < 1)")
    return levels, path


def _operators(names: list, has_u: bool, has_v: bool) -> list[tuple[str, str]]:
    known = sorted({o for o, _ in operators.OPERATORS})
    out = []
    _distinct(names, "study.operators")
    for i, name in enumerate(names):
        if not isinstance(name, str):
            fail(f"study.operators[{i}]", f"expected a string, got {name!r}")
        op, slash, variant = name.partition("/")
        if slash and not variant:
            fail(f"study.operators[{i}]", f"'{name}': no variant after '/' (name the operator "
                                           f"alone for its family's variants)")
        if op not in known:
            fail(f"study.operators[{i}]", f"unknown operator '{op}' (valid: {', '.join(known)})")
        forms = [operators.OPERATORS[k] for k in sorted(operators.OPERATORS) if k[0] == op]
        if variant:
            valid = [f.variant for f in forms]
            if variant not in valid:
                fail(f"study.operators[{i}]",
                     f"unknown variant '{variant}' of {op} (valid: {', '.join(valid)})")
            forms = [f for f in forms if f.variant == variant]
        else:
            forms = [f for f in forms if f.by_family]
        usable = [f for f in forms if (f.acts_on == "scalar" and has_u)
                  or (f.acts_on == "vector" and has_v)]
        if not usable:
            need = "a vector field v" if forms[0].acts_on == "vector" else "a scalar field u"
            fail(f"study.operators[{i}]", f"'{name}' needs {need} in [field]")
        again = [f"{f.operator}/{f.variant}" for f in usable if (f.operator, f.variant) in out]
        if again:
            fail(f"study.operators[{i}]", f"'{name}' repeats {', '.join(again)}, "
                                           "already named by an earlier entry")
        out += [(f.operator, f.variant) for f in usable]
    return out


def _check_mps_reach(ops, kernels, levels, mps_re) -> None:
    """MPS forms sum over the pairs of the kernel's support: it must reach their radius
    re = mps_re x eps at every level."""
    mps = [f"{o}/{v}" for o, v in ops if "mps_re" in operators.OPERATORS[(o, v)].params]
    if not mps:
        return
    for i, lv in enumerate(levels):
        for k in kernels:
            if KERNELS[k].support(lv.h) < max(mps_re) * lv.eps * (1.0 + 1e-9):
                fail(f"discretization (level {i})",
                     f"{mps[0]} needs the support of {k} ({KERNELS[k].support(lv.h):g}) to "
                     f"reach re = {max(mps_re):g} eps = {max(mps_re) * lv.eps:g}: raise h/eps")


def _mesh_bounds(domain: dict, dim: int):
    """Bounding box of a mesh file, read once here to size the particle count."""
    from .references.fem import FEMError, build_mesh

    try:
        mesh = build_mesh(domain)
    except FEMError as e:
        fail("domain.file", str(e).splitlines()[0])
    if mesh.dim() != dim:
        fail("domain.file", f"the mesh is {mesh.dim()}-D but dim = {dim}")
    return mesh.p.min(axis=1), mesh.p.max(axis=1)


def _portable(data: dict, domain: dict) -> dict:
    """The scene as given, with its domain's file paths (a mesh file's) made absolute, so that
    the task dict a worker re-validates does not depend on the worker's current directory."""
    files = {k: domain[k] for k, key in get_domain(domain["kind"]).keys.items()
             if key.type == "file" and k in domain}
    return {**data, "domain": {**data["domain"], **files}} if files else data


def scene_from_dict(data: dict, origin: str = "<scene>") -> Scene:
    """Validate a scene given as a plain dict (the parsed TOML); the installed plugins
    (entry points, :mod:`sphverify.plugins`) are loaded first, so their names are known."""
    plugins.load_entry_points()
    check_keys(data, {"name", "dim", "description", "domain", "field", "discretization",
                      "study"}, "")
    name = get(data, "name", str, "")
    if not is_name(name):
        fail("name", f"{one_line(repr(name), 60)} is not a usable name: letters, digits and "
                      ". _ - + only, at most 80 characters, starting with a letter or digit")
    dim = get(data, "dim", int, "", choices=(1, 2, 3))
    for section in ("domain", "field", "discretization", "study"):
        get(data, section, dict, "")
    base = Path(origin).parent if origin != "<scene>" else Path.cwd()
    domain = domains.validate(data["domain"], dim, base)
    _check_extent(domain, dim)
    fld = _field(data["field"], dim, domain)
    _probe_finite(domain, fld, dim)
    _check_periodic(domain, fld, dim)
    disc = data["discretization"]
    check_keys(disc, {"kernels", "h", "h_over_eps", "eps_exponent", "eps_coefficient", "eps",
                      "lattice", "jitter", "seed", "mps_re"}, "discretization")
    mps_re = tuple(floats(get(disc, "mps_re", list, "discretization", [2.1, 3.1]),
                          "discretization.mps_re"))
    if len(mps_re) != 2 or min(mps_re) <= 0:
        fail("discretization.mps_re", "expected two positive radii in units of the spacing "
                                       f"(gradient-divergence, Laplacian), got {list(mps_re)!r}")
    kernels = get(disc, "kernels", list, "discretization")
    for i, k in enumerate(kernels):
        if not isinstance(k, str):
            fail(f"discretization.kernels[{i}]", f"expected a kernel name, got {k!r}")
        if k not in KERNELS:
            fail(f"discretization.kernels[{i}]",
                 f"unknown kernel '{k}' (valid: {', '.join(sorted(KERNELS))})")
        if dim not in KERNELS[k].norm:
            fail(f"discretization.kernels[{i}]",
                 f"kernel '{k}' has no normalisation in {dim}-D (its norm gives C_d for "
                 f"d = {', '.join(map(str, sorted(KERNELS[k].norm)))})")
    if not kernels:
        fail("discretization.kernels", "name at least one kernel")
    _distinct(kernels, "discretization.kernels")
    levels, path = _levels(disc)
    lattice = get(disc, "lattice", str, "discretization", "cartesian", choices=LATTICES)
    if lattice == "hexagonal" and dim != 2:
        fail("discretization.lattice", "the hexagonal lattice is 2-D only")
    jitter = float(get(disc, "jitter", (int, float), "discretization",
                       0.25 if lattice == "jittered" else 0.0))
    if not 0.0 <= jitter < 0.5 or (jitter and lattice != "jittered"):
        fail("discretization.jitter", "a fraction of eps in [0, 0.5), with lattice = 'jittered'")
    seed = get(disc, "seed", int, "discretization", 0)
    if seed < 0:
        fail("discretization.seed", f"must be a non-negative integer, got {seed}")
    box = domain["kind"] in BOX_KINDS
    if lattice == "polar" and not (domain["kind"] == "annulus"
                                   or (domain["kind"] == "disc" and dim == 2)):
        fail("discretization.lattice", f"the polar lattice fills a disc or an annulus (this is "
                                        f"a {domain['kind']})")
    if not box and lattice not in ("cartesian", "polar"):
        fail("discretization.lattice", f"the {lattice} lattice needs an interval, rectangle or "
                                        f"box domain (this is a {domain['kind']})")
    if domain["kind"] == "mesh":
        lo, hi = _mesh_bounds(domain, dim)
    else:
        geo = make_domain(domain)
        lo, hi = geo.lo, geo.hi
    volume = math.prod(b - a for a, b in zip(lo, hi))
    for i, lv in enumerate(levels):
        n = volume / lv.eps**dim
        if n > MAX_PARTICLES:
            fail(f"discretization (level {i})",
                 f"h = {lv.h:g}, eps = {lv.eps:g} needs ~{n:.2g} particles "
                 f"(limit {MAX_PARTICLES:.0e}); coarsen it")
    _check_resolved(domain, levels, lattice, lo, hi)
    study = data["study"]
    check_keys(study, {"operators", "treatments", "levels", "quadrature", "two_scale",
                       "stability", "stability_h", "heat", "targets", "window"}, "study")
    formulations = get(study, "levels", list, "study", ["discrete"])
    for i, lv in enumerate(formulations):
        if lv not in ("discrete", "continuous"):
            fail(f"study.levels[{i}]", f"unknown level {lv!r} (valid: discrete, continuous)")
    if not formulations:
        fail("study.levels", "name at least one level (valid: discrete, continuous)")
    _distinct(formulations, "study.levels")
    quad = get(study, "quadrature", int, "study", 16)
    if quad < 2:
        fail("study.quadrature", f"quadrature nodes spacing h/{quad}: give at least 2")
    if "continuous" in formulations and domain["kind"] not in CONTINUOUS_KINDS:
        fail("study.levels", "the continuous formulation is evaluated by Gauss quadrature on "
                              f"{', '.join(CONTINUOUS_KINDS)} only (this is a {domain['kind']})")
    targets = get(study, "targets", str, "study", "all")
    if targets not in ("all", "band"):
        fail("study.targets", f"unknown targets {one_line(repr(targets), 40)} (valid: all, band)")
    has_u = "u" in fld or fld["kind"] in FIELD_KINDS[1:]
    has_v = "v" in fld or fld["kind"] == "stokes"
    ops = _operators(get(study, "operators", list, "study"), has_u, has_v)
    treatments = get(study, "treatments", list, "study")
    _distinct(treatments, "study.treatments")
    periodic_all = all(domain.get("periodic", [False]))
    for i, t in enumerate(treatments):
        if not isinstance(t, str):
            fail(f"study.treatments[{i}]", f"expected a treatment name, got {t!r}")
        if t not in boundary.TREATMENTS:
            fail(f"study.treatments[{i}]",
                 f"unknown treatment '{t}' (valid: {', '.join(sorted(boundary.TREATMENTS))})")
        why = boundary.refusal(boundary.TREATMENTS[t], domain["kind"], dim,
                               [operators.OPERATORS[k] for k in ops],
                               "continuous" in formulations, domain.get("periodic", ()))
        if why:
            fail(f"study.treatments[{i}]", f"'{t}' {why}")
        if boundary.TREATMENTS[t].needs_walls == periodic_all:
            fail(f"study.treatments[{i}]",
                 f"'{t}' needs a domain with walls" if periodic_all else
                 f"'{t}' is the free-space control: it needs a fully periodic domain")
    if not ops or not treatments:
        fail("study", "name at least one operator and one treatment")
    _check_mps_reach(ops, kernels, levels, mps_re)
    two_scale = get(study, "two_scale", bool, "study", False)
    if two_scale and (not box or periodic_all or "discrete" not in formulations
                      or path == "fixed-h"):
        fail("study.two_scale", "the two-scale map needs an interval, rectangle or box with a "
                                 "wall, the discrete level, and a path that refines h")
    stability = _stability(get(study, "stability", list, "study", []))
    heat = _heat(get(study, "heat", dict, "study", None), stability, domain, dim,
                 fld["boundary"])
    stability_h = _stability_h(get(study, "stability_h", list, "study", []), stability, levels)
    if targets == "band" and (stability or heat):
        fail("study.targets", "the spectra and the heat runs need the operators at every "
                               "particle: targets = \"band\" leaves the interior out")
    window = _window(study, domain, dim, levels, lattice, jitter, seed, kernels)
    if "continuous" in formulations:
        _check_nodes(domain, geo, volume, levels, kernels, quad, targets, window, treatments)
    if window is not None and (stability or heat):
        fail("study.window", "the spectra and the heat runs need the operators at every "
                              "particle: a window leaves the rest out")
    return Scene(name=name, dim=dim, domain=domain, field=fld, kernels=tuple(kernels),
                 levels=tuple(levels), path=path, operators=tuple(ops),
                 treatments=tuple(treatments), formulations=tuple(formulations),
                 quadrature=quad, lattice=lattice, jitter=jitter, seed=seed,
                 two_scale=two_scale, stability=stability, stability_h=stability_h,
                 heat=heat, mps_re=mps_re,
                 targets=targets, window=window,
                 description=get(data, "description", str, "", ""),
                 source=_portable(data, domain))


def load_scene(path: str | Path) -> Scene:
    """Read and validate a scene file; every problem is one SceneError line. The file must be a
    regular file of at most MAX_SCENE_BYTES (a folder, a device or a FIFO is refused unread),
    UTF-8 text, with or without the byte-order mark that some Windows editors write."""
    path = Path(path)
    try:
        text = read_bounded(path, MAX_SCENE_BYTES, "scene file").decode("utf-8-sig")
        data = tomllib.loads(text)
    except PathError as e:
        raise SceneError(str(e)) from None
    except UnicodeDecodeError:
        raise SceneError(f"{path}: not valid TOML (not UTF-8 text)") from None
    except tomllib.TOMLDecodeError as e:
        raise SceneError(f"{path}: not valid TOML ({e})") from None
    except RecursionError:
        raise SceneError(f"{path}: not valid TOML (nested too deeply)") from None
    try:
        return scene_from_dict(data, str(path))
    except SceneError as e:
        raise SceneError(f"{path}: {e}") from None


def check_distinct(scenes: list[Scene], origins: list[str] | None = None) -> None:
    """Refuse two scenes of one run with the same name (the same file given twice, or two files
    that share a name; ``origins``: their files): their rows would be merged into one fit."""
    first: dict[str, int] = {}
    for i, scene in enumerate(scenes):
        j = first.setdefault(scene.name, i)
        if j == i:
            continue
        if origins is None:
            raise SceneError(f"two scenes are named '{scene.name}': a run needs distinct names")
        if Path(origins[i]).resolve() == Path(origins[j]).resolve():
            raise SceneError(f"{origins[i]}: given twice")
        raise SceneError(f"{origins[i]}: named '{scene.name}' like {origins[j]}: a run needs "
                         "distinct scene names")
