"""The treatment catalogue near a wall: the reference values A1-A3 of docs/theory.md §4.13, the
band orders of §4.10 at the continuous level and on the two-scale path, the boundary-integral
trap at a fixed h/eps (§5.1), and first-order consistency where a treatment claims it."""

from __future__ import annotations

import numpy as np
import pytest

import sphverify as sv
from sphverify import boundary, operators, study
from sphverify.boundary import Context
from sphverify.fields import AnalyticField
from sphverify.geometry import Box
from sphverify.kernels import get_kernel
from sphverify.particles import quadrature

U_WALL = "exp(0.9*x) + sin(2*x + 0.3)"      # u, u', u'', u''' nonzero at both walls (§4.11)


def _continuous_at(targets, h: float, treatment: str, kernel: str = "cubic") -> Context:
    """The continuous formulation on (0, 1) evaluated at arbitrary targets: Gauss nodes (5 per
    cell, cells h/16 wide, so that the kernel's knots about the targets fall on cell ends)."""
    dom = Box((0.0,), (1.0,), (False,))
    k = get_kernel(kernel)
    cell = h / 16
    src = quadrature(dom, cell, 5)
    x = np.asarray(targets, float)[:, None]
    return Context(dom, k, h, cell, x, np.ones(len(x)), src.x, src.volume, k.support(h),
                   operators.block(x, src.x, src.volume, k, h),
                   dom.wall_distance(x) < k.support(h), gauss=5, cell=cell,
                   mirror_ghosts="mirror" in boundary.get_treatment(treatment).sources)


def _error(treatment, operator, variant, u, targets, h):
    field = AnalyticField.from_text(u, 1)
    ctx = _continuous_at(targets, h, treatment)
    blocks, maps = boundary.closure(boundary.get_treatment(treatment), ctx, field)
    form = operators.get_operator(operator, variant)
    got = study.evaluate(operators.assemble(form, blocks, ctx.x), maps, field.value(ctx.y),
                         field.value(ctx.x))
    return (got - form.exact(field, ctx.x).reshape(len(ctx.x), -1))[:, 0]


# --- docs/theory.md §4.13: A1-A3, cubic kernel, exact integrals -----------------------------
REFERENCE = [
    ("A1", "boundary-integral", "gradient", "standard", "exp(x)", (0.0, 1.0), {
        0.1: (4.838382e-02, 7.351404e-03), 0.05: (2.375623e-02, 3.117523e-03),
        0.025: (1.177161e-02, 1.428599e-03)}),
    ("A2", "boundary-integral", "laplacian", "morris", "sin(x) + x**2/2", (0.5, 1.0), {
        0.1: (-1.349236e-02, -3.384747e-03), 0.05: (-6.767974e-03, -1.727423e-03),
        0.025: (-3.386713e-03, -8.681012e-04)}),
    ("A3", "ghost-antisymmetric", "laplacian", "morris", "sin(x) + x**2/2", (0.5, 1.0), {
        0.1: (-2.087306e-01, -2.250557e-02), 0.05: (-2.087670e-01, -2.257831e-02),
        0.025: (-2.087715e-01, -2.258742e-02)}),
]


@pytest.mark.parametrize("name,treatment,operator,variant,u,at,table", REFERENCE,
                         ids=[r[0] for r in REFERENCE])
def test_4_13_reference_values_at_the_continuous_level(name, treatment, operator, variant, u,
                                                       at, table):
    """The continuous operators of the harness reproduce A1 (boundary-integral gradient), A2
    (Takeda-BI Morris divided by gamma) and A3 (antisymmetric ghosts, Morris) at x = s h to
    1e-6 relative (the tables give 7 digits)."""
    for h, expected in table.items():
        got = _error(treatment, operator, variant, u, [s * h for s in at], h)
        np.testing.assert_allclose(got, expected, rtol=1e-6, atol=0)


# --- docs/theory.md §4.10 at the continuous level ----------------------------------------------
CATALOGUE = ["boundary-integral", "boundary-integral-analytic", "usaw", "takeda", "takeda-gamma",
             "morris1997", "adami2012", "marrone2011", "ghost-condition", "ghost-symmetric",
             "truncation", "shepard"]
OPERATORS = ["interpolation", "gradient/standard", "gradient/difference", "gradient/corrected",
             "laplacian/morris", "laplacian/fatehi-manzari", "laplacian/schwaiger"]


def _continuous_scene(make_scene_dict, boundary_kind: str) -> sv.Scene:
    """1-D, wendland-c4, h/eps = 4: the band particles sit at the same s = x/h on every level,
    where the profile h^(m-k) E(s) of §4.2 is sampled."""
    return sv.scene_from_dict(make_scene_dict(
        field={"u": U_WALL, "boundary": boundary_kind},
        discretization={"kernels": ["wendland-c4"], "h": [0.02, 0.01, 0.005, 0.0025],
                        "h_over_eps": 4.0},
        study={"operators": OPERATORS, "treatments": CATALOGUE, "levels": ["continuous"]}))


@pytest.fixture(scope="module")
def continuous_dirichlet(make_scene_dict):
    return sv.run(_continuous_scene(make_scene_dict, "dirichlet"))


@pytest.fixture(scope="module")
def continuous_neumann(make_scene_dict):
    return sv.run(_continuous_scene(make_scene_dict, "neumann"))


def _band(st, treatment, operator, variant):
    o = st.orders
    rows = o[(o.treatment == treatment) & (o.operator == operator) & (o.variant == variant)
             & (o.region == "band") & (o.norm == "linf")]
    assert len(rows) == 1
    return rows.iloc[0]


# (treatment, operator, variant, order or None for an O(1) row): §4.10 with Dirichlet data
DIRICHLET_ROWS = [
    ("boundary-integral", "interpolation", "plain", 1), ("boundary-integral", "gradient",
                                                         "standard", 1),
    ("boundary-integral", "gradient", "difference", 1), ("boundary-integral", "gradient",
                                                          "corrected", 1),
    ("boundary-integral", "laplacian", "morris", 1),
    ("boundary-integral-analytic", "gradient", "standard", 1),
    ("boundary-integral-analytic", "laplacian", "morris", 1),
    ("usaw", "gradient", "standard", 1), ("usaw", "laplacian", "morris", 1),
    ("takeda", "interpolation", "plain", 2), ("takeda", "gradient", "standard", 1),
    ("takeda", "laplacian", "morris", None),
    ("takeda-gamma", "laplacian", "morris", 1),
    ("morris1997", "interpolation", "plain", 1), ("morris1997", "gradient", "standard", None),
    ("morris1997", "laplacian", "morris", -1),
    ("adami2012", "interpolation", "plain", 1), ("adami2012", "gradient", "standard", None),
    ("adami2012", "laplacian", "morris", -1),
    ("marrone2011", "interpolation", "plain", 2), ("marrone2011", "gradient", "standard", 1),
    ("marrone2011", "laplacian", "morris", None),
    ("ghost-condition", "interpolation", "plain", 2), ("ghost-condition", "gradient",
                                                        "standard", 1),
    ("ghost-condition", "laplacian", "morris", None),
    ("truncation", "laplacian", "fatehi-manzari", 1), ("truncation", "laplacian", "schwaiger",
                                                       None),
]

NEUMANN_ROWS = [
    ("ghost-symmetric", "interpolation", "plain", 2), ("ghost-symmetric", "gradient", "standard",
                                                       2),
    ("ghost-symmetric", "laplacian", "morris", 1),
    ("ghost-condition", "gradient", "standard", 2), ("ghost-condition", "laplacian", "morris", 1),
    ("marrone2011", "interpolation", "plain", 2), ("marrone2011", "gradient", "standard", 1),
    ("marrone2011", "laplacian", "morris", None),
    ("adami2012", "interpolation", "plain", 1), ("adami2012", "gradient", "standard", None),
    ("adami2012", "laplacian", "morris", -1),
    ("boundary-integral", "gradient", "standard", 1), ("boundary-integral", "laplacian",
                                                       "morris", None),
]


def _check(row, order):
    if order is None:
        assert row.verdict == "inconsistent", (row.verdict, row.order, row.pairwise)
        return
    assert row.verdict == ("divergent" if order < 0 else "consistent"), (row.verdict, row.order)
    assert abs(row.order - order) <= 0.15, (row.order, row.pairwise)


@pytest.mark.parametrize("treatment,operator,variant,order", DIRICHLET_ROWS)
def test_4_10_rows_at_the_continuous_level_dirichlet(continuous_dirichlet, treatment, operator,
                                                     variant, order):
    """docs/theory.md §4.10 (and §4.14 for the corrected Laplacians), Dirichlet data: the band
    L-infinity order within +-0.15 of the predicted one; an O(1) row 'inconsistent'."""
    _check(_band(continuous_dirichlet, treatment, operator, variant), order)


@pytest.mark.parametrize("treatment,operator,variant,order", NEUMANN_ROWS)
def test_4_10_rows_at_the_continuous_level_neumann(continuous_neumann, treatment, operator,
                                                   variant, order):
    """docs/theory.md §4.10, Neumann data: the Neumann-corrected mirror (m = 3), Marrone's MLS
    mirror (m* = 2), Adami's pressure without the body force (m* = 1), the naive Neumann term of
    the boundary-integral Laplacian (O(1))."""
    _check(_band(continuous_neumann, treatment, operator, variant), order)


# --- the discrete level ------------------------------------------------------------------------
TWO_SCALE_ROWS = [
    ("boundary-integral", "gradient", "standard", 1),
    ("takeda", "laplacian", "morris", None), ("takeda-gamma", "laplacian", "morris", 1),
    ("adami2012", "laplacian", "morris", -1), ("marrone2011", "gradient", "standard", 1),
    ("marrone2011", "laplacian", "morris", None),
]


@pytest.fixture(scope="module")
def two_scale(make_scene_dict):
    """eps = 2 h^2: the discrete sums follow the continuous operators near the wall, the
    boundary-integral gradient included (docs/theory.md §5.2: p >= 2)."""
    return sv.run(sv.scene_from_dict(make_scene_dict(
        field={"u": U_WALL}, discretization={"kernels": ["wendland-c2"],
                                            "h": [0.08, 0.04, 0.02, 0.01], "h_over_eps": None,
                                            "eps_exponent": 2.0, "eps_coefficient": 2.0},
        study={"operators": ["interpolation", "gradient/standard", "laplacian/morris"],
               "treatments": sorted({r[0] for r in TWO_SCALE_ROWS})})))


@pytest.mark.parametrize("treatment,operator,variant,order", TWO_SCALE_ROWS)
def test_two_scale_path_follows_the_continuous_rows(two_scale, pick, treatment, operator,
                                                    variant, order):
    row = pick(two_scale.orders, treatment, operator, variant)
    _check(row, order)


def test_discrete_boundary_integral_gradient_is_divergent_at_a_fixed_ratio(make_scene_dict,
                                                                           pick):
    """docs/theory.md §5.1: an exact boundary term against a discrete volume sum leaves
    u(0) k0 (eps/h)^2 / (12 h) at the wall, O(1/h) at a fixed h/eps: 'divergent', not
    'consistent'; the exact gamma does not remove it (the trap is in the volume sum)."""
    st = sv.run(sv.scene_from_dict(make_scene_dict(
        field={"u": U_WALL}, discretization={"kernels": ["wendland-c2"],
                                            "h": [0.04, 0.02, 0.01, 0.005], "h_over_eps": 4.0},
        study={"operators": ["gradient/standard"],
               "treatments": ["boundary-integral", "boundary-integral-analytic"]})))
    for t in ("boundary-integral", "boundary-integral-analytic"):
        row = pick(st.orders, t, "gradient", "standard")
        assert row.verdict == "divergent", (t, row.verdict, row.pairwise)
        assert abs(row.order + 1.0) <= 0.15, (t, row.order, row.pairwise)


# --- first-order consistency --------------------------------------------------------------------
LINEAR = "0.7 + 1.3*x - 0.4*y"


def _on(make_scene_dict, domain: dict, ops: list[str], treatments: list[str]) -> sv.Scene:
    """A 2-D scene on ``domain`` with the linear field, wendland-c2 at h/eps = 2.5."""
    d = make_scene_dict(2, field={"u": LINEAR},
                        discretization={"kernels": ["wendland-c2"], "h": [0.1, 0.05],
                                        "h_over_eps": 2.5},
                        study={"operators": ops, "treatments": treatments})
    d["domain"] = domain
    return sv.scene_from_dict(d)
FIRST_ORDER = ["truncation", "shepard", "boundary-integral", "boundary-integral-analytic",
               "usaw", "ghost-antisymmetric", "marrone2011"]


@pytest.mark.parametrize("domain", [
    {"kind": "rectangle", "bounds": [[0.0, 1.0], [0.0, 1.0]]},
    {"kind": "disc", "center": [0.0, 0.0], "radius": 1.0},
    {"kind": "lshape"}], ids=["rectangle", "disc", "lshape"])
@pytest.mark.parametrize("treatment", FIRST_ORDER)
def test_corrected_gradient_is_exact_for_linear_fields(make_scene_dict, evaluate, domain,
                                                       treatment):
    """The Bonet-Lok corrected gradient reproduces a linear field exactly (1e-10 of its
    gradient) under every treatment whose sources carry values exact for linear fields: none
    (truncation, Shepard), the boundary integrals (the wall term enters the moment), the odd
    mirror across flat walls, and Marrone's linear MLS values; on a disc and the L-shape too
    (except the odd mirror, whose reflection through a curved wall is not linear)."""
    if treatment == "ghost-antisymmetric" and domain["kind"] == "disc":
        pytest.skip("the odd extension through a curved wall is not linear (docs/theory.md §4.14)")
    scene = _on(make_scene_dict, domain, ["gradient/corrected"], [treatment])
    lv = scene.levels[0]
    s = study.prepare(scene, "wendland-c2", lv.h, lv.eps)
    u = AnalyticField.from_text(LINEAR, 2)
    got = evaluate(s, treatment, "gradient", "corrected", u)
    np.testing.assert_allclose(got, u.gradient(s.x)[:, 0, :], rtol=0, atol=1e-10)


@pytest.mark.parametrize("domain", [
    {"kind": "disc", "center": [0.0, 0.0], "radius": 1.0},
    {"kind": "annulus", "center": [0.0, 0.0], "inner": 0.4, "outer": 1.0},
    {"kind": "lshape"}], ids=["disc", "annulus", "lshape"])
def test_mls_ghost_values_are_exact_for_linear_fields_on_curved_walls(make_scene_dict, domain):
    """Marrone's dummies take the linear MLS interpolation of the fluid at their mirror points:
    exact for linear fields (1e-12) on curved walls and at the L-shape's corners; the antisymmetric
    rule then gives 2 g - u(x_m) = u at the dummy itself for a linear field."""
    from sphverify.boundary.dummy import mls_weights

    scene = _on(make_scene_dict, domain, ["gradient/standard"], ["marrone2011"])
    lv = scene.levels[0]
    s = study.prepare(scene, "wendland-c2", lv.h, lv.eps)
    lay = s.layer()[0]
    assert lay.n > 100 and (lay.depth > 0).all() and (lay.depth < s.radius).all()
    mirror = lay.foot - lay.depth[:, None] * lay.normal
    assert s.domain.contains(mirror).all()
    u = AnalyticField.from_text(LINEAR, 2)
    S = mls_weights(s, mirror)
    np.testing.assert_allclose(S @ u.value(s.y)[:, 0], u.value(mirror)[:, 0], rtol=0, atol=1e-12)
    m = boundary.get_treatment("marrone2011").values(s, "layer", u, boundary.Conditions())
    np.testing.assert_allclose(m.apply(u.value(s.y))[:, 0], u.value(lay.y)[:, 0], atol=1e-12)


def test_fatehi_manzari_laplacian_is_exact_for_quadratics_on_any_particle_set(make_scene_dict,
                                                                              evaluate):
    """docs/theory.md §4.14: its tensor B_i makes it exact for every quadratic field, on
    jittered particles and on the truncated support at the walls alike (1e-9 of lap u); the
    trace-normalised Schwaiger form is exact only in the lattice's interior."""
    quad = "1 + x + 2*y + 0.5*x*x - 0.3*x*y + 0.7*y*y"
    for lattice in ("cartesian", "jittered"):
        scene = sv.scene_from_dict(make_scene_dict(
            2, field={"u": quad}, discretization={"kernels": ["wendland-c4"], "h": [0.1, 0.05],
                                                  "h_over_eps": 3.0, "lattice": lattice,
                                                  "seed": 3},
            study={"operators": ["laplacian/fatehi-manzari"], "treatments": ["truncation"]}))
        lv = scene.levels[0]
        s = study.prepare(scene, "wendland-c4", lv.h, lv.eps)
        u = AnalyticField.from_text(quad, 2)
        fm = evaluate(s, "truncation", "laplacian", "fatehi-manzari", u)
        np.testing.assert_allclose(fm, u.laplacian(s.x), rtol=0, atol=1e-9)
        sch = evaluate(s, "truncation", "laplacian", "schwaiger", u)[:, 0] - u.laplacian(s.x)[:, 0]
        assert np.abs(sch[s.band]).max() > 0.1            # the trace normalisation near a wall
        if lattice == "cartesian":
            assert np.abs(sch[~s.band]).max() < 1e-9
