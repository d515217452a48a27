"""The continuous level on curved walls: the polar Gauss quadrature of the disc and the annulus
(exact for polynomials, converging for the kernel's moments), its mirror images and dummy layer,
the continuous operators against an independent adaptive integral, the band orders of
docs/theory.md §4.14 at that level, and the one-line refusal where no quadrature is built."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from scipy import integrate

import sphverify as sv
from sphverify import boundary, operators, study
from sphverify.geometry import Annulus, Ball
from sphverify.kernels import get_kernel
from sphverify.particles import polar_layer, quadrature
from sphverify.scene import SceneError

DISC = Ball((0.1, -0.2), 1.3)
ANNULUS = Annulus((0.0, 0.0), 0.5, 1.5)
U = "exp(0.5*x + 0.3*y) + sin(x - 0.7*y + 0.3)"


def _u(p: np.ndarray) -> np.ndarray:
    return np.exp(0.5 * p[..., 0] + 0.3 * p[..., 1]) + np.sin(p[..., 0] - 0.7 * p[..., 1] + 0.3)


def _radii(domain) -> tuple[float, float]:
    return (0.0, domain.radius) if isinstance(domain, Ball) else (domain.inner, domain.outer)


def _integrals(a: float, b: float) -> dict:
    """Exact integrals over a <= r <= b about the centre: the area, int r^2, int x^2 y^2
    (r^4 cos^2 sin^2: pi (b^6 - a^6)/24), int x^4 y^4 (degree 8: 3 pi (b^10 - a^10)/640),
    int x^3 y (zero) and int exp(-r^2)."""
    return {"1": np.pi * (b**2 - a**2), "r^2": np.pi * (b**4 - a**4) / 2,
            "x^2 y^2": np.pi * (b**6 - a**6) / 24,
            "x^4 y^4": 3 * np.pi * (b**10 - a**10) / 640, "x^3 y": 0.0,
            "exp(-r^2)": np.pi * (np.exp(-a**2) - np.exp(-b**2))}


def _moments(z: np.ndarray, w: np.ndarray) -> dict:
    r2 = np.sum(z**2, axis=1)
    return {"1": w.sum(), "r^2": w @ r2, "x^2 y^2": w @ (z[:, 0]**2 * z[:, 1]**2),
            "x^4 y^4": w @ (z[:, 0]**4 * z[:, 1]**4),
            "x^3 y": w @ (z[:, 0]**3 * z[:, 1]), "exp(-r^2)": w @ np.exp(-r2)}


@pytest.mark.parametrize("domain", [DISC, ANNULUS], ids=["disc", "annulus"])
@pytest.mark.parametrize("spacing", [0.1, 0.037])
def test_polar_quadrature_integrates_polynomials_and_radial_functions_to_round_off(domain,
                                                                                   spacing):
    q = quadrature(domain, spacing, order=5)
    assert domain.contains(q.x).all() and (q.volume > 0).all()
    got = _moments(q.x - np.asarray(domain.center), q.volume)
    for name, exact in _integrals(*_radii(domain)).items():
        assert got[name] == pytest.approx(exact, rel=1e-13, abs=1e-14), name


def test_cells_end_at_the_walls_and_at_the_rings_of_the_polar_lattice():
    # quadrature_cells gives dr / (2m): the walls and every ring inner + (k + 1/2) dr of the
    # polar lattice are cell edges, and the nodes' radii are the Gauss points of those cells
    parts = sv.particles.fill(ANNULUS, 0.1, "polar")
    cell = study.quadrature_cells(parts, 0.1, 4)
    g = np.polynomial.legendre.leggauss(3)[0]
    q = quadrature(ANNULUS, cell, order=3)
    radii = np.unique(np.round(np.linalg.norm(q.x, axis=1), 12))
    cells = round(1.0 / cell)
    assert cells * cell == pytest.approx(1.0, rel=1e-12)
    expected = 0.5 + cell * (np.arange(cells)[:, None] + 0.5 * (g + 1.0)).ravel()
    np.testing.assert_allclose(radii, expected, rtol=0, atol=1e-11)
    rings = np.unique(np.round(np.linalg.norm(parts.x, axis=1), 12))
    offsets = (rings - 0.5) / cell
    np.testing.assert_allclose(offsets, np.round(offsets), rtol=0, atol=1e-9)


@pytest.mark.parametrize("domain", [DISC, ANNULUS], ids=["disc", "annulus"])
def test_kernel_moments_converge_deep_inside(domain):
    # gamma = int W = 1 and int W z = 0 at a point more than a support from the walls; the
    # Gauss sums reach them as the cells shrink (h / 2 -> h / 8)
    kernel, h = get_kernel("wendland-c4"), 0.15
    x = np.asarray(domain.center) + np.array([0.6, 0.8]) * (0.5 if domain is DISC else 1.0)
    assert domain.wall_distance(x[None])[0] > kernel.support(h)
    errors = []
    for cell in (h / 2, h / 4, h / 8):
        q = quadrature(domain, cell, order=5)
        z = q.x - x
        w = q.volume * kernel.value(np.linalg.norm(z, axis=1), h, 2)
        errors.append(max(abs(w.sum() - 1.0), np.abs(w @ z).max() / h))
    assert errors[-1] < 1e-10
    assert errors[0] > errors[1] > errors[2]


def test_layer_continues_the_quadrature_across_both_walls():
    lay = polar_layer(ANNULUS, 0.05, 0.2, order=5)
    r = np.linalg.norm(lay.x, axis=1)
    assert not ANNULUS.contains(lay.x).any()
    assert lay.volume.sum() == pytest.approx(np.pi * (1.7**2 - 1.5**2 + 0.5**2 - 0.3**2),
                                             rel=1e-13)
    assert r.min() > 0.3 and r.max() < 1.7
    outer = r > 1.5       # the shell's polynomial moments, exactly
    assert lay.volume[outer] @ r[outer]**2 == pytest.approx(np.pi * (1.7**4 - 1.5**4) / 2,
                                                             rel=1e-13)


def test_mirror_images_of_the_nodes_are_a_quadrature_of_the_shells_outside():
    # reflected with the volume factor J = (R + d)/(R - d) (r' = 2R - r, weight r' dr dtheta),
    # the nodes within `reach` of a wall are the Gauss rule of the mirrored cells
    from sphverify.boundary.images import images

    q = quadrature(ANNULUS, 0.05, order=5)
    img = images(ANNULUS, q.x, q.volume, 0.2, walls=True)
    r = np.linalg.norm(img.y, axis=1)
    outer = r > 1.5
    assert img.volume[outer].sum() == pytest.approx(np.pi * (1.7**2 - 1.5**2), rel=1e-13)
    assert img.volume[~outer].sum() == pytest.approx(np.pi * (0.5**2 - 0.3**2), rel=1e-13)
    assert img.volume[outer] @ r[outer]**2 == pytest.approx(np.pi * (1.7**4 - 1.5**4) / 2,
                                                             rel=1e-13)


def _scene(h, quad, treatments=("truncation",), operators_=("gradient/standard",),
           domain=None, lattice="polar"):
    return sv.scene_from_dict({
        "name": "polar-c", "dim": 2,
        "domain": domain or {"kind": "annulus", "center": [0.0, 0.0], "inner": 0.5,
                             "outer": 1.5},
        "field": {"kind": "analytic", "u": U, "boundary": "dirichlet"},
        "discretization": {"kernels": ["wendland-c6"], "h": list(h), "h_over_eps": 1.0,
                           "lattice": lattice},
        "study": {"operators": list(operators_), "treatments": list(treatments),
                  "levels": ["continuous"], "quadrature": quad}})


def _ray_integral(x: np.ndarray, h: float, extended, kernel) -> np.ndarray:
    """The continuous standard gradient int ubar(y) grad_x W(x - y) dy by nested adaptive
    quadrature in polar coordinates about the target (y = x + rho e): the rho-integral split
    where the ray crosses a wall circle, so every piece is smooth."""
    reach = kernel.support(h)

    def along(phi: float, comp: int) -> float:
        e = np.array([np.cos(phi), np.sin(phi)])
        xe, xx = x @ e, x @ x
        cuts = []
        for R in (0.5, 1.5):
            disc = xe**2 - xx + R**2
            if disc > 0:
                cuts += [-xe - np.sqrt(disc), -xe + np.sqrt(disc)]
        edges = [0.0, *sorted(c for c in cuts if 0.0 < c < reach), reach]

        def f(rho: float) -> float:
            return -extended(x + rho * e) * kernel.derivative(rho, h, 2) * e[comp] * rho
        return sum(integrate.quad(f, a, b, epsabs=1e-13, epsrel=1e-12, limit=200)[0]
                   for a, b in zip(edges[:-1], edges[1:]))
    return np.array([integrate.quad(along, 0.0, 2 * np.pi, args=(c,), epsabs=1e-12,
                                    epsrel=1e-12, limit=400)[0] for c in (0, 1)])


def _truncated(p: np.ndarray) -> float:
    return float(_u(p)) if 0.5 <= np.hypot(*p) <= 1.5 else 0.0


def _odd_mirror(p: np.ndarray) -> float:
    """The antisymmetric ghost's extension through the nearer circle: 2 u(foot) - u(mirror)."""
    r = np.hypot(*p)
    if 0.5 <= r <= 1.5:
        return float(_u(p))
    foot = (1.5 if r > 1.5 else 0.5) * p / r
    return float(2.0 * _u(foot) - _u(2.0 * foot - p))


@pytest.mark.parametrize("treatment, extended", [("truncation", _truncated),
                                                 ("ghost-antisymmetric", _odd_mirror)])
def test_continuous_gradient_matches_an_adaptive_integral(treatment, extended):
    # the quadrature sum (fluid nodes, and their mirror images with the volume factor) against
    # scipy's adaptive integral of the same continuous operator, at band points of both walls
    h = 0.1
    scene = _scene([h, h / 2], quad=4, treatments=[treatment])
    s = study.prepare(scene, "wendland-c6", h, h, gauss=5)
    field = study.fields(scene)["scalar"]
    t = boundary.get_treatment(treatment)
    form = operators.get_operator("gradient", "standard")
    got = study.evaluate(operators.assemble(form, boundary.source_blocks(t, s), s.x),
                         boundary.value_maps(t, s, field, False), field.value(s.y),
                         field.value(s.x))
    r = np.linalg.norm(s.x, axis=1)
    for ring, k in ((1.45, 3), (0.55, 5)):             # dr/2 from the outer and inner walls
        i = np.flatnonzero(np.isclose(r, ring))[k]
        exact = _ray_integral(s.x[i], h, extended, get_kernel("wendland-c6"))
        np.testing.assert_allclose(got[i], exact, rtol=0, atol=1e-6 * np.abs(exact).max())


# The band orders of docs/theory.md §4.4, §4.5 and §4.14 at the continuous level (no lattice
# floor: the orders are the continuum's), on two coarse pairs of levels: band L-infinity.
ROWS = [("truncation", "gradient", "standard", -1.0),
        ("shepard", "interpolation", "plain", 1.0),
        ("ghost-antisymmetric", "interpolation", "plain", 2.0),
        ("ghost-antisymmetric", "gradient", "corrected", 1.0),
        ("ghost-constant", "laplacian", "morris", -1.0)]


def test_band_orders_on_the_annulus_follow_the_continuum():
    scene = _scene([0.2, 0.1, 0.05], quad=2,
                   treatments=sorted({r[0] for r in ROWS}),
                   operators_=["interpolation", "gradient/standard", "gradient/corrected",
                               "laplacian/morris"])
    o = sv.run(scene).orders
    band = o[(o.region == "band") & (o.norm == "linf") & (o.level == "continuous")]
    for treatment, op, variant, order in ROWS:
        row = band[(band.treatment == treatment) & (band.operator == op)
                   & (band.variant == variant)].iloc[0]
        assert row.order == pytest.approx(order, abs=0.2), (treatment, op, variant)


def test_dummy_layer_is_the_quadrature_continued():
    # a linear field: Marrone's MLS value at the mirror point is exact, so its dummies carry
    # 2 u(foot) - u(mirror), which for a linear u is u itself on any wall: the standard gradient
    # with the layer is then the free-space integral of a linear field, exact up to the
    # quadrature's error -- if the layer fills the shell outside the wall with the right weights
    # (the truncated one misses the boundary term u W = O(1/h)). A disc on the cartesian
    # lattice: the quadrature and the layer are polar whatever the particles' lattice.
    h = 0.2
    scene = sv.scene_from_dict({
        "name": "layer-c", "dim": 2,
        "domain": {"kind": "disc", "center": [0.0, 0.0], "radius": 1.0},
        "field": {"kind": "analytic", "u": "1 + 2*x - y", "boundary": "dirichlet"},
        "discretization": {"kernels": ["wendland-c6"], "h": [h, h / 2], "h_over_eps": 1.0},
        "study": {"operators": ["gradient/standard"], "treatments": ["marrone2011"],
                  "levels": ["continuous"], "quadrature": 2}})
    field = study.fields(scene)["scalar"]
    form = operators.get_operator("gradient", "standard")

    def gradient(name: str, gauss: int) -> np.ndarray:
        s = study.prepare(scene, "wendland-c6", h, h, gauss=gauss)
        t = boundary.get_treatment(name)
        return s, study.evaluate(operators.assemble(form, boundary.source_blocks(t, s), s.x),
                                 boundary.value_maps(t, s, field, False), field.value(s.y),
                                 field.value(s.x))
    s, got = gradient("marrone2011", 5)
    estimate = np.abs(got - gradient("marrone2011", 3)[1]).max(axis=1)   # the harness's ref_err
    err = np.abs(got - [2.0, -1.0]).max(axis=1)
    assert s.band.sum() > 40 and estimate.max() < 1e-3
    assert (err <= estimate).all()
    truncated = gradient("truncation", 5)[1]
    assert np.abs(truncated[s.band] - [2.0, -1.0]).max() > 1.0


BALL = {"name": "b", "dim": 3, "domain": {"kind": "ball", "center": [0, 0, 0], "radius": 1.0},
        "field": {"kind": "analytic", "u": "x + y*z"},
        "discretization": {"kernels": ["wendland-c2"], "h": [0.4, 0.2], "h_over_eps": 2.0},
        "study": {"operators": ["interpolation"], "treatments": ["truncation"],
                  "levels": ["continuous"]}}


def test_continuous_level_is_refused_where_no_quadrature_is_built():
    with pytest.raises(SceneError, match=r"study\.levels.*Gauss quadrature.*disc, annulus, "
                                         r"lshape only \(this is a ball\)"):
        sv.scene_from_dict(BALL | {"field": {"kind": "analytic", "u": "x + y"}})


def test_continuous_level_on_a_3d_ball_is_refused_in_one_line(tmp_path):
    path = tmp_path / "b.toml"
    path.write_text('name = "b"\ndim = 3\n[domain]\nkind = "ball"\ncenter = [0, 0, 0]\n'
                    'radius = 1.0\n[field]\nkind = "analytic"\nu = "x + y*z"\n'
                    '[discretization]\nkernels = ["wendland-c2"]\nh = [0.4, 0.2]\n'
                    'h_over_eps = 2.0\n[study]\noperators = ["interpolation"]\n'
                    'treatments = ["truncation"]\nlevels = ["continuous"]\n')
    done = subprocess.run([sys.executable, "-m", "sphverify", "run", str(path), "--out",
                           str(tmp_path / "out")], capture_output=True, text=True)
    assert done.returncode == 2
    assert len(done.stderr.strip().splitlines()) == 1 and "this is a ball" in done.stderr
    assert not (tmp_path / "out").exists()


def test_budget_counts_the_dummy_layers_interpolation_at_the_continuous_level():
    # the layer's Shepard / MLS sums at its nodes dominate a continuous task with dummies
    # (docs/theory.md §4.19): the estimate covers them, on the safe side by at most 2.5x
    from sphverify import budget
    from sphverify.boundary import dummy

    def scene(treatments):
        return _scene([0.2, 0.1], quad=2, treatments=treatments, operators_=["interpolation"],
                      domain={"kind": "disc", "center": [0.0, 0.0], "radius": 1.0})
    with_layer = budget.estimates(scene(["marrone2011"]))[0]
    without = budget.estimates(scene(["ghost-antisymmetric"]))[0]
    counted = 0
    for gauss in (5, 3):
        s = study.prepare(scene(["marrone2011"]), "wendland-c6", 0.2, 0.2, gauss=gauss)
        lay = s.layer()[0]
        counted += dummy.mls_weights(s, lay.foot - lay.depth[:, None] * lay.normal).nnz
    estimated = with_layer.pairs - without.pairs
    assert counted <= estimated <= 2.5 * counted
