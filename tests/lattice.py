"""The 2-D cartesian lattice around a particle, for the tests that recompute lattice sums: the
neighbour offsets (x, y), their distances r and the weights V K = -V W'(r)/r at h = 1."""

from __future__ import annotations

import numpy as np

from sphverify.kernels import get_kernel


def cartesian_2d(kernel: str, ratio: float):
    """(kk, x, y, r) over the neighbours inside the support of ``kernel`` at h = 1 on the
    lattice of spacing 1/ratio (the particle itself left out)."""
    k = get_kernel(kernel)
    eps = 1.0 / ratio
    n = int(np.ceil(k.radius_scale * ratio)) + 1
    x, y = (a.ravel() for a in np.meshgrid(np.arange(-n, n + 1) * eps,
                                           np.arange(-n, n + 1) * eps, indexing="ij"))
    r = np.hypot(x, y)
    m = (r > 0) & (r < k.radius_scale)
    x, y, r = x[m], y[m], r[m]
    return -k.derivative(r, 1.0, 2) / r * eps**2, x, y, r
