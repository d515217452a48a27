"""The closest point on a set of segments (polygons and 2-D mesh boundaries): the compiled pass
against a brute-force projection written here, and the L-shape's feet at points whose answer is
known by hand."""

import numpy as np
import pytest

from sphverify.geometry import LSHAPE, nearest_on_segments


def brute_force(x, a, b):
    """Every point projected on every segment, the nearest kept (the first of equals)."""
    e = b - a
    t = np.clip(((x[:, None, :] - a[None]) * e[None]).sum(-1) / (e * e).sum(-1), 0.0, 1.0)
    p = a[None] + t[..., None] * e[None]
    d = np.sqrt(((x[:, None, :] - p) ** 2).sum(-1))
    j = np.argmin(d, axis=1)
    return p[np.arange(len(x)), j], j, d.min(axis=1)


def test_the_nearest_segment_is_the_brute_force_one():
    rng = np.random.default_rng(7)
    a, b = rng.uniform(-1, 1, (12, 2)), rng.uniform(-1, 1, (12, 2))
    x = rng.uniform(-2, 2, (5000, 2))
    foot, j = nearest_on_segments(x, a, b)
    want_foot, want_j, dist = brute_force(x, a, b)
    assert np.array_equal(j, want_j)
    np.testing.assert_allclose(foot, want_foot, rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(x - foot, axis=1), dist, rtol=1e-14)


def test_each_points_candidates_give_the_segment_index_itself():
    rng = np.random.default_rng(8)
    a, b = rng.uniform(-1, 1, (30, 2)), rng.uniform(-1, 1, (30, 2))
    x = rng.uniform(-1, 1, (400, 2))
    _, nearest = nearest_on_segments(x, a, b)
    others = np.array([rng.choice(np.setdiff1d(np.arange(30), [k]), 4, replace=False)
                       for k in nearest])
    candidates = np.column_stack([others[:, :2], nearest, others[:, 2:]])
    foot, j = nearest_on_segments(x, a, b, candidates)
    assert np.array_equal(j, nearest)           # an index into a, b, not into the candidates
    assert np.array_equal(foot, nearest_on_segments(x, a, b)[0])


@pytest.mark.parametrize("point, foot, edge", [
    ((0.5, 0.5), (0.5, 0.0), 2),       # above the inner horizontal edge (0, 0)-(1, 0)
    ((-0.5, -0.4), (0.0, -0.4), 1),    # left of the inner vertical edge (0, -1)-(0, 0)
    ((0.5, -0.5), (0.0, -0.5), 1),     # in the missing quadrant, on its bisector: the tie goes
                                       # to the first edge
    ((1.5, 1.5), (1.0, 1.0), 3),       # beyond a convex vertex: the vertex, first edge there
    ((-0.2, 0.3), (0.0, 0.0), 1),      # nearest to the re-entrant corner itself
])
def test_the_lshape_feet_known_by_hand(point, foot, edge):
    got, j = LSHAPE.closest_point(np.array([point]))
    np.testing.assert_allclose(got[0], foot, atol=1e-15)
    assert nearest_on_segments(np.array([point]), *LSHAPE._edges())[1][0] == edge
