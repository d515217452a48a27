"""Finite-element reference solutions with their own error estimate (scikit-fem).

A :class:`ReferenceProblem` -- Poisson ``-lap u = f``, Stokes ``-lap u + grad p = f, div u = 0``
(Taylor-Hood P_p / P_(p-1)) or heat ``u_t = lap u + f`` (theta scheme) -- on a rectangle, box,
interval, disc, ball, annulus, L-shape or mesh file is solved **twice**: with Lagrange degree
``p`` and ``p + 1`` on the same mesh, or, where no degree ``p + 1`` exists (tetrahedra and
intervals stop at P2), with degree ``p`` on meshes of size ``h`` and ``h/2``; a heat problem
also halves ``dt`` for the second solve.

* The **second (better) solution is reported**: values, gradients, Laplacian.
* ``ref_err(x, q)`` is the pointwise difference of the two solutions. With e_i = u_i - u,
  ``u_1 - u_2 = e_1 - e_2 ~ e_1`` when ``|e_2| << |e_1|``: it estimates the error of the *first*
  solution, and so over-estimates that of the reported one by about ``e_1 / e_2`` (h, or 2^p):
  conservative on purpose.

Degree, then mesh size (and ``dt``), are raised until the largest estimate of value and gradient
at sample points (quadrature points of the elements and boundary facets) is below
``target_error``, or the next pair would exceed ``max_dofs`` unknowns (a count, not a clock,
so the same problem gets the same reference on every machine); then
``info["reference_limited"] = True``. The disc, annulus and ball are isoparametric P2 meshes
(MeshTri2, MeshTet2): curved walls do not cap the order (``shared/notes/skfem.md`` §2b). SPD
systems above 2e4 unknowns use CG with a pyamg smoothed-aggregation preconditioner (notes §4),
the rest SuperLU.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import io
import math
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import meshio
import numpy as np
import pyamg
import sympy
from scipy.sparse import bmat
from scipy.sparse.linalg import cg, splu, spsolve
from skfem import (
    Basis,
    BilinearForm,
    CellBasis,
    ElementLineP1,
    ElementLineP2,
    ElementTetP1,
    ElementTetP2,
    ElementTriP1,
    ElementTriP2,
    ElementTriP3,
    ElementTriP4,
    ElementVector,
    FacetBasis,
    Functional,
    LinearForm,
    MeshLine,
    MeshLine1,
    MeshTet1,
    MeshTet2,
    MeshTri1,
    MeshTri2,
    condense,
)
from skfem.helpers import ddot, div, dot, grad
from skfem.io.meshio import from_meshio

from . import pointeval, refcache
from .fields import AnalyticField, FieldError, parse_expression

__all__ = ["FEMError", "ReferenceProblem", "FEMField", "Discrete", "build_mesh",
           "solve_discrete", "solve_reference"]

KINDS = ("poisson", "stokes", "heat")
DOMAINS = ("rectangle", "box", "disc", "ball", "annulus", "lshape", "interval", "mesh")
ELEMENTS = {"line": {1: ElementLineP1, 2: ElementLineP2},
            "tri": {1: ElementTriP1, 2: ElementTriP2, 3: ElementTriP3, 4: ElementTriP4},
            "tet": {1: ElementTetP1, 2: ElementTetP2}}
FAMILY = {MeshLine1: "line", MeshTri1: "tri", MeshTri2: "tri", MeshTet1: "tet", MeshTet2: "tet"}
DIRECT_MAX = 20_000  # SPD systems with more unknowns go to pyamg SA + CG
AMG_TOL = 1e-11
SAMPLE_MAX = 40_000
_SYMBOLS = sympy.symbols("x y z")


class FEMError(ValueError):
    """A reference problem cannot be set up or solved; the message is one line."""


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


# ---------------------------------------------------------------------------------------------
# the problem
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ReferenceProblem:
    """A reference problem, JSON-serialisable with :meth:`to_dict` / :meth:`from_dict`.

    Expressions are text in x, y, z parsed by :func:`sphverify.fields.parse_expression`.

    Attributes
    ----------
    kind : "poisson" | "stokes" | "heat"
    domain : dict
        ``{"kind": "rectangle", "bounds": [[x0, x1], [y0, y1]]}``, ``"box"`` (3 bounds),
        ``"interval"`` (``"bounds": [a, b]``), ``{"kind": "disc", "center": [cx, cy],
        "radius": R}``, ``{"kind": "annulus", "center": .., "inner": r0, "outer": r1}``,
        ``{"kind": "ball", "center": [..], "radius": R}``, ``{"kind": "lshape"}`` ([-1, 1]^2
        minus [0, 1] x [-1, 0]) or ``{"kind": "mesh", "file": path}`` (meshio; gmsh physical
        groups become boundary tags). Tags: rectangle and box ``left right bottom top (front
        back)``, interval ``left right``, disc and ball ``outer``, annulus ``inner outer``.
    f : str or list of str, optional
        Source (a list for Stokes). Default: from ``exact`` (``-lap u``; Stokes ``-lap u +
        grad p``), else 0. Heat: default 0.
    dirichlet, neumann : str or dict, optional
        ``u = g`` / ``du/dn = g`` (outward normal). A string covers the boundary not named
        elsewhere; a dict maps tags to data, key ``"*"`` = the rest. With no condition at all:
        Dirichlet with ``exact`` (or 0) on the whole boundary.
    robin : [alpha, g] or dict of them, optional
        ``du/dn + alpha u = g``.
    exact : str, optional
        Exact solution (heat: at the final time), for default data and ``info["true_err"]``.
    velocity : list of str or dict of them (Stokes)
        Velocity Dirichlet data on the whole boundary (default ``exact_velocity``).
    exact_velocity : list of str; exact_pressure : str (Stokes, optional)
    initial, time, dt, theta : heat data; ``dt`` None = automatic; theta 0.5 = Crank-Nicolson.
        Source and boundary data of a heat problem are constant in time (the expression parser
        has no ``t``).
    degree : int, optional
        Degree ``p`` of the first (error-estimating) solve; the reported one has ``p + 1`` (or
        ``p`` on ``h/2``). None: automatic from 2.
    mesh_size : float, optional
        Mesh size ``h`` of the first solve; None: automatic from 1/8 of the domain size.
    target_error : float
        The estimated max error of value and gradient to reach.
    max_dofs : int
        No further refinement whose solve would have more unknowns (deterministic, unlike a
        time budget).
    """

    kind: str
    domain: dict
    f: str | list | None = None
    dirichlet: str | dict | None = None
    neumann: str | dict | None = None
    robin: list | dict | None = None
    exact: str | None = None
    velocity: list | dict | None = None
    exact_velocity: list | None = None
    exact_pressure: str | None = None
    initial: str | None = None
    time: float | None = None
    dt: float | None = None
    theta: float = 0.5
    degree: int | None = None
    mesh_size: float | None = None
    target_error: float = 1e-6
    max_dofs: int = 400_000

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise FEMError(f"unknown problem kind {self.kind!r}; valid: {', '.join(KINDS)}")
        if not isinstance(self.domain, dict) or self.domain.get("kind") not in DOMAINS:
            raise FEMError(f"domain must be a dict with kind in {', '.join(DOMAINS)}, "
                           f"got {self.domain!r}")
        if self.kind == "heat" and (self.initial is None or not _positive(self.time)):
            raise FEMError("a heat problem needs 'initial' and a positive 'time'")
        if self.kind == "stokes" and self.velocity is None and self.exact_velocity is None:
            raise FEMError("a Stokes problem needs 'velocity' or 'exact_velocity'")
        if not 0.5 <= self.theta <= 1.0:
            raise FEMError(f"theta must be in [0.5, 1], got {self.theta}")
        if self.degree is not None and (not isinstance(self.degree, int) or self.degree < 1):
            raise FEMError(f"degree must be a positive integer or None, got {self.degree!r}")
        for name in ("mesh_size", "dt"):
            if getattr(self, name) is not None and not _positive(getattr(self, name)):
                raise FEMError(f"{name} must be positive or None, got {getattr(self, name)!r}")
        for name in ("target_error", "max_dofs"):
            if not _positive(getattr(self, name)):
                raise FEMError(f"{name} must be positive, got {getattr(self, name)!r}")

    def to_dict(self) -> dict:
        """Plain dict of the fields (JSON-serialisable)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> ReferenceProblem:
        """Inverse of :meth:`to_dict`; unknown keys raise FEMError naming the valid ones."""
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(data) - set(names))
        if unknown:
            raise FEMError(f"unknown reference problem key(s) {unknown}; valid: {', '.join(names)}")
        return cls(**data)


def _positive(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v > 0


# ---------------------------------------------------------------------------------------------
# expressions
# ---------------------------------------------------------------------------------------------

def _sym(text, dim: int) -> sympy.Expr:
    """Parse a data string (a number is accepted too) with the package's safe parser."""
    if isinstance(text, int | float) and not isinstance(text, bool):
        text = repr(float(text))
    try:
        return parse_expression(text, dim)
    except FieldError as exc:
        raise FEMError(str(exc)) from None


def _fn(expr: sympy.Expr, dim: int) -> Callable[[np.ndarray], np.ndarray]:
    """Compile an expression to ``g(x)`` for coordinates x of shape (dim, ...)."""
    g = sympy.lambdify(_SYMBOLS[:dim], expr, modules="numpy")
    return lambda x: np.broadcast_to(np.asarray(g(*x[:dim]), dtype=np.float64), x.shape[1:])


def _laplacian(expr: sympy.Expr, dim: int) -> sympy.Expr:
    return sum(sympy.diff(expr, s, 2) for s in _SYMBOLS[:dim])


@dataclass
class _Data:
    """The compiled expressions of a problem in dimension dim."""

    dim: int
    f: list  # one callable per component
    exact: AnalyticField | None = None
    exact_pressure: AnalyticField | None = None
    initial: Callable | None = None

    @classmethod
    def build(cls, problem: ReferenceProblem, dim: int) -> _Data:
        exact = problem.exact_velocity if problem.kind == "stokes" else problem.exact
        field = _analytic(exact, dim)
        pressure = _analytic(problem.exact_pressure, dim)
        ncomp = dim if problem.kind == "stokes" else 1
        if problem.f is not None:
            texts = problem.f if isinstance(problem.f, list) else [problem.f]
            if len(texts) != ncomp:
                raise FEMError(f"f needs {ncomp} component(s), got {len(texts)}")
            f = [_sym(t, dim) for t in texts]
        elif field is not None and problem.kind != "heat":
            u = [_sym(t, dim) for t in field.components]
            p = _sym(problem.exact_pressure, dim) if pressure is not None else sympy.Integer(0)
            f = [-_laplacian(u[c], dim) + (sympy.diff(p, _SYMBOLS[c]) if ncomp > 1 else 0)
                 for c in range(ncomp)]
        else:
            f = [sympy.Integer(0)] * ncomp
        initial = _fn(_sym(problem.initial, dim), dim) if problem.kind == "heat" else None
        return cls(dim, [_fn(e, dim) for e in f], field, pressure, initial)


def _analytic(text, dim: int) -> AnalyticField | None:
    if text is None:
        return None
    try:
        return AnalyticField.from_text(text, dim)
    except FieldError as exc:
        raise FEMError(str(exc)) from None


# ---------------------------------------------------------------------------------------------
# meshes
# ---------------------------------------------------------------------------------------------

def domain_size(domain: dict) -> float:
    """Characteristic length: smallest side, radius, ring width, 1 (L-shape), file's own h."""
    kind = domain["kind"]
    if kind in ("rectangle", "box", "interval"):
        return float(np.min(np.ptp(_bounds(domain), axis=1)))
    if kind in ("disc", "ball"):
        return float(domain["radius"])
    if kind == "annulus":
        return float(domain["outer"] - domain["inner"])
    if kind == "lshape":
        return 1.0
    return 8.0 * _read_mesh(domain).param()  # default h = 1/8 of it = the file's mesh


def build_mesh(domain: dict, h: float | None = None):
    """Mesh of a domain with its boundary tags, element size about ``h``.

    Default ``h`` is ``domain_size / 8``; rectangle, box, interval and L-shape are structured
    with cells of side ``h`` or less. The disc (``MeshTri2.init_circle``), ball
    (``MeshTet2.init_ball``) and annulus (a polar mesh) are isoparametric P2 meshes with the
    boundary edge nodes on the circles / sphere. A mesh file is refined uniformly
    ``ceil(log2(h_file / h))`` times (h_file: its longest edge); a refined curved (triangle6)
    file mesh keeps straight new edges.

    Raises
    ------
    FEMError
        Bad domain data, or a mesh file that meshio cannot read, that is not a simplex mesh, or
        that has no boundary facets.
    """
    if domain.get("kind") not in _BUILDERS:
        raise FEMError(f"unknown domain kind {domain.get('kind')!r}; valid: {', '.join(DOMAINS)}")
    try:
        h = float(h) if h is not None else domain_size(domain) / 8.0
        return _BUILDERS[domain["kind"]](domain, h)
    except (KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, FEMError):
            raise
        raise FEMError(f"bad {domain['kind']} domain {domain!r}: {_one_line(exc)}") from None


def _bounds(domain: dict) -> np.ndarray:
    b = np.array(domain["bounds"], dtype=np.float64).reshape(-1, 2)
    if not (b[:, 1] > b[:, 0]).all():
        raise FEMError(f"bounds must be increasing pairs, got {domain['bounds']!r}")
    return b


def _axis(a: float, b: float, h: float) -> np.ndarray:
    return np.linspace(a, b, max(1, math.ceil((b - a) / h - 1e-9)) + 1)


def _rectangle(domain, h):
    b = _bounds(domain)
    return MeshTri1.init_tensor(*(_axis(lo, hi, h) for lo, hi in b)).with_defaults()


def _box(domain, h):
    b = _bounds(domain)
    return MeshTet1.init_tensor(*(_axis(lo, hi, h) for lo, hi in b)).with_defaults()


def _interval(domain, h):
    (a, b), = _bounds(domain)
    m = MeshLine(_axis(a, b, h))
    return m.with_boundaries({"left": lambda x: x[0] < 0.5 * (a + b),
                              "right": lambda x: x[0] > 0.5 * (a + b)})


def _disc(domain, h):
    c, radius = np.array(domain["center"], dtype=np.float64), float(domain["radius"])
    nref = max(1, math.ceil(math.log2(1.8 * radius / h)))  # init_circle(n): h = 1.77 2^-n
    m = MeshTri2.init_circle(nref)
    m = replace(m, doflocs=c[:, None] + radius * m.doflocs)
    return replace(m, _boundaries={"outer": m.boundary_facets()})


def _ball(domain, h):
    c, radius = np.array(domain["center"], dtype=np.float64), float(domain["radius"])
    nref = max(1, 3 + math.ceil(math.log2(radius / (8 * h)) - 1e-9))  # 4096 tets at h = R/8
    m = MeshTet2.init_ball(nref)
    m = replace(m, doflocs=c[:, None] + radius * m.doflocs)
    return replace(m, _boundaries={"outer": m.boundary_facets()})


def _annulus(domain, h):
    c = np.array(domain["center"], dtype=np.float64)
    r0, r1 = float(domain["inner"]), float(domain["outer"])
    if not 0 < r0 < r1:
        raise FEMError(f"annulus needs 0 < inner < outer, got {r0}, {r1}")
    nth, nr = max(8, math.ceil(2 * np.pi * r1 / h)), max(1, math.ceil((r1 - r0) / h))
    r, th = np.meshgrid(np.linspace(r0, r1, nr + 1), 2 * np.pi * np.arange(nth) / nth,
                        indexing="ij")
    p = c[:, None] + np.vstack([(r * np.cos(th)).ravel(), (r * np.sin(th)).ravel()])
    i, j = np.meshgrid(np.arange(nr), np.arange(nth), indexing="ij")
    a, b = i * nth + j, i * nth + (j + 1) % nth
    t = np.hstack([np.vstack([a.ravel(), (a + nth).ravel(), (b + nth).ravel()]),
                   np.vstack([a.ravel(), (b + nth).ravel(), b.ravel()])])
    m = MeshTri2.from_mesh(MeshTri1(p, t))
    dofs = m.dofs.get_facet_dofs(m.boundary_facets()).flatten()
    y = m.doflocs[:, dofs] - c[:, None]
    rad = np.linalg.norm(y, axis=0)
    doflocs = m.doflocs.copy()
    doflocs[:, dofs] = c[:, None] + y * np.where(rad < 0.5 * (r0 + r1), r0, r1) / rad
    m = replace(m, doflocs=doflocs)
    mid = m.p[:, m.facets].mean(axis=1) - c[:, None]
    inner = np.linalg.norm(mid, axis=0) < 0.5 * (r0 + r1)
    bf = m.boundary_facets()
    return replace(m, _boundaries={"inner": bf[inner[bf]], "outer": bf[~inner[bf]]})


def _lshape(domain, h):
    axis = np.linspace(-1.0, 1.0, 2 * max(1, math.ceil(1 / h - 1e-9)) + 1)  # a node at 0
    m = MeshTri1.init_tensor(axis, axis)
    centroid = m.p[:, m.t].mean(axis=1)
    return m.remove_elements(np.flatnonzero((centroid[0] > 0) & (centroid[1] < 0)))


def _read_mesh(domain: dict):
    path = Path(domain["file"])
    said = io.StringIO()
    try:   # meshio prints to the terminal and calls sys.exit on an unknown format: keep it quiet
        with contextlib.redirect_stdout(said), contextlib.redirect_stderr(said):
            m = from_meshio(meshio.read(path))
    except (Exception, SystemExit) as exc:
        why = " ".join(said.getvalue().split()) or _one_line(exc)
        raise FEMError(f"cannot read mesh file {path}: {why}") from None
    if type(m) not in FAMILY:
        raise FEMError(f"mesh file {path}: {type(m).__name__} is not supported (simplex "
                       "meshes: line, triangle, triangle6, tetra)")
    if m.boundary_facets().size == 0:
        raise FEMError(f"mesh file {path} has no boundary facets (a closed surface?)")
    return m


def _mesh_file(domain, h):
    m = _read_mesh(domain)
    return m.refined(max(0, math.ceil(math.log2(m.param() / h) - 1e-9)))


_BUILDERS = {"rectangle": _rectangle, "box": _box, "interval": _interval, "disc": _disc,
             "ball": _ball, "annulus": _annulus, "lshape": _lshape, "mesh": _mesh_file}


def _element(mesh, degree: int):
    family = FAMILY[type(mesh)]
    if degree not in ELEMENTS[family]:
        raise FEMError(f"no degree-{degree} Lagrange element on {family} meshes "
                       f"(available: {sorted(ELEMENTS[family])})")
    return ELEMENTS[family][degree]()


def _max_degree(mesh) -> int:
    return max(ELEMENTS[FAMILY[type(mesh)]])


# ---------------------------------------------------------------------------------------------
# boundary conditions
# ---------------------------------------------------------------------------------------------

def _conditions(mesh, specs: dict) -> list[tuple[str, np.ndarray, object]]:
    """Split the boundary facets among the conditions: [(kind, facets, data)].

    Each spec is None, plain data (covers the rest of the boundary) or a dict tag -> data (the
    key ``"*"`` = the rest). At most one condition may cover the rest; every boundary facet
    must get one.
    """
    tags = mesh.boundaries or {}
    named, rest = [], []
    for kind, spec in specs.items():
        if spec is None:
            continue
        for tag, data in (spec.items() if isinstance(spec, dict) else [("*", spec)]):
            if tag == "*":
                rest.append((kind, data))
            elif tag not in tags:
                raise FEMError(f"{kind}: unknown boundary tag {tag!r}; the mesh has: "
                               f"{', '.join(sorted(tags)) or 'no tags'}")
            else:
                named.append((kind, np.asarray(tags[tag]), data))
    if len(rest) > 1:
        raise FEMError("only one condition may cover the rest of the boundary; give the others "
                       "as {tag: data}")
    claimed = np.concatenate([f for _, f, _ in named]) if named else np.array([], int)
    left = np.setdiff1d(mesh.boundary_facets(), claimed)
    if rest:
        named.append((rest[0][0], left, rest[0][1]))
    elif left.size:
        raise FEMError(f"{left.size} boundary facets have no condition (mesh tags: "
                       f"{', '.join(sorted(tags)) or 'none'}); add '*' or a plain one for the rest")
    return [c for c in named if len(c[1])]


# ---------------------------------------------------------------------------------------------
# discrete solves
# ---------------------------------------------------------------------------------------------

@dataclass
class Discrete:
    """A finite-element function: a scalar basis and one dof vector per component (ncomp, N)."""

    basis: CellBasis
    dofs: np.ndarray


@BilinearForm
def _laplace(u, v, _):
    return dot(grad(u), grad(v))


@BilinearForm
def _vector_laplace(u, v, _):
    return ddot(grad(u), grad(v))


@BilinearForm
def _mass(u, v, _):
    return u * v


@BilinearForm
def _divergence(u, q, _):
    return div(u) * q


def _integrate(basis, values: np.ndarray | None = None, fn: Callable | None = None) -> float:
    """``int u_h dx`` of dof vector ``values``, or ``int fn dx``, or the domain measure."""
    if values is not None:
        return Functional(lambda w: w.u).assemble(basis, u=basis.interpolate(values))
    if fn is not None:
        return Functional(lambda w: fn(w.x)).assemble(basis)
    return Functional(lambda w: 1.0 + 0.0 * w.x[0]).assemble(basis)


def _as_fn(field: AnalyticField) -> Callable:
    """A scalar analytic field as ``g(x)`` for coordinates of shape (dim, ...)."""
    return lambda y: field.value(y.reshape(len(y), -1).T).reshape(y.shape[1:])


def _steps(total: float, dt: float) -> tuple[int, float]:
    """Number of time steps (at least 4, for BDF2) and the step that ends exactly at total."""
    n = max(4, math.ceil(total / dt - 1e-9))
    return n, total / n


def _load(basis, fn: Callable):
    return LinearForm(lambda v, w: fn(w.x) * v).assemble(basis)


def _solve_spd(A, b, D, x) -> np.ndarray:
    """Solve with the Dirichlet dofs D eliminated: SuperLU up to DIRECT_MAX unknowns, else CG
    preconditioned by a pyamg smoothed-aggregation V-cycle (notes §4) to relative residual
    AMG_TOL, falling back to SuperLU if that is missed by 100x.

    Strength threshold 0.1: with pyamg's default 0 the P3/P4 aggregates grow so large that CG
    stalls (measured: P4, h = 1/64, 500 iterations to 1e-7; with 0.1: 39 to 5e-12). Prolongation
    smoother weighted by Gershgorin ("local"): 2-4x cheaper setup than the default spectral
    radius estimate, same iterations within 10 %. scipy's CG, not pyamg's: pyamg's drifts upwards
    when asked for a residual below its roundoff floor (measured 1.3e-12, then 1e-9, P4 on the
    curved disc, 1.3e5 dofs)."""
    AII, bI, x, I = condense(A, b, x=x, D=D)
    if len(I) > DIRECT_MAX:
        AII = AII.tocsr()
        ml = pyamg.smoothed_aggregation_solver(AII, strength=("symmetric", {"theta": 0.1}),
                                               smooth=("jacobi", {"weighting": "local"}))
        x[I] = cg(AII, bI, rtol=AMG_TOL, maxiter=500, M=ml.aspreconditioner())[0]
        if np.linalg.norm(bI - AII @ x[I]) <= 100 * AMG_TOL * np.linalg.norm(bI):
            return x
    x[I] = splu(AII.tocsc(), permc_spec="MMD_AT_PLUS_A").solve(bI)
    return x


def _scalar_system(problem: ReferenceProblem, data: _Data, mesh, degree: int):
    """Stiffness (+ Robin) matrix A, load b (+ Neumann, Robin), Dirichlet dofs D and values x."""
    elem = _element(mesh, degree)
    intorder = 2 * degree + 2
    basis = Basis(mesh, elem, intorder=intorder)
    A, b = _laplace.assemble(basis), _load(basis, data.f[0])
    specs = {"dirichlet": problem.dirichlet, "neumann": problem.neumann, "robin": problem.robin}
    if all(s is None for s in specs.values()):  # heat: exact is u(T), not boundary data
        use_exact = problem.kind == "poisson" and problem.exact is not None
        specs["dirichlet"] = problem.exact if use_exact else "0"
    x, D = np.zeros(basis.N), [np.array([], int)]
    for kind, facets, spec in _conditions(mesh, specs):
        if kind == "dirichlet":
            dofs = basis.get_dofs(facets).all()
            x[dofs] = _fn(_sym(spec, data.dim), data.dim)(basis.doflocs[:, dofs])
            D.append(dofs)
            continue
        fb = FacetBasis(mesh, elem, facets=facets, intorder=intorder)
        if kind == "robin":
            if not isinstance(spec, list | tuple) or len(spec) != 2:
                raise FEMError(f"robin data must be a pair [alpha, g], got {spec!r}")
            alpha = _fn(_sym(spec[0], data.dim), data.dim)
            A = A + BilinearForm(lambda u, v, w, a=alpha: a(w.x) * u * v).assemble(fb)
            spec = spec[1]
        b = b + _load(fb, _fn(_sym(spec, data.dim), data.dim))
    return basis, A, b, np.unique(np.concatenate(D)), x, problem.robin is not None


def _solve_poisson(problem, data, mesh, degree, dt):
    basis, A, b, D, x, robin = _scalar_system(problem, data, mesh, degree)
    if D.size or robin:
        return {"u": Discrete(basis, _solve_spd(A, b, D, x)[None])}
    # pure Neumann: constraint int u_h = int exact (or 0) by a Lagrange multiplier
    ones = _load(basis, lambda y: np.ones(y.shape[1:]))
    total = 0.0 if data.exact is None else _integrate(basis, fn=_as_fn(data.exact))
    K = bmat([[A, ones[:, None]], [ones[None, :], None]], "csc")
    u = spsolve(K, np.concatenate([b, [total]]))[:-1]
    return {"u": Discrete(basis, u[None])}


def _solve_heat(problem, data, mesh, degree, dt):
    """Theta scheme ``(M + theta dt A) u^{n+1} = (M - (1 - theta) dt A) u^n + dt b``, factorised
    once; u_t(T) by BDF2 ``(3 u^N - 4 u^{N-1} + u^{N-2}) / (2 dt)``, stored as ``"ut"``."""
    basis, A, b, D, x, _ = _scalar_system(problem, data, mesh, degree)
    steps, dt = _steps(problem.time, dt)
    M = _mass.assemble(basis)
    L, R = (M + problem.theta * dt * A).tocsr(), (M - (1 - problem.theta) * dt * A).tocsr()
    I = np.setdiff1d(np.arange(basis.N), D)
    lu = splu(L[I][:, I].tocsc(), permc_spec="MMD_AT_PLUS_A")
    u = data.initial(basis.doflocs).copy()
    u[D] = x[D]
    history = [u]
    lift = L[I][:, D] @ x[D]
    for _ in range(steps):
        u = u.copy()
        u[I] = lu.solve((R @ history[-1] + dt * b)[I] - lift)
        history = history[-2:] + [u]
    ut = (3 * history[2] - 4 * history[1] + history[0]) / (2 * dt)
    return {"u": Discrete(basis, u[None]), "ut": Discrete(basis, ut[None])}


def _solve_stokes(problem, data, mesh, degree, dt):
    """Taylor-Hood P_degree / P_(degree-1): ``[[A, -B^T], [-B, 0]] [u; p] = [f; 0]``, SuperLU,
    one pressure dof pinned and the mean then set to that of exact_pressure (or 0)."""
    if problem.neumann is not None or problem.robin is not None:
        raise FEMError("Stokes references take velocity Dirichlet data only")
    if degree < 2:
        raise FEMError("Taylor-Hood needs velocity degree >= 2")
    dim, elem = data.dim, _element(mesh, degree)
    intorder = 2 * degree + 2
    ub = Basis(mesh, ElementVector(elem), intorder=intorder)
    sb = ub.with_element(elem)
    pb = ub.with_element(_element(mesh, degree - 1))
    A, B = _vector_laplace.assemble(ub), _divergence.assemble(ub, pb)
    K = bmat([[A, -B.T], [-B, None]], "csr")
    F = LinearForm(lambda v, w: dot(np.array([f(w.x) for f in data.f]), v)).assemble(ub)
    rhs = np.concatenate([F, np.zeros(pb.N)])
    comp = ub.split_indices()[:dim]  # global index of component c of scalar dof j: comp[c][j]
    velocity = problem.velocity if problem.velocity is not None else problem.exact_velocity
    x, D = np.zeros(ub.N + pb.N), [np.array([ub.N])]
    for _, facets, spec in _conditions(mesh, {"dirichlet": velocity}):
        if not isinstance(spec, list | tuple) or len(spec) != dim:
            raise FEMError(f"velocity data needs {dim} components, got {spec!r}")
        dofs = sb.get_dofs(facets).all()
        for c in range(dim):
            x[comp[c][dofs]] = _fn(_sym(spec[c], dim), dim)(sb.doflocs[:, dofs])
            D.append(comp[c][dofs])
    AII, bI, x, I = condense(K, rhs, x=x, D=np.unique(np.concatenate(D)))
    x[I] = spsolve(AII.tocsc(), bI)
    p = x[ub.N:]
    target = 0.0 if data.exact_pressure is None else _integrate(pb, fn=_as_fn(data.exact_pressure))
    p = p + (target - _integrate(pb, values=p)) / _integrate(pb)
    return {"u": Discrete(sb, np.array([x[comp[c]] for c in range(dim)])),
            "p": Discrete(pb, p[None])}


_SOLVERS = {"poisson": _solve_poisson, "stokes": _solve_stokes, "heat": _solve_heat}


def solve_discrete(problem: ReferenceProblem, mesh, degree: int, dt: float | None = None,
                   data: _Data | None = None) -> dict[str, Discrete]:
    """One finite-element solve of ``problem`` on ``mesh`` with Lagrange degree ``degree``.

    Returns
    -------
    dict
        ``"u"``: the solution (Stokes: the velocity components); ``"p"``: Stokes pressure;
        ``"ut"``: heat, the BDF2 time derivative at the final time.
    """
    data = data or _Data.build(problem, mesh.dim())
    FEMField.solves += 1
    return _SOLVERS[problem.kind](problem, data, mesh, degree, dt or _first_dt(problem))


def _first_dt(problem: ReferenceProblem) -> float | None:
    """The time step of the first solve: the given dt, else time / 16 (heat only)."""
    if problem.kind != "heat":
        return None
    return problem.dt or problem.time / 16


# ---------------------------------------------------------------------------------------------
# the field
# ---------------------------------------------------------------------------------------------

class FEMField:
    """A solved reference: the field protocol of ``sphverify`` plus ``ref_err``.

    ``levels[0]`` is the reported solution, ``levels[1]`` the first, coarser one; each is a dict
    of :class:`Discrete` (``"u"``, and ``"p"`` / ``"ut"``). Derived quantities:

    * Poisson: ``laplacian = -f`` exactly; its ``ref_err`` is 0.
    * Stokes: components are the velocity; ``pressure`` is a FEMField of p (value, gradient).
      ``laplacian = grad p_h - f`` (momentum equation): it carries the error of the pressure
      gradient, O(h^(p-1)) for Taylor-Hood P_p/P_(p-1), far larger than the velocity error; its
      ``ref_err`` is the difference of the two levels. ``divergence`` returns the exact 0;
      ``ref_err(x, "divergence")`` is ``|div u_h|`` of the reported solution.
    * Heat: ``laplacian = u_t - f`` with the BDF2 ``u_t`` at the final time (error O(dt^2) plus
      the spatial error of u_t); its ``ref_err`` is the difference of the two levels.

    ``info`` describes the reported solution. ``n_outside_last`` counts the points of the last
    call that were outside a mesh (the largest count over the meshes that call used) and were
    extrapolated from the nearest element. Evaluation matrices are cached per point array
    (keyed by a hash of its bytes), so repeated calls on the same particles cost mat-vecs.
    """

    solves: int = 0  # class-level: number of discrete solves done (cache hits do none)
    MAX_CACHED = 12  # entries; at 1e6 points a P4 value+gradient entry is about 0.5 GB

    def __init__(self, kind: str, dim: int, levels: tuple[dict, dict], f: list | None = None,
                 info: dict | None = None):
        self.kind, self.dim, self.levels, self._f = kind, dim, levels, f or []
        self.info = info if info is not None else {}
        self.n_components = levels[0]["u"].dofs.shape[0]
        self.is_vector = kind == "stokes"
        self.n_outside_last = 0
        self._cache: OrderedDict = OrderedDict()  # point locations and evaluation matrices
        self._geometry: dict = {}  # pointeval.Geometry per mesh
        self.pressure = (self._sharing(FEMField("pressure", dim, tuple(
            {"u": lv["p"]} for lv in levels))) if kind == "stokes" else None)

    def _sharing(self, other: FEMField) -> FEMField:
        """``other`` with this field's caches (same meshes and bases)."""
        other._cache, other._geometry = self._cache, self._geometry
        return other

    def coarse(self) -> FEMField:
        """The first (error-estimating) solution as a FEMField; its ref_err is the same."""
        return self._sharing(FEMField(self.kind, self.dim, self.levels[::-1], self._f,
                                      dict(self.info)))

    # -- evaluation ---------------------------------------------------------------------------
    def _points(self, x) -> tuple[np.ndarray, tuple]:
        x = np.ascontiguousarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.dim:
            raise ValueError(f"points must have shape (n, {self.dim}), got {x.shape}")
        return x, (hashlib.sha1(x.tobytes()).hexdigest(), x.shape)

    def _cached(self, key, build):
        if key not in self._cache:
            self._cache[key] = build()
            while len(self._cache) > self.MAX_CACHED:
                self._cache.popitem(last=False)
        self._cache.move_to_end(key)
        return self._cache[key]

    def _eval(self, level: int, name: str, x, counts: list) -> tuple[np.ndarray, np.ndarray]:
        """Values (n, ncomp) and gradients (n, ncomp, dim) of ``levels[level][name]``."""
        x, key = self._points(x)
        disc = self.levels[level][name]
        mesh = disc.basis.mesh
        if id(mesh) not in self._geometry:
            self._geometry[id(mesh)] = pointeval.Geometry(mesh)
        geo = self._geometry[id(mesh)]
        loc = self._cached(("loc", id(mesh), key), lambda: pointeval.locate(mesh, x, geo))
        P, G = self._cached(("mat", id(disc.basis), key),
                            lambda: pointeval.eval_matrices(disc.basis, loc))
        counts.append(loc.n_outside)
        dofs = disc.dofs.T
        return P @ dofs, np.stack([g @ dofs for g in G], axis=-1)

    def _call(self, fn, *args):
        counts: list = []
        out = fn(counts, *args)
        self.n_outside_last = max(counts, default=0)
        return out

    def value(self, x) -> np.ndarray:
        """u_h(x), shape (n, n_components)."""
        return self._call(lambda c: self._eval(0, "u", x, c)[0])

    def gradient(self, x) -> np.ndarray:
        """grad u_h(x), ``[i, c, k] = d u_c / d x_k``, shape (n, n_components, dim)."""
        return self._call(lambda c: self._eval(0, "u", x, c)[1])

    def divergence(self, x) -> np.ndarray:
        """Stokes velocity: the exact divergence 0, shape (n,) (see ref_err for div u_h)."""
        if not self.is_vector:
            raise FEMError(f"divergence needs a vector field, this is a {self.kind} field")
        return np.zeros(self._points(x)[0].shape[0])

    def laplacian(self, x) -> np.ndarray:
        """Laplacian of each component, shape (n, n_components); see the class docstring."""
        return self._call(lambda c: self._laplacian(0, x, c))

    def _laplacian(self, level: int, x, counts: list) -> np.ndarray:
        x, _ = self._points(x)
        f = np.stack([fc(x.T) for fc in self._f], axis=1) if self._f else 0.0
        if self.kind == "poisson":
            return -f
        if self.kind == "stokes":
            return self._eval(level, "p", x, counts)[1][:, 0, :] - f
        if self.kind == "heat":
            return self._eval(level, "ut", x, counts)[0] - f
        raise FEMError(f"the laplacian of a {self.kind} field is not available")

    def normal_derivative(self, x, normal) -> np.ndarray:
        """``grad u_c . normal`` (normal as given), shape (n, n_components)."""
        g = self.gradient(x)
        return np.einsum("ick,ik->ic", g, np.asarray(normal, dtype=np.float64))

    def ref_err(self, x, quantity: str) -> np.ndarray:
        """Estimated absolute error of the reference at x, shape (n,).

        The norm over components (and directions) of the difference between the two levels: an
        estimate of the first solution's error and so an upper estimate for the reported one.
        Exceptions: ``laplacian`` of a Poisson field is exact (0); ``divergence`` of a Stokes
        velocity is ``|div u_h|`` of the reported solution (its exact value is 0).
        """
        def err(counts):
            if quantity in ("value", "gradient"):
                i = 0 if quantity == "value" else 1
                d = self._eval(0, "u", x, counts)[i] - self._eval(1, "u", x, counts)[i]
                return np.linalg.norm(d.reshape(len(d), -1), axis=1)
            if quantity == "divergence":
                if not self.is_vector:
                    raise FEMError(f"divergence needs a vector field, this is a {self.kind} field")
                return np.abs(np.trace(self._eval(0, "u", x, counts)[1], axis1=1, axis2=2))
            if quantity == "laplacian":
                if self.kind == "poisson":
                    return np.zeros(self._points(x)[0].shape[0])
                d = self._laplacian(0, x, counts) - self._laplacian(1, x, counts)
                return np.linalg.norm(d, axis=1)
            raise FEMError(f"unknown quantity {quantity!r}; valid: value, gradient, divergence,"
                           " laplacian")
        return self._call(err)

    def write_vtu(self, path, points, point_data: dict | None = None) -> None:
        """Write the points with value, ref_err and extra ``point_data`` for ParaView."""
        data = {"value": self.value(points), "ref_err_value": self.ref_err(points, "value"),
                "ref_err_gradient": self.ref_err(points, "gradient"), **(point_data or {})}
        pointeval.write_particles_vtu(path, points, data)


# ---------------------------------------------------------------------------------------------
# the reference: two solves, estimate, automatic refinement, cache
# ---------------------------------------------------------------------------------------------

def _sample_points(mesh) -> np.ndarray:
    """Quadrature points (order 4) of the elements and of the boundary facets, each set thinned
    by a stride to at most SAMPLE_MAX points, shape (n, dim)."""
    pts = []
    for basis in (Basis(mesh, mesh.elem(), intorder=4), FacetBasis(mesh, mesh.elem(), intorder=4)):
        x = np.asarray(basis.global_coordinates()).reshape(mesh.dim(), -1).T
        pts.append(x[:: max(1, math.ceil(len(x) / SAMPLE_MAX))])
    return np.vstack(pts)


def _quantities(field: FEMField) -> list[str]:
    return ["value", "gradient"] + {"poisson": [], "heat": ["laplacian"],
                                    "stokes": ["laplacian", "divergence"]}[field.kind]


def _estimate(field: FEMField, x: np.ndarray) -> dict:
    est = {q: float(field.ref_err(x, q).max()) for q in _quantities(field)}
    if field.pressure is not None:
        est |= {f"pressure_{q}": float(field.pressure.ref_err(x, q).max())
                for q in ("value", "gradient")}
    return est


def _true_errors(field: FEMField, data: _Data, x: np.ndarray) -> dict:
    """Max errors of the reported solution against ``exact`` at the sample points."""
    out = {}
    if data.exact is not None:
        ex = data.exact
        out["value"] = float(np.abs(field.value(x) - ex.value(x)).max())
        out["gradient"] = float(np.linalg.norm((field.gradient(x) - ex.gradient(x)).reshape(
            len(x), -1), axis=1).max())
        if field.kind != "poisson":
            out["laplacian"] = float(np.linalg.norm(field.laplacian(x) - ex.laplacian(x),
                                                    axis=1).max())
        if field.kind == "stokes":
            out["divergence"] = float(field.ref_err(x, "divergence").max())
    if data.exact_pressure is not None:
        p, ex = field.pressure, data.exact_pressure
        out["pressure_value"] = float(np.abs(p.value(x) - ex.value(x)).max())
        out["pressure_gradient"] = float(np.linalg.norm(p.gradient(x)[:, 0] - ex.gradient(x)[:, 0],
                                                        axis=1).max())
    return out


def _solve_pair(problem, data, mesh, h, p, dt) -> FEMField:
    """Solve (mesh, p, dt) and the better (p + 1 or h/2, dt/2); the field reports the latter."""
    half = dt / 2 if dt is not None else None
    if p + 1 <= _max_degree(mesh):
        fmesh, fdeg, estimator = mesh, p + 1, f"degree {p} on the same mesh"
    else:
        fmesh, fdeg = build_mesh(problem.domain, h / 2), p
        estimator = f"degree {p} on a mesh of twice the size"
    coarse = solve_discrete(problem, mesh, p, dt, data)
    fine = solve_discrete(problem, fmesh, fdeg, half, data)
    info = {"kind": problem.kind, "element": type(fine["u"].basis.elem).__name__,
            "degree": fdeg, "n_dofs": int(sum(fine[k].dofs.size for k in ("u", "p") if k in fine)),
            "mesh_size": float(fmesh.param()), "n_elements": int(fmesh.nelements),
            "estimator": estimator, "coarse_degree": p, "coarse_mesh_size": float(mesh.param())}
    if problem.kind == "heat":
        info |= {"dt": _steps(problem.time, half)[1], "theta": problem.theta}
    return FEMField(problem.kind, data.dim, (fine, coarse), data.f, info)


def _solve_auto(problem: ReferenceProblem) -> FEMField:
    """Solve pairs, raising the degree (up to the largest element) then halving h (and dt),
    until the estimate meets target_error or the next pair would exceed max_dofs unknowns."""
    start = time.perf_counter()
    h = problem.mesh_size or domain_size(problem.domain) / 8.0
    p = problem.degree or 2
    auto_dt = problem.kind == "heat" and problem.dt is None
    dt = _first_dt(problem)
    data = None
    while True:
        t0 = time.perf_counter()
        mesh = build_mesh(problem.domain, h)
        data = data or _Data.build(problem, mesh.dim())
        field = _solve_pair(problem, data, mesh, h, p, dt)
        cost = time.perf_counter() - t0
        sample = _sample_points(mesh)
        est = _estimate(field, sample)
        done = max(est["value"], est["gradient"]) <= problem.target_error
        step, growth = None, 1.0
        if problem.degree is None and p + 2 <= _max_degree(mesh):
            step, growth = (p + 1, h), ((p + 3) / (p + 2)) ** mesh.dim()
        elif problem.mesh_size is None:
            step, growth = (p, h / 2), 2.0 ** mesh.dim()
        over = growth * field.info["n_dofs"] > problem.max_dofs
        if done or step is None or over:
            break
        (p, h), dt = step, (dt / 2 if auto_dt else dt)
    field.info |= {"est_err": est, "target_error": problem.target_error,
                   "reference_limited": not done, "solve_time": time.perf_counter() - start,
                   "solve_time_last": cost, "n_sample": len(sample)}
    if data.exact is not None or data.exact_pressure is not None:
        field.info["true_err"] = _true_errors(field, data, sample)
    return field


def solve_reference(problem: ReferenceProblem, cache_dir: Path | str | None = None, *,
                    use_cache: bool = True) -> FEMField:
    """Solve a reference problem, or load it from the on-disk cache.

    Parameters
    ----------
    problem : ReferenceProblem
    cache_dir : path, optional
        Default :data:`sphverify.refcache.DEFAULT_DIR` (``reference/cache``).
    use_cache : bool
        False: neither read nor write the cache.

    Returns
    -------
    FEMField
        ``info`` holds element, degree, n_dofs, mesh_size, solve_time, ``est_err`` (largest
        ref_err per quantity at the sample points), ``reference_limited``, ``true_err`` (when
        exact data are given) and ``cached`` (True when loaded).
    """
    extra = {}
    if problem.domain.get("kind") == "mesh":
        try:
            extra["mesh_sha256"] = hashlib.sha256(Path(problem.domain["file"]).read_bytes()
                                                  ).hexdigest()
        except (OSError, KeyError, TypeError) as exc:
            raise FEMError(f"cannot read mesh file {problem.domain.get('file')!r}: "
                           f"{_one_line(exc)}") from None
    key = refcache.cache_key(problem.to_dict(), extra)
    directory = Path(cache_dir) if cache_dir is not None else refcache.DEFAULT_DIR
    if use_cache:
        hit = refcache.load(directory, key)
        if hit is not None:
            return _from_cache(problem, *hit)
    field = _solve_auto(problem)
    field.info["cached"] = False
    if use_cache:
        refcache.store(directory, key, *_to_cache(problem, field))
    return field


# -- cache (de)serialisation -------------------------------------------------------------------

_MESHES = {cls.__name__: cls for cls in FAMILY}


def _to_cache(problem: ReferenceProblem, field: FEMField):
    """(meta, arrays, view): meshes and dof vectors as exact arrays, a VTU for viewing."""
    meshes, arrays, levels = [], {}, []
    for lv in field.levels:
        entry = {}
        for name, disc in lv.items():
            mesh = disc.basis.mesh
            if all(m is not mesh for m in meshes):
                i = len(meshes)
                meshes.append(mesh)
                arrays |= {f"mesh{i}_doflocs": mesh.doflocs, f"mesh{i}_t": mesh.t}
                arrays |= {f"mesh{i}_b_{tag}": np.asarray(f)
                           for tag, f in (mesh.boundaries or {}).items()}
            i = next(j for j, m in enumerate(meshes) if m is mesh)
            key = f"level{len(levels)}_{name}"
            arrays[key] = disc.dofs
            entry[name] = {"mesh": i, "degree": disc.basis.elem.maxdeg, "dofs": key}
        levels.append(entry)
    meta = {"problem": problem.to_dict(), "info": field.info, "levels": levels,
            "meshes": [type(m).__name__ for m in meshes]}
    return meta, arrays, _view(field)


def _view(field: FEMField) -> meshio.Mesh:
    """The reported solution's mesh with its vertex values (Lagrange: vertex dofs come first)."""
    u = field.levels[0]["u"]
    mesh = u.basis.mesh
    cell = {1: "line", 2: "triangle", 3: "tetra"}[mesh.dim()]
    pts = np.zeros((mesh.nvertices, 3))
    pts[:, : mesh.dim()] = mesh.p[:, : mesh.nvertices].T
    return meshio.Mesh(pts, [(cell, mesh.t.T)], point_data={"u": u.dofs[:, : mesh.nvertices].T})


def _from_cache(problem: ReferenceProblem, meta: dict, arrays: dict) -> FEMField:
    meshes = []
    for i, name in enumerate(meta["meshes"]):
        tags = {k[len(f"mesh{i}_b_"):]: v for k, v in arrays.items()
                if k.startswith(f"mesh{i}_b_")}
        meshes.append(_MESHES[name](arrays[f"mesh{i}_doflocs"], arrays[f"mesh{i}_t"],
                                    _boundaries=tags or None))
    levels = tuple({name: Discrete(Basis(meshes[e["mesh"]], _element(meshes[e["mesh"]],
                                                                     e["degree"]), intorder=1),
                                   arrays[e["dofs"]])
                    for name, e in lv.items()} for lv in meta["levels"])
    data = _Data.build(problem, meshes[0].dim())
    info = dict(meta["info"], cached=True)
    return FEMField(problem.kind, meshes[0].dim(), levels, data.f, info)
