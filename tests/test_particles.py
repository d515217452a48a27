"""Particle sets: volumes tile the domain, walls sit half a spacing away, lattices are what they
say; and the exactness identities hold on each of them."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

import sphverify as sv
from sphverify import boundary, operators, study
from sphverify.geometry import LSHAPE, Ball, Box
from sphverify.particles import fill, quadrature

RECT = Box((0.0, 0.0), (1.0, 0.6), (False, False))


@pytest.mark.parametrize("lattice", ["cartesian", "hexagonal", "jittered"])
def test_volumes_tile_the_rectangle(lattice):
    p = fill(RECT, 0.05, lattice, jitter=0.25 if lattice == "jittered" else 0.0, seed=1)
    assert p.volume.sum() == pytest.approx(0.6, rel=1e-12)
    assert RECT.contains(p.x).all()


def test_hexagonal_lattice_has_six_equidistant_neighbours():
    p = fill(RECT, 0.05, "hexagonal")
    d, _ = cKDTree(p.x).query(p.x, k=7)
    inner = RECT.wall_distance(p.x) > 0.1
    np.testing.assert_allclose(d[inner, 1:], 0.05, rtol=0.03)   # rows ~ eps sqrt(3)/2 apart


def test_cartesian_walls_are_half_a_spacing_away():
    p = fill(RECT, 0.05)
    assert RECT.wall_distance(p.x).min() == pytest.approx(0.025, rel=1e-12)


@pytest.mark.parametrize("domain, area", [(Ball((0.0, 0.0), 1.0), np.pi), (LSHAPE, 3.0)])
def test_curved_and_polygonal_domains_keep_cells_whose_centre_is_inside(domain, area):
    p = fill(domain, 0.01)
    assert domain.contains(p.x).all()
    assert p.volume.sum() == pytest.approx(area, rel=5e-3)


def test_gauss_nodes_integrate_polynomials_exactly():
    q = quadrature(RECT, 0.1, order=5)
    x, y = q.x[:, 0], q.x[:, 1]
    assert np.sum(q.volume * x**9 * y**4) == pytest.approx(0.1 * 0.6**5 / 5, rel=1e-12)


def test_shepard_constant_and_corrected_linear_are_exact_on_the_hexagonal_lattice():
    scene = sv.scene_from_dict({
        "name": "hex", "dim": 2, "domain": {"kind": "rectangle", "bounds": [[0, 1], [0, 0.6]]},
        "field": {"kind": "analytic", "u": "2 + 3*x - y"},
        "discretization": {"kernels": ["wendland-c2"], "h": [0.1, 0.05], "h_over_eps": 2.2,
                           "lattice": "hexagonal"},
        "study": {"operators": ["gradient/corrected"], "treatments": ["shepard"]}})
    s = study.prepare(scene, "wendland-c2", 0.1, 0.1 / 2.2)
    t = boundary.get_treatment("shepard")
    blocks = boundary.source_blocks(t, s)
    ones = np.ones((len(s.x), 1))
    interp = operators.assemble(operators.get_operator("interpolation", "plain"), blocks, s.x)
    np.testing.assert_allclose(interp.apply([ones], ones), 1.0, atol=1e-13)
    field = study.fields(scene)["scalar"]
    grad = operators.assemble(operators.get_operator("gradient", "corrected"), blocks, s.x)
    got = study.evaluate(grad, boundary.value_maps(t, s, field, False), field.value(s.x))
    np.testing.assert_allclose(got, np.tile([3.0, -1.0], (len(s.x), 1)), atol=1e-11)
    assert s.band.sum() > 0


@pytest.mark.parametrize("domain", [
    Box((0.0, 0.0), (1.0, 0.6), (False, False)), Ball((0.2, -0.1), 0.8), LSHAPE,
    __import__("sphverify.geometry", fromlist=["Annulus"]).Annulus((0.0, 0.0), 0.3, 1.0)])
def test_closest_point_is_on_the_wall_at_the_wall_distance_with_an_outward_normal(domain):
    p = fill(domain, 0.05)
    foot, normal = domain.closest_point(p.x)
    d = domain.wall_distance(p.x)
    np.testing.assert_allclose(np.linalg.norm(p.x - foot, axis=1), d, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(normal, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(domain.wall_distance(foot), 0.0, atol=1e-12)
    # a step outward along the normal leaves the domain, a step inward stays in it (away from
    # the polygon's vertices, where the normal of either edge is as good as the other)
    edge = np.ones(len(foot), bool)
    for v in getattr(domain, "vertices", ()):
        edge &= np.linalg.norm(foot - np.asarray(v), axis=1) > 1e-9
    assert not domain.contains(foot[edge] + 1e-6 * normal[edge]).any()
    assert domain.contains(foot[edge] - 1e-6 * normal[edge]).all()


def test_mesh_domain_closest_point_matches_the_polygon():
    from sphverify.geometry import MeshDomain
    from sphverify.references.fem import build_mesh

    mesh, poly = MeshDomain(build_mesh({"kind": "lshape"}, 0.1)), LSHAPE
    p = fill(poly, 0.05)
    np.testing.assert_allclose(mesh.wall_distance(p.x), poly.wall_distance(p.x), atol=1e-12)
    f1, n1 = mesh.closest_point(p.x)
    f2, n2 = poly.closest_point(p.x)
    np.testing.assert_allclose(poly.wall_distance(f1), 0.0, atol=1e-12)     # on the boundary
    same = np.linalg.norm(f1 - f2, axis=1) < 1e-12     # elsewhere a tie between two walls
    assert same.mean() > 0.95
    at_vertex = np.zeros(len(f1), bool)
    for v in poly.vertices:
        at_vertex |= np.linalg.norm(f1 - np.asarray(v), axis=1) < 1e-9
    ok = same & ~at_vertex
    np.testing.assert_allclose(n1[ok], n2[ok], atol=1e-12)
