"""The treatment catalogue in 3-D (docs/theory.md §4.18): the slab's exact gamma and wall
quadrature against scipy, exact identities of the treatments on 3-D particle sets, the exact-gamma
interpolation trap against its Euler-Maclaurin prediction, a few band orders of a small slab
against §4.10, and the region growth behind catalogue-box3d's interior tolerances (§2.7)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import tomllib
from scipy import integrate

import sphverify as sv
from sphverify import study
from sphverify.boundary.walls import exact_gamma, wall_nodes
from sphverify.fields import AnalyticField
from sphverify.geometry import Box
from sphverify.kernels import get_kernel
from sphverify.scene import SceneError

ROOT = Path(__file__).resolve().parents[1]
U_SLAB = "exp(0.9*z) + sin(2*z + 0.3)"      # u, u', u'', u''' nonzero at z = 0 and z = 0.6
SLAB = {"kind": "box", "bounds": [[0.0, 0.24], [0.0, 0.24], [0.0, 0.6]],
        "periodic": [True, True, False]}
KERNEL = get_kernel("wendland-c4")


def _w(r: float) -> float:
    return float(KERNEL.value(np.array([r]), 1.0, 3)[0])


def _marginal(q: float) -> float:
    """The 3-D kernel's marginal across a plane (h = 1): 2 pi int_|q|^R W(r) r dr (§4.1)."""
    return 2 * np.pi * integrate.quad(lambda r: _w(r) * r, abs(q), KERNEL.radius_scale)[0]


def _slab_scene(make_scene_dict, treatments, operators, h, **field):
    return sv.scene_from_dict(make_scene_dict(
        3, domain=SLAB, field={"u": U_SLAB, **field},
        discretization={"kernels": ["wendland-c4"], "h": h, "h_over_eps": 3.0},
        study={"operators": operators, "treatments": treatments}))


# --- the slab's exact gamma and wall quadrature (§4.18) ---------------------------------------
def test_exact_gamma_on_a_slab_is_the_marginal_kernels_mass():
    """gamma(s) = 1/2 + int_0^s W_bar, by scipy quadrature of the marginal, near either wall."""
    h = 0.1
    box = Box((0.0, 0.0, 0.0), (0.24, 0.24, 0.6), (True, True, False))
    z = np.array([0.0, 0.01, 0.05, 0.1, 0.15, 0.19, 0.3, 0.55])
    x = np.stack([np.full_like(z, 0.1), np.full_like(z, 0.05), z], axis=1)
    got = exact_gamma(box, x, KERNEL, h)
    d = np.minimum(z, 0.6 - z) / h
    want = [0.5 + integrate.quad(_marginal, 0.0, min(s, 2.0))[0] for s in d]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


def test_wall_quadrature_on_a_plane_integrates_a_smooth_trace():
    """oint f W_h dS over both walls of the slab, for f varying along the wall, against
    scipy's dblquad on the support's square (to 1e-9 relative)."""
    h = 0.1
    box = Box((0.0, 0.0, 0.0), (0.24, 0.24, 0.6), (True, True, False))
    x = np.array([[0.1, 0.05, 0.01], [0.2, 0.1, 0.12], [0.03, 0.2, 0.55]])
    nodes = wall_nodes(box, x, KERNEL, h)
    rows = np.repeat(np.arange(len(x)), np.diff(nodes.pairs.indptr))
    trace = np.cos(7 * nodes.y[:, 0]) * np.exp(nodes.y[:, 1])
    r = np.linalg.norm(x[rows] - nodes.y, axis=1)
    got = np.bincount(rows, nodes.area * KERNEL.value(r, h, 3) * trace, minlength=len(x))
    reach = KERNEL.support(h)
    for i, (a, b, z) in enumerate(x):
        d = min(z, 0.6 - z)

        def f(q, p, a=a, b=b, d=d):
            return (KERNEL.value(np.array([np.sqrt(d**2 + (p - a)**2 + (q - b)**2)]), h, 3)[0]
                    * np.cos(7 * p) * np.exp(q))
        want = integrate.dblquad(f, a - reach, a + reach, b - reach, b + reach,
                                 epsabs=1e-13)[0]
        assert got[i] == pytest.approx(want, rel=1e-9)


def test_boundary_integrals_on_a_3d_ball_are_refused_in_one_line(make_scene_dict):
    """A sphere's wall quadrature and exact gamma are not built: one line."""
    d = make_scene_dict(3, discretization={"h": [0.25, 0.2], "h_over_eps": 2.0},
                        study={"treatments": ["boundary-integral"]})
    d["domain"] = {"kind": "ball", "center": [0.0, 0.0, 0.0], "radius": 1.0}
    with pytest.raises(SceneError) as info:
        sv.scene_from_dict(d)
    assert "'boundary-integral' needs a boundary quadrature" in str(info.value)
    assert "3-D boxes only" in str(info.value) and "\n" not in str(info.value)


# --- a box walled on every axis: faces cut by edges, gamma at edges and corners ---------------
CUBOID = Box((0.0, 0.0, 0.0), (1.0, 0.8, 1.2), (False, False, False))
EDGE_AND_CORNER = np.array([[0.03, 0.05, 0.5], [0.15, 0.01, 0.12], [0.97, 0.76, 1.15]])


def test_exact_gamma_at_the_edges_and_corners_of_a_box():
    """Inclusion-exclusion over the walls (boundary/walls.py) against scipy's tplquad of W_h
    over the box (to 1e-9) at a corner, where three walls cut the ball and every term enters."""
    h, k = 0.1, get_kernel("wendland-c2")
    reach = k.support(h)
    got = exact_gamma(CUBOID, EDGE_AND_CORNER, k, h)
    lo, hi = np.asarray(CUBOID.lo), np.asarray(CUBOID.hi)
    for p, g in zip(EDGE_AND_CORNER[[2]], got[[2]]):
        a, b = np.maximum(p - reach, lo), np.minimum(p + reach, hi)

        def f(z, y, x, p=p):
            return k.value(np.sqrt((x - p[0])**2 + (y - p[1])**2 + (z - p[2])**2), h, 3)
        want = integrate.tplquad(f, a[0], b[0], a[1], b[1], a[2], b[2], epsabs=1e-10,
                                 epsrel=1e-10)[0]
        assert g == pytest.approx(want, abs=1e-9)
    assert 0.125 < got[2] < 0.5                      # more than the corner's octant


def test_wall_quadrature_on_faces_cut_by_edges():
    """oint f W_h dS over every face within reach, the disc clipped by the faces' edges, for f
    varying over the walls: against scipy's dblquad on each face's part of the support's square
    (to 1e-7 relative; 1e-11 for a target whose disc stays inside one face)."""
    h, k = 0.1, get_kernel("wendland-c2")
    reach = k.support(h)
    x = np.vstack([EDGE_AND_CORNER, [[0.5, 0.4, 0.05]]])
    nodes = wall_nodes(CUBOID, x, k, h)
    rows = np.repeat(np.arange(len(x)), np.diff(nodes.pairs.indptr))

    def trace(y):
        return np.exp(0.9 * y[..., 0] + 0.3 * y[..., 1] - 0.4 * y[..., 2])
    w = k.value(np.linalg.norm(nodes.y - x[rows], axis=1), h, 3)
    got = np.bincount(rows, trace(nodes.y) * w * nodes.area, minlength=len(x))
    for i, p in enumerate(x):
        want = 0.0
        for face in CUBOID.walls:
            if face.distance(p[None])[0] >= reach:
                continue
            a, b = (q for q in range(3) if q != face.axis)

            def f(yb, ya, face=face, a=a, b=b, p=p):
                y = np.zeros(3)
                y[face.axis], y[a], y[b] = face.position, ya, yb
                return trace(y) * k.value(np.array([np.linalg.norm(y - p)]), h, 3)[0]
            want += integrate.dblquad(f, max(CUBOID.lo[a], p[a] - reach),
                                      min(CUBOID.hi[a], p[a] + reach),
                                      max(CUBOID.lo[b], p[b] - reach),
                                      min(CUBOID.hi[b], p[b] + reach), epsabs=1e-13,
                                      epsrel=1e-12)[0]
        assert got[i] == pytest.approx(want, rel=1e-11 if i == 3 else 1e-7)


# --- exact identities on 3-D particle sets ----------------------------------------------------
@pytest.fixture(scope="module")
def slab_level(make_scene_dict):
    sc = _slab_scene(make_scene_dict, ["shepard"], ["interpolation"], [0.12, 0.09])
    return study.prepare(sc, "wendland-c4", 0.09, 0.03)


@pytest.mark.parametrize("treatment", ["shepard", "boundary-integral", "takeda-gamma"])
def test_shepard_interpolation_of_a_constant_is_one(slab_level, evaluate, treatment):
    """Divided by the discrete gamma, the interpolation of u = 1 is 1 to round-off, in the band
    as inside."""
    got = evaluate(slab_level, treatment, "interpolation", "plain",
                   AnalyticField.from_text("1 + 0*z", 3))[:, 0]
    np.testing.assert_allclose(got, 1.0, rtol=0, atol=1e-13)


@pytest.mark.parametrize("treatment", ["truncation", "shepard", "boundary-integral",
                                       "boundary-integral-analytic", "usaw",
                                       "ghost-antisymmetric", "ghost-condition", "takeda",
                                       "takeda-gamma", "marrone2011"])
def test_corrected_gradient_is_exact_on_a_linear_field(slab_level, evaluate, treatment):
    """Bonet-Lok on truncated support (§4.3 adjustment 4), with the boundary integrals' wall term
    in its moment, and on the extensions that reproduce a linear field (the odd mirror, Takeda's
    chord, Marrone's linear MLS): the gradient of 2 - 3 z is (0, 0, -3) to round-off."""
    got = evaluate(slab_level, treatment, "gradient", "corrected",
                   AnalyticField.from_text("2 - 3*z", 3))
    np.testing.assert_allclose(got, np.broadcast_to([0.0, 0.0, -3.0], got.shape), rtol=0,
                               atol=1e-10)


@pytest.mark.parametrize("treatment", ["truncation", "boundary-integral",
                                       "boundary-integral-analytic", "usaw"])
def test_corrected_gradient_at_the_edges_and_corners_of_a_box(make_scene_dict, evaluate,
                                                              treatment):
    """The unit cube walled on every face (edges, corners): truncated Bonet-Lok, and with the
    boundary integrals' wall term (over faces cut by edges) in its moment, is exact on a linear
    field of all three coordinates."""
    sc = sv.scene_from_dict(make_scene_dict(
        3, discretization={"kernels": ["wendland-c4"], "h": [0.25, 0.2], "h_over_eps": 2.0},
        study={"operators": ["gradient/corrected"], "treatments": [treatment]}))
    s = study.prepare(sc, "wendland-c4", 0.2, 0.1)
    got = evaluate(s, treatment, "gradient", "corrected",
                   AnalyticField.from_text("1 + 0.5*x - 2*y + 3*z", 3))
    np.testing.assert_allclose(got, np.broadcast_to([0.5, -2.0, 3.0], got.shape), rtol=0,
                               atol=1e-10)


def test_boundary_integral_interpolation_of_a_constant_in_a_box(make_scene_dict, evaluate):
    """Divided by the discrete gamma the interpolation of 1 is 1 to round-off, at the edges and
    corners as on a face."""
    sc = sv.scene_from_dict(make_scene_dict(
        3, discretization={"kernels": ["wendland-c4"], "h": [0.25, 0.2], "h_over_eps": 2.0},
        study={"operators": ["interpolation"], "treatments": ["boundary-integral"]}))
    s = study.prepare(sc, "wendland-c4", 0.2, 0.1)
    got = evaluate(s, "boundary-integral", "interpolation", "plain",
                   AnalyticField.from_text("1 + 0*x", 3))[:, 0]
    np.testing.assert_allclose(got, 1.0, rtol=0, atol=1e-13)


def test_exact_gamma_interpolation_trap_matches_euler_maclaurin(make_scene_dict, evaluate):
    """§4.18: divided by the exact gamma, the interpolation of the first rows differs from the
    Shepard one by u (eps/h)^2 2 pi s W(s) / (24 gamma(s)) (the midpoint trap of §5.1 with the
    3-D marginal): within 8 % at h = 0.06, h/eps = 3, at s = 1/6 and 1/2 on both walls."""
    sc = _slab_scene(make_scene_dict, ["shepard"], ["interpolation"], [0.12, 0.06])
    h, eps = 0.06, 0.02
    s = study.prepare(sc, "wendland-c4", h, eps)
    field = AnalyticField.from_text(U_SLAB, 3)
    shep = evaluate(s, "shepard", "interpolation", "plain", field)[:, 0]
    exact = evaluate(s, "boundary-integral-analytic", "interpolation", "plain", field)[:, 0]
    z = s.x[:, 2]
    for zz in (eps / 2, 3 * eps / 2, 0.6 - eps / 2, 0.6 - 3 * eps / 2):
        row = np.isclose(z, zz)
        d = min(zz, 0.6 - zz) / h
        gamma = 0.5 + integrate.quad(_marginal, 0.0, d)[0]
        trap = shep[row].mean() * (eps / h) ** 2 * 2 * np.pi * d * _w(d) / (24 * gamma)
        np.testing.assert_allclose(exact[row] - shep[row], trap, rtol=0.08)


# --- band orders of a small slab (§4.10, §4.18) ------------------------------------------------
BAND = [   # (treatment, operator, variant, order, tol), theory §4.10 at a fixed ratio
    ("ghost-antisymmetric", "interpolation", "plain", 2.0, 0.3),
    ("shepard", "interpolation", "plain", 1.0, 0.15),
    ("ghost-antisymmetric", "gradient", "standard", 1.0, 0.15),
    ("shepard", "gradient", "standard", -1.0, 0.15),
    ("boundary-integral", "gradient", "corrected", 1.0, 0.15),
    ("takeda", "interpolation", "plain", 2.0, 0.3),
    ("ghost-constant", "laplacian", "morris", -1.0, 0.15),
    ("takeda-gamma", "laplacian", "morris", 1.0, 0.15),
]


@pytest.fixture(scope="module")
def small_slab(make_scene_dict):
    sc = _slab_scene(make_scene_dict, sorted({b[0] for b in BAND}),
                     ["interpolation", "gradient/standard", "gradient/corrected",
                      "laplacian/morris"], [0.12, 0.09, 0.072])
    return sv.run(sc).orders


@pytest.mark.parametrize("treatment,operator,variant,order,tol", BAND,
                         ids=[f"{b[0]}-{b[1]}-{b[2]}" for b in BAND])
def test_band_orders_of_a_small_slab(small_slab, pick, treatment, operator, variant, order, tol):
    row = pick(small_slab, treatment, operator, variant)
    assert row.verdict in ("consistent", "divergent"), row.verdict
    assert row.order == pytest.approx(order, abs=tol)


# --- band orders at a corner of a box walled on every face (§4.12, §4.22, §4.24) --------------
CORNER = [   # (data, treatment, operator, variant, order, tol)
    ("dirichlet", "ghost-antisymmetric", "interpolation", "plain", 2.0, 0.3),   # composed, m = 2
    ("dirichlet", "ghost-antisymmetric", "gradient", "standard", 1.0, 0.15),
    ("dirichlet", "shepard", "interpolation", "plain", 1.0, 0.15),
    ("dirichlet", "takeda", "interpolation", "plain", 1.0, 0.15),   # m* = 1 at a corner (2 above)
    ("dirichlet", "takeda-gamma", "laplacian", "morris", -1.0, 0.15),   # 1/gamma no help (1 above)
    # the Neumann-corrected mirror's edge and corner ghosts carry 4ab d_a d_b u (m = 3): without
    # the cross terms the corner quadrant's first derivative jumps and Morris is O(1)
    ("neumann", "ghost-symmetric", "gradient", "corrected", 2.0, 0.15),
    ("neumann", "ghost-symmetric", "laplacian", "morris", 1.0, 0.15),
]


@pytest.fixture(scope="module")
def small_corner(make_scene_dict):
    """catalogue-box3d-corner's field and window on a cube 4h wide at the coarsest level (the
    direct sums and the mirror images of the targets within 2h of the corner reach 4h), with
    Dirichlet and with Neumann data: {data: orders}."""
    out = {}
    for data in ("dirichlet", "neumann"):
        treatments = sorted({c[1] for c in CORNER if c[0] == data})
        sc = sv.scene_from_dict(make_scene_dict(
            dim=3, domain={"kind": "box", "bounds": [[0.0, 0.1]] * 3},
            field={"kind": "analytic", "boundary": data,
                   "u": "exp(0.9*x + 0.6*y + 0.7*z) + 0.5*sin(1.2*x + 0.9*y + 1.1*z - 0.5)"},
            discretization={"kernels": ["wendland-c4"], "h": [0.025, 0.0125, 0.00625],
                            "h_over_eps": 4.0},
            study={"operators": ["interpolation", "gradient/standard", "gradient/corrected",
                                 "laplacian/morris"],
                   "treatments": treatments, "targets": "band",
                   "window": {"origin": [0.0, 0.0, 0.0], "h": [[0.0, 2.0]] * 3}}))
        out[data] = sv.run(sc).orders
    return out


@pytest.mark.parametrize("data,treatment,operator,variant,order,tol", CORNER,
                         ids=[f"{c[0]}-{c[1]}-{c[2]}-{c[3]}" for c in CORNER])
def test_band_orders_at_a_box_corner(small_corner, pick, data, treatment, operator, variant,
                                     order, tol):
    row = pick(small_corner[data], treatment, operator, variant)
    assert row.verdict in ("consistent", "divergent"), row.verdict
    assert row.order == pytest.approx(order, abs=tol)


def test_the_lattice_first_moment_defect_at_a_fixed_ratio():
    """§4.24: sum_j (x_j - x_i) (x) grad W(x_i - x_j) V_j - I on the complete cartesian lattice
    in 3-D (wendland-c4, at a site): the floor of the standard and difference gradients of a
    treatment whose own error is below it (the Neumann-corrected mirror at the corner)."""
    got = {}
    for ratio in (3.0, 4.0):
        eps = 1.0 / ratio
        g = np.arange(-int(2 * ratio) - 1, int(2 * ratio) + 2) * eps
        p = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
        r = np.linalg.norm(p, axis=1)
        p, r = p[(r > 0) & (r < 2.0)], r[(r > 0) & (r < 2.0)]
        grad = -p / r[:, None] * KERNEL.derivative(r, 1.0, 3)[:, None]
        moment = np.einsum("ja,jb->ab", p, grad) * eps**3
        got[ratio] = np.abs(moment - np.eye(3)).max()
    assert got[3.0] == pytest.approx(2.67e-5, rel=0.01)
    assert got[4.0] == pytest.approx(3.0e-6, rel=0.01)


# --- the interior tolerances of catalogue-box3d (§2.7) ---------------------------------------
def test_interior_tolerances_cover_the_region_growth():
    """Each interior entry of catalogue-box3d has tol in [0.15 + delta, max(0.3, 0.15 + delta +
    0.05)], delta the growth of max |D u| over the interior z in (R h, 0.6 - R h) across the fit
    window (u'' interpolation, u''' gradients, u'''' Morris)."""
    sc = sv.load_scene(ROOT / "reference" / "scenes" / "catalogue-box3d.toml")
    hs = [lv.h for lv in sc.levels][-3:]
    reach = KERNEL.radius_scale
    derivs = {"interpolation": lambda z: 0.81 * np.exp(0.9 * z) - 4 * np.sin(2 * z + 0.3),
              "gradient": lambda z: 0.729 * np.exp(0.9 * z) - 8 * np.cos(2 * z + 0.3),
              "laplacian": lambda z: 0.6561 * np.exp(0.9 * z) + 16 * np.sin(2 * z + 0.3)}
    with open(ROOT / "reference" / "expected.toml", "rb") as f:
        entries = [e for e in tomllib.load(f)["expect"]
                   if e["scene"] == "catalogue-box3d" and e["region"] == "interior"]
    assert entries
    for e in entries:
        ops = e["operator"] if isinstance(e["operator"], list) else [e["operator"]]
        for op in ops:
            c = [np.abs(derivs[op](np.linspace(reach * h, 0.6 - reach * h, 4001))).max()
                 for h in (hs[0], hs[-1])]
            delta = np.log(c[1] / c[0]) / np.log(hs[0] / hs[-1])
            assert 0.15 + delta <= e["tol"] <= max(0.3, 0.15 + delta + 0.05), (op, delta)
