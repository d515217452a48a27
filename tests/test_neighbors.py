"""Neighbour search: the numba cell list against scipy's cKDTree (the check neighbors.py names)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from sphverify import neighbors
from sphverify.neighbors import Pairs, pairs


def _reference(x: np.ndarray, y: np.ndarray, radius: float) -> list[list[int]]:
    """Sorted cKDTree.query_ball_point lists (it uses <= radius; ties have measure zero here)."""
    if len(y) == 0:
        return [[] for _ in range(len(x))]
    return [sorted(row) for row in cKDTree(y).query_ball_point(x, radius)]


def _rows(p: Pairs) -> list[list[int]]:
    return [p.indices[p.indptr[i]:p.indptr[i + 1]].tolist() for i in range(len(p.indptr) - 1)]


def _check(x: np.ndarray, y: np.ndarray, radius: float) -> Pairs:
    p = pairs(x, y, radius)
    assert p.indptr.shape == (len(x) + 1,)
    assert p.indptr[0] == 0 and np.all(np.diff(p.indptr) >= 0)
    assert p.n_sources == len(y)
    assert p.n_pairs == p.indptr[-1] == len(p.indices)
    rows = _rows(p)
    for row in rows:                                       # sorted and unique within each row
        assert all(a < b for a, b in zip(row[:-1], row[1:], strict=True))
    assert rows == _reference(x, y, radius)
    np.testing.assert_array_equal(p.rows, np.repeat(np.arange(len(x)), np.diff(p.indptr)))
    return p


@pytest.mark.parametrize("dim", [1, 2, 3])
@pytest.mark.parametrize("seed", [0, 1])
def test_random_self_pairs_match_ckdtree(dim, seed):
    rng = np.random.default_rng([seed, dim])
    n = {1: 400, 2: 1500, 3: 2500}[dim]
    x = rng.uniform(-0.3, 1.7, size=(n, dim))
    radius = {1: 0.03, 2: 0.09, 3: 0.22}[dim]
    p = _check(x, x, radius)
    assert p.n_pairs > 5 * n                               # a real test: many neighbours each
    for i in range(n):                                     # a point is its own neighbour
        assert i in p.indices[p.indptr[i]:p.indptr[i + 1]]


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_distinct_query_and_source_sets(dim):
    """x != y, different sizes, sources reaching beyond the queries' bounding box (and far from
    the origin, where the cell index is computed from large coordinates)."""
    rng = np.random.default_rng(10 + dim)
    x = 1000.0 + rng.uniform(0.0, 1.0, size=(700, dim))
    y = 1000.0 + rng.uniform(-0.5, 1.8, size=(1100, dim))
    radius = {1: 0.01, 2: 0.07, 3: 0.15}[dim]
    p = _check(x, y, radius)
    assert p.n_pairs > len(x)
    _check(y, x, radius)                                   # and the other way round


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_jittered_lattice(dim):
    """Cell-centred lattice, spacing 0.05, jitter +-0.25 spacing, radius 2.3 spacings."""
    rng = np.random.default_rng(7)
    m = {1: 200, 2: 40, 3: 14}[dim]
    axes = [(np.arange(m) + 0.5) * 0.05] * dim
    x = np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], axis=1)
    x = x + rng.uniform(-0.25, 0.25, size=x.shape) * 0.05
    _check(x, x, 2.3 * 0.05)


def test_radius_larger_than_the_extent_gives_all_pairs():
    rng = np.random.default_rng(3)
    x, y = rng.uniform(size=(30, 2)), rng.uniform(size=(20, 2))
    p = _check(x, y, 10.0)
    assert p.n_pairs == 600


def test_radius_is_strict():
    """Pairs are |x_i - y_j| < radius: a source exactly at the radius is not a neighbour."""
    p = pairs(np.array([[0.0]]), np.array([[0.0], [0.5], [1.0], [-1.0]]), 1.0)
    assert _rows(p) == [[0, 1]]
    p2 = pairs(np.array([[0.0, 0.0]]), np.array([[0.0, 1.0], [0.0, 0.999], [1.0, 0.0]]), 1.0)
    assert _rows(p2) == [[1]]


def test_coincident_points_are_neighbours():
    x = np.array([[0.2, 0.2], [0.2, 0.2], [0.9, 0.9]])
    p = _check(x, x, 0.1)
    assert _rows(p) == [[0, 1], [0, 1], [2]]


@pytest.mark.parametrize("nx,ny", [(0, 5), (5, 0), (0, 0)])
def test_empty_sets(nx, ny):
    rng = np.random.default_rng(0)
    x, y = rng.uniform(size=(nx, 2)), rng.uniform(size=(ny, 2))
    p = pairs(x, y, 0.5)
    np.testing.assert_array_equal(p.indptr, np.zeros(nx + 1, np.int64))
    assert p.n_pairs == 0 and p.n_sources == ny
    assert p.rows.shape == (0,)


@pytest.mark.parametrize("dim,n,ratio", [(1, 5000, 150), (1, 1000, 3), (2, 60, 6)])
def test_lattice_aligned_with_the_cut_keeps_its_mirror_symmetry(dim, n, ratio):
    """On a cell-centred lattice whose support radius is an integer number of spacings (the
    Gaussian's 3h on eps = 2h^2 at h = 0.01: 150), the neighbours at exactly one radius must be
    treated alike on both sides of every particle, whatever the last bit of the positions: the
    pair lists are symmetric, and every particle away from the ends has a neighbour set that is
    its own mirror image (as many neighbours at +k as at -k along each axis)."""
    eps = 1.0 / n
    axes = [(np.arange(n) + 0.5) * eps] * dim
    x = np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], axis=1)
    p = pairs(x, x, ratio * eps)
    rows = p.rows
    forward = set(zip(rows.tolist(), p.indices.tolist()))
    assert all((j, i) in forward for i, j in forward)              # (i, j) iff (j, i)
    inner = np.all((x > (ratio + 1) * eps) & (x < 1 - (ratio + 1) * eps), axis=1)
    offsets = np.rint((x[p.indices] - x[rows]) / eps).astype(int)
    for k in range(dim):
        net = np.bincount(rows, weights=offsets[:, k], minlength=len(x))
        assert np.all(net[inner] == 0), f"axis {k}: one-sided neighbours at the cut"
    counts = np.diff(p.indptr)[inner]
    assert counts.min() == counts.max()
    if dim == 1:
        assert counts[0] == 2 * ratio - 1                            # the cut pairs are out


def test_sparse_clusters_over_a_large_box():
    """A few clusters far apart: the cell grid is coarsened to stay within its budget (a few
    cells per point, not (extent / radius)^3 = 1e13), and the pairs are still exact."""
    rng = np.random.default_rng(8)
    centres = rng.uniform(0.0, 1e4, size=(5, 3))
    x = (centres[:, None, :] + rng.uniform(0.0, 2.0, size=(5, 60, 3))).reshape(-1, 3)
    assert np.prod(neighbors._grid(x, x, 0.7).ncell) <= 8 * len(x) + 64
    p = _check(x, x, 0.7)
    assert p.n_pairs > 2 * len(x)


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_permuted_points_give_the_permuted_pairs(dim):
    """Sources in cell order (rows come out sorted as found) and shuffled (rows sorted after):
    the same pair set, relabelled."""
    rng = np.random.default_rng(20 + dim)
    x = np.sort(rng.uniform(size=(900, dim)), axis=0)
    radius = {1: 0.01, 2: 0.08, 3: 0.2}[dim]
    p = _check(x, x, radius)
    perm = rng.permutation(len(x))
    q = _check(x[perm], x[perm], radius)
    got = {(perm[i], perm[j]) for i, j in zip(q.rows.tolist(), q.indices.tolist())}
    assert got == set(zip(p.rows.tolist(), p.indices.tolist()))


@pytest.mark.parametrize("dim", [2, 3])
def test_long_rows_out_of_order_come_out_sorted(dim):
    """Rows longer than the insertion sort takes (the continuous level's Gauss nodes: 1e4 per
    row, in quadrature-cell order) are sorted by merging their runs: the same rows as
    cKDTree's."""
    rng = np.random.default_rng(30 + dim)
    x = rng.uniform(size=({2: 3000, 3: 4000}[dim], dim))
    p = _check(x[:300], x, {2: 0.2, 3: 0.35}[dim])
    assert np.diff(p.indptr).min() > neighbors._INSERTION


@pytest.mark.parametrize("runs", [2, 3, 7, 25, 100])
def test_merging_the_runs_of_a_row_sorts_it(runs):
    """A row is a concatenation of ascending runs (a cell's sources in increasing index); the
    natural merge sorts it whatever the number and the lengths of the runs (some of length 1),
    whether the last pass ends in the row or in the scratch."""
    rng = np.random.default_rng(runs)
    for _ in range(20):
        lengths = rng.integers(1, 40, size=runs)
        keys = rng.permutation(10 * int(lengths.sum()))[:lengths.sum()]
        row = np.concatenate([np.sort(part) for part in np.split(keys, np.cumsum(lengths)[:-1])])
        row = np.concatenate([row, [-1, -1]]).astype(np.int64)    # past k: left alone
        spare = np.empty_like(row)
        neighbors._merge_runs(row, len(keys), spare)
        assert row[:len(keys)].tolist() == sorted(keys.tolist())
        assert row[len(keys):].tolist() == [-1, -1]
