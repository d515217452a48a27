"""MPS (Koshizuka & Oka 1996) in the harness: n0 and lambda on the ideal lattice, the dictionary
MPS = SPH with W_g and W_L pair by pair (docs/theory.md §8.2), exactness on the ideal lattice
(§8.3), Koshizuka's min form against a brute-force sum, and the jittered Laplacian at a fixed
re/l0 reported divergent (§8.4)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.distance import cdist

import sphverify as sv
from sphverify import neighbors, operators, study
from sphverify.fields import AnalyticField
from sphverify.operators.mps import dictionary_kernel, ideal_lattice

RE = (2.1, 3.1)


@pytest.mark.parametrize("d, re, n0, lam", [
    (1, 2.1, 2.3, 1.130435), (1, 3.1, 5.366667, 1.714286),
    (2, 2.1, 6.539697, 1.388351), (2, 3.1, 18.976417, 2.448472),
    (3, 2.1, 14.418575, 1.701738), (3, 3.1, 54.321209, 3.243422)])
def test_ideal_lattice_constants_are_the_theory_table(d, re, n0, lam):
    """docs/theory.md §8.3 to its 7 digits."""
    got = ideal_lattice(d, re)
    assert got == pytest.approx((n0, lam), rel=1e-6)


def _jittered_square(make_scene_dict, ops):
    scene = sv.scene_from_dict(make_scene_dict(
        2, domain={"periodic": True}, field={"u": "sin(2*pi*x)*cos(2*pi*y) + 0.3*sin(4*pi*y)"},
        discretization={"kernels": ["wendland-c2"], "h": [0.08, 0.04], "h_over_eps": 2.0,
                        "lattice": "jittered", "seed": 5},
        study={"operators": ops, "treatments": ["none"]}))
    lv = scene.levels[1]
    return scene, study.prepare(scene, "wendland-c2", lv.h, lv.eps)


def test_mps_is_sph_with_the_dictionary_kernels(make_scene_dict, evaluate):
    """Pair by pair with V = l0^d: the MPS gradient is int w / (n0 l0^d) times the SPH
    difference gradient with W_g, the MPS Laplacian int w r^2 / (lambda n0 l0^d) times Morris
    with W_L (docs/theory.md §8.2) -- on jittered particles (1e-12 relative)."""
    scene, s = _jittered_square(make_scene_dict, ["gradient/mps", "laplacian/mps"])
    u = AnalyticField.from_text(scene.field["u"], 2)
    l0 = s.eps
    assert np.allclose(s.volume, l0**2, rtol=1e-14)
    mps_grad = evaluate(s, "none", "gradient", "mps", u)
    mps_lap = evaluate(s, "none", "laplacian", "mps", u)
    img = s.images
    y = np.concatenate([s.y, img.y])
    uy = u.value(y)[:, 0]
    out = {}
    for kind, re, variant in (("gradient", RE[0], "difference"), ("laplacian", RE[1], "morris")):
        kernel = dictionary_kernel(kind, 2)
        reach = re * l0
        pairs = neighbors.pairs(s.x, y, reach)
        blk = operators.make_block(s.x, y, np.full(len(y), l0**2), pairs, kernel, reach)
        form = operators.get_operator(kind, variant)
        op = operators.assemble(form, [blk], s.x)
        out[kind] = op.apply([uy[:, None]], u.value(s.x))
    n0g = ideal_lattice(2, RE[0])[0]
    n0l, lam = ideal_lattice(2, RE[1])
    int_w = math.pi * (RE[0] * l0) ** 2                       # int (re/r - 1) over the disc
    int_wr2 = math.pi * (RE[1] * l0) ** 4 / 6
    np.testing.assert_allclose(mps_grad, int_w / (n0g * l0**2) * out["gradient"], rtol=1e-12,
                               atol=1e-12 * np.abs(mps_grad).max())
    np.testing.assert_allclose(mps_lap, int_wr2 / (lam * l0**2 * n0l * l0**2) * out["laplacian"],
                               rtol=1e-12, atol=1e-12 * np.abs(mps_lap).max())
    assert int_w / (n0g * l0**2) == pytest.approx(2.119, abs=1e-3)     # far from 1 (§8.2)


@pytest.mark.parametrize("field,operator,exact", [
    ("0.3 + 1.2*x - 0.7*y", "gradient", lambda x: np.tile([1.2, -0.7], (len(x), 1))),
    ("0.3 + 1.2*x - 0.7*y + 2*x*x - 0.5*x*y + 3*y*y", "laplacian",
     lambda x: np.full((len(x), 1), 10.0))])
def test_mps_exact_on_the_ideal_lattice_interior(make_scene_dict, evaluate, field, operator,
                                                 exact):
    """docs/theory.md §8.3: with n0 and lambda of the operator's own re the MPS Laplacian is
    exact for quadratics and the gradient for linear fields, away from the walls (1e-10)."""
    scene = sv.scene_from_dict(make_scene_dict(
        2, field={"u": field}, discretization={"kernels": ["wendland-c2"], "h": [0.1, 0.05],
                                               "h_over_eps": 2.0},
        study={"operators": [f"{operator}/mps"], "treatments": ["truncation"]}))
    lv = scene.levels[1]
    s = study.prepare(scene, "wendland-c2", lv.h, lv.eps)
    u = AnalyticField.from_text(field, 2)
    got = evaluate(s, "truncation", operator, "mps", u)
    inner = s.domain.wall_distance(s.x) > RE[1] * s.eps
    np.testing.assert_allclose(got[inner], exact(s.x[inner]), rtol=0, atol=1e-10)


def test_mps_min_gradient_is_the_brute_force_sum(make_scene_dict, evaluate):
    """Koshizuka's form (d/n0) sum_j (p_j - min p) z w / r^2 with the minimum over the target
    and its neighbours within re, against a sum over all pairs (rtol 1e-12)."""
    scene, s = _jittered_square(make_scene_dict, ["gradient/mps-min"])
    u = AnalyticField.from_text(scene.field["u"], 2)
    got = evaluate(s, "none", "gradient", "mps-min", u)
    y = np.concatenate([s.y, s.images.y])
    p, pi = u.value(y)[:, 0], u.value(s.x)[:, 0]
    re = RE[0] * s.eps
    n0 = ideal_lattice(2, RE[0])[0]
    r = cdist(s.x, y)
    near = (r < re) & (r > 0)
    w = np.where(near, re / np.where(r > 0, r, 1.0) - 1.0, 0.0)
    low = np.minimum(pi, np.where(r < re, p[None, :], np.inf).min(axis=1))
    z = y[None, :, :] - s.x[:, None, :]
    expected = 2 / n0 * np.einsum("ij,ijk->ik", (p[None, :] - low[:, None]) * w
                                  / np.where(near, r * r, 1.0), z)
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max())
    consistent = evaluate(s, "none", "gradient", "mps", u)
    assert np.abs(got - consistent).max() > 1e-3      # the min form differs from p_i's


def test_mps_laplacian_on_jittered_particles_is_divergent(make_scene_dict, pick):
    """docs/theory.md §8.4: at a fixed re/l0 the first-order term of the jittered sum no longer
    cancels and grows like 1/l0: 'divergent' with an order near -1."""
    st = sv.run(sv.scene_from_dict(make_scene_dict(
        2, domain={"periodic": True}, field={"u": "sin(2*pi*x + 0.3)*cos(2*pi*y)"},
        discretization={"kernels": ["wendland-c2"], "h": [0.08, 0.04, 0.02, 0.01],
                        "h_over_eps": 2.0, "lattice": "jittered", "seed": 7},
        study={"operators": ["laplacian/mps"], "treatments": ["none"]})))
    row = pick(st.orders, "none", "laplacian", "mps", region="all")
    assert row.verdict == "divergent", (row.verdict, row.pairwise)
    assert -1.3 <= row.order <= -0.8, (row.order, row.pairwise)


def test_mps_needs_the_support_to_reach_re(make_scene_dict):
    """An MPS form sums over the kernel's pairs: a support shorter than re = 3.1 eps is refused
    in one line naming the level."""
    d = make_scene_dict(discretization={"h_over_eps": 1.3},
                        study={"operators": ["laplacian/mps"], "treatments": ["truncation"]})
    with pytest.raises(sv.SceneError, match=r"discretization \(level 0\).*re = 3\.1"):
        sv.scene_from_dict(d)
    d = make_scene_dict(study={"operators": ["laplacian/mps"], "treatments": ["shepard"]})
    with pytest.raises(sv.SceneError, match="does not use"):
        sv.scene_from_dict(d)
