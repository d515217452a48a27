"""The continuous level on the L-shape: Gauss cells of its bounding box that it holds, ending at
its walls and its re-entrant corner (sphverify.particles.quadrature), and the particle layer's
volume the memory estimate charges for a polygon."""

from __future__ import annotations

import numpy as np
import pytest

from sphverify.geometry import make_domain
from sphverify.particles import layer_volume, quadrature

LSHAPE = make_domain({"kind": "lshape"})          # [-1, 1]^2 without the quadrant x > 0, y < 0


@pytest.mark.parametrize("p, q", [(0, 0), (3, 2), (1, 4), (5, 5)])
def test_the_cells_integrate_polynomials_over_the_l_exactly(p, q):
    """5 Gauss points per axis are exact for degree 9 in each variable; the square's integral of
    x^p y^q less the missing quadrant's."""
    nodes = quadrature(LSHAPE, 0.05, 5)

    def box(a, b, c, d):
        return ((b ** (p + 1) - a ** (p + 1)) / (p + 1)) * ((d ** (q + 1) - c ** (q + 1)) / (q + 1))
    want = box(-1, 1, -1, 1) - box(0, 1, -1, 0)
    got = np.sum(nodes.volume * nodes.x[:, 0] ** p * nodes.x[:, 1] ** q)
    assert got == pytest.approx(want, rel=1e-13, abs=1e-14)


def test_cells_that_miss_a_vertex_are_refused_in_one_line():
    with pytest.raises(ValueError, match="do not end at the polygon's vertices"):
        quadrature(LSHAPE, 0.3, 5)


def test_the_polygon_layer_is_a_strip_along_the_edges_with_discs_at_the_vertices():
    """Perimeter 8, six vertices: 8 d + 6 pi d^2, against the bounding box's (2 + 2d)^2 that
    was charged before (10 times more at d = 0.05); it bounds the band inside as well."""
    d = 0.05
    assert layer_volume(LSHAPE, d) == pytest.approx(8 * d + 6 * np.pi * d**2)
    nodes = quadrature(LSHAPE, 0.01, 2)
    band = nodes.volume[LSHAPE.wall_distance(nodes.x) < d].sum()
    assert band <= layer_volume(LSHAPE, d)                # it bounds the band inside
    assert layer_volume(LSHAPE, d) < (2 + 2 * d) ** 2 / 9
