"""How smooth a treatment makes the field across the wall, and the band order that follows
(docs/theory.md §4.3, §4.16).

A treatment that sums over sources outside the domain (mirror images, a dummy layer) gives them
values u_g = P u + a (``values.ValueMap``), or per pair u_ig = alpha (P u + a)_g + beta u_i +
gamma (``values.PairValues``: Takeda's chord). Their deviation from the field's own smooth
continuation at the source,

    D_ig = u_ig - u(y_g),

is the extension lemma's D(y) of §4.2 sampled at the sources within the support of the band
targets. With the source depths at a fixed fraction of h, max |D| = O(h^m*), m* the effective
jump order of §4.3 (the first normal derivative that jumps, plus the order in h of that jump),
so m* is the slope of ln max |D| against ln h over the levels (:func:`jump_order`), and the
band order of an operator of differential order k is min(m* - k, 2) with the adjustments of
§4.3 (:func:`band_order`). A vector field is split at each source into the normal component
and the tangential ones (the divergence takes min(m*(v_n) - 1, m*(v_t)), §4.9).

An operator whose pair weight depends on the distance alone (``OperatorForm.radial``:
interpolation, Morris, their MPS twins) sums D over a target's sources with that weight, so a
part of D odd in the offset along the wall cancels where the sources are symmetric about the
target's normal (a flat or curved wall) and survives where they are not (a corner): Takeda's
chord misses the tangential offset t u_t, a value jump O(h), which only the gradient sees on a
smooth wall (§4.17, §4.22). For these operators m* is read off the weighted means
max_i |sum_g w_ig D_ig| / sum_g w_ig instead, with the two weights V W and V |W'|/r, whichever
cancels less.
"""

from __future__ import annotations

import math

import numpy as np

from ..geometry import Box
from .context import outside_frame

__all__ = ["deviation", "jump_order", "band_order", "predict", "INTERIOR_ORDER", "ROUNDOFF",
           "SETTLED"]

INTERIOR_ORDER = 2     # the interior smoothing order of the registered kernels (§2)
ROUNDOFF = 1e3         # deviations below ROUNDOFF eps_mach (field scale) are round-off
SETTLED = 0.3          # a fitted m* within this of an integer is that integer


def _one_wall(domain, y: np.ndarray, names: np.ndarray) -> np.ndarray:
    """True for points beyond a single wall (not beyond an edge or a corner)."""
    if not isinstance(domain, Box):
        return names != "corner"
    walled = ~np.asarray(domain.periodic)
    lo, hi = np.asarray(domain.lo)[walled], np.asarray(domain.hi)[walled]
    beyond = (y[:, walled] < lo) | (y[:, walled] > hi)
    return beyond.sum(axis=1) <= 1


def _outside(ctx, treatment):
    """(block, source mask, outward normals, beyond a single wall, index of the value map) of
    every source set beyond the walls that ``treatment`` sums over, in the order of
    ``boundary.value_maps``."""
    out, k = [], 1
    if ctx.has_images:
        if "mirror" in treatment.sources:
            img, blk = ctx.image_part()
            ghost = img.wall_mask()
            used = np.zeros(img.n, bool)            # the images a band target sums over
            used[blk.pairs.indices[_band_pairs(blk.pairs.indptr, ctx.band)[0]]] = True
            ghost &= used
            normal, single = np.zeros_like(img.y), np.zeros(img.n, bool)
            if ghost.any():
                _, normal[ghost], _, names = outside_frame(ctx.domain, img.y[ghost])
                single[ghost] = _one_wall(ctx.domain, img.y[ghost], names)
            out.append((blk, ghost, normal, single, k))
        k += 1
    if "layer" in treatment.sources:
        lay, blk = ctx.layer()
        out.append((blk, np.ones(lay.n, bool), lay.normal, _one_wall(ctx.domain, lay.y, lay.wall),
                    k))
    return out


def _band_pairs(indptr: np.ndarray, band: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(positions, targets) of the pairs of the targets ``band`` selects, in the pairs' order
    (without a pass over the pairs of the other targets)."""
    targets = np.flatnonzero(band)
    counts = indptr[targets + 1] - indptr[targets]
    start = np.repeat(indptr[targets] - (np.cumsum(counts) - counts), counts)
    return start + np.arange(len(start)), np.repeat(targets, counts)


def _pair_values(vmap, u_src: np.ndarray, u_own: np.ndarray, rows: np.ndarray,
                 cols: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """u_ig on the pairs at positions ``keep`` (targets i ``rows``, sources g ``cols``):
    (P u + a)_g, or with pair values alpha (P u + a)_g + beta u_i + gamma."""
    base = vmap.apply(u_src)[cols]
    p = vmap.pair
    if p is None:
        return base
    return (p.alpha[keep, None] * base + p.beta[keep, None] * u_own[rows] + p.gamma[keep])


def _largest_mean(num: np.ndarray, den: np.ndarray) -> float:
    """max over the targets with sources of |num_i| / den_i (num: (2, n, c) per weight)."""
    out = 0.0
    for s, w in zip(num, den):
        has = w > 0
        if has.any():
            out = max(out, float(np.linalg.norm(s[has] / w[has, None], axis=1).max()))
    return out


def deviation(ctx, treatment, maps, field, values=None
              ) -> tuple[float, float, float, float, float]:
    """(max |D| of the scalar field or of the normal component, max |D| of the tangential
    components (nan for a scalar), the field's scale max |u| over the fluid, the largest
    weighted mean of the scalar or normal D over a band target's sources (module docstring),
    the same of the tangential D (nan for a scalar)) over the pairs of a band target and a
    source beyond the walls; nan when there is no such pair.
    A vector field is split along the normal at the sources beyond a single wall only: beyond
    an edge or a corner there is no one normal, and the composed extension carries there the
    first jumps of its walls (docs/theory.md §4.12).

    ``maps``: the treatment's value maps for ``field`` (``boundary.value_maps``); ``field`` must
    evaluate anywhere (an analytic field): its values beyond the walls are the continuation;
    ``values``: its (values at ctx.y, values at ctx.x) when the caller has them."""
    u_src, u_own = values if values is not None else (field.value(ctx.y), field.value(ctx.x))
    scale = float(np.max(np.linalg.norm(u_src, axis=1)))
    parts = _outside(ctx, treatment)
    vector = field.n_components > 1
    none = (math.nan, math.nan, scale, math.nan, math.nan)
    if not parts:
        return none
    dev_n, dev_t, seen = 0.0, 0.0 if vector else math.nan, False
    n, c = len(ctx.x), field.n_components
    num_n, num_t = np.zeros((2, n, 1)), np.zeros((2, n, c))     # sum w D per weight, target
    den = np.zeros((2, n))                                       # sum w (V W, then V |W'|/r)
    for blk, mask, normal, single, k in parts:
        pos, tgt = _band_pairs(blk.pairs.indptr, ctx.band)
        src = blk.pairs.indices[pos]
        ok = mask[src] & (single[src] if vector else True)
        keep, rows, cols = pos[ok], tgt[ok], src[ok]
        if not len(keep):
            continue
        seen = True
        vals = _pair_values(maps[k], u_src, u_own, rows, cols, keep)
        beyond, at = np.unique(cols, return_inverse=True)   # the continuation, once per source
        e = vals - field.value(blk.y[beyond])[at]
        et = None
        if vector:
            nrm = normal[cols]
            en = np.einsum("ic,ic->i", e, nrm)
            et = e - en[:, None] * nrm
            dev_t = max(dev_t, float(np.linalg.norm(et, axis=1).max()))
        else:
            en = e[:, 0]
        dev_n = max(dev_n, float(np.abs(en).max()))
        for j, weight in enumerate((blk.w[keep], np.abs(blk.f[keep]))):
            num_n[j, :, 0] += np.bincount(rows, weight * en, n)
            den[j] += np.bincount(rows, weight, n)
            for a in range(c if vector else 0):
                num_t[j, :, a] += np.bincount(rows, weight * et[:, a], n)
    if not seen:
        return none
    mean_t = _largest_mean(num_t, den) if vector else math.nan
    return dev_n, dev_t, scale, _largest_mean(num_n, den), mean_t


def jump_order(h, dev, scale, window: int = 3) -> tuple[float, str]:
    """(m*, how) from the deviations ``dev`` at the levels ``h`` (any order): the least-squares
    slope of ln dev on ln h over the finest ``window`` levels whose deviation is above
    ROUNDOFF eps_mach ``scale``; inf ("smooth") when the finest level's is below it (the
    extension is exact to round-off); nan when it cannot be measured (fewer than two values of
    h above round-off: a single level, a fixed-h path)."""
    h, dev, scale = (np.asarray(a, float) for a in (h, dev, scale))
    ok = np.isfinite(dev) & np.isfinite(h) & (h > 0)
    if not ok.any():
        return math.nan, "no deviation measured"
    h, dev, scale = h[ok], dev[ok], scale[ok]
    order = np.argsort(h)
    h, dev, scale = h[order], dev[order], scale[order]
    floor = ROUNDOFF * np.finfo(float).eps * scale
    if dev[0] <= floor[0]:
        return math.inf, "smooth: exact to round-off"
    above = np.flatnonzero(dev > floor)[:window]
    hs = np.unique(h[above])
    if len(hs) < 2:
        return math.nan, "fewer than two values of h above round-off: no order in h"
    m = float(np.polyfit(np.log(h[above]), np.log(dev[above]), 1)[0])
    return m, f"slope of ln max|D| over {len(above)} levels"


def _settled(m: float) -> float:
    """m rounded to an integer when within SETTLED of one (inf and nan kept), else nan."""
    if not math.isfinite(m):
        return m
    r = round(m)
    return float(r) if abs(m - r) <= SETTLED else math.nan


def band_order(m: float, m_t: float, treatment, form, norm: str = "linf",
               m_mean: float = math.nan, m_t_mean: float = math.nan) -> tuple[float, str]:
    """(predicted band order, note) of ``form`` under ``treatment`` from the jump orders m*
    (m_t: the tangential components' for a vector field, else nan; m_mean, m_t_mean: the
    weighted means', where known), docs/theory.md §4.3, §4.16:

      min(m* - k, 2) with k = form.order, m* of the weighted means for a radial form
      (``form.radial``); the divergence min(m*(v_n) - 1, m*_t, 2) (§4.9), with m*_t = m*(v_t),
      or m*(v_t) - 1 where the tangential deviation is odd along the wall (its means of a
      higher order: the tangential derivative sees it); another operator on a vector field
      min(m*(v_n), m*(v_t)) - k; every gradient form alike, the corrected one included (the
      support is complete, adjustment 1); L2 over the band + 1/2 (§4.10).

    nan, with the reason, for a treatment without sources beyond the walls (its table
    prediction stands), for one that also divides by gamma (adjustment 2: it raises the order
    by one only where the leading error is -(1 - gamma) times the exact value, which the
    extension alone does not tell; the Bonet-Lok corrected gradient is unchanged by a row
    factor and keeps its prediction) and for an m* that is not (near) an integer."""
    if not treatment.ghosts:
        return math.nan, "no extension (the theory table's prediction stands)"
    if treatment.shepard and form.variant != "corrected":
        return math.nan, (f"m* = {m:.2f}; divided by gamma over a complete support: +1 only "
                          "where the leading error is -(1 - gamma) x exact (§4.3, adj. 2), "
                          "not computed")
    vector = form.acts_on == "vector"
    radial = form.radial and not vector and not math.isnan(m_mean)
    if radial:
        m_max, m = m, m_mean
    mn, mt = _settled(m), _settled(m_t) if vector else math.inf
    if math.isnan(mn) or math.isnan(mt):
        what = f"m* = {m:.2f}" + (f", m*(v_t) = {m_t:.2f}" if vector else "")
        return math.nan, f"{what}: not settled on an integer"
    k = form.order
    odd = vector and math.isfinite(mt) and _settled(m_t_mean) > mt
    if vector and form.operator == "divergence" and odd:
        p, rule = min(mn - 1, mt - 1), ("min(m*(v_n) - 1, m*(v_t) - 1, 2): v_t's deviation is "
                                       f"odd along the wall (means m* = {m_t_mean:.2f})")
    elif vector and form.operator == "divergence":
        p, rule = min(mn - 1, mt), "min(m*(v_n) - 1, m*(v_t), 2)"
    elif vector:
        p, rule = min(mn, mt) - k, f"min(m*(v_n), m*(v_t)) - {k}, capped at 2"
    else:
        p, rule = mn - k, f"min(m* - {k}, 2)"
    p = float(min(p, INTERIOR_ORDER))
    shown = "inf" if math.isinf(mn) else f"{mn:.0f}"
    note = f"m* = {shown}" + (f", m*(v_t) = {mt:g}" if vector else "") + f": {rule}"
    if radial:
        note = f"{note} (m* of the weighted means, radial weight; of max |D|: {m_max:.2f})"
    if norm == "l2":
        return p + 0.5, note + " + 1/2 (L2 over the band)"
    return p, note


def predict(treatment, form, h, dev, dev_t, scale, dev_mean=None, dev_mean_t=None
            ) -> tuple[float, float, dict]:
    """(m*, m*(v_t), {norm: (predicted band order, note)}) of one case from its levels'
    deviations (``deviation``; ``dev_mean``, ``dev_mean_t`` the weighted means, None where the
    results lack them): :func:`jump_order` then :func:`band_order` for the band's L-infinity
    and L2 norms. m*(v_t) is nan for a scalar field."""
    m, how = jump_order(h, dev, scale)
    m_t = m_mean = m_t_mean = math.nan
    if form.acts_on == "vector":
        m_t, how_t = jump_order(h, dev_t, scale)
        how = f"{how}; v_t: {how_t}"
        if dev_mean_t is not None:
            m_t_mean = jump_order(h, dev_mean_t, scale)[0]
    elif form.radial and dev_mean is not None:
        m_mean = jump_order(h, dev_mean, scale)[0]
    out = {}
    for norm in ("linf", "l2"):
        p, note = band_order(m, m_t, treatment, form, norm, m_mean, m_t_mean)
        out[norm] = (p, note if np.isfinite(p) or not treatment.ghosts else f"{note} ({how})")
    return m, m_t, out
