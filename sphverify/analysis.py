"""Convergence orders, Richardson/GCI estimates and verdicts for refinement studies.

Every sequence passed to the order functions is ordered **coarse to fine** (``h`` decreasing).
All logarithms are natural logarithms of the actual ratios, so non-constant refinement ratios
are handled exactly. The verdict rules are written out for users in ``docs/verdicts.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

GROUP_KEYS = ("scene", "kernel", "operator", "variant", "treatment", "level", "path")
REGIONS = ("band", "interior", "all")
NORMS = ("linf", "l2")
COLUMNS = (*GROUP_KEYS, "region", "norm", "order", "order_stderr", "verdict", "predicted",
           "pairwise", "floor", "finest_err", "finest_rel", "n_levels")


@dataclass(frozen=True)
class VerdictRules:
    """Thresholds of :func:`classify` (see ``docs/verdicts.md``)."""

    window: int = 3
    roundoff: float = 1e-11
    ref_ratio: float = 10.0
    zero_order: float = 0.3
    divergent_order: float = -0.5
    spread: float = 0.5
    drop: float = 10.0
    floor_rel: float = 1e-3

    def __post_init__(self) -> None:
        if self.window < 2:
            raise ValueError("window must be at least 2")


@dataclass(frozen=True)
class OrderFit:
    """Outcome of :func:`classify`; ``floor`` is nan unless ``verdict == "saturated"``."""

    verdict: str
    order: float
    order_stderr: float
    pairwise: tuple[float, ...]
    floor: float
    n_levels: int


def pairwise_orders(h, err) -> np.ndarray:
    """Observed order between consecutive levels.

    ``p_i = ln(E_i / E_{i+1}) / ln(h_i / h_{i+1})``, natural logs of the actual ratios
    (Roache 1998, ch. 5); positive when the error decreases as ``h`` decreases.

    Parameters
    ----------
    h, err : array_like
        Smoothing lengths and errors, coarse to fine.

    Returns
    -------
    numpy.ndarray
        ``len(h) - 1`` orders.
    """
    h, err = np.asarray(h, float), np.asarray(err, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.log(err[:-1] / err[1:]) / np.log(h[:-1] / h[1:])


def fit_power_law(h, err, window: int | None = 3) -> tuple[float, float]:
    """Least-squares order of ``ln E = a + p ln h`` over the finest ``window`` levels.

    Written explicitly (no ``polyfit`` covariance): with ``x = ln h``, ``y = ln E``,
    ``Sxx = sum (x - mean x)^2``, ``p = sum (x - mean x) y / Sxx``, residuals
    ``r = y - a - p x``, ``s^2 = sum r^2 / (n - 2)`` and ``SE = s / sqrt(Sxx)``.

    Parameters
    ----------
    h, err : array_like
        Smoothing lengths and errors, coarse to fine.
    window : int or None
        Number of finest levels used (all if fewer are given, or if None).

    Returns
    -------
    (float, float)
        Order ``p`` and its standard error (nan when ``n = 2``).
    """
    h, err = np.asarray(h, float), np.asarray(err, float)
    if window is not None:
        h, err = h[-window:], err[-window:]
    n = h.size
    if n < 2:
        return np.nan, np.nan
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y = np.log(h), np.log(err)
        dx = x - x.mean()
        sxx = float(dx @ dx)
        p = float(dx @ y) / sxx
        a = y.mean() - p * x.mean()
        se = np.sqrt(np.sum((y - a - p * x) ** 2) / (n - 2) / sxx) if n > 2 else np.nan
    return p, float(se)


def richardson(h, f, fs: float = 1.25, tol: float = 1e-12, maxiter: int = 200):
    """Richardson extrapolation and Roache's grid convergence index for three levels.

    Levels may be given in **any order**; they are sorted so that 1 is the finest and 3 the
    coarsest, ``r21 = h2/h1``, ``r32 = h3/h2``, ``eps21 = f2 - f1``, ``eps32 = f3 - f2``.
    The order solves the fixed point of Celik et al. (2008), J. Fluids Eng. 130, 078001::

        p = |ln|eps32/eps21| + q(p)| / ln r21,  q(p) = ln((r21^p - s)/(r32^p - s)),

    ``s = sign(eps32/eps21)``, started from ``q = 0`` (exact for a constant ratio). Then
    ``f_ext = (r21^p f1 - f2)/(r21^p - 1)`` and, after Roache (1994, 1998),
    ``GCI_12 = Fs |(f2 - f1)/f1| / (r21^p - 1)``, ``GCI_23 = Fs |(f3 - f2)/f2| / (r32^p - 1)``,
    as fractions (not percent). Each eps is normalised by its own finer value, so the
    asymptotic ratio ``GCI_23 / (r21^p GCI_12)`` tends to ``f1/f2`` (not 1) in the
    asymptotic range, for any refinement ratios.

    Returns
    -------
    tuple of float
        ``(p, f_extrapolated, gci_12, gci_23, asymptotic_ratio)``; all nan when an eps is zero
        or the iteration does not converge in ``maxiter`` steps.
    """
    h, f = np.asarray(h, float), np.asarray(f, float)
    if h.shape != (3,) or f.shape != (3,):
        raise ValueError("richardson needs exactly three levels")
    idx = np.argsort(h)
    (h1, h2, h3), (f1, f2, f3) = h[idx], f[idx]
    r21, r32 = h2 / h1, h3 / h2
    eps21, eps32 = f2 - f1, f3 - f2
    nan5 = (np.nan,) * 5
    if eps21 == 0 or eps32 == 0:
        return nan5
    lnq, s = np.log(abs(eps32 / eps21)), np.sign(eps32 / eps21)
    p = abs(lnq) / np.log(r21)
    with np.errstate(divide="ignore", invalid="ignore"):
        for _ in range(maxiter):
            p_new = abs(lnq + np.log((r21**p - s) / (r32**p - s))) / np.log(r21)
            if abs(p_new - p) <= tol * max(1.0, abs(p)):
                break
            p = p_new
        else:
            return nan5
    p = float(p_new)
    f_ext = (r21**p * f1 - f2) / (r21**p - 1)
    gci12 = fs * abs(eps21 / f1) / (r21**p - 1)
    gci23 = fs * abs(eps32 / f2) / (r32**p - 1)
    return p, float(f_ext), float(gci12), float(gci23), float(gci23 / (r21**p * gci12))


def classify(h, err, rel, ref_err, rules: VerdictRules | None = None,
             fixed_h: bool = False) -> OrderFit:
    """Fit the order of one case and give its verdict (rules in ``docs/verdicts.md``).

    Levels with non-finite ``err`` are dropped first. Then: ``no-data`` (< 2 levels);
    ``exact`` (every ``rel <= roundoff``); ``reference-limited`` (finest ``err <= ref_ratio *``
    finest ``ref_err``, or that ``ref_err`` unknown/non-finite); else by the fitted order ``p``
    over the finest ``window`` levels: ``divergent`` (``p <= divergent_order``); flat
    (``|p| < zero_order``): ``saturated`` if the error first fell by the factor ``drop``
    (coarsest over smallest) and then flattened (the fixed-ratio discretisation floor of
    Quinlan et al. 2006, IJNME 66, 2064), or sits below ``floor_rel`` of the field from the
    start, or the path holds h fixed (eps -> 0 at fixed h converges to the continuous operator,
    whose smoothing error at that h is the floor); ``floor`` = finest error, order nan;
    otherwise ``inconsistent`` (the error stays O(1) relative to the field); mildly growing
    (``p <= -zero_order``): ``divergent`` if the last pairwise order is ``< -zero_order``,
    else ``not-asymptotic``; positive (``p >= zero_order``):
    ``not-asymptotic`` if the pairwise orders inside the window spread by more than
    ``spread``, else ``consistent``. A non-finite fit, or one from only two levels (a single
    pairwise order shows no trend), is ``not-asymptotic``.

    Parameters
    ----------
    h, err, rel, ref_err : array_like
        Abscissa, absolute error, relative error and reference error estimate (0 for analytic
        references), coarse to fine.
    rules : VerdictRules, optional

    Returns
    -------
    OrderFit
        ``pairwise`` holds the pairwise orders of the whole (finite) sequence.
    """
    rules = rules or VerdictRules()
    h, err, rel, ref_err = (np.asarray(a, float) for a in (h, err, rel, ref_err))
    keep = np.isfinite(err)
    h, err, rel, ref_err = h[keep], err[keep], rel[keep], ref_err[keep]
    n = int(h.size)
    if n < 2:
        return OrderFit("no-data", np.nan, np.nan, (), np.nan, n)
    pw = pairwise_orders(h, err)
    pairwise = tuple(float(x) for x in pw)
    if np.all(rel <= rules.roundoff):
        return OrderFit("exact", np.nan, np.nan, pairwise, np.nan, n)
    p, se = fit_power_law(h, err, rules.window)

    def fit(verdict: str) -> OrderFit:
        return OrderFit(verdict, p, se, pairwise, np.nan, n)

    finest_ref = ref_err[-1]
    if not np.isfinite(finest_ref) or (finest_ref > 0 and err[-1] <= rules.ref_ratio * finest_ref):
        return fit("reference-limited")
    if not np.isfinite(p) or n < 3:     # two levels give one pairwise order: no trend to judge
        return fit("not-asymptotic")
    if p <= rules.divergent_order:
        return fit("divergent")
    if abs(p) < rules.zero_order:
        if fixed_h or err[0] >= rules.drop * err.min() or rel[-1] < rules.floor_rel:
            return OrderFit("saturated", np.nan, np.nan, pairwise, float(err[-1]), n)
        return fit("inconsistent")
    if p < 0:
        return fit("divergent" if pw[-1] < -rules.zero_order else "not-asymptotic")
    inner = pw[-(min(rules.window, n) - 1):]
    return fit("not-asymptotic" if np.ptp(inner) > rules.spread else "consistent")


def orders_table(results: pd.DataFrame, rules: VerdictRules | None = None) -> pd.DataFrame:
    """One verdict row per case, region and norm of a refinement study.

    Rows are grouped by :data:`GROUP_KEYS`; rows with ``status != "ok"`` are dropped and the rest
    sorted by ``abscissa`` descending (coarse first) before :func:`classify` is applied to
    ``err_{norm}_{region}``, ``rel_{norm}_{region}`` and ``ref_err``. A region whose errors are
    nan in every ok row is omitted; a group with no ok row at all yields ``no-data`` rows for
    every region (a failed case never disappears). ``predicted`` is left nan for a later stage;
    ``pairwise`` is a string of 2-decimal orders. Rows are sorted by the group keys, then region
    (band, interior, all), then norm (linf, l2); columns are :data:`COLUMNS`.
    """
    rules = rules or VerdictRules()
    rows = []
    for key, group in results.groupby(list(GROUP_KEYS), sort=True, dropna=False):
        ok = group[group["status"] == "ok"].sort_values("abscissa", ascending=False,
                                                        kind="mergesort")
        for region in REGIONS:
            cols = [f"err_{norm}_{region}" for norm in NORMS]
            if len(ok) and ok[cols].isna().all(axis=None):
                continue
            for norm in NORMS:
                err = ok[f"err_{norm}_{region}"].to_numpy(float)
                rel = ok[f"rel_{norm}_{region}"].to_numpy(float)
                ref = ok.get(f"ref_err_{region}", ok["ref_err"])
                fit = classify(ok["abscissa"], err, rel, ref, rules,
                               fixed_h=key[GROUP_KEYS.index("path")] == "fixed-h")
                last = np.flatnonzero(np.isfinite(err))
                i = last[-1] if last.size else None
                rows.append((*key, region, norm, fit.order, fit.order_stderr, fit.verdict,
                             np.nan, " ".join(f"{x:.2f}" for x in fit.pairwise), fit.floor,
                             np.nan if i is None else err[i], np.nan if i is None else rel[i],
                             fit.n_levels))
    return pd.DataFrame(rows, columns=list(COLUMNS))
