"""Takeda's ghosts: values that depend on the pair (Takeda, Miyama & Sekiya 1994, PTP 92:939;
Morris, Fox & Zhu 1997, JCP 136:214).

The ghosts are the mirror images of the fluid (``boundary.images``); for a target i and a ghost
g the ghost's value is the chord through the target's wall value and its own value, extrapolated
to the ghost's depth:

  takeda        u_ig = u_w - (d_g/d_i) (u_i - u_w)
  takeda-gamma  the same, every row divided by gamma_i = sum_j V_j W_ij over the fluid
  morris1997    u_ig = u_w - min(beta_max, d_g/d_i) (u_i - u_w), beta_max = 1.5

with d_i the target's wall distance, u_w the field's value at the target's foot on the wall and
d_g the ghost's distance from the domain (beyond an edge or corner, from that edge or corner).
A value of the target, not of the ghost's source, it enters the operator as pair values
(``values.PairValues``: alpha = 0, beta = -r, gamma = (1 + r) u_w with r = d_g/d_i); periodic
images copy their source. docs/theory.md §4.7: Takeda's Morris Laplacian is O(1),
-u''(0)(1 - gamma); divided by gamma O(h); the cap makes it O(1/h) (m* = 1).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from . import Treatment, register_treatment
from .context import outside_frame
from .values import PairValues, mixing

BETA_MAX = 1.5


def _chord(cap: float | None):
    def values(ctx, part, field, conditions):
        img, blk = ctx.image_part()
        ghost = img.wall_mask()
        depth = np.where(ghost, outside_frame(ctx.domain, img.y)[2], 0.0)
        foot, _, dist = ctx.targets()
        rows, cols = blk.pairs.rows, blk.pairs.indices
        r = depth[cols] / dist[rows]
        if cap is not None:
            r = np.minimum(r, cap)
        g = ghost[cols]
        wall = field.value(foot)[rows]
        pair = PairValues(np.where(g, 0.0, 1.0), np.where(g, -r, 0.0),
                          np.where(g[:, None], (1.0 + r)[:, None] * wall, 0.0))
        copy = mixing(img.source, np.ones(img.n), np.zeros((img.n, field.n_components)),
                      len(ctx.y))
        return replace(copy, pair=pair)
    return values


register_treatment(Treatment(
    "takeda", "Takeda et al. 1994: ghost value u_w - (d_g/d_i)(u_i - u_w), per pair",
    sources=("mirror",), values=_chord(None)))
register_treatment(Treatment(
    "takeda-gamma", "Takeda's ghosts, every row divided by gamma_i = sum_j V_j W_ij over the fluid",
    sources=("mirror",), values=_chord(None), renormalise="discrete"))
register_treatment(Treatment(
    "morris1997", f"Morris et al. 1997: u_w - min({BETA_MAX:g}, d_g/d_i)(u_i - u_w), per pair",
    sources=("mirror",), values=_chord(BETA_MAX)))
