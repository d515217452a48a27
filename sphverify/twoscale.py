"""The two-scale picture: the band error over (h, h/eps), with the continuous level as its limit.

SPH is a two-scale method (the smoothing length h and the spacing eps): a discrete operator
follows its continuous formulation only where eps/h -> 0 fast enough. For a case whose band error
does not converge at a fixed h/eps, the study measures a small map E(h, h/eps) -- at the scene's
h values and h/eps = r_min (the scene's smallest ratio) times 1, 2, 4, 8, within a pair budget,
and the continuous level at the same h (evaluated at the band particles, by Gauss quadrature)
-- and fits the discrete part

    D(h, r) = E(h, r) - E_c(h) ~ A h^a r^(-k),        r = h/eps,

where it is resolved (at least twice E_c, so that norms may be subtracted). On a path eps ~ h^p,
r ~ h^(1-p) and D ~ h^(a + (p-1) k): the discrete order matches the continuous order q when
p >= 1 + (q - a)/k, the slowest such path (docs/theory.md §5; Macia et al. 2012 for the
boundary-integral case, where D ~ (eps/h)^2/h gives p >= 2).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from . import analysis

__all__ = ["MAP_PAIRS", "FACTORS", "map_tasks", "maps", "slowest_path"]

MAP_PAIRS = 4e6          # the largest measurement of a map cell
FACTORS = (2, 4, 8)       # the map's h/eps: the scene's smallest, times 1 and these
QUADRATURE = 4            # cells per h of the map's continuous column (its error is in ref_err)
BALL = {1: 2.0, 2: math.pi, 3: 4.0 * math.pi / 3.0}


def _pairs(n: float, dim: int, radius: float, eps: float) -> float:
    return n * BALL[dim] * (radius / eps) ** dim


def map_tasks(scene, results: pd.DataFrame, orders: pd.DataFrame, radius,
              max_memory: float | None = None) -> list[dict]:
    """The tasks of the map of one scene on a box domain with walls, for its first kernel, for
    the band cases worth a map: on a fixed-ratio path those not consistent there; on a two-scale
    path every band case (the map's columns are fixed-ratio paths of their own). No companion
    measurement changes the choice (it turns a floor into saturated, inconsistent or flat, never
    consistent: docs/verdicts.md), so the run starts a map beside its scene's companions.
    A cell is measured when its pairs stay within MAP_PAIRS and its memory estimate
    (``budget.estimate``) within ``max_memory`` (default: the run's default limit)."""
    from . import budget

    limit = budget.limit(max_memory)
    kernel = scene.kernels[0]
    band = orders[(orders.scene == scene.name) & (orders.kernel == kernel)
                  & (orders.level == "discrete") & (orders.region == "band")
                  & (orders.norm == "linf")]
    if scene.path.startswith("h/eps="):
        band = band[~band.verdict.isin(["consistent", "exact"])]
    if band.empty:
        return []
    cases = {"treatments": sorted(set(band.treatment)),
             "operators": sorted({f"{o}/{v}" for o, v in zip(band.operator, band.variant)})}
    own = results[(results.scene == scene.name) & (results.kernel == kernel)
                  & (results.role == "main")].groupby("h").agg(n=("n_particles", "max"),
                                                                nb=("n_band", "max"))
    grid = _grid([lv.h / lv.eps for lv in scene.levels])
    out = []
    for i, lv in enumerate(scene.levels):
        n, nb = own.loc[lv.h, "n"], own.loc[lv.h, "nb"]
        base = {"scene": scene.to_dict(), "kernel": kernel, "resolution": i, "vtu": None,
                "role": "map", **cases}
        for r in grid:
            eps = lv.h / r
            if abs(eps / lv.eps - 1.0) < 1e-9:
                continue                                   # the scene's own level
            if _pairs(n * (lv.eps / eps) ** scene.dim, scene.dim, radius(lv.h), eps) <= MAP_PAIRS:
                out.append(base | {"level": "discrete", "eps_factor": eps / lv.eps})
        cell = lv.h / QUADRATURE
        if _pairs(nb, scene.dim, radius(lv.h), cell) * 5**scene.dim <= MAP_PAIRS:
            out.append(base | {"level": "continuous", "quadrature": QUADRATURE,
                               "band_only": True})
    return [t for t in out if budget.estimate(scene, t).bytes <= limit]


def _grid(ratios) -> list[float]:
    r0 = min(ratios)
    return [r0 * 2.0**k for k in range(len(FACTORS) + 1)]


def _table(cells: pd.DataFrame, grid: list[float]) -> pd.DataFrame:
    """E(h, h/eps) on the grid's columns (a cell whose h/eps is within 10 % of a grid ratio;
    the spacing is rounded to fit the box) and the continuous level as the last column."""
    disc = cells[cells.level == "discrete"]
    table = pd.DataFrame(index=sorted(set(cells.h), reverse=True), dtype=float)
    for r in grid:
        near = disc[(disc.ratio / r - 1.0).abs() < 0.1].set_index("h")["err"]
        table[f"{r:.3g}"] = near.groupby(level=0).first().reindex(table.index)
    table["continuous"] = cells[cells.level == "continuous"].set_index("h")["err"].reindex(
        table.index)
    table.index.name = "h"
    return table


def slowest_path(cells: pd.DataFrame, q: float) -> dict:
    """Fit ln D = c + a ln h - k ln r over the resolved cells (D = E - E_c with E >= 2 E_c,
    E_c the continuous error at that h) and return a, k, the slowest exponent
    p_min = max(1, 1 + (q - a)/k) and the cell count; nan where fewer than four resolved
    cells span two h and two ratios, or the discrete part does not fall with h/eps (k <= 0)."""
    cont = cells[cells.level == "continuous"].set_index("h")["err"]
    disc = cells[cells.level == "discrete"]
    ec = disc.h.map(cont)
    ok = disc[np.isfinite(ec) & (disc.err >= 2.0 * ec)]
    out = {"a": math.nan, "k": math.nan, "p_min": math.nan, "cells": len(ok), "q": q}
    if len(ok) < 4 or ok.h.nunique() < 2 or ok.ratio.round(1).nunique() < 2:
        return out
    design = np.column_stack([np.ones(len(ok)), np.log(ok.h), -np.log(ok.ratio)])
    coef, *_ = np.linalg.lstsq(design, np.log(ok.err - ec[ok.index]), rcond=None)
    a, k = float(coef[1]), float(coef[2])
    out |= {"a": a, "k": k}
    if k > 0 and np.isfinite(q):
        out["p_min"] = max(1.0, 1.0 + (q - a) / k)
    return out


def maps(results: pd.DataFrame) -> list[dict]:
    """Every measured map: its case, the table of band L-infinity errors, the continuous order
    q (fitted on the continuous column; 0 where it is flat) and the fitted slowest path."""
    out = []
    if "role" not in results:
        return out
    ok = results[(results.status == "ok") & results.role.isin(["main", "map"])]
    keys = ["scene", "kernel", "treatment", "operator", "variant"]
    mapped = set(map(tuple, ok.loc[ok.role == "map", keys].drop_duplicates().to_numpy()))
    for key, rows in ok.groupby(keys, sort=True):
        if key not in mapped:
            continue
        cells = pd.DataFrame({"h": rows.h, "ratio": rows.h / rows.eps, "level": rows.level,
                              "err": rows.err_linf_band})
        main = rows[(rows.role == "main") & (rows.level == "discrete")]
        table = _table(cells, _grid(main.h / main.eps))
        cont = table["continuous"].dropna()
        q = math.nan
        if len(cont) >= 3:
            fit = analysis.classify(cont.index.to_numpy(), cont.to_numpy(), level="continuous")
            q = fit.order if fit.verdict == "consistent" else (
                0.0 if fit.verdict == "inconsistent" else math.nan)
        out.append(dict(zip(keys, key)) | {"table": table} | slowest_path(cells, q))
    return out
