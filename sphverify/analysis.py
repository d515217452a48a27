"""Convergence orders, Richardson/GCI estimates and verdicts for refinement studies.

Every sequence passed to the order functions is ordered **coarse to fine** (``h`` decreasing).
All logarithms are natural logarithms of the actual ratios, so non-constant refinement ratios
are handled exactly. The verdict rules are written out for users in ``docs/verdicts.md``: a
verdict is a claim, and every claim rests on the sequence itself or on a *companion* measurement
of the same case (the continuous level, or the same h at twice h/eps), never on the size of the
error alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.optimize import brentq

from .kernels import KERNELS

GROUP_KEYS = ("scene", "kernel", "operator", "variant", "treatment", "level", "path")
REGIONS = ("band", "interior", "all")
NORMS = ("linf", "l2")
COLUMNS = (*GROUP_KEYS, "region", "norm", "order", "order_stderr", "verdict", "predicted",
           "predicted_ext", "ext_m", "ext_m_t", "ext_note", "pairwise", "floor", "evidence",
           "finest_err", "finest_rel", "finest_ref", "n_levels")
VERDICTS = ("exact", "consistent", "saturated", "inconsistent", "divergent", "flat",
            "not-asymptotic", "reference-limited", "no-data")


NO_COMPANION = "no companion measurement"
DEFECT_ALONE = "the lattice defect on the field's Taylor polynomials"   # and no companion


@dataclass(frozen=True)
class VerdictRules:
    """Thresholds of :func:`classify`; what each one means is in ``docs/verdicts.md``."""

    window: int = 3             # levels in the least-squares order (the finest ones)
    ref_ratio: float = 10.0     # an error must be this many times the reference's
    zero_order: float = 0.2     # |p| below this is not resolved from 0: the error is flat
    spread: float = 0.5         # pairwise orders in the window may differ by this much
    decel: float = 0.1          # a fall of the pairwise orders beyond this (per halving of h,
                                # over at most one) is a deceleration
    floor_share: float = 0.5    # extrapolated floor / finest error: the floor dominates
    partial_share: float = 0.2  # ... a floor is in sight: not yet asymptotic
    settled: float = 0.5        # last pairwise order below this: the floor is reached
    falls: float = 0.5          # companion: a discretisation floor at least halves when h/eps
    stays: float = 0.8          # doubles; at least this much of it left: it is not one

    def __post_init__(self) -> None:
        if self.window < 2:
            raise ValueError("window must be at least 2")


@dataclass(frozen=True)
class Companion:
    """A companion measurement of a flat case: the same case with its discretisation refined.

    ``kind`` is ``"ratio"`` (the same h at twice h/eps: the particle sum refined at fixed
    smoothing) or ``"continuous"`` (the continuous formulation at the same h: no particle sum).
    ``err`` is its error and ``err_main`` the case's own error at that ``h``; ``defect`` and
    ``defect_main`` are their lattice defects (``sphverify.defect``; nan outside the interior).
    """

    kind: str
    h: float
    err: float
    err_main: float
    defect: float = math.nan
    defect_main: float = math.nan


@dataclass(frozen=True)
class OrderFit:
    """Outcome of :func:`classify`. ``order`` is nan unless the sequence is measurable and not
    at a floor; ``floor`` is the floor (``saturated``, ``inconsistent``, ``flat``); ``evidence``
    says what the verdict rests on."""

    verdict: str
    order: float
    order_stderr: float
    pairwise: tuple[float, ...]
    floor: float
    n_levels: int
    evidence: str = ""


def _halvings(h) -> float:
    """How many halvings of h separate the first and the last pairwise order of the levels
    ``h`` (each order placed at the geometric centre of its two levels): 1 for three levels
    refined by 2, 0.5 for three refined by sqrt(2). Towards a floor F, E = F + C h^q, the
    pairwise order is q g, g = C h^q / E the share of E that is not F, and it changes by
    q^2 g (1 - g) per unit of ln h: over a shorter span of h the same deceleration makes a
    smaller fall."""
    h = np.asarray(h, float)
    return float(np.log(np.sqrt(h[0] * h[1]) / np.sqrt(h[-2] * h[-1])) / np.log(2.0))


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


def floor_estimate(h, err) -> float:
    """The limit of the error as h -> 0 under the model E = F + C h^q, from three levels.

    With the levels a, b, c (coarse to fine) and any refinement ratios, q > 0 solves
    (E_a - E_b) / (E_b - E_c) = (h_a^q - h_b^q) / (h_b^q - h_c^q) (Richardson extrapolation of
    the error itself, Roache 1998 ch. 5, on a non-constant ratio as in Celik et al. 2008), then
    C = (E_b - E_c) / (h_b^q - h_c^q) and F = E_c - C h_c^q. A pure power law gives F = 0; an
    error falling onto (C > 0) or rising onto (C < 0) a plateau gives its level F. Returns nan
    unless the three errors move the same way with shrinking steps (no q > 0 fits otherwise)
    and the three steps are distinct and positive.
    """
    (ha, hb, hc), (ea, eb, ec) = np.asarray(h[-3:], float), np.asarray(err[-3:], float)
    if not (ea - eb) * (eb - ec) > 0 or len({ha, hb, hc}) < 3 or min(ha, hb, hc) <= 0:
        return math.nan
    rho = (ea - eb) / (eb - ec)

    def gap(q):
        return (ha**q - hb**q) / (hb**q - hc**q) - rho

    q_small, q_large = 1e-9, 60.0
    with np.errstate(all="ignore"):
        low, high = gap(q_small), gap(q_large)
    if not (np.isfinite(low) and np.isfinite(high)) or low >= 0 or high <= 0:
        return math.nan
    q = brentq(gap, q_small, q_large, xtol=1e-12)
    c = (eb - ec) / (hb**q - hc**q)
    return float(ec - c * hc**q)


def floor_share(floor: float, finest: float) -> float:
    """How much of the finest error is the plateau F it is heading for: F / (F + |E - F|),
    1 at the plateau, 0 without one (F nan or <= 0)."""
    if not np.isfinite(floor) or floor <= 0:
        return 0.0
    return floor / (floor + abs(finest - floor))


def _floor_verdict(floor: float, companion: Companion | None, defect: float, level: str,
                   fixed_h: bool, rules: VerdictRules, smooth_cut: bool) -> tuple[str, str]:
    """(verdict, evidence) of a case whose error stops at ``floor``: told apart by evidence.

    On the continuous level there is no particle sum left (its quadrature error is in the
    reference error), so a floor there is the formulation's own: inconsistent. On the discrete
    level a companion decides: a discretisation floor falls at least as fast as (eps/h)^1 when
    the particle sum is refined at fixed h (at least halves when h/eps doubles), and is absent
    from the continuous level. A floor that does not fall (its part of the companion's error is
    at least ``stays`` of it; it may rise, since the finer particles sample the same O(1) error
    profile closer to the wall) is carried by the continuous operator: inconsistent.

    In the interior the floor at a fixed ratio is the limit of the lattice defect D of the
    operator's own degree (``sphverify.defect``), which holds the particle sum's moment error
    and the continuous operator's. Where D accounts for the floor (within 1 - ``stays``), the
    companion's part is read off the two defects, D_c / D: the smoothing error at the
    companion's h, which may be larger than the floor and of either sign, does not enter.
    Without a companion D decides alone -- at least ``stays`` of the floor: saturated, at most
    1 - ``stays``: inconsistent -- but only for a kernel that vanishes at its support edge
    (``smooth_cut``): the continuous operator is exact on the field's Taylor polynomials there,
    so D is the particle sum's. A kernel cut with a jump leaves a continuous moment error in D.
    Anything between, or no evidence: flat.
    """
    if level == "continuous" and not fixed_h:
        return "inconsistent", "the continuous level itself"
    if companion is None:
        if not np.isfinite(defect):
            return "flat", NO_COMPANION
        if not smooth_cut:
            return "flat", (f"{NO_COMPANION}; the kernel jumps at its cut, so the lattice "
                            f"defect holds the continuous operator's moment error too")
        share = defect / floor
        text = f"{DEFECT_ALONE} is {share:.3g} x the floor"
        if share >= rules.stays:
            return "saturated", text
        if share <= 1.0 - rules.stays:
            return "inconsistent", text
        return "flat", text
    where = f"h = {companion.h:.4g}"
    if companion.kind == "continuous":
        ratio = companion.err / floor
        text = f"continuous level at {where}: {companion.err:.3g} = {ratio:.3g} x the floor"
        if fixed_h:   # eps -> 0 at fixed h: the discrete error must tend to the continuous one
            ok = abs(ratio - 1.0) <= 1.0 - rules.stays
            return ("saturated" if ok else "flat"), text
    elif (np.isfinite(companion.defect)
          and abs(companion.defect_main / floor - 1.0) <= 1.0 - rules.stays):
        # the floor is the lattice defect's (its limit at a fixed ratio): whether that falls
        # is read off the defects themselves, free of the smoothing error at h
        ratio = companion.defect / companion.defect_main
        text = (f"twice h/eps at {where}: the lattice defect, "
                f"{companion.defect_main / floor:.3g} x the floor, x {ratio:.3g}")
    else:
        own = companion.err - (companion.err_main - floor)    # the floor part of the companion
        ratio = own / floor
        text = f"twice h/eps at {where}: floor x {ratio:.3g}"
    if ratio <= rules.falls:
        return "saturated", text
    if ratio >= rules.stays:
        return "inconsistent", text
    return "flat", text


def classify(h, err, roundoff=None, ref_err=None, rules: VerdictRules | None = None, *,
             level: str = "discrete", fixed_h: bool = False,
             companion: Companion | None = None, defect: float = math.nan,
             smooth_cut: bool = True) -> OrderFit:
    """Fit the order of one case and give its verdict (rules in ``docs/verdicts.md``).

    Parameters
    ----------
    h, err : array_like
        Abscissa (h, or eps on a fixed-h path) and absolute error, coarse to fine; levels with
        a non-finite error are dropped.
    roundoff : array_like, optional
        Per level, the error that round-off alone can make (``eps_machine`` times the operator's
        absolute coefficient sums): an error at or below it carries no information. 0 if absent.
    ref_err : array_like, optional
        Per level, the reference's error as the measurement sees it (0 for analytic fields).
    level : "discrete" | "continuous"
    fixed_h : bool
        The path refines eps at a fixed h.
    companion : Companion, optional
        Evidence for a flat case (see :func:`_floor_verdict`).
    defect : float
        The finest level's lattice defect (``sphverify.defect``): the discretisation floor a
        lattice sum predicts for this region, nan where unknown. A converging sequence whose
        finest error is not at least 1/``partial_share`` times it is not yet asymptotic.
    smooth_cut : bool
        The kernel vanishes at its support edge, so that the defect alone may tell a floor
        apart when there is no companion (see :func:`_floor_verdict`).

    Returns
    -------
    OrderFit
        ``pairwise`` holds the pairwise orders of the measurable levels.
    """
    rules = rules or VerdictRules()
    h, err = np.asarray(h, float), np.asarray(err, float)
    zeros = np.zeros_like(err)
    ro = zeros if roundoff is None else np.nan_to_num(np.asarray(roundoff, float), nan=0.0)
    ref = zeros if ref_err is None else np.asarray(ref_err, float)
    keep = np.isfinite(err)
    h, err, ro, ref = h[keep], err[keep], ro[keep], ref[keep]
    n = int(h.size)
    if n < 2:
        return OrderFit("no-data", math.nan, math.nan, (), math.nan, n)
    at_roundoff = err <= ro
    if at_roundoff.all():
        return OrderFit("exact", math.nan, math.nan, (), math.nan, n, "round-off at every level")
    if not np.isfinite(ref[-1]) or (ref[-1] > 0 and err[-1] <= rules.ref_ratio * ref[-1]):
        return OrderFit("reference-limited", math.nan, math.nan, (), math.nan, n,
                        f"finest error {err[-1]:.3g}, reference {ref[-1]:.3g}")
    # levels at round-off say nothing about the order: measure the rest
    h, err = h[~at_roundoff], err[~at_roundoff]
    n = int(h.size)
    pw = pairwise_orders(h, err)
    pairwise = tuple(float(x) for x in pw)
    p, se = fit_power_law(h, err, rules.window)

    def fit(verdict: str, evidence: str = "") -> OrderFit:
        return OrderFit(verdict, p, se, pairwise, math.nan, n, evidence)

    def at_floor(floor: float, how: str) -> OrderFit:
        verdict, evidence = _floor_verdict(floor, companion, defect, level, fixed_h, rules,
                                           smooth_cut)
        return OrderFit(verdict, math.nan, math.nan, pairwise, floor, n, f"{how}; {evidence}")

    if not np.isfinite(p) or n < 3:     # two levels give one pairwise order: no trend to judge
        return fit("not-asymptotic", f"{n} measurable levels")
    if abs(p) < rules.zero_order:
        return at_floor(float(err[-1]), f"flat: order {p:+.2f}")
    floor = floor_estimate(h, err)
    share = floor_share(floor, err[-1])
    settled = abs(pw[-1]) < rules.settled
    k = min(3, len(pw))
    recent = pw[-k:]
    step = rules.decel * min(1.0, _halvings(h[-k - 1:]))
    if p < 0:
        growing = pw[-1] <= -rules.zero_order
        levelling = recent[-1] - recent[0] > step       # the growth slows down
        if (levelling or not growing) and share > rules.floor_share and settled:
            return at_floor(floor, f"the growth levels off ({share:.0%} of a plateau)")
        if levelling and share > rules.partial_share:
            return fit("not-asymptotic", f"the growth slows towards a plateau of {floor:.3g} "
                                         f"({share:.0%} of the finest error)")
        if growing:
            return fit("divergent")
        return fit("not-asymptotic", "the growth stops at the finest level")
    decelerating = recent[0] - recent[-1] > step
    if decelerating and share > rules.floor_share and settled:
        return at_floor(floor, f"heading for a floor ({share:.0%} of the finest error)")
    if decelerating and share > rules.partial_share:
        return fit("not-asymptotic", f"decelerating towards a floor of {floor:.3g} "
                                     f"({share:.0%} of the finest error)")
    inner = pw[-(min(rules.window, n) - 1):]
    if np.ptp(inner) > rules.spread:
        return fit("not-asymptotic", f"pairwise orders spread by {np.ptp(inner):.2f}")
    if np.isfinite(defect) and defect > rules.partial_share * err[-1]:
        return fit("not-asymptotic", f"a discretisation floor of {defect:.3g} (the lattice "
                                     f"defect) is {defect / err[-1]:.0%} of the finest error")
    return fit("consistent")


def orders_table(results: pd.DataFrame, rules: VerdictRules | None = None) -> pd.DataFrame:
    """One verdict row per case, region and norm of a refinement study.

    Rows are grouped by :data:`GROUP_KEYS`; rows with ``status != "ok"`` are dropped and the rest
    sorted by ``abscissa`` descending (coarse first) before :func:`classify` is applied to
    ``err_{norm}_{region}`` with ``roundoff_{norm}_{region}`` and ``ref_err_{region}``.
    Rows whose ``role`` is ``"companion"`` are not levels of the sequence: they are the
    companion measurement of their case (the same h at twice h/eps); the continuous level of
    the same case, when the study has it, is the companion of a discrete case. A region whose
    errors are nan in every ok row is omitted; a group with no ok row at all yields ``no-data``
    rows for every region (a failed case never disappears). ``predicted`` is left nan for a
    later stage; ``predicted_ext``, ``ext_m``, ``ext_m_t`` and ``ext_note`` are the band order
    predicted from the treatment's own extension (``boundary.smoothness.predict``, from the
    ``ext_dev`` columns; nan outside the band, and for treatments without sources beyond the
    walls, with the reason in ``ext_note``); they take no part in a verdict. ``pairwise`` is a
    string of 2-decimal orders. Rows are sorted by the group
    keys, then region (band, interior, all), then norm (linf, l2); columns are :data:`COLUMNS`.
    """
    rules = rules or VerdictRules()
    results = results.reset_index(drop=True)
    if "role" not in results:
        results = results.assign(role="main")
    table = {c: results[c].to_numpy() for c in results.columns}
    ok_all = table["status"] == "ok"
    level, path = GROUP_KEYS.index("level"), GROUP_KEYS.index("path")

    def groups(rows: np.ndarray, only_ok: bool) -> dict:
        """key -> _Rows of ``rows`` (positions), ok rows alone if ``only_ok``, coarse first."""
        out = {}
        for key, g in results.loc[rows].groupby(list(GROUP_KEYS), sort=True,
                                                 dropna=False)["status"]:
            index = g.index.to_numpy()
            index = index[ok_all[index]] if only_ok else index
            out[key] = _Rows(table, index[np.argsort(-table["abscissa"][index].astype(float),
                                                     kind="mergesort")])
        return out

    role = table["role"]
    companions = groups(np.flatnonzero(ok_all & (role == "companion")), True)
    by_key = groups(np.flatnonzero(role == "main"), True)
    rows = []
    for key, ok in by_key.items():
        lv = key[level]
        twin = None
        if lv == "discrete":
            other = list(key)
            other[level] = "continuous"
            twin = by_key.get(tuple(other))
        ext_m, ext_m_t, ext = _extension_prediction(key, ok)
        smooth_cut = _smooth_cut(key[GROUP_KEYS.index("kernel")])
        for region in REGIONS:
            if len(ok) and all(np.isnan(ok[f"err_{norm}_{region}"].astype(float)).all()
                               for norm in NORMS):
                continue
            for norm in NORMS:
                col = f"err_{norm}_{region}"
                err = ok[col].astype(float)
                companion = _companion(ok, col, companions.get(key), twin)
                dcol = ok.get(f"defect_{norm}_{region}")
                defect = float(dcol[-1]) if dcol is not None and len(dcol) else math.nan
                ref = ok.get(f"ref_err_{region}", ok.get("ref_err"))
                fit = classify(ok["abscissa"], err, ok.get(f"roundoff_{norm}_{region}"), ref,
                               rules, level=lv, fixed_h=key[path] == "fixed-h",
                               companion=companion, defect=defect, smooth_cut=smooth_cut)
                last = np.flatnonzero(np.isfinite(err))
                i = last[-1] if last.size else None
                rel = ok[f"rel_{norm}_{region}"].astype(float)
                p_ext, note = ext.get(norm, (np.nan, "")) if region == "band" else (np.nan, "")
                rows.append((*key, region, norm, fit.order, fit.order_stderr, fit.verdict,
                             np.nan, p_ext, ext_m, ext_m_t, note,
                             " ".join(f"{x:.2f}" for x in fit.pairwise), fit.floor, fit.evidence,
                             np.nan if i is None else err[i], np.nan if i is None else rel[i],
                             np.nan if i is None or ref is None else float(ref[i]),
                             fit.n_levels))
    return pd.DataFrame(rows, columns=list(COLUMNS))


class _Rows:
    """Some rows of a results table, column by column as numpy arrays: what one case's verdict
    reads, many times over (a pandas column access costs ~0.1 ms, an array's slice ~1 us: the
    default suite's table, 4478 verdicts, took 11 s through pandas)."""

    def __init__(self, table: dict[str, np.ndarray], index: np.ndarray):
        self._table, self._index = table, index

    def __getitem__(self, column: str) -> np.ndarray:
        return self._table[column][self._index]

    def __contains__(self, column: str) -> bool:
        return column in self._table

    def __len__(self) -> int:
        return len(self._index)

    def get(self, column: str, default=None):
        return self[column] if column in self._table else default


def _smooth_cut(kernel: str) -> bool:
    """The kernel vanishes at its support edge (smoothness >= 0); False for a kernel this
    process does not know."""
    known = KERNELS.get(kernel)
    return known is not None and known.smoothness >= 0


def _extension_prediction(key: tuple, ok: _Rows) -> tuple[float, float, dict]:
    """(m*, m*(v_t), {norm: (predicted band order, note)}) of one case from the extension's
    deviations of its levels (``boundary.smoothness``); nan without them (results from before
    the columns, an unknown treatment or operator)."""
    if "ext_dev" not in ok or not len(ok):
        return np.nan, np.nan, {}
    from . import boundary, operators
    from .boundary import smoothness

    name = dict(zip(GROUP_KEYS, key))
    try:
        treatment = boundary.get_treatment(name["treatment"])
        form = operators.get_operator(name["operator"], name["variant"])
    except KeyError:
        return np.nan, np.nan, {}
    return smoothness.predict(treatment, form, ok["h"], ok["ext_dev"], ok["ext_dev_t"],
                              ok["ext_scale"], ok.get("ext_dev_mean"), ok.get("ext_dev_mean_t"))


def _companion(ok: _Rows, col: str, extra: _Rows | None, twin: _Rows | None) -> Companion | None:
    """The companion of one case, region and norm: the continuous level at the finest h the
    two share (when the study has it), else the study's twice-h/eps measurement."""
    own = dict(zip(ok["h"], ok[col].astype(float)))
    if twin is not None and len(twin):
        shared = [h for h in twin["h"] if h in own and np.isfinite(own[h])]
        if shared:
            h = min(shared)
            value = float(twin[col][twin["h"] == h][0])
            if np.isfinite(value):
                return Companion("continuous", float(h), value, float(own[h]))
    if extra is not None and len(extra):
        dcol = col.replace("err_", "defect_", 1)
        nan = np.full(len(extra), np.nan)
        defect = extra[dcol].astype(float) if dcol in extra else nan
        own_defect = dict(zip(ok["h"], ok[dcol])) if dcol in ok else {}
        order = np.argsort(extra["h"].astype(float), kind="stable")
        for h, value, d in zip(extra["h"][order], extra[col].astype(float)[order],
                               defect[order]):
            if h in own and np.isfinite(value) and np.isfinite(own[h]):
                return Companion("ratio", float(h), float(value), float(own[h]), float(d),
                                 float(own_defect.get(h, math.nan)))
    return None
