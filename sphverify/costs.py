"""The cost to reach a stated error: the number a user chooses a treatment by.

For every case (scene, kernel, operator/variant, treatment, level, path) the relative L-infinity
error of the boundary band (of the interior where a domain has no walls) is read against the run
time of its levels (the work-precision curve of the report's figures) at a target error E*:

* reached within the measured levels: interpolated on the curve in log-log between the first
  level that reaches it and the one before;
* below the finest error of a case that converges (verdict ``consistent``): extrapolated along
  the line ``ln E = a + b ln t`` fitted over the finest ``window`` levels, and marked so;
* above the coarsest error: reached at the coarsest level already (``<= t``);
* never, when the finest error is above it and the case does not converge (an inconsistent,
  saturated, flat or divergent row: its error stops, or grows), or the fitted line does not
  fall.

Time is ``time_s``: the case's set-up (particles, images, neighbour search), assembly and one
evaluation (the median of repeats) -- the cost of computing the operator once from particle
positions.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

__all__ = ["TARGETS", "CASE", "cost_to_error", "describe"]

TARGETS = (1e-2, 1e-3)
CASE = ["scene", "kernel", "operator", "variant", "treatment", "level", "path"]


def _one(t: np.ndarray, e: np.ndarray, verdict: str, target: float, window: int
         ) -> tuple[float, str]:
    """(seconds, how): how = "interpolated", "extrapolated", "coarsest" or "never"."""
    keep = np.isfinite(t) & np.isfinite(e) & (t > 0) & (e > 0)
    t, e = np.log(t[keep]), np.log(e[keep])
    goal = math.log(target)
    if len(t) < 2:
        return math.nan, "never"
    if e[0] <= goal:
        return float(math.exp(t[0])), "coarsest"
    below = np.flatnonzero(e <= goal)
    if below.size:                     # the first level that reaches it, and the one before
        k = int(below[0])
        w = (goal - e[k - 1]) / (e[k] - e[k - 1])
        return float(math.exp(t[k - 1] + w * (t[k] - t[k - 1]))), "interpolated"
    b, a = np.polyfit(t[-window:], e[-window:], 1)
    if verdict != "consistent" or not b < 0:
        return math.nan, "never"
    return float(math.exp((goal - a) / b)), "extrapolated"


def cost_to_error(results: pd.DataFrame, orders: pd.DataFrame,
                  targets: tuple[float, ...] = TARGETS, window: int = 3) -> pd.DataFrame:
    """One row per case: the region used, its verdict, and per target the time to reach it
    (``t_<target>``) with how it was read (``how_<target>``); module docstring."""
    rows = []
    main = results[results.role == "main"] if "role" in results else results
    main = main[main.status == "ok"]
    linf = orders[orders.norm == "linf"]
    verdicts = dict(zip(linf[CASE + ["region"]].itertuples(index=False, name=None),
                        linf.verdict.astype(str)))
    for key, g in main.groupby(CASE, sort=True):
        region = "band" if g.rel_linf_band.notna().to_numpy().any() else "interior"
        g = g.sort_values("abscissa", ascending=False)
        verdict = verdicts.get((*key, region), "no-data")
        row = dict(zip(CASE, key)) | {"region": region, "verdict": verdict}
        t, e = g.time_s.to_numpy(float), g[f"rel_linf_{region}"].to_numpy(float)
        for target in targets:
            row[f"t_{target:g}"], row[f"how_{target:g}"] = _one(t, e, verdict, target, window)
        rows.append(row)
    return pd.DataFrame(rows)


def describe(seconds: float, how: str) -> str:
    """A cell: '0.42 s', '~3.1 s' (extrapolated), '<= 0.01 s' (the coarsest level), 'never'."""
    if how == "never":
        return "never"
    mark = {"extrapolated": "~", "coarsest": "<= "}.get(how, "")
    return f"{mark}{seconds:.3g} s"
