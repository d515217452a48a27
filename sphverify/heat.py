"""Time stepping of the heat equation with a treatment's Laplacian, against the FEM reference.

The semi-discrete problem on the fluid particles is

    du/dt = M u + c(t) + f(t),

M u + c the treatment's Laplacian (``boundary.closure``, ``operators.assemble``, ``study.affine``;
c carries the wall data at time t), f the source. The theta scheme

    (I - theta dt M) u^{n+1} = (I + (1 - theta) dt M) u^n + dt (theta b^{n+1} + (1 - theta) b^n),
    b = c + f,

is forward Euler (``explicit``, theta = 0) at :data:`EXPLICIT_FRACTION` of the spectral step
limit dt_max (docs/theory.md §10.2), backward Euler (theta = 1) or Crank-Nicolson (theta = 1/2)
with ``ceil(L / h)`` steps (L the domain's largest extent: dt ~ h, so the time error is O(h)
for backward Euler and O(h^2) for Crank-Nicolson), factorised once. The error at the final time
T is taken against the FEM heat reference of the scene's ``[study] heat`` table (the keys of
``fem.ReferenceProblem``, on the scene's domain), whose own error estimate covers its space and
its time error (three solves, h and dt refined together).

The wall data, the source and the initial value come from the problem's ``exact`` solution in x
and t (the source u_t - lap u unless ``f`` is given), as the FEM reference takes them.

Stability is measured on the same steps: a perturbation e^0 (unit, seeded) is carried by the
homogeneous scheme beside the solution; the **growth factor** is max_n |e^n| / |e^0|, and a
run is ``unstable`` when it exceeds :data:`GROWTH_LIMIT` or the values stop being finite (a
NaN or an overflow is a row that says so, the run stopped there).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import sympy

from . import boundary, operators, study
from .fields import parse_expression
from .geometry import make_domain
from .linear import factorized

__all__ = ["SCHEMES", "THETA", "EXPLICIT_FRACTION", "GROWTH_LIMIT", "SpaceTime", "Snapshot",
           "problem_of", "theta_steps", "default_steps", "heat_row"]

SCHEMES = ("explicit", "backward-euler", "crank-nicolson")
THETA = {"explicit": 0.0, "backward-euler": 1.0, "crank-nicolson": 0.5}
EXPLICIT_FRACTION = 0.5
GROWTH_LIMIT = 10.0
MAX_STEPS = 200_000      # time steps of one run; a longer one is a row that says so, not run
STEADY_TIME = 50.0 / math.pi**2   # times L^2: every transient mode has decayed by e^-50 by then
SEED = 20240807
_X = sympy.symbols("x y z")
_T = sympy.Symbol("t")


@dataclass(frozen=True)
class Snapshot:
    """A scalar field at one time, with the methods a treatment's value maps ask of a field
    (value, gradient, hessian, laplacian, normal_derivative)."""

    space: "SpaceTime"
    t: float

    dim = property(lambda self: self.space.dim)
    n_components = 1
    is_vector = False

    def value(self, x: np.ndarray) -> np.ndarray:
        return self.space.call(self.space.u, x, self.t)[:, None]

    def gradient(self, x: np.ndarray) -> np.ndarray:
        g = [self.space.call(d, x, self.t) for d in self.space.du]
        return np.stack(g, axis=1)[:, None, :]

    def hessian(self, x: np.ndarray) -> np.ndarray:
        d = self.space.dim
        H = [self.space.call(e, x, self.t) for e in self.space.ddu]
        return np.stack(H, axis=1).reshape(len(x), 1, d, d)

    def laplacian(self, x: np.ndarray) -> np.ndarray:
        return np.trace(self.hessian(x), axis1=2, axis2=3)

    def normal_derivative(self, x: np.ndarray, normal: np.ndarray) -> np.ndarray:
        return np.einsum("ick,ik->ic", self.gradient(x), np.asarray(normal, float))


class SpaceTime:
    """u(x, t) and the source f(x, t) of a heat problem, parsed once (fields.parse_expression)
    and compiled with t as an argument: ``at(t)`` is a field at one time, without parsing."""

    def __init__(self, exact: str, dim: int, source: str | None = None,
                 initial: str | None = None):
        self.dim = dim
        u = parse_expression(exact, dim, time=True)
        xs = _X[:dim]
        f = (parse_expression(source, dim, time=True) if source is not None else
             sympy.diff(u, _T) - sum(sympy.diff(u, s, 2) for s in xs))
        u0 = parse_expression(initial, dim, time=True) if initial is not None else u
        self.u = self._compile(u)
        self.du = [self._compile(sympy.diff(u, s)) for s in xs]
        self.ddu = [self._compile(sympy.diff(u, a, b)) for a in xs for b in xs]
        self.f = self._compile(f)
        self.u0 = self._compile(u0.subs(_T, 0))

    def _compile(self, expr: sympy.Expr):
        return sympy.lambdify((*_X[:self.dim], _T), expr, modules="numpy")

    def call(self, fn, x: np.ndarray, t: float) -> np.ndarray:
        with np.errstate(all="ignore"):
            v = np.asarray(fn(*np.asarray(x, float).T, t), float)
        return np.broadcast_to(v, (len(x),)).copy()

    def at(self, t: float) -> Snapshot:
        return Snapshot(self, float(t))


def problem_of(table: dict, domain: dict, dim: int, boundary_kind: str):
    """The FEM heat problem of a scene's ``[study] heat`` table (the ``fem.ReferenceProblem``
    keys) on the scene's domain. ValueError (one line) when the treatments cannot step it: no
    exact solution in x and t to take the wall data from, or walls of more than one kind (the
    ghost rules take one kind of wall data, ``[field] boundary``: that needs a rule per wall).
    """
    from .references.fem import ReferenceProblem
    from .scene import fem_domain

    if not isinstance(boundary_kind, str):
        raise ValueError("steps with one kind of wall data on every wall ([field] boundary = "
                         "'dirichlet' or 'neumann'), not one kind per wall")
    exact = table.get("exact")
    if not isinstance(exact, str) or _T not in parse_expression(exact, dim, True).free_symbols:
        raise ValueError("needs 'exact', a solution in x and t: the wall data, the source and "
                         "the initial value of the time stepping")
    other = "dirichlet" if boundary_kind == "neumann" else "neumann"
    mine = table.get(boundary_kind)
    if table.get(other) is not None or table.get("robin") is not None or (
            boundary_kind == "neumann" and not (isinstance(mine, str) or (
                isinstance(mine, dict) and "*" in mine))):
        raise ValueError(f"every wall must carry {boundary_kind} data ([field] boundary = "
                         f"'{boundary_kind}'): walls of more than one kind need a ghost rule "
                         "per wall")
    problem = ReferenceProblem(kind="heat", domain=fem_domain(domain), **table)
    geo = make_domain(domain)
    length = float(np.max(np.subtract(geo.hi, geo.lo)))
    if problem.time > STEADY_TIME * length**2:
        raise ValueError(f"time = {problem.time:g} is past the steady state: the slowest "
                         f"transient mode, exp(-pi^2 t / L^2) at most (L = {length:g}), is "
                         f"e^-50 of itself by t = {STEADY_TIME * length**2:.3g}; step to that "
                         "time or less (a Poisson reference gives the steady state)")
    return problem


def theta_steps(M: sp.csr_matrix, data, u0: np.ndarray, T: float, steps: int, theta: float,
                seed: int = SEED) -> tuple[np.ndarray, float, int, str]:
    """u^steps of the theta scheme for du/dt = M u + data(t) (data(t) -> the vector b at time t),
    with a unit perturbation carried beside it by the homogeneous scheme. Returns (u, growth
    factor, steps done, status): status ``ok``, or why the run stopped (non-finite values)."""
    n = M.shape[0]
    dt = T / steps
    e = np.random.default_rng(seed).standard_normal(n)
    U = np.column_stack([u0, e / np.linalg.norm(e)])
    eye = sp.identity(n, format="csc")
    solve = factorized(eye - theta * dt * M) if theta > 0 else None
    right = (eye + (1.0 - theta) * dt * M).tocsr()
    b_old = data(0.0)
    growth = 1.0
    with np.errstate(all="ignore"):
        for k in range(steps):
            b_new = data((k + 1) * dt)
            rhs = right @ U
            rhs[:, 0] += dt * (theta * b_new + (1.0 - theta) * b_old)
            U = rhs if solve is None else solve(rhs)
            size = float(np.linalg.norm(U[:, 1]))
            growth = max(growth, size)
            if not (np.isfinite(U).all() and math.isfinite(size)):
                return U[:, 0], math.inf, k + 1, "stopped: values not finite (overflow)"
            b_old = b_new
    return U[:, 0], growth, steps, "ok"


def default_steps(scheme: str, T: float, dt_max: float, rho: float, length: float,
                  h: float) -> int:
    """Explicit: dt at EXPLICIT_FRACTION of the spectral limit dt_max (2 / rho when there is
    none, the limit of a real spectrum); implicit: ceil(length / h) steps, dt ~ h."""
    if THETA[scheme] == 0.0:
        limit = dt_max if 0.0 < dt_max < math.inf else 2.0 / rho
        return max(1, math.ceil(T / (EXPLICIT_FRACTION * limit)))
    return max(1, math.ceil(length / h))


def heat_row(setup: study.Setup, treatment: str, variant: str, space: SpaceTime, T: float,
             scheme: str, reference, neumann: bool, dt_max: float, rho: float,
             length: float, h: float, steps: int | None = None) -> dict:
    """One heat row: the theta scheme ``scheme`` with the ``laplacian/<variant>`` of
    ``treatment`` to time T, its error against ``reference`` (the FEM field at T) per region,
    the reference's error there, the growth factor and the verdict ``unstable``. ``steps``:
    the number of time steps, instead of the scheme's own choice (module docstring)."""
    t0 = time.perf_counter()
    steps = steps or default_steps(scheme, T, dt_max, rho, length, h)
    if steps > MAX_STEPS:      # before anything is assembled
        return {"scheme": scheme, "dt": T / steps, "steps": steps, "steps_done": 0, "T": T,
                "growth": math.nan, "unstable": False} | {
            f"{k}_{r}": math.nan for k in ("err_T", "rel_T", "ref_err_T")
            for r in ("band", "interior", "all")} | {
            "seconds": time.perf_counter() - t0,
            "status": f"not run: {steps} steps to T = {T:g} (limit {MAX_STEPS})"}
    t = boundary.get_treatment(treatment)
    form = operators.get_operator("laplacian", variant)
    blocks, maps = boundary.closure(t, setup, space.at(0.0), neumann)
    op = operators.assemble(form, blocks, setup.x)
    M, _ = study.affine(op, maps)
    n = len(setup.x)
    zero = np.zeros((n, 1))
    f_points = setup.x

    def data(time_: float) -> np.ndarray:
        snap = space.at(time_)
        _, maps_t = boundary.closure(t, setup, snap, neumann)
        c = study.evaluate(op, maps_t, np.zeros((len(setup.y), 1)), zero)[:, 0]
        return c + space.call(space.f, f_points, time_)

    u0 = space.call(space.u0, setup.x, 0.0)
    u, growth, done, status = theta_steps(M, data, u0, T, steps, THETA[scheme])
    exact = reference.value(setup.x)[:, 0]
    err = np.abs(u - exact)
    ref = reference.ref_err(setup.x, "value") if hasattr(reference, "ref_err") else np.zeros(n)
    scale = float(np.abs(exact).max()) or 1.0
    out = {"scheme": scheme, "dt": T / steps, "steps": steps, "steps_done": done, "T": T,
           "growth": growth, "unstable": bool(growth > GROWTH_LIMIT or not math.isfinite(growth))}
    regions = {"band": setup.band, "interior": ~setup.band, "all": np.ones(n, bool)}
    for name, mask in regions.items():
        e = float(err[mask].max()) if mask.any() else math.nan
        out[f"err_T_{name}"] = e
        out[f"rel_T_{name}"] = e / scale
        out[f"ref_err_T_{name}"] = float(ref[mask].max()) if mask.any() else math.nan
    return out | {"seconds": time.perf_counter() - t0, "status": status}
