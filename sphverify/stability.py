"""Spectra of the treatments' operators: the stability half of Lax's theorem.

Consistency (the error of an operator on a known field) is half of convergence; the other half
is stability: a diffusion step u' = M u + c must not amplify. The operator on the fluid
unknowns with a treatment folded in is the affine map ``M u + c`` (``boundary.closure``,
``operators.assemble``, ``study.affine``); its spectrum decides:

* ``max_real``: the largest real part of an eigenvalue. Positive: exp(t M) grows, and no
  explicit or implicit step of u_t = M u is stable for every dt (docs/theory.md §10.1);
* ``spectral_radius`` rho = max |lambda|, and the explicit (forward Euler) step limit
  ``dt_max`` = min over lambda of -2 Re(lambda) / |lambda|^2 (2 / rho for a real spectrum),
  reported also as ``dt_max_h2`` = dt_max / h^2;
* ``n_right``: eigenvalues with Re(lambda) > RIGHT_TOL rho -- a smaller real part grows a mode by
  at most e^0.2 over 10^5 explicit steps (dt ~ 2/rho), and is as small as the round-off of a
  defective eigenvalue of a non-normal M (an m-fold one moves by ~ eps_mach^(1/m) rho); ``n_null``:
  those with |lambda| <= NULL_TOL rho (the null space: constants for a Neumann-like closure; for
  div grad also the lattice's alternating modes, §10.3); ``min_abs``: the smallest |lambda|
  above that; ``right_cond``, ``right_resolved``: the condition number kappa of the rightmost
  eigenvalue that is shown to lie in the right half plane (its real part beyond its error
  bound eps_mach ||M||_1 kappa), and whether one is -- a real part inside its bound, as of a
  defective eigenvalue, is no evidence of growth (:func:`_resolved`);
* non-normality: the numerical abscissa ``abscissa`` = the largest eigenvalue of (M + M^T)/2,
  the initial growth rate d/dt ||exp(tM)||_2 at t = 0 (Trefethen & Embree 2005, ch. 14; it
  bounds ``max_real`` from above), and, from a full spectrum, Henrici's departure from
  normality ``departure`` = sqrt(||M||_F^2 - sum |lambda|^2) / ||M||_F (0 for a normal M).

Targets: ``laplacian/<variant>`` (any registered Laplacian) and ``divgrad/<variant>``, the
pressure Poisson operator as a code builds it, the divergence of the gradient, both in one form
(``divergence/<variant>`` after ``gradient/<variant>``), the treatment closing both supports.
Up to :data:`DENSE_MAX` unknowns (three times as many when linear.DENSE_FILL of M's entries
are nonzero, a support that holds most particles) the spectrum is computed in full (LAPACK);
above, ARPACK (scipy.sparse.linalg) gives the largest-magnitude eigenvalues (rho), those nearest
0 by shift-invert (the null space and the rightmost ones of a diffusion operator), the
largest-real-part ones, and the numerical abscissa by symmetric Lanczos; ``method`` says which.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pandas as pd
import scipy.linalg as la
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from . import analysis, boundary, operators, study
from .fields import AnalyticField
from .linear import DENSE_FILL, factorized, product

__all__ = ["TARGETS", "NULL_TOL", "RIGHT_TOL", "DENSE_MAX", "parse_target", "operator_matrix",
           "spectrum", "spectrum_row", "tasks", "run_task", "tables", "verdicts"]

TARGETS = ("laplacian", "divgrad")
NULL_TOL = 1e-8     # relative to rho: an eigenvalue this close to 0 is 0 (the null space)
RIGHT_TOL = 1e-6    # relative to rho: a real part above it is a growth (the right half plane)
DENSE_MAX = 1000    # unknowns up to which the whole spectrum is computed
NEAR = 12           # eigenvalues nearest 0 asked from ARPACK

def parse_target(name: str) -> tuple[str, str]:
    """``"laplacian/morris"`` -> ("laplacian", "morris"); ``"divgrad/difference"`` ->
    ("divgrad", "difference"). KeyError (one line) for anything else."""
    op, _, variant = name.partition("/")
    if op not in TARGETS or not variant:
        raise KeyError(f"'{name}' is no stability target (valid: laplacian/<variant>, "
                       f"divgrad/<gradient variant>)")
    operators.get_operator("gradient" if op == "divgrad" else op, variant)
    if op == "divgrad":
        operators.get_operator("divergence", variant)
    return op, variant


def _zero(dim: int, vector: bool) -> AnalyticField:
    """A field that is 0: the data do not enter M (the value maps' P are geometry and rule)."""
    return AnalyticField.from_text(["0"] * dim if vector else "0", dim)


def _affine(treatment, setup: study.Setup, form, field, neumann: bool):
    blocks, maps = boundary.closure(treatment, setup, field, neumann)
    return study.affine(operators.assemble(form, blocks, setup.x), maps)


def operator_matrix(setup: study.Setup, treatment: str, target: str, neumann: bool = False,
                    field=None) -> tuple[sp.csr_matrix, np.ndarray | None]:
    """(M, c) of a stability target under a treatment on a prepared level.

    ``laplacian/<v>``: the Laplacian on the fluid values, M u + c, with c from ``field`` (the
    wall data; None: 0). ``divgrad/<v>``: M = D G, the divergence of the gradient (each closed
    by the treatment), and c = None: its affine part would need the gradient's wall data.
    """
    op, variant = parse_target(target)
    t = boundary.get_treatment(treatment)
    dim = setup.x.shape[1]
    if op == "laplacian":
        form = operators.get_operator(op, variant)
        data = field if field is not None else _zero(dim, form.acts_on == "vector")
        return _affine(t, setup, form, data, neumann)
    G, _ = _affine(t, setup, operators.get_operator("gradient", variant), _zero(dim, False),
                   neumann)
    D, _ = _affine(t, setup, operators.get_operator("divergence", variant), _zero(dim, True),
                   neumann)
    return product(D, G), None


def _quantities(lam: np.ndarray, rho: float, near: np.ndarray | None = None,
                right: np.ndarray | None = None) -> dict:
    """max_real, n_right, n_null, min_abs and dt_max from eigenvalues ``lam``: all of them, or
    with ``near`` (those nearest 0) and ``right`` (the rightmost) from separate ARPACK calls,
    which find some eigenvalues twice: then the null space is counted in ``near`` and the
    right half plane in whichever of ``near`` and ``right`` holds more of it."""
    tiny, grows = NULL_TOL * rho, RIGHT_TOL * rho
    near = lam if near is None else near
    right = lam if right is None else right
    mag = np.abs(lam)
    live = mag > tiny
    n_right = max(int((near.real > grows).sum()), int((right.real > grows).sum()))
    if n_right:
        dt_max = 0.0
    elif live.any():
        dt_max = max(0.0, float(np.min(-2.0 * lam.real[live] / mag[live] ** 2)))
    else:
        dt_max = math.inf
    near_mag = np.abs(near)
    pool = near if (near.real > grows).sum() >= (right.real > grows).sum() else right
    return {"max_real": float(lam.real.max()), "n_right": n_right,
            "_right": np.unique(pool[pool.real > grows])[::-1],
            "n_null": int((near_mag <= tiny).sum()),
            "min_abs": float(near_mag[near_mag > tiny].min()) if (near_mag > tiny).any()
            else math.nan, "dt_max": dt_max}


def _dense(M: sp.csr_matrix, symmetric: bool) -> dict:
    A = M.toarray()
    lam = la.eigvalsh(A) if symmetric else la.eigvals(A)
    rho = float(np.abs(lam).max()) if lam.size else 0.0
    frob2 = float(np.sum(A * A))
    departure = math.sqrt(max(0.0, frob2 - float(np.sum(np.abs(lam) ** 2)))) / math.sqrt(frob2) \
        if frob2 > 0 else 0.0
    abscissa = float(la.eigvalsh(0.5 * (A + A.T))[-1])
    return {"spectral_radius": rho, **_quantities(np.asarray(lam, complex), rho),
            "abscissa": abscissa, "departure": 0.0 if symmetric else departure, "converged": True,
            "method": "dense (all eigenvalues)" + (", symmetric" if symmetric else "")}


def _arpack(fn, *args, **kwargs) -> tuple[np.ndarray, bool]:
    """ARPACK's eigenvalues and whether all converged; on no convergence, the ones that did."""
    try:
        return np.atleast_1d(fn(*args, return_eigenvectors=False, **kwargs)), True
    except spla.ArpackNoConvergence as e:
        return np.atleast_1d(e.eigenvalues), False


def _sparse(M: sp.csr_matrix, symmetric: bool) -> dict:
    n = M.shape[0]
    k = min(NEAR, n - 2)
    eig = spla.eigsh if symmetric else spla.eigs
    limit = {"maxiter": 50 * n}
    # the spectral radius: the largest |lambda| sit in a tight cluster (a diffusion operator's
    # shortest waves), where ARPACK converges its vector slowly (4 minutes for 6400 unknowns
    # at tol 1e-8) but the value fast: tol 1e-5 puts rho within ~1e-5 of itself in a second
    wide = min(n - 1, 80)
    big, ok_big = _arpack(eig, M, k=1, which="LM", tol=1e-5, ncv=min(n - 1, 40), **limit)
    rho = float(np.abs(big).max())
    sigma = NULL_TOL * rho     # not 0: a null space makes M itself singular
    near, ok_near = _arpack(eig, M, k=k, sigma=sigma, which="LM", tol=1e-10, **limit)
    near = near.astype(complex)
    sym = (0.5 * (M + M.T)).tocsr()
    # the top of a diffusion operator's spectrum clusters near 0: with ARPACK's default 20
    # Lanczos vectors the largest algebraic one took minutes (6400 unknowns, 200 neighbours
    # each), with 80 a second
    top, ok_top = _arpack(spla.eigsh, sym, k=1, which="LA", tol=1e-8, ncv=wide, **limit)
    abscissa = float(top.max())
    # the abscissa bounds max_real from above: at or below RIGHT_TOL rho nothing grows. Else
    # ask for the rightmost, which ARPACK finds slowly when they cluster near 0: a bounded
    # number of restarts, and the row says when they did not converge
    right, ok_right = near, True
    if not symmetric and abscissa > RIGHT_TOL * rho:
        right, ok_right = _arpack(spla.eigs, M, k=4, which="LR", tol=1e-8, ncv=wide,
                                  maxiter=500)
        right = right if right.size else near
    lam = np.concatenate([big, near, right]).astype(complex)
    failed = [name for name, ok in (("largest", ok_big), ("nearest 0", ok_near),
                                    ("abscissa", ok_top), ("rightmost", ok_right)) if not ok]
    return {"spectral_radius": rho, **_quantities(lam, rho, near, right), "abscissa": abscissa,
            "departure": 0.0 if symmetric else math.nan, "converged": not failed,
            "method": f"arpack ({'symmetric, ' if symmetric else ''}the largest |lambda|, "
                      f"{k} nearest 0, 4 rightmost unless the abscissa is <= 0; n_right and "
                      "n_null among these" + (f"; not converged: {', '.join(failed)}"
                                              if failed else "") + ")"}


def spectrum(M: sp.spmatrix, dense_max: int = DENSE_MAX) -> dict:
    """The stability quantities of M (module docstring). A matrix with a non-finite entry is a
    row whose ``status`` says so; so is a failure of the eigensolver."""
    M = sp.csr_matrix(M, dtype=float)
    if not np.isfinite(M.data).all():
        return {"status": "failed: the matrix has non-finite entries (NaN or overflow)"}
    if M.shape[0] < 3:
        return {"status": f"failed: {M.shape[0]} unknowns"}
    frob = sp.linalg.norm(M)
    symmetric = bool(sp.linalg.norm(M - M.T) <= 1e-13 * frob)
    try:
        n = M.shape[0]
        dense = n <= dense_max or (M.nnz >= DENSE_FILL * n * n and n <= 3 * dense_max)
        out = _dense(M, symmetric) if dense else _sparse(M, symmetric)
    except (la.LinAlgError, RuntimeError, ValueError) as e:   # singular shift, LAPACK, ARPACK
        return {"status": f"failed: {type(e).__name__}: {e}".splitlines()[0]}
    out["symmetric"] = symmetric
    out["stable"] = out["n_right"] == 0
    out |= _resolved(M, out.pop("_right"))
    return out | {"status": "ok"}


def condition(M: sp.spmatrix, lam: complex, steps: int = 3) -> float:
    """The condition number kappa = ||x|| ||y|| / |y^H x| of the eigenvalue ``lam`` of M, with x, y
    its right and left eigenvectors, found by inverse iteration on one sparse LU of M - lam I
    (shifted off lam by a round-off amount, so the LU exists). kappa = 1 for a normal M and grows
    without bound as an eigenvalue becomes defective (Wilkinson 1965, ch. 2; Golub & Van Loan
    2013, §7.2.2)."""
    n = M.shape[0]
    scale = max(float(abs(M).sum(axis=0).max()), np.finfo(float).tiny)
    rng = np.random.default_rng(0)
    for shift in (1e-13, 1e-10, 1e-7):
        try:
            solve = factorized(M - (lam + shift * scale) * sp.identity(n, complex))
            break
        except RuntimeError:      # exactly singular at this shift
            continue
    else:
        return math.inf
    x = rng.standard_normal(n) + 0j
    y = x.copy()
    for _ in range(steps):
        x = solve(x)
        x /= np.linalg.norm(x)
        y = solve(y, trans="H")
        y /= np.linalg.norm(y)
    overlap = abs(np.vdot(y, x))
    return math.inf if overlap == 0 else 1.0 / overlap


CANDIDATES = 16     # rightmost eigenvalues whose conditioning is checked, at most


def _resolved(M: sp.csr_matrix, right: np.ndarray) -> dict:
    """Whether the right half plane is shown to hold an eigenvalue: one of the (up to
    CANDIDATES) rightmost computed eigenvalues with Re(lambda) beyond its error bound
    eps_mach ||M||_1 kappa (LAPACK Users' Guide, 3rd ed., §4.8: the computed eigenvalue is exact
    for a matrix within eps_mach ||M|| of M, and moves by kappa times that). A real part inside
    its bound (a defective or nearly defective eigenvalue, kappa huge) has an unknown sign: it
    is no evidence of growth. ``right_cond`` is kappa of the first resolved one (else of the
    rightmost)."""
    if not len(right):
        return {"right_cond": math.nan, "right_resolved": False}
    norm1 = float(abs(M).sum(axis=0).max())
    first = math.nan
    for lam in right[:CANDIDATES]:
        kappa = condition(M, complex(lam))
        first = kappa if math.isnan(first) else first
        if lam.real > np.finfo(float).eps * norm1 * kappa:
            return {"right_cond": kappa, "right_resolved": True}
    return {"right_cond": first, "right_resolved": False}


def spectrum_row(setup: study.Setup, h: float, treatment: str, target: str, neumann: bool,
                 dense_max: int = DENSE_MAX) -> dict:
    """One stability row: the spectrum of ``target`` under ``treatment`` on ``setup`` (of
    smoothing length h), or a row whose status says why there is none (a singular moment
    matrix, a non-finite entry)."""
    t0 = time.perf_counter()
    try:
        M, _ = operator_matrix(setup, treatment, target, neumann)
        out = spectrum(M, dense_max)
        n = M.shape[0]
    except (np.linalg.LinAlgError, FloatingPointError) as e:
        out, n = {"status": f"failed: {type(e).__name__}: {e}".splitlines()[0]}, len(setup.x)
    return {"n": n, "dt_max_h2": out.get("dt_max", math.nan) / h**2, **out,
            "seconds": time.perf_counter() - t0}


def tasks(scene) -> list[dict]:
    """One stability task per kernel and resolution of a scene that asks for any (the levels of
    ``[study] stability_h`` alone when it names some)."""
    if not scene.stability:
        return []
    return [{"scene": scene.to_dict(), "kernel": k, "resolution": i}
            for k in scene.kernels for i, lv in enumerate(scene.levels)
            if not scene.stability_h or lv.h in scene.stability_h]


def _extent(domain) -> float:
    return float(np.max(np.asarray(domain.hi) - np.asarray(domain.lo)))


def run_task(task: dict) -> tuple[list[dict], list[dict]]:
    """The stability rows of one (scene, kernel, resolution) -- every asked target under every
    treatment of the scene -- and, when the scene has a heat problem (``[study] heat``), the
    heat rows of every scalar Laplacian target, treatment and scheme (sphverify.heat)."""
    from . import heat
    from .references.fem import ReferenceProblem, solve_reference
    scene = study.task_scene(task["scene"])
    level = scene.levels[task["resolution"]]
    setup = study.prepare(scene, task["kernel"], level.h, level.eps)
    neumann = boundary.Conditions.of(scene.field)     # each wall's kind of data
    problem = space = reference = None
    if scene.heat is not None:
        problem = ReferenceProblem.from_dict(scene.heat)
        space = heat.SpaceTime(problem.exact, scene.dim, problem.f, problem.initial)
        reference = solve_reference(problem)
    rows, heat_rows = [], []
    for target in scene.stability:
        op, variant = parse_target(target)
        steppable = op == "laplacian" and operators.get_operator(op, variant).acts_on == "scalar"
        for tname in scene.treatments:
            case = {"scene": scene.name, "kernel": task["kernel"], "operator": op,
                    "variant": variant, "treatment": tname, "level": "discrete",
                    "path": scene.path, "resolution": task["resolution"], "h": level.h,
                    "eps": setup.eps}
            row = spectrum_row(setup, level.h, tname, target, neumann)
            stepped = problem is not None and steppable and row.get("status") == "ok"
            rows.append(case | row | {"heat": "stepped" if stepped else "-"})
            if not stepped:
                continue
            for scheme in heat.SCHEMES:
                heat_rows.append(case | {"n": row["n"]} | heat.heat_row(
                    setup, tname, variant, space, float(problem.time), scheme, reference,
                    neumann, row["dt_max"], row["spectral_radius"], _extent(setup.domain),
                    level.h))
    return rows, heat_rows


def tables(done: list[tuple[list[dict], list[dict]]]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The (stability, heat) tables of finished tasks (:func:`run_task`'s pairs), in order."""
    return (pd.DataFrame([r for rows, _ in done for r in rows]),
            pd.DataFrame([r for _, heat_rows in done for r in heat_rows]))


CASE = ("scene", "kernel", "operator", "variant", "treatment", "level", "path")


def verdicts(stab: pd.DataFrame, heat_rows: pd.DataFrame,
             rules: analysis.VerdictRules | None = None) -> pd.DataFrame:
    """Per case (scene, kernel, target, treatment): stability and convergence together.

    ``unstable`` when an eigenvalue is shown to lie in the right half plane at some level (its
    real part above RIGHT_TOL rho and beyond its error bound, ``right_resolved``) or a time
    stepping run amplifies (heat.GROWTH_LIMIT); else, with heat runs on at least three levels,
    the error at T under refinement (Crank-Nicolson; ``analysis.classify`` with the
    reference's error): ``convergent`` (a consistent order), ``inconsistent`` (a floor, or an
    error that grows: stable, but the solution does not converge), or the verdict of the
    sequence that prevents either (``not-asymptotic``, ``reference-limited``); ``stable``
    without heat runs (``undecided`` when an eigensolver did not converge at some level, or a
    right-half-plane eigenvalue lies within its error bound);
    ``failed`` when a level has no spectrum. A heat run that was not run (more steps than
    heat.MAX_STEPS) counts as none.
    """
    out = []
    if stab.empty:
        return pd.DataFrame(out)
    runs = dict(iter(heat_rows.groupby(list(CASE)))) if len(heat_rows) else {}
    for key, g in stab.groupby(list(CASE), sort=True):
        x = "eps" if dict(zip(CASE, key))["path"] == "fixed-h" else "h"   # what is refined
        g = g.sort_values(x, ascending=False)
        finest = g.iloc[-1]
        row = dict(zip(CASE, key)) | {
            "max_real": finest.get("max_real", math.nan),
            "dt_max_h2": finest.get("dt_max_h2", math.nan),
            "n_null": finest.get("n_null", math.nan), "n_levels": len(g)}
        h = runs.get(key, pd.DataFrame(columns=["scheme", "h", "eps", "unstable"]))
        if "status" in h:       # a run of more steps than heat.MAX_STEPS: no evidence either way
            h = h[~h.status.astype(str).str.startswith("not run")]
        if len(h):
            row["unstable_runs"] = ", ".join(
                sc for sc, d in h.groupby("scheme", sort=False) if d.unstable.any()) or "none"
        cn = h[h.scheme == "crank-nicolson"].sort_values(x, ascending=False)
        if len(cn):
            row["err_T"] = float(cn.err_T_all.iloc[-1])
            fit = analysis.classify(cn[x], cn.err_T_all, ref_err=cn.ref_err_T_all, rules=rules)
            row["order_T"], row["evidence"] = fit.order, fit.verdict
        resolved = g.right_resolved.astype(bool) if "right_resolved" in g else True
        if (g.status != "ok").any():
            verdict = "failed"
        elif ((g.n_right > 0) & resolved).any() or h.unstable.astype(bool).any():
            verdict = "unstable"
        elif not len(cn) and ((g.n_right > 0).any() or (
                "converged" in g and not g.converged.astype(bool).all())):
            verdict = "undecided"      # an eigensolver did not converge, or a right-half-plane
            #                            eigenvalue within its error bound: no claim either way
        elif not len(cn):
            verdict = "stable"
        else:
            verdict = {"consistent": "convergent", "saturated": "inconsistent",
                       "inconsistent": "inconsistent", "flat": "inconsistent",
                       "divergent": "inconsistent"}.get(row["evidence"], row["evidence"])
        out.append(row | {"verdict": verdict})
    return pd.DataFrame(out)
