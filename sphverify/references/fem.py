"""Finite-element reference solutions with their own error estimate (scikit-fem).

A :class:`ReferenceProblem` -- Poisson ``-lap u = f``, Stokes ``-lap u + grad p = f, div u = 0``
(Taylor-Hood P_q / P_(q-1)) or heat ``u_t = lap u + f`` (theta scheme) -- on a rectangle, box,
interval, disc, ball, annulus, L-shape or mesh file is solved **three times**, with Lagrange
degree ``q`` on meshes of size ``h``, ``2h`` and ``4h`` (a heat problem also takes ``dt``,
``4 dt``, ``16 dt``: the time error of Crank-Nicolson, O(dt^2), then falls like h^4).

* The **finest solution is reported**: values, gradients, Laplacian.
* ``ref_err(x, quantity)`` estimates the error of that reported solution: the finest difference
  ``|u_1(x) - u_2(x)|`` times a factor from the observed reduction of the sequence, per quantity
  (value, gradient; Stokes: the Laplacian ``grad p - f``, pressure value and gradient; heat: the
  Laplacian ``u_t - f``) -- Richardson's estimate with Roache's factor of safety 3, and a
  conservative fallback where the sequence does not converge
  (:mod:`sphverify.references.refestimate`).
  Measured on the problems with an exact solution (tests/test_fem.py), the estimate lies
  between 1 and 10 times the true max error.

The degree (up to the largest element, P4 on triangles, P2 on tetrahedra and intervals), then
the mesh size (and ``dt``), are raised until the estimate of value and gradient at the sample
points (quadrature points of the finest mesh's elements and boundary facets) is below
``target_error``, or the next sequence would exceed ``max_dofs`` unknowns (a count, not a
clock, so the same problem gets the same reference on every machine); then
``info["reference_limited"] = True``. Halving h reuses two of the three solves. The disc,
annulus and ball are isoparametric P2 meshes (MeshTri2, MeshTet2), so curved walls do not cap
the order (Lenoir 1986, SIAM J. Numer. Anal. 23, 562). SPD systems above 2e4 unknowns use CG
with a pyamg smoothed-aggregation preconditioner (Vanek, Mandel & Brezina 1996, Computing 56,
179), the rest SuperLU.

Resources are checked before anything is built: the unknowns of the finest solve estimated from
the mesh size, degree and domain against ``max_dofs`` (itself at most :data:`DOFS_CEILING`,
unless the environment variable ``SPHVERIFY_MAX_DOFS`` allows more), the number of heat time
steps against :data:`MAX_STEPS`, a mesh file's size against :data:`MAX_MESH_BYTES`; source and
boundary data that are NaN or infinite where they are sampled are refused. Every refusal is a
one-line :class:`FEMError`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import math
import os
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
from skfem.quadrature import get_quadrature

from ..fields import AnalyticField, FieldError, parse_expression
from ..paths import PathError, meshio_quietly
from . import corners, pointeval, refcache
from .refestimate import P_MIN, reduction

__all__ = ["FEMError", "ReferenceProblem", "FEMField", "Discrete", "build_mesh",
           "check_problem", "solve_discrete", "solve_reference"]

KINDS = ("poisson", "stokes", "heat")
DOMAINS = ("rectangle", "box", "disc", "ball", "annulus", "lshape", "interval", "mesh")
ELEMENTS = {"line": {1: ElementLineP1, 2: ElementLineP2},
            "tri": {1: ElementTriP1, 2: ElementTriP2, 3: ElementTriP3, 4: ElementTriP4},
            "tet": {1: ElementTetP1, 2: ElementTetP2}}
FAMILY = {MeshLine1: "line", MeshTri1: "tri", MeshTri2: "tri", MeshTet1: "tet", MeshTet2: "tet"}
DIRECT_MAX = 20_000  # SPD systems with more unknowns go to pyamg SA + CG
AMG_TOL = 1e-13  # relative residual: the algebraic error stays ~1e-13, below any estimate
SAMPLE_MAX = 40_000
NEAR = 3.0  # singular zone: within NEAR coarsest-mesh sizes of a singular point
LAMBDA_TOL = 1e-3  # an exponent within this of 1 (a right-angle junction) is no singularity
DOFS_CEILING = 20_000_000  # max_dofs above this needs SPHVERIFY_MAX_DOFS (a P4 solve of 2e7
#                            unknowns takes tens of GB)
MAX_STEPS = 100_000  # heat time steps of the finest solve
MAX_MESH_BYTES = 200_000_000  # a mesh file larger than this is refused unread
_SYMBOLS = sympy.symbols("x y z")
_TIME = sympy.Symbol("t")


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
        back)``, interval ``left right``, disc and ball ``outer``, and the disc's halves
        ``upper`` (y >= cy) and ``lower`` (y < cy) (by facet midpoint), annulus ``inner
        outer``, L-shape ``reentrant`` (the two edges that meet at the corner (0, 0)) and
        ``outer`` (the other four).
    f : str or list of str, optional
        Source (a list for Stokes). Default: from ``exact`` (``-lap u``; Stokes ``-lap u +
        grad p``; heat, when ``exact`` depends on ``t``: ``u_t - lap u``), else 0.
    dirichlet, neumann : str or dict, optional
        ``u = g`` / ``du/dn = g`` (outward normal). A string covers the boundary not named
        elsewhere; a dict maps tags to data, key ``"*"`` = the rest. With no condition at all:
        Dirichlet with ``exact`` (or 0) on the whole boundary (heat: with ``exact`` only if it
        depends on ``t``).
    robin : [alpha, g] or dict of them, optional
        ``du/dn + alpha u = g``.
    exact : str, optional
        Exact solution, for default data and ``info["true_err"]``. Heat: a function of x and
        ``t`` (its value at ``t = time`` is compared), or of x alone, the solution at the final
        time.
    velocity : list of str or dict of them (Stokes)
        Velocity Dirichlet data on the whole boundary (default ``exact_velocity``).
    exact_velocity : list of str; exact_pressure : str (Stokes, optional)
    initial, time, dt, theta : heat data; ``initial`` defaults to ``exact`` at ``t = 0`` when
        that depends on ``t``; ``dt`` is the finest step (None = automatic, time / 64; the
        coarser solves take 4 and 16 times it);
        theta 0.5 = Crank-Nicolson. Source and boundary data may depend on ``t`` (Robin's alpha
        may not).
    degree : int, optional
        Lagrange degree ``q`` of the three solves (Stokes: of the velocity). None: automatic
        from 2.
    mesh_size : float, optional
        Mesh size ``h`` of the finest (reported) solve; the others have ``2h`` and ``4h``.
        None: automatic from 1/16 of the domain size.
    target_error : float
        The estimated max error of value and gradient to reach.
    max_dofs : int
        No refinement whose finest solve would have more unknowns (deterministic, unlike a
        time budget); at most :data:`DOFS_CEILING` unless ``SPHVERIFY_MAX_DOFS`` is larger.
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
        if self.kind == "heat" and not _positive(self.time):
            raise FEMError(f"a heat problem needs a positive 'time', got {self.time!r}")
        if self.kind == "heat" and self.initial is None and not _timed(self.exact):
            raise FEMError("a heat problem needs 'initial', or an 'exact' solution in x and t")
        if self.kind == "stokes" and self.velocity is None and self.exact_velocity is None:
            raise FEMError("a Stokes problem needs 'velocity' or 'exact_velocity'")
        if not (isinstance(self.theta, int | float) and 0.5 <= self.theta <= 1.0):
            raise FEMError(f"theta must be in [0.5, 1], got {self.theta!r}")
        if self.degree is not None and (not isinstance(self.degree, int)
                                        or isinstance(self.degree, bool) or self.degree < 1):
            raise FEMError(f"degree must be a positive integer or None, got {self.degree!r}")
        for name in ("mesh_size", "dt"):
            if getattr(self, name) is not None and not _positive(getattr(self, name)):
                raise FEMError(f"{name} must be positive or None, got {getattr(self, name)!r}")
        for name in ("target_error", "max_dofs"):
            if not _positive(getattr(self, name)):
                raise FEMError(f"{name} must be positive, got {getattr(self, name)!r}")
        ceiling = dofs_ceiling()
        if self.max_dofs > ceiling:
            raise FEMError(f"max_dofs = {self.max_dofs:.3g} is above the ceiling {ceiling:.3g} "
                           "(set the environment variable SPHVERIFY_MAX_DOFS to allow more)")
        if self.kind == "heat" and self.dt is not None and self.time / self.dt > MAX_STEPS:
            raise FEMError(f"time / dt = {self.time:g} / {self.dt:g} = "
                           f"{self.time / self.dt:.3g} time steps (limit {MAX_STEPS:.0e})")
        if self.domain["kind"] != "mesh":
            try:
                h, q = self.mesh_size or default_size(self.domain), self.degree or 2
                n = estimate_dofs(self, 4 * h, q, 2)
            except (KeyError, TypeError, ValueError, ZeroDivisionError) as exc:
                if isinstance(exc, FEMError):
                    raise
                raise FEMError(f"bad {self.domain['kind']} domain {self.domain!r}: "
                               f"{_one_line(exc)}") from None
            check_dofs(self, n, h, q)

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


def _timed(text) -> bool:
    """Whether an expression text names the time t (parsed, never evaluated)."""
    if not isinstance(text, str):
        return False
    try:
        return _TIME in parse_expression(text, 3, time=True).free_symbols
    except FieldError:
        return False


def dofs_ceiling() -> int:
    """:data:`DOFS_CEILING`, or the integer in ``SPHVERIFY_MAX_DOFS`` when that is larger."""
    text = os.environ.get("SPHVERIFY_MAX_DOFS", "")
    try:
        return max(DOFS_CEILING, int(float(text))) if text else DOFS_CEILING
    except (ValueError, OverflowError):
        raise FEMError(f"SPHVERIFY_MAX_DOFS must be a number, got {text!r}") from None


# ---------------------------------------------------------------------------------------------
# expressions
# ---------------------------------------------------------------------------------------------

def _sym(text, dim: int, time: bool = False) -> sympy.Expr:
    """Parse a data string (a number is accepted too) with the package's safe parser; ``time``:
    the expression may name ``t``."""
    if isinstance(text, int | float) and not isinstance(text, bool):
        text = repr(float(text))
    try:
        return parse_expression(text, dim, time=time)
    except FieldError as exc:
        raise FEMError(str(exc)) from None


def _fn(expr: sympy.Expr, dim: int, what: str) -> Callable[..., np.ndarray]:
    """Compile an expression to ``g(x, t=0)`` for coordinates x of shape (dim, ...).

    A value that is NaN, infinite or complex where it is sampled raises FEMError naming
    ``what`` (the data key and its text) and the first such point.
    """
    g = sympy.lambdify((*_SYMBOLS[:dim], _TIME), expr, modules="numpy")

    def call(x: np.ndarray, t: float = 0.0) -> np.ndarray:
        with np.errstate(all="ignore"):
            v = np.asarray(g(*x[:dim], t))
        if np.iscomplexobj(v):
            v = np.where(v.imag == 0, v.real, np.nan)
        v = np.broadcast_to(v.astype(np.float64), x.shape[1:])
        bad = ~np.isfinite(v)
        if bad.any():
            i = tuple(np.argwhere(bad)[0])
            at = ", ".join(f"{c:.6g}" for c in x[(slice(0, dim), *i)])
            when = f", t = {t:.6g}" if _TIME in expr.free_symbols else ""
            raise FEMError(f"{what} is not a finite real number at x = ({at}){when}")
        return v

    return call


def _data_fn(text, dim: int, what: str, time: bool = False) -> Callable[..., np.ndarray]:
    """:func:`_fn` of a data text, labelled ``what = 'text'``."""
    shown = text if len(str(text)) <= 60 else str(text)[:57] + "..."
    return _fn(_sym(text, dim, time), dim, f"{what} = {shown!r}")


def _laplacian(expr: sympy.Expr, dim: int) -> sympy.Expr:
    return sum(sympy.diff(expr, s, 2) for s in _SYMBOLS[:dim])


@dataclass
class _Data:
    """The compiled expressions of a problem in dimension dim; every callable is ``g(x, t=0)``.

    Heat: ``exact`` is the AnalyticField at the final time; the default source of an ``exact``
    in x and t is ``u_t - lap u`` and its default initial value ``u(x, 0)``.
    """

    dim: int
    f: list  # one callable per component
    exact: AnalyticField | None = None
    exact_pressure: AnalyticField | None = None
    initial: Callable | None = None
    final_time: float = 0.0
    timed: bool = False  # the source depends on t

    @classmethod
    def build(cls, problem: ReferenceProblem, dim: int) -> _Data:
        heat = problem.kind == "heat"
        final = float(problem.time) if heat else 0.0
        exact = problem.exact_velocity if problem.kind == "stokes" else problem.exact
        field = _analytic(exact, dim, final if heat else None)
        pressure = _analytic(problem.exact_pressure, dim)
        ncomp = dim if problem.kind == "stokes" else 1
        if problem.f is not None:
            texts = problem.f if isinstance(problem.f, list) else [problem.f]
            if len(texts) != ncomp:
                raise FEMError(f"f needs {ncomp} component(s), got {len(texts)}")
            f = [_sym(t, dim, heat) for t in texts]
            labels = [f"f = {t!r}" for t in texts]
        elif field is not None and (not heat or _timed(problem.exact)):
            f = _source_of_exact(problem, dim)
            labels = ["the source from exact"] * ncomp
        else:
            f, labels = [sympy.Integer(0)] * ncomp, ["f"] * ncomp
        initial = None
        if heat:
            text = problem.initial if problem.initial is not None else problem.exact
            what = "initial" if problem.initial is not None else "exact at t = 0"
            initial = _fn(_sym(text, dim, True).subs(_TIME, 0), dim, f"{what} = {text!r}")
        return cls(dim, [_fn(e, dim, w) for e, w in zip(f, labels, strict=True)], field,
                   pressure, initial, final, any(_TIME in e.free_symbols for e in f))

    def source_at_final_time(self) -> list[Callable]:
        """The source components as ``g(x)`` at the final time (0 for steady problems)."""
        return [lambda x, fc=fc: fc(x, self.final_time) for fc in self.f]


def _source_of_exact(problem: ReferenceProblem, dim: int) -> list[sympy.Expr]:
    """The source an exact solution makes: -lap u (Poisson), -lap v_c + d_c p (Stokes, p = 0
    without ``exact_pressure``), u_t - lap u (heat), one expression per component."""
    heat, stokes = problem.kind == "heat", problem.kind == "stokes"
    texts = problem.exact_velocity if stokes else [problem.exact]
    u = [_sym(t, dim, heat) for t in texts]
    p = _sym(problem.exact_pressure, dim) if problem.exact_pressure is not None else 0
    return [-_laplacian(u[c], dim) + (sympy.diff(p, _SYMBOLS[c]) if stokes else 0)
            + (sympy.diff(u[c], _TIME) if heat else 0) for c in range(len(u))]


def _analytic(text, dim: int, t: float | None = None) -> AnalyticField | None:
    if text is None:
        return None
    try:
        return AnalyticField.from_text(text, dim, t=t)
    except FieldError as exc:
        raise FEMError(str(exc)) from None


# ---------------------------------------------------------------------------------------------
# meshes
# ---------------------------------------------------------------------------------------------

def domain_size(domain: dict) -> float:
    """Characteristic length: smallest side, radius, ring width, 1 (L-shape); a mesh file: four
    times its longest edge (so that the default sequence starts from the file's own mesh)."""
    kind = domain["kind"]
    if kind in ("rectangle", "box", "interval"):
        return float(np.min(np.ptp(_bounds(domain), axis=1)))
    if kind in ("disc", "ball"):
        return float(domain["radius"])
    if kind == "annulus":
        return float(domain["outer"] - domain["inner"])
    if kind == "lshape":
        return 1.0
    return 4.0 * _read_mesh(domain).param()


def default_size(domain: dict) -> float:
    """The automatic mesh size of the finest solve: 1/16 of :func:`domain_size` (the coarsest
    of the three meshes then has 1/4 of it)."""
    return domain_size(domain) / 16.0


def build_mesh(domain: dict, h: float | None = None, halvings: int = 0):
    """Mesh of a domain with its boundary tags, element size about ``h``, refined ``halvings``
    times by halving its resolution (so that meshes of one ``h`` are nested and exactly 2, 4,
    ... times finer).

    Default ``h`` is ``domain_size / 8`` (a mesh file: as it is); rectangle, box, interval and
    L-shape are structured with cells of side ``h`` or less. The disc (``MeshTri2.init_circle``),
    ball (``MeshTet2.init_ball``) and annulus (a polar mesh) are isoparametric P2 meshes with the
    boundary edge nodes on the circles / sphere. A mesh file is refined uniformly
    ``ceil(log2(h_file / h))`` times (h_file: its longest edge); a refined curved (triangle6)
    file mesh keeps straight new edges.

    Raises
    ------
    FEMError
        Bad domain data, or a mesh file that is too large, that meshio cannot read, that is not
        a simplex mesh, or that has no boundary facets.
    """
    if domain.get("kind") not in _BUILDERS:
        raise FEMError(f"unknown domain kind {domain.get('kind')!r}; valid: {', '.join(DOMAINS)}")
    try:
        if h is None and domain["kind"] != "mesh":
            h = domain_size(domain) / 8.0
        return _BUILDERS[domain["kind"]](domain, _resolution(domain, h, halvings))
    except (KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, FEMError):
            raise
        raise FEMError(f"bad {domain['kind']} domain {domain!r}: {_one_line(exc)}") from None


def _resolution(domain: dict, h: float | None, halvings: int):
    """The integer resolution a builder takes, from the size h, then halved ``halvings`` times:
    cells per axis (rectangle, box, interval), cells per unit side (L-shape), (radial, angular)
    cells (annulus), refinement levels (disc, ball, mesh file)."""
    kind, twice = domain["kind"], 2 ** halvings
    if kind in ("disc", "ball") and not _positive(float(domain["radius"])):
        raise FEMError(f"{kind} radius must be positive, got {domain['radius']!r}")
    if kind in ("rectangle", "box", "interval"):
        return [max(1, math.ceil((hi - lo) / h - 1e-9)) * twice for lo, hi in _bounds(domain)]
    if kind == "lshape":
        return max(1, math.ceil(1 / h - 1e-9)) * twice
    if kind == "disc":  # init_circle(n): h = 1.77 2^-n
        return max(1, math.ceil(math.log2(1.8 * float(domain["radius"]) / h))) + halvings
    if kind == "ball":  # 4096 tets at h = R/8
        return max(1, 3 + math.ceil(math.log2(float(domain["radius"]) / (8 * h)) - 1e-9)) \
            + halvings
    if kind == "annulus":
        r0, r1 = float(domain["inner"]), float(domain["outer"])
        if not 0 < r0 < r1:
            raise FEMError(f"annulus needs 0 < inner < outer, got {r0}, {r1}")
        return (max(1, math.ceil((r1 - r0) / h)) * twice,
                max(8, math.ceil(2 * np.pi * r1 / h)) * twice)
    param = _read_mesh(domain).param()
    return (0 if h is None else max(0, math.ceil(math.log2(param / h) - 1e-9))) + halvings


def _bounds(domain: dict) -> np.ndarray:
    b = np.array(domain["bounds"], dtype=np.float64).reshape(-1, 2)
    if not (np.isfinite(b).all() and (b[:, 1] > b[:, 0]).all()):
        raise FEMError(f"bounds must be increasing pairs, got {domain['bounds']!r}")
    return b


def _rectangle(domain, n):
    b = _bounds(domain)
    return MeshTri1.init_tensor(*(np.linspace(lo, hi, m + 1) for (lo, hi), m in zip(b, n))
                                ).with_defaults()


def _box(domain, n):
    b = _bounds(domain)
    return MeshTet1.init_tensor(*(np.linspace(lo, hi, m + 1) for (lo, hi), m in zip(b, n))
                                ).with_defaults()


def _interval(domain, n):
    (a, b), = _bounds(domain)
    m = MeshLine(np.linspace(a, b, n[0] + 1))
    return m.with_boundaries({"left": lambda x: x[0] < 0.5 * (a + b),
                              "right": lambda x: x[0] > 0.5 * (a + b)})


def _disc(domain, nref):
    c, radius = np.array(domain["center"], dtype=np.float64), float(domain["radius"])
    m = MeshTri2.init_circle(nref)
    m = replace(m, doflocs=c[:, None] + radius * m.doflocs)
    bf = m.boundary_facets()
    upper = m.p[1, m.facets[:, bf]].mean(axis=0) >= c[1]
    return replace(m, _boundaries={"outer": bf, "upper": bf[upper], "lower": bf[~upper]})


def _ball(domain, nref):
    c, radius = np.array(domain["center"], dtype=np.float64), float(domain["radius"])
    m = MeshTet2.init_ball(nref)
    m = replace(m, doflocs=c[:, None] + radius * m.doflocs)
    return replace(m, _boundaries={"outer": m.boundary_facets()})


def _annulus(domain, n):
    c = np.array(domain["center"], dtype=np.float64)
    r0, r1 = float(domain["inner"]), float(domain["outer"])
    nr, nth = n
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


def _lshape(domain, m):
    axis = np.linspace(-1.0, 1.0, 2 * m + 1)  # a node at 0
    mesh = MeshTri1.init_tensor(axis, axis)
    centroid = mesh.p[:, mesh.t].mean(axis=1)
    mesh = mesh.remove_elements(np.flatnonzero((centroid[0] > 0) & (centroid[1] < 0)))
    bf = mesh.boundary_facets()
    x, y = mesh.p[:, mesh.facets[:, bf]].mean(axis=1)
    corner = ((np.abs(y) < 1e-12) & (x > 0)) | ((np.abs(x) < 1e-12) & (y < 0))
    return mesh.with_boundaries({"reentrant": bf[corner], "outer": bf[~corner]})


def _read_mesh(domain: dict):
    """The checked skfem mesh of a domain's mesh file, read once per file version: a scene's
    validation, its geometry, its reference checks and the solve each ask for it, and every
    ask read and checked the file again."""
    path = Path(domain["file"])
    try:
        info = path.stat()
        regular = path.is_file()
    except OSError as exc:
        raise FEMError(f"cannot read mesh file {path}: {_one_line(exc)}") from None
    if not regular:
        raise FEMError(f"mesh file {path} is not a regular file")
    if info.st_size > MAX_MESH_BYTES:
        raise FEMError(f"mesh file {path} has {info.st_size / 1e6:.0f} MB (limit "
                       f"{MAX_MESH_BYTES / 1e6:.0f} MB); not read")
    return _mesh_file_version(path, info.st_mtime_ns, info.st_size)


@functools.lru_cache(maxsize=8)
def _mesh_file_version(path: Path, mtime_ns: int, size: int):
    """:func:`_read_mesh`'s reading and checks, for one version (time, size) of the file."""
    try:
        with meshio_quietly():
            raw = meshio.read(path)
            m = from_meshio(raw)
    except PathError as exc:
        raise FEMError(f"cannot read mesh file {path}: {exc}") from None
    if type(m) not in FAMILY:
        raise FEMError(f"mesh file {path}: {type(m).__name__} is not supported (simplex "
                       "meshes: line, triangle, triangle6, tetra)")
    dropped = np.asarray(raw.points, float)[:, m.dim():]     # skfem keeps the first dim axes
    if dropped.size and np.isfinite(dropped).all() and np.ptp(dropped, axis=0).max() > 1e-12 * (
            1.0 + np.abs(raw.points).max()):
        axis = "xyz"[m.dim() + int(np.argmax(np.ptp(dropped, axis=0)))]
        where = "on one line" if m.dim() == 1 else "in one plane"
        raise FEMError(f"mesh file {path}: its {m.dim()}-D cells do not lie {where} (the "
                       f"nodes' {axis} varies): a surface or curve in space bounds no domain")
    if not np.isfinite(m.p).all():
        raise FEMError(f"mesh file {path}: a node's coordinates are not finite numbers")
    _check_connectivity(m, path)
    flat = np.flatnonzero(~_proper(m))
    if flat.size:
        what = {1: "length", 2: "area", 3: "volume"}[m.dim()]
        raise FEMError(f"mesh file {path}: {flat.size} element(s) of zero {what} (the first: "
                       f"element {flat[0]}, nodes {m.t[:m.dim() + 1, flat[0]].tolist()}); "
                       "a degenerate mesh bounds no domain")
    if m.boundary_facets().size == 0:
        raise FEMError(f"mesh file {path} has no boundary facets (a closed surface?)")
    _check_overlap(m, path)
    return m


def _check_connectivity(m, path) -> None:
    """Refuse (FEMError) elements that name a node the file does not have, and nodes that
    belong to no element (each would be an equation without a term: a singular stiffness
    matrix)."""
    n, t = m.p.shape[1], m.t[:m.dim() + 1]
    outside = (t < 0) | (t >= n)
    if outside.any():
        e = int(np.flatnonzero(outside.any(axis=0))[0])
        raise FEMError(f"mesh file {path}: element {e} refers to node {int(t[outside][0])}, "
                       f"and the file has {n} nodes")
    used = np.zeros(n, bool)
    used[t.ravel()] = True
    if isinstance(m, (MeshTri2, MeshTet2)):     # the midpoint nodes follow the vertices
        used[m.nvertices:] = True
    if not used.all():
        k = int(np.flatnonzero(~used)[0])
        raise FEMError(f"mesh file {path}: {int((~used).sum())} node(s) belong to no element "
                       f"(the first: node {k} at {np.round(m.p[:, k], 6).tolist()}); remove "
                       "them")


def _check_overlap(m, path, tol: float = 1e-8) -> None:
    """Refuse (FEMError) elements that overlap or repeat: their measures add up to more than
    the boundary encloses. The boundary is the facets that one element alone has, each oriented
    by its element (the side of its opposite vertex), and the measure it encloses is, by the
    divergence theorem, sum_f s_f det(v_f,1, ..., v_f,d) / d! over them (the signed cones from
    the nodes' centroid); a conforming mesh without overlaps has exactly its elements' sum,
    to round-off, holes and several pieces included. The assembly would count an overlap twice
    and solve another problem without a word."""
    d = m.dim()
    t = m.t[:d + 1]
    p = m.p - m.p.mean(axis=1, keepdims=True)
    facets = np.concatenate([np.delete(t, j, axis=0) for j in range(d + 1)], axis=1)
    opposite = np.concatenate(list(t))
    _, at, count = np.unique(np.sort(facets, axis=0), axis=1, return_inverse=True,
                             return_counts=True)
    alone = count[at.ravel()] == 1
    v, w = p[:, facets[:, alone]], p[:, opposite[alone]]       # (dim, d, nb), (dim, nb)
    side = np.sign(np.linalg.det(np.moveaxis(v - w[:, None, :], -1, 0)))
    enclosed = float(np.sum(side * np.linalg.det(np.moveaxis(v, -1, 0)))) / math.factorial(d)
    cells = p[:, t]
    total = float(np.abs(np.linalg.det(np.moveaxis(cells[:, 1:] - cells[:, :1], -1, 0))).sum()
                  ) / math.factorial(d)
    if abs(total - enclosed) > tol * total:
        what = {1: "length", 2: "area", 3: "volume"}[d]
        raise FEMError(f"mesh file {path}: its elements' {what} {total:.6g} exceeds the "
                       f"{enclosed:.6g} their boundary encloses: elements overlap or repeat")


def _proper(m, tol: float = 1e-10) -> np.ndarray:
    """Per element of a simplex mesh: whether its measure |det(p_1 - p_0, ..., p_d - p_0)| / d!
    exceeds ``tol`` L^d / d!, L its longest edge from p_0 (a repeated node, or nodes on one
    line or plane, give 0; a sliver of aspect ratio beyond 1 / tol is refused with them)."""
    d = m.dim()
    v = m.p[:, m.t[:d + 1]]                       # (d, d + 1, elements)
    edges = np.moveaxis(v[:, 1:] - v[:, :1], -1, 0)   # (elements, d, d)
    longest = np.linalg.norm(edges, axis=1).max(axis=1)
    return np.abs(np.linalg.det(edges)) > tol * longest**d


def _mesh_file(domain, refinements):
    return _read_mesh(domain).refined(refinements)


_BUILDERS = {"rectangle": _rectangle, "box": _box, "interval": _interval, "disc": _disc,
             "ball": _ball, "annulus": _annulus, "lshape": _lshape, "mesh": _mesh_file}


def estimate_dofs(problem: ReferenceProblem, h: float, degree: int, halvings: int,
                  mesh=None) -> int:
    """Unknowns of the solve of degree ``degree`` on the mesh of size ``h`` refined ``halvings``
    times (as :func:`build_mesh` makes it), from the resolution alone, nothing built: exact for
    the structured domains, within ~25 % for the disc, ball and annulus; a mesh file needs its
    unrefined ``mesh``.

    Scalar P_q dofs: ``prod(q n_i + 1)`` on an n_1 x ... grid, ``q^2 / 2`` per triangle and
    ``1.25 q^3 / 6`` per tetrahedron elsewhere; Stokes: ``dim N_q + N_(q-1)``.
    """
    domain, kind = problem.domain, problem.domain["kind"]
    res = _resolution(domain, h, halvings) if kind != "mesh" else None

    def scalar(q: int) -> float:
        if kind in ("rectangle", "box", "interval"):
            return float(np.prod([q * n + 1.0 for n in res]))
        if kind == "lshape":
            return (2.0 * q * res + 1) ** 2 - (q * res) ** 2
        if kind == "disc":
            return q * q * 4.0 ** (res + 1) / 2 + q * 2.0 ** (res + 1) + 1
        if kind == "ball":
            return 1.25 * q ** 3 * 8.0 ** (res + 1) / 6
        if kind == "annulus":
            return (q * res[0] + 1.0) * q * res[1]
        levels = max(0, math.ceil(math.log2(mesh.param() / h) - 1e-9)) + halvings
        d = mesh.dim()
        per = {1: q, 2: q * q / 2, 3: 1.25 * q ** 3 / 6}[d]
        return per * mesh.nelements * 2.0 ** (d * levels) + q + 1

    dim = {"interval": 1, "box": 3, "ball": 3}.get(kind, mesh.dim() if mesh is not None else 2)
    if problem.kind == "stokes":
        return int(dim * scalar(degree) + (scalar(degree - 1) if degree > 1 else 0))
    return int(scalar(degree))


def check_dofs(problem: ReferenceProblem, n: int, h: float, degree: int) -> None:
    """Refuse (FEMError, one line) a finest solve of about ``n`` unknowns above max_dofs."""
    if n > problem.max_dofs:
        size = f"mesh_size = {h:.3g}" if problem.mesh_size is not None else \
            f"the automatic mesh_size {h:.3g}"
        raise FEMError(f"{size} with degree {degree} on the {problem.domain['kind']} needs about "
                       f"{n:.3g} unknowns (max_dofs = {problem.max_dofs:.3g}): coarsen mesh_size"
                       " or raise max_dofs")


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


def _load(basis, fn: Callable):
    return LinearForm(lambda v, w: fn(w.x) * v).assemble(basis)


def _solve_spd(A, b, D, x) -> np.ndarray:
    """Solve with the Dirichlet dofs D eliminated: SuperLU up to DIRECT_MAX unknowns, else CG
    preconditioned by a pyamg smoothed-aggregation V-cycle (Vanek, Mandel & Brezina 1996) to
    relative residual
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


def _intorder(mesh, degree: int) -> int:
    """Quadrature order: 2q integrates the stiffness of an affine P_q mesh exactly (and the load
    to O(h^(2q+1))); an isoparametric mesh's rational integrands take 2q + 2. (2q + 2 on a fine
    P2 tetrahedral mesh held 1.5 GB of basis values.)"""
    return 2 * degree + (0 if mesh.affine else 2)


EXPRESSION_KEYS = ("f", "dirichlet", "neumann", "robin", "exact", "velocity", "exact_velocity",
                   "exact_pressure", "initial")


def check_problem(problem: ReferenceProblem) -> None:
    """Refuse now, in one FEMError line, what the solve would refuse only when it runs: an
    expression that does not parse, a boundary tag the domain's mesh does not have, boundary
    facets no condition covers, a degree the mesh family has no element of. Builds the
    domain's coarsest mesh (a mesh file as it is) and parses the data; solves nothing."""
    mesh = build_mesh(problem.domain)
    dim, stokes = mesh.dim(), problem.kind == "stokes"

    def parse(value, key: str) -> None:
        if isinstance(value, dict):
            for tag, v in value.items():
                parse(v, f"{key}.{tag}")
        elif isinstance(value, list | tuple):
            for v in value:
                parse(v, key)
        elif value is not None:
            try:
                _sym(value, dim, time=problem.kind == "heat")
            except FEMError as exc:
                raise FEMError(f"{key}: {exc}") from None

    for key in EXPRESSION_KEYS:
        parse(getattr(problem, key), key)
    if problem.degree is not None:
        _element(mesh, problem.degree)
        if stokes:
            _element(mesh, problem.degree - 1)
    velocity = problem.velocity if problem.velocity is not None else problem.exact_velocity
    _conditions(mesh, {"dirichlet": velocity} if stokes else _scalar_specs(problem))
    if not stokes:
        _check_robin(problem, mesh)
    _check_balance(problem, mesh)
    _check_exact(problem, mesh)


EXACT_TOL = 1e-8   # relative mismatch of f and the exact solution's source, far above round-off


def _check_exact(problem: ReferenceProblem, mesh) -> None:
    """Refuse (FEMError) an ``exact`` solution that does not solve the problem's own source:
    f against -lap u (Stokes: -lap v + grad p with ``exact_pressure``, and div v = 0; heat:
    u_t - lap u at t = 0 and at the final time), at the centroids of the coarsest mesh's
    elements, where a corner singularity of the exact solution (r^(2/3) at the L-shape's
    re-entrant corner) is not sampled. The solve uses f, and ``exact`` only to report the
    reference's true error, so a mismatch would report the error of another problem. Relative
    to the largest |f| and |source| there, and to max |u| over the domain's size squared."""
    stokes, heat = problem.kind == "stokes", problem.kind == "heat"
    exact = problem.exact_velocity if stokes else problem.exact
    if problem.f is None or exact is None or (heat and not _timed(problem.exact)):
        return
    dim = mesh.dim()
    x = mesh.p[:, mesh.t].mean(axis=1)
    times = (0.0, float(problem.time)) if heat else (0.0,)
    texts = problem.f if isinstance(problem.f, list) else [problem.f]
    source = _source_of_exact(problem, dim)
    checks = [(f"f[{c}]" if len(texts) > 1 else "f", _sym(t, dim, heat), e)
              for c, (t, e) in enumerate(zip(texts, source))]
    if stokes:
        div = sum(sympy.diff(_sym(v, dim), _SYMBOLS[c]) for c, v in enumerate(exact))
        checks.append(("div exact_velocity", sympy.Integer(0), div))
    if stokes and problem.exact_pressure is None:
        checks = checks[-1:]            # without the pressure the momentum source is unknown
    size = domain_size(problem.domain)
    solution = [_fn(_sym(e, dim, heat), dim, "exact")
                for e in (exact if isinstance(exact, list) else [exact])]
    largest = {t: max(np.abs(np.broadcast_to(g(x, t), x.shape[1:])).max() for g in solution)
               for t in times}
    for what, given, made in checks:
        for t in times:
            a = np.broadcast_to(_fn(given, dim, what)(x, t), x.shape[1:])
            b = np.broadcast_to(_fn(made, dim, "the source from exact")(x, t), x.shape[1:])
            scale = max(np.abs(a).max(), np.abs(b).max(), largest[t] / size**2)
            gap = np.abs(a - b)
            if gap.max() > EXACT_TOL * scale:
                i = int(np.argmax(gap))
                at = ", ".join(f"{c:.3g}" for c in x[:, i])
                when = f" at t = {t:g}" if heat else ""
                raise FEMError(f"exact does not solve the problem: {what} = {a[i]:.6g} but "
                               f"the exact solution gives {b[i]:.6g} at ({at}){when}")


def _check_robin(problem: ReferenceProblem, mesh) -> None:
    """Refuse (FEMError) a Robin coefficient alpha (du/dn + alpha u = g) that is negative
    somewhere on its walls, sampled at their quadrature points: the form is then not coercive
    and the solve may be singular (a Steklov eigenvalue) or grow in time; and one that is 0 on
    every Robin wall of a problem without Dirichlet data: that is a pure Neumann problem, whose
    mean value nothing fixes (the solve returned 1e14 for du/dn = 1)."""
    specs = _scalar_specs(problem)
    if specs["robin"] is None:
        return
    elem, dim, largest = _element(mesh, 2), mesh.dim(), 0.0
    for kind, facets, spec in _conditions(mesh, specs):
        if kind != "robin":
            continue
        if not isinstance(spec, list | tuple) or len(spec) != 2:
            raise FEMError(f"robin data must be a pair [alpha, g], got {spec!r}")
        x = np.asarray(FacetBasis(mesh, elem, facets=facets, intorder=4).global_coordinates())
        alpha = np.broadcast_to(_data_fn(spec[0], dim, "robin alpha")(x, 0.0), x.shape[1:])
        if alpha.min() < 0:
            raise FEMError(f"robin alpha = {spec[0]!r} is negative on its wall (down to "
                           f"{alpha.min():.3g}): du/dn + alpha u = g needs alpha >= 0")
        largest = max(largest, float(alpha.max()))
    if largest == 0 and specs["dirichlet"] is None:
        raise FEMError("robin alpha is 0 on every Robin wall and no wall has Dirichlet data: "
                       "that is a pure Neumann problem (give its data as neumann)")


BALANCE_TOL = 1e-6   # relative imbalance of the data, far above its quadrature's error
ROUNDOFF = 1e-12     # an imbalance below this share of the data's inside scale is round-off


def _inside_scale(mesh, specs: dict, data, stokes: bool) -> float:
    """The flux that data of their size inside the domain would carry: max |data| at the
    element centroids (the velocity's components; f and the Neumann data) times the boundary's
    measure. Data that vanish on the walls up to round-off (sin(pi x) on x = 1) have an
    imbalance and an absolute integral of 1e-17 alike, and only this scale tells them apart."""
    x, dim = mesh.p[:, mesh.t].mean(axis=1), mesh.dim()
    texts = []

    def collect(spec):
        if isinstance(spec, dict):
            for v in spec.values():
                collect(v)
        elif isinstance(spec, list | tuple):
            for v in spec:
                collect(v)
        elif spec is not None:
            texts.append(spec)

    collect(specs["dirichlet"] if stokes else specs["neumann"])
    values = [np.abs(np.broadcast_to(_data_fn(t, dim, "data")(x, 0.0), x.shape[1:])).max()
              for t in texts]
    if not stokes:
        values.append(np.abs(np.broadcast_to(data.f[0](x, 0.0), x.shape[1:])).max())
    boundary = Functional(lambda w: 1.0 + 0.0 * w.x[0]).assemble(
        FacetBasis(mesh, _element(mesh, 1)))
    return float(max(values, default=0.0) * boundary)


def _check_balance(problem: ReferenceProblem, mesh) -> None:
    """Refuse (FEMError) data that admit no solution by the divergence theorem: pure Neumann
    data of -lap u = f with du/dn = g everywhere need int f dx + oint g ds = 0, Stokes velocity
    data need oint v.n ds = 0 (div v = 0). The solve would otherwise absorb the imbalance (into
    a constant source by the mean-value constraint; into a velocity that is not divergence-free)
    and return the solution of another problem. The integrals by Gauss quadrature of order 8
    (its error ~1e-12 relative for smooth data) on the coarsest mesh and on the mesh twice as
    fine. A curved wall's mesh has an imbalance of its own, its geometric error (9e-6 relative
    on the coarsest ball for balanced data), which falls as the mesh is refined; one that is
    above BALANCE_TOL times the integral of the absolute values on the finer mesh and has not
    fallen by half is in the data."""
    stokes = problem.kind == "stokes"
    specs = ({"dirichlet": problem.velocity if problem.velocity is not None
              else problem.exact_velocity} if stokes else _scalar_specs(problem))
    if problem.kind == "heat" or not stokes and (specs["dirichlet"] is not None
                                                 or specs["robin"] is not None):
        return
    data = _Data.build(problem, mesh.dim())

    def steady(fn: Callable) -> Callable:
        return lambda w: fn(w.x, 0.0)

    def flux(fns: list[Callable]) -> Callable:
        return lambda w: sum(fn(w.x, 0.0) * w.n[k] for k, fn in enumerate(fns))

    def magnitude(form: Callable) -> Callable:
        return lambda w: np.abs(form(w))

    def integrals(m) -> tuple[float, float]:
        """(the signed integral, the integral of its absolute value) on the mesh ``m``."""
        elem, dim = _element(m, 2), m.dim()
        parts = [] if stokes else [(Basis(m, elem, intorder=8), steady(data.f[0]))]
        for kind, facets, spec in _conditions(m, specs):
            fb = FacetBasis(m, elem, facets=facets, intorder=8)
            parts.append((fb, flux([_data_fn(c, dim, "velocity") for c in spec]) if stokes
                          else steady(_data_fn(spec, dim, kind))))
        return (sum(Functional(form).assemble(b) for b, form in parts),
                sum(Functional(magnitude(form)).assemble(b) for b, form in parts))

    coarse, _ = integrals(mesh)
    total, size = integrals(build_mesh(problem.domain, halvings=1))
    if abs(total) > max(BALANCE_TOL * size, ROUNDOFF * _inside_scale(mesh, specs, data, stokes)) \
            and abs(total) > 0.5 * abs(coarse):
        law = ("Stokes velocity data must carry no net flux, oint v.n ds = 0 (div v = 0)"
               if stokes else "pure Neumann data must balance, int f dx + oint g ds = 0 (the "
               "divergence theorem for -lap u = f, du/dn = g)")
        raise FEMError(f"{law}; here it is {total:.4g} (of {size:.4g} in absolute value), and "
                       "it does not fall as the mesh is refined: no solution exists")


def _scalar_specs(problem: ReferenceProblem) -> dict:
    """The boundary data of a scalar problem by kind; with none given, Dirichlet with exact (or
    0; heat: an exact without t is u(T) only, not boundary data)."""
    specs = {"dirichlet": problem.dirichlet, "neumann": problem.neumann, "robin": problem.robin}
    if all(s is None for s in specs.values()):
        heat = problem.kind == "heat"
        use_exact = problem.exact is not None and (not heat or _timed(problem.exact))
        specs["dirichlet"] = problem.exact if use_exact else "0"
    return specs


def singularities(problem: ReferenceProblem, mesh) -> tuple[float, np.ndarray]:
    """The corner and junction singularities of a 2-D problem on ``mesh``
    (:mod:`sphverify.references.corners`): the smallest exponent below 1 (inf if there is none)
    and the points where one below 1 is, shape (m, dim). 1-D and 3-D are not analysed (the
    built-in box and ball have no singular edge or corner)."""
    none = (math.inf, np.zeros((0, mesh.dim())))
    if mesh.dim() != 2:
        return none
    stokes = problem.kind == "stokes"
    velocity = problem.velocity if problem.velocity is not None else problem.exact_velocity
    conditions = _conditions(mesh, {"dirichlet": velocity} if stokes else _scalar_specs(problem))
    kind = np.full(mesh.facets.shape[1], -1)
    which = np.full(mesh.facets.shape[1], -1)
    for i, (name, facets, _) in enumerate(conditions):
        kind[facets], which[facets] = name == "dirichlet", i
    vertices, facets, omega = corners.boundary_vertices(mesh)
    found = {}
    for v, (fa, fb), w in zip(vertices, facets, omega, strict=True):
        a, b = which[fa], which[fb]
        if a != b and kind[fa] == kind[fb] == 1 and _jump(problem, conditions, a, b,
                                                           mesh.p[:, v]):
            found[v] = 0.0
            continue
        lam = (corners.stokes_exponent(w) if stokes else
               corners.laplace_exponent(w, bool(kind[fa] != kind[fb])))
        if lam < 1 - LAMBDA_TOL:
            found[v] = lam
    if not found:
        return none
    return min(found.values()), mesh.p[:, sorted(found)].T.copy()


def _jump(problem, conditions, a: int, b: int, x: np.ndarray) -> bool:
    """Whether the Dirichlet data of conditions a and b differ at the point x (at the final
    time for heat data)."""
    t = float(problem.time) if problem.kind == "heat" else 0.0
    heat, dim = problem.kind == "heat", len(x)
    values = []
    for i in (a, b):
        spec = conditions[i][2]
        texts = spec if isinstance(spec, list | tuple) else [spec]
        values.append(np.array([float(_data_fn(s, dim, "dirichlet", heat)(x[:, None], t)[0])
                                for s in texts]))
    return not np.allclose(values[0], values[1], rtol=1e-9, atol=1e-12)


def _scalar_system(problem: ReferenceProblem, data: _Data, mesh, degree: int):
    """The scalar problem on a mesh: (basis, A, load, D, boundary, robin, timed).

    A is the stiffness (+ Robin) matrix; ``load(t)`` the load vector (source + Neumann + Robin
    data) and ``boundary(t)`` a vector holding the Dirichlet values on the Dirichlet dofs D, both
    at time t; ``timed`` says whether any of them depends on t (heat data).
    """
    elem = _element(mesh, degree)
    intorder = _intorder(mesh, degree)
    basis = Basis(mesh, elem, intorder=intorder)
    A = _laplace.assemble(basis)
    heat = problem.kind == "heat"
    specs = _scalar_specs(problem)
    loads, values, D = [(basis, data.f[0])], [], [np.array([], int)]
    timed = data.timed
    for kind, facets, spec in _conditions(mesh, specs):
        if kind == "robin":
            if not isinstance(spec, list | tuple) or len(spec) != 2:
                raise FEMError(f"robin data must be a pair [alpha, g], got {spec!r}")
            fb = FacetBasis(mesh, elem, facets=facets, intorder=intorder)
            alpha = _data_fn(spec[0], data.dim, "robin alpha")
            A = A + BilinearForm(lambda u, v, w, a=alpha: a(w.x) * u * v).assemble(fb)
            spec = spec[1]
        timed = timed or heat and _timed(spec)
        fn = _data_fn(spec, data.dim, kind, heat)
        if kind == "dirichlet":
            dofs = basis.get_dofs(facets).all()
            values.append((dofs, fn))
            D.append(dofs)
        else:
            loads.append((FacetBasis(mesh, elem, facets=facets, intorder=intorder), fn))

    def load(t: float) -> np.ndarray:
        return sum(_load(b, lambda y, fn=fn: fn(y, t)) for b, fn in loads)

    def boundary(t: float) -> np.ndarray:
        x = np.zeros(basis.N)
        for dofs, fn in values:
            x[dofs] = fn(basis.doflocs[:, dofs], t)
        return x

    return (basis, A, load, np.unique(np.concatenate(D)), boundary, problem.robin is not None,
            timed)


def _solve_poisson(problem, data, mesh, degree, steps):
    basis, A, load, D, boundary, robin, _ = _scalar_system(problem, data, mesh, degree)
    b = load(0.0)
    if D.size or robin:
        return {"u": Discrete(basis, _solve_spd(A, b, D, boundary(0.0))[None])}
    # pure Neumann: constraint int u_h = int exact (or 0) by a Lagrange multiplier
    ones = _load(basis, lambda y: np.ones(y.shape[1:]))
    total = 0.0 if data.exact is None else _integrate(basis, fn=_as_fn(data.exact))
    K = bmat([[A, ones[:, None]], [ones[None, :], None]], "csc")
    u = spsolve(K, np.concatenate([b, [total]]))[:-1]
    return {"u": Discrete(basis, u[None])}


def _solve_heat(problem, data, mesh, degree, steps):
    """Theta scheme ``(M + theta dt A) u^{n+1} = (M - (1 - theta) dt A) u^n + dt (theta b^{n+1}
    + (1 - theta) b^n)`` with the Dirichlet values of t_{n+1}, ``steps`` steps of ``dt = time /
    steps``, factorised once; u_t(T) by BDF2 ``(3 u^N - 4 u^{N-1} + u^{N-2}) / (2 dt)``, stored
    as ``"ut"``."""
    basis, A, load, D, boundary, _, timed = _scalar_system(problem, data, mesh, degree)
    dt, theta = problem.time / steps, problem.theta
    M = _mass.assemble(basis)
    L, R = (M + theta * dt * A).tocsr(), (M - (1 - theta) * dt * A).tocsr()
    I = np.setdiff1d(np.arange(basis.N), D)
    lu = splu(L[I][:, I].tocsc(), permc_spec="MMD_AT_PLUS_A")
    L_ID = L[I][:, D]
    g, b_old = boundary(0.0), load(0.0)
    u = data.initial(basis.doflocs).copy()
    u[D] = g[D]
    history = [u]
    for n in range(steps):
        t = (n + 1) * dt
        b_new, g = (load(t), boundary(t)) if timed else (b_old, g)
        rhs = R @ history[-1] + dt * (theta * b_new + (1 - theta) * b_old)
        u = g.copy()
        u[I] = lu.solve(rhs[I] - L_ID @ g[D])
        history, b_old = history[-2:] + [u], b_new
    ut = (3 * history[2] - 4 * history[1] + history[0]) / (2 * dt)
    return {"u": Discrete(basis, u[None]), "ut": Discrete(basis, ut[None])}


def _solve_stokes(problem, data, mesh, degree, steps):
    """Taylor-Hood P_degree / P_(degree-1): ``[[A, -B^T], [-B, 0]] [u; p] = [f; 0]``, SuperLU,
    one pressure dof pinned and the mean then set to that of exact_pressure (or 0)."""
    if problem.neumann is not None or problem.robin is not None:
        raise FEMError("Stokes references take velocity Dirichlet data only")
    if degree < 2:
        raise FEMError("Taylor-Hood needs velocity degree >= 2")
    dim, elem = data.dim, _element(mesh, degree)
    intorder = _intorder(mesh, degree)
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
            fn = _data_fn(spec[c], dim, f"velocity[{c}]")
            x[comp[c][dofs]] = fn(sb.doflocs[:, dofs])
            D.append(comp[c][dofs])
    AII, bI, x, I = condense(K, rhs, x=x, D=np.unique(np.concatenate(D)))
    x[I] = spsolve(AII.tocsc(), bI)
    p = x[ub.N:]
    target = 0.0 if data.exact_pressure is None else _integrate(pb, fn=_as_fn(data.exact_pressure))
    p = p + (target - _integrate(pb, values=p)) / _integrate(pb)
    return {"u": Discrete(sb, np.array([x[comp[c]] for c in range(dim)])),
            "p": Discrete(pb, p[None])}


_SOLVERS = {"poisson": _solve_poisson, "stokes": _solve_stokes, "heat": _solve_heat}


def solve_discrete(problem: ReferenceProblem, mesh, degree: int, steps: int | None = None,
                   data: _Data | None = None) -> dict[str, Discrete]:
    """One finite-element solve of ``problem`` on ``mesh`` with Lagrange degree ``degree``; a
    heat problem takes ``steps`` time steps (default: that of the first finest solve).

    Returns
    -------
    dict
        ``"u"``: the solution (Stokes: the velocity components); ``"p"``: Stokes pressure;
        ``"ut"``: heat, the BDF2 time derivative at the final time.
    """
    data = data or _Data.build(problem, mesh.dim())
    FEMField.solves += 1
    if problem.kind == "heat" and steps is None:
        steps = _steps(problem, 2, 2)
    return _SOLVERS[problem.kind](problem, data, mesh, degree, steps)


def _steps(problem: ReferenceProblem, halvings: int, finest: int) -> int | None:
    """Time steps of the heat solve on the mesh refined ``halvings`` times, in a sequence whose
    finest mesh has ``finest`` halvings. dt shrinks like h^2 (4 times the steps per halving),
    so that the time error, O(dt^2) for Crank-Nicolson, is O(h^4) and the sequence converges
    at the spatial order (q + 1 <= 4): automatic dt: 4 steps on the first coarsest mesh; a given
    dt: the finest of each sequence has ``time / dt`` (rounded up to a multiple of 16, at least
    64), the others 1/4 and 1/16 of it."""
    if problem.kind != "heat":
        return None
    if problem.dt is None:
        return 4 * 4 ** halvings
    n = max(64, 16 * math.ceil(math.ceil(problem.time / problem.dt - 1e-9) / 16))
    return n // 4 ** (finest - halvings)


# ---------------------------------------------------------------------------------------------
# the field
# ---------------------------------------------------------------------------------------------

class FEMField:
    """A solved reference: the field protocol of ``sphverify`` plus ``ref_err``.

    ``levels`` holds the solutions on meshes h, 2h, 4h, finest (the reported one) first; each is
    a dict of :class:`Discrete` (``"u"``, and ``"p"`` / ``"ut"``). ``factors`` maps a quantity
    to the factor of the finest difference that estimates the reported solution's error
    (:mod:`sphverify.references.refestimate`). Derived quantities:

    * Poisson: ``laplacian = -f`` exactly; its ``ref_err`` is 0.
    * Stokes: components are the velocity; ``pressure`` is a FEMField of p (value, gradient).
      ``laplacian = grad p_h - f`` (momentum equation): it carries the error of the pressure
      gradient, O(h^(q-1)) for Taylor-Hood P_q/P_(q-1), far larger than the velocity error.
      ``divergence`` returns the exact 0; ``ref_err(x, "divergence")`` is ``|div u_h|`` of the
      reported solution.
    * Heat: ``laplacian = u_t - f`` with the BDF2 ``u_t`` at the final time (error O(dt^2) plus
      the spatial error of u_t).

    ``info`` describes the reported solution. ``n_outside_last`` counts the points of the last
    call that were outside a mesh (the largest count over the meshes that call used) and were
    extrapolated from the nearest element. Evaluation matrices are cached per point array
    (keyed by a hash of its bytes), so repeated calls on the same particles cost mat-vecs.
    """

    solves: int = 0  # class-level: number of discrete solves done (cache hits do none)
    MAX_CACHED = 12  # entries; at 1e6 points a P4 value+gradient entry is about 0.5 GB

    def __init__(self, kind: str, dim: int, levels: tuple[dict, ...], f: list | None = None,
                 info: dict | None = None, factors: dict | None = None):
        self.kind, self.dim, self.levels, self._f = kind, dim, levels, f or []
        self.info = info if info is not None else {}
        self.factors = {"far": {}, "near": {}} | {z: dict(v) for z, v in (factors or {}).items()}
        self.singular_points, self.near_radius = np.zeros((0, dim)), 0.0
        self.n_components = levels[0]["u"].dofs.shape[0]
        self.is_vector = kind == "stokes"
        self.n_outside_last = 0
        self._cache: OrderedDict = OrderedDict()  # point locations and evaluation matrices
        self._geometry: dict = {}  # pointeval.Geometry per mesh
        self.pressure = None
        if kind == "stokes":
            own = {z: {q: f[f"pressure_{q}"] for q in ("value", "gradient")
                       if f"pressure_{q}" in f} for z, f in self.factors.items()}
            self.pressure = self._sharing(FEMField(
                "pressure", dim, tuple({"u": lv["p"]} for lv in levels), factors=own))

    def _sharing(self, other: FEMField) -> FEMField:
        """``other`` with this field's caches (same meshes and bases)."""
        other._cache, other._geometry = self._cache, self._geometry
        return other

    def set_singular(self, points, radius: float) -> None:
        """Singular points (m, dim) and the radius of their zone, also for the pressure."""
        for f in (self, self.pressure) if self.pressure is not None else (self,):
            f.singular_points = np.asarray(points, dtype=np.float64).reshape(-1, self.dim)
            f.near_radius = float(radius)

    def near(self, x) -> np.ndarray:
        """Whether each point lies within ``near_radius`` of a singular point, shape (n,)."""
        x, _ = self._points(x)
        if not len(self.singular_points):
            return np.zeros(len(x), bool)
        d = np.linalg.norm(x[:, None, :] - self.singular_points[None], axis=2)
        return d.min(axis=1) <= self.near_radius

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

    def difference(self, x, quantity: str, level: int = 0) -> np.ndarray:
        """``|Q(levels[level]) - Q(levels[level + 1])|`` at x (the norm over components and
        directions) for Q = value, gradient or laplacian, shape (n,)."""
        def diff(counts):
            if quantity in ("value", "gradient"):
                i = 0 if quantity == "value" else 1
                d = (self._eval(level, "u", x, counts)[i]
                     - self._eval(level + 1, "u", x, counts)[i])
                return np.linalg.norm(d.reshape(len(d), -1), axis=1)
            if quantity == "laplacian":
                d = self._laplacian(level, x, counts) - self._laplacian(level + 1, x, counts)
                return np.linalg.norm(d, axis=1)
            raise FEMError(f"no difference of {quantity!r}; valid: value, gradient, laplacian")
        return self._call(diff)

    def ref_err(self, x, quantity: str) -> np.ndarray:
        """Estimated absolute error of the reported solution at x, shape (n,).

        ``factor * |Q(u_1) - Q(u_2)|`` for value, gradient and laplacian (the finest difference,
        scaled by the observed reduction of the sequence; :mod:`sphverify.references.refestimate`).
        Exceptions: ``laplacian`` of a Poisson field is exact (0); ``divergence`` of a Stokes
        velocity is ``|div u_h|`` of the reported solution (its exact value is 0).
        """
        if quantity == "divergence":
            if not self.is_vector:
                raise FEMError(f"divergence needs a vector field, this is a {self.kind} field")
            return self._call(lambda counts: np.abs(np.trace(
                self._eval(0, "u", x, counts)[1], axis1=1, axis2=2)))
        if quantity not in ("value", "gradient", "laplacian"):
            raise FEMError(f"unknown quantity {quantity!r}; valid: value, gradient, divergence,"
                           " laplacian")
        if quantity == "laplacian" and self.kind == "poisson":
            return np.zeros(self._points(x)[0].shape[0])
        far, near = self.factors["far"], self.factors["near"]
        if quantity not in far and quantity not in near:
            raise FEMError(f"this {self.kind} field has no error estimate of its {quantity}")
        factor = np.where(self.near(x), near.get(quantity, 0.0), far.get(quantity, 0.0))
        return factor * self.difference(x, quantity)

    def error_field(self) -> ErrorField:
        """The reported solution's estimated *signed* error as a field (see :class:`ErrorField`)."""
        return ErrorField(self)

    def write_vtu(self, path, points, point_data: dict | None = None) -> None:
        """Write the points with value, ref_err and extra ``point_data`` for ParaView."""
        data = {"value": self.value(points), "ref_err_value": self.ref_err(points, "value"),
                "ref_err_gradient": self.ref_err(points, "gradient"), **(point_data or {})}
        pointeval.write_particles_vtu(path, points, data)


class ErrorField:
    """The estimated signed error of a reference, e = factor (u_1 - u_2), as a field.

    ``factor`` is the one of :meth:`FEMField.ref_err` (per quantity, near or far from singular
    points), applied to the signed finest difference instead of its norm: e(x) estimates
    u_h(x) - u(x) with its sign, so an operator applied to it, op(e), estimates the effect
    |op(u_h) - op(u)| of the reference's error on the measurement. That is far smaller than the
    bound sum_j |c_ij| |e_j| for a smooth error, where the operator's cancellations act on it as
    on any smooth field: a Laplacian sees the error's curvature, not 1/h^2 times its size.
    """

    def __init__(self, field: FEMField):
        self.field, self.dim = field, field.dim
        self.n_components = field.n_components

    def _factor(self, x, quantity: str) -> np.ndarray:
        f = self.field
        far, near = f.factors["far"].get(quantity, 0.0), f.factors["near"].get(quantity, 0.0)
        return np.where(f.near(x), near, far)

    def _signed(self, x, i: int) -> np.ndarray:
        f = self.field
        return f._call(lambda c: f._eval(0, "u", x, c)[i] - f._eval(1, "u", x, c)[i])

    def value(self, x) -> np.ndarray:
        """e(x), shape (n, n_components)."""
        return self._factor(x, "value")[:, None] * self._signed(x, 0)

    def gradient(self, x) -> np.ndarray:
        """The gradient of the error, estimated alike, shape (n, n_components, dim)."""
        return self._factor(x, "gradient")[:, None, None] * self._signed(x, 1)

    def normal_derivative(self, x, normal) -> np.ndarray:
        return np.einsum("ick,ik->ic", self.gradient(x), np.asarray(normal, dtype=np.float64))


# ---------------------------------------------------------------------------------------------
# the reference: three solves, estimate, automatic refinement, cache
# ---------------------------------------------------------------------------------------------

def _sample_points(mesh) -> np.ndarray:
    """Quadrature points (order 4) of the elements and of the boundary facets of ``mesh``, each
    set thinned by a stride to at most SAMPLE_MAX points (a stride through the points, element by
    element, so that every element keeps some), shape (n, dim). Mapped directly: no basis is
    built (on a fine 3-D mesh that holds GBs)."""
    mapping, dim = mesh._mapping(), mesh.dim()
    X, _ = get_quadrature(mesh.elem.refdom, 4)
    sets = [mapping.F(X).reshape(dim, -1).T]
    if dim > 1:
        Xf, _ = get_quadrature(mesh.elem.refdom.brefdom, 4)
        sets.append(mapping.G(Xf, find=mesh.boundary_facets()).reshape(dim, -1).T)
    else:
        sets.append(mesh.p[:, mesh.boundary_facets()].T)
    return np.vstack([x[:: max(1, math.ceil(len(x) / SAMPLE_MAX))] for x in sets])


def _quantities(field: FEMField) -> list[tuple[str, FEMField, str]]:
    """(name, field, quantity) of every estimated quantity."""
    out = [("value", field, "value"), ("gradient", field, "gradient")]
    if field.kind in ("stokes", "heat"):
        out.append(("laplacian", field, "laplacian"))
    if field.kind == "stokes":
        out += [("pressure_value", field.pressure, "value"),
                ("pressure_gradient", field.pressure, "gradient")]
    return out


def formal_orders(problem: ReferenceProblem, degree: int, lam: float = math.inf,
                  near: bool = False) -> dict[str, float]:
    """The order in h of each estimated quantity's max error for Lagrange degree q (Stokes:
    Taylor-Hood P_q / P_(q-1)).

    Smooth data: value q + 1, gradient q; pressure value q, pressure gradient and Stokes
    Laplacian (grad p - f) q - 1; heat (dt ~ h^2): its Laplacian (u_t - f) q + 1 in space, each
    capped by twice the time order (2 for Crank-Nicolson, theta = 1/2, else 1).

    A corner or junction exponent ``lam < 1`` (:func:`singularities`) caps, ``near`` the
    singular points, the value (the velocity) at ``lam`` and every derivative quantity, which is
    unbounded there, at the least order :data:`sphverify.references.refestimate.P_MIN`; away
    from them, every order at ``2 lam``, the pollution of the singularity (Schatz & Wahlbin
    1978, Math. Comp. 32, 73). No order is below P_MIN.
    """
    q = degree
    orders = {"value": q + 1, "gradient": q}
    if problem.kind == "stokes":
        orders |= {"laplacian": q - 1, "pressure_value": q, "pressure_gradient": q - 1}
    if problem.kind == "heat":
        in_time = 4 if problem.theta == 0.5 else 2
        orders = {name: min(p, in_time) for name, p in (orders | {"laplacian": q + 1}).items()}
    if lam < 1 and near:
        orders = {name: lam if name == "value" else 0.0 for name in orders}
    elif lam < 1:
        orders = {name: min(p, 2 * lam) for name, p in orders.items()}
    return {name: float(max(p, P_MIN)) for name, p in orders.items()}


def _estimate(field: FEMField, x: np.ndarray, orders: dict, near_orders: dict
              ) -> tuple[dict, dict]:
    """Set the factors of ``field`` (and of its pressure) from the three levels at the sample
    points x, apart near its singular points and elsewhere; returns the estimate (max over x of
    ref_err) and the reduction of each quantity per zone ("far", "near")."""
    est, reductions = {}, {}
    near = field.near(x)
    for name, sub, q in _quantities(field):
        d = [sub.difference(x, q, level) for level in (0, 1)]
        est[name], reductions[name] = 0.0, {}
        for zone, mask, own in (("far", ~near, orders), ("near", near, near_orders)):
            if not mask.any():
                continue
            d12, d23 = (float(di[mask].max()) for di in d)
            red = reduction(d12, d23, own[name])
            for target in {id(field): field, id(sub): sub}.values():
                target.factors[zone][name if target is field else q] = red.factor
            est[name] = max(est[name], red.factor * d12)
            reductions[name][zone] = red.to_dict() | {"d12": d12, "d23": d23}
    if field.kind == "stokes":
        est["divergence"] = float(field.ref_err(x, "divergence").max())
    return est, reductions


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


def _sequence(problem, data, h4, degree, k, memo) -> tuple[tuple[dict, ...], _Data]:
    """The solves of degree ``degree`` on the mesh of size h4 refined k + 2, k + 1, k times
    (finest first), reusing those in ``memo`` (a dict that is updated); coarsest first, so that
    bad data fail on the cheapest mesh."""
    out = {}
    for j in (k, k + 1, k + 2):
        key = (degree, j, _steps(problem, j, k + 2))
        if key not in memo:
            mesh = build_mesh(problem.domain, h4, j)
            data = data or _Data.build(problem, mesh.dim())
            memo[key] = solve_discrete(problem, mesh, degree, key[2], data)
        out[j] = memo[key]
    for key in [key for key in memo if key[1] < k or key[0] != degree]:
        del memo[key]
    return (out[k + 2], out[k + 1], out[k]), data


def _describe(problem: ReferenceProblem, levels: tuple[dict, ...], k: int) -> dict:
    fine = levels[0]["u"].basis
    sizes = [{"mesh_size": float(lv["u"].basis.mesh.param()),
              "n_elements": int(lv["u"].basis.mesh.nelements),
              "n_dofs": int(sum(lv[n].dofs.size for n in ("u", "p") if n in lv)),
              **({"steps": _steps(problem, k + 2 - i, k + 2)} if problem.kind == "heat" else {})}
             for i, lv in enumerate(levels)]
    info = {"kind": problem.kind, "element": type(fine.elem).__name__,
            "degree": int(fine.elem.maxdeg), **{n: sizes[0][n] for n in
                                                 ("n_dofs", "mesh_size", "n_elements")},
            "sequence": sizes,
            "estimator": "the same degree on meshes h, 2h, 4h: Richardson's estimate of the "
                         "finest with the observed reduction, factor of safety 3"}
    if problem.kind == "heat":
        info |= {"dt": problem.time / sizes[0]["steps"], "theta": problem.theta}
    return info


def _solve_auto(problem: ReferenceProblem) -> FEMField:
    """Solve sequences (degree q on meshes h, 2h, 4h), raising the degree (up to the largest
    element) then halving h (and dt), until the estimate meets target_error or the next
    sequence's finest solve would exceed max_dofs unknowns (or MAX_STEPS time steps)."""
    start = time.perf_counter()
    h = problem.mesh_size or default_size(problem.domain)
    h4, q, k = 4 * h, problem.degree or 2, 0
    file_mesh = _read_mesh(problem.domain) if problem.domain["kind"] == "mesh" else None
    check_dofs(problem, estimate_dofs(problem, h4, q, 2, file_mesh), h, q)
    data, memo = None, {}
    while True:
        t0 = time.perf_counter()
        levels, data = _sequence(problem, data, h4, q, k, memo)
        field = FEMField(problem.kind, data.dim, levels, data.source_at_final_time())
        cost = time.perf_counter() - t0
        sample = _sample_points(levels[0]["u"].basis.mesh)
        lam, points = singularities(problem, levels[0]["u"].basis.mesh)
        field.set_singular(points, NEAR * levels[2]["u"].basis.mesh.param())
        est, reductions = _estimate(field, sample, formal_orders(problem, q, lam),
                                    formal_orders(problem, q, lam, near=True))
        done = max(est["value"], est["gradient"]) <= problem.target_error
        step = None
        if problem.degree is None and q + 1 <= _max_degree(levels[0]["u"].basis.mesh):
            step = (q + 1, k)
        elif problem.mesh_size is None:
            step = (q, k + 1)
        over = step is not None and (
            estimate_dofs(problem, h4, step[0], step[1] + 2, file_mesh) > problem.max_dofs
            or (_steps(problem, step[1] + 2, step[1] + 2) or 0) > MAX_STEPS)
        if done or step is None or over:
            break
        q, k = step
    field.info = _describe(problem, levels, k) | {
        "est_err": est, "reduction": reductions, "singular_exponent": lam,
        "singular_points": points.tolist(), "near_radius": field.near_radius,
        "target_error": problem.target_error,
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
        Default :func:`sphverify.references.refcache.default_dir` (``references/`` of the
        user's cache folder, :mod:`sphverify.cachedir`).
    use_cache : bool
        False: neither read nor write the cache.

    Returns
    -------
    FEMField
        ``info`` holds element, degree, n_dofs, mesh_size, n_elements (of the reported solve),
        ``sequence`` (mesh size, elements, unknowns, heat steps of the three solves, finest
        first), ``est_err`` (largest ref_err per quantity at the sample points),
        ``reduction`` (per quantity: rho, factor, converged, d12, d23), ``reference_limited``,
        ``true_err`` (when exact data are given) and ``cached`` (True when loaded).

    The cache entry is read and written under its lock
    (:func:`sphverify.references.refcache.lock`): of two runs of the same problem at once, one
    solves and the other waits and reads it; a damaged entry is reported on stderr, discarded
    and solved again.
    """
    extra = {}
    if problem.domain.get("kind") == "mesh":
        _read_mesh(problem.domain)  # bounded size, readable: before hashing its bytes
        extra["mesh_sha256"] = _file_sha256(Path(problem.domain["file"]))
    key = refcache.cache_key(problem.to_dict(), extra)
    if not use_cache:
        field = _solve_auto(problem)
        field.info["cached"] = False
        return field
    directory = Path(cache_dir) if cache_dir is not None else refcache.default_dir()
    with contextlib.ExitStack() as held:
        try:
            held.enter_context(refcache.lock(directory, key))
        except OSError as exc:
            raise FEMError(f"cannot use the cache folder {directory}: {_one_line(exc)}"
                           ) from None
        hit = refcache.load(directory, key)
        if hit is not None:
            return _from_cache(problem, *hit)
        field = _solve_auto(problem)
        field.info["cached"] = False
        meta, arrays, view = _to_cache(problem, field)
        refcache.store(directory, key, meta | {"extra": extra}, arrays, view)
        return field


def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    try:
        with open(path, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    except OSError as exc:
        raise FEMError(f"cannot read mesh file {path}: {_one_line(exc)}") from None
    return h.hexdigest()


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
    factors = {"far": {}, "near": {}}
    for name, zones in info["reduction"].items():
        for zone, r in zones.items():
            factors[zone][name] = r["factor"]
    field = FEMField(problem.kind, meshes[0].dim(), levels, data.source_at_final_time(), info,
                     factors)
    field.set_singular(info["singular_points"], info["near_radius"])
    return field
