"""The band order predicted from a treatment's own extension (docs/theory.md §4.16).

The jump orders m* of the mirror rules, Takeda's chord and a value-jumping rule measured from
their value maps at a flat wall; the catalogue-1d rows predicted from them agree with the
expectations from the theory table; a wrong expectation is listed as a disagreement.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import tomllib

from sphverify import boundary, gate, library, operators, report, study
from sphverify.boundary import mirror, smoothness
from sphverify.scene import load_scene, scene_from_dict

H = [0.02, 0.01, 0.005]


def _jump_order(scene: dict, treatment: str) -> float:
    """m* of ``treatment`` from its deviations at the levels H of ``scene`` (wendland-c4)."""
    h, dev, _, scale, _, _ = _deviations(scene, treatment)
    return smoothness.jump_order(h, dev, scale)[0]


def _scene(make_scene_dict, treatment: str, data: str = "dirichlet") -> dict:
    return make_scene_dict(field={"boundary": data},
                           discretization={"kernels": ["wendland-c4"], "h": H},
                           study={"treatments": [treatment]})


@pytest.mark.parametrize("treatment, data, m", [
    ("ghost-constant", "dirichlet", 1),
    ("ghost-symmetric", "dirichlet", 1),
    ("ghost-symmetric", "neumann", 3),
    ("ghost-antisymmetric", "dirichlet", 2),
    ("ghost-condition", "neumann", 3),
    ("takeda", "dirichlet", 2),
    ("morris1997", "dirichlet", 1),
    ("adami2012", "dirichlet", 1),
    ("marrone2011", "dirichlet", 2),
])
def test_jump_orders_of_the_extensions_at_a_flat_wall(make_scene_dict, treatment, data, m):
    """§4.5: constant and Dirichlet-symmetric m = 1, Neumann-corrected symmetric 3, odd 2;
    §4.7: Takeda's chord 2, the capped chord 1; §4.8: Adami 1, Marrone 2."""
    got = _jump_order(_scene(make_scene_dict, treatment, data), treatment)
    assert abs(got - m) < 0.2, f"{treatment} ({data}): m* = {got:.3f}, theory {m}"


def _offset(wall, pre, g, dn, kind, conditions):
    """The odd mirror plus a constant: the value jumps by 0.5 at the wall."""
    return -np.ones(len(pre)), 2.0 * g + 0.5


@pytest.fixture
def jumping(monkeypatch):
    """A user-like treatment whose ghosts carry 2 g - u_i + 0.5 (registered in a private copy of the
    registry)."""
    monkeypatch.setattr(boundary, "TREATMENTS", dict(boundary.TREATMENTS))

    def values(ctx, part, field, conditions):
        return mirror.extension(_offset, ctx.images, len(ctx.y), ctx.domain, field, conditions)
    boundary.register_treatment(boundary.Treatment(
        "ghost-offset", "mirror ghosts carrying 2 g - u_i + 0.5 (test)", sources=("mirror",),
        values=values))
    return "ghost-offset"


def test_a_value_jump_is_order_zero_and_predicts_its_band_orders(make_scene_dict, jumping):
    got = _jump_order(_scene(make_scene_dict, jumping), jumping)
    assert abs(got) < 0.1
    t = boundary.get_treatment(jumping)
    orders = {(o, v): smoothness.band_order(got, math.nan, t, operators.get_operator(o, v))[0]
              for o, v in [("interpolation", "plain"), ("gradient", "standard"),
                           ("laplacian", "morris")]}
    assert orders == {("interpolation", "plain"): 0, ("gradient", "standard"): -1,
                      ("laplacian", "morris"): -2}


def test_an_exact_extension_is_smooth_and_capped_at_the_interior_order(make_scene_dict):
    """A linear field is extended exactly by the odd mirror: D is round-off, m* = inf, and the
    prediction is the interior order 2 for every operator."""
    scene = make_scene_dict(field={"u": "1 + 3*x"},
                            discretization={"kernels": ["wendland-c4"], "h": H},
                            study={"treatments": ["ghost-antisymmetric"]})
    m = _jump_order(scene, "ghost-antisymmetric")
    assert m == math.inf
    t = boundary.get_treatment("ghost-antisymmetric")
    assert smoothness.band_order(m, math.nan, t, operators.get_operator("laplacian", "morris")
                                 )[0] == 2


def test_jump_order_reads_a_power_law_and_refuses_a_single_h():
    h = np.array([0.04, 0.02, 0.01])
    assert smoothness.jump_order(h, 3.0 * h**2, np.ones(3))[0] == pytest.approx(2.0)
    m, how = smoothness.jump_order(np.full(3, 0.02), np.array([1e-3, 2e-3, 3e-3]), np.ones(3))
    assert math.isnan(m) and "fewer than two values of h" in how


def test_a_fixed_h_path_predicts_nothing_and_says_why():
    """A fixed-h path (hard/thin-channel, hard/curved-wall) has one h: the prediction is nan
    with its reason, not an error (it once raised on round(nan))."""
    mirror_rule = boundary.get_treatment("ghost-antisymmetric")
    form = operators.get_operator("laplacian", "morris")
    m, _, out = smoothness.predict(mirror_rule, form, np.full(3, 0.06), np.array([1e-3, 5e-4,
                                   2e-4]), np.full(3, np.nan), np.ones(3))
    assert math.isnan(m) and math.isnan(out["linf"][0])
    assert "fewer than two values of h" in out["linf"][1]


@pytest.fixture(scope="module")
def catalogue_orders():
    """(results, orders) of the catalogue-1d scene (its domain, field, operators and
    treatments) on three levels at h/eps = 2.3, with the expectations' predictions filled in.
    At a fixed h/eps the discrete sums have floors of their own (docs/theory.md §5.1): the
    observed orders may differ from both predictions, which themselves must agree."""
    with open(library.scene_file("catalogue-1d"), "rb") as f:
        d = tomllib.load(f)
    d["discretization"] = {"kernels": ["wendland-c4"], "h": [0.04, 0.02, 0.01],
                           "h_over_eps": 2.3}
    run = study.run(scene_from_dict(d))
    return run.results, gate.predicted(run.orders, library.expected())


def test_catalogue_1d_predictions_from_the_extension_match_the_theory_table(catalogue_orders):
    catalogue_orders = catalogue_orders[1]
    band = catalogue_orders[(catalogue_orders.region == "band")
                            & (catalogue_orders.norm == "linf")]
    both = band[band.predicted_ext.notna() & band.predicted.notna()]
    assert len(both) >= 28, "every mirror rule, Takeda, Morris 1997, Adami and Marrone x 4"
    wrong = both[both.predicted_ext != both.predicted]
    assert wrong.empty, wrong[["treatment", "operator", "variant", "predicted", "predicted_ext",
                               "ext_note"]].to_string()
    none = band[band.treatment.isin(["truncation", "shepard", "boundary-integral"])]
    assert none.predicted_ext.isna().all()
    assert none.ext_note.str.contains("no extension").all()
    gamma = band[(band.treatment == "takeda-gamma") & (band.operator == "laplacian")]
    assert gamma.predicted_ext.isna().all() and gamma.ext_note.str.contains("gamma").all()
    odd = report.disagreements(catalogue_orders)     # the observed order alone, if any:
    assert (odd.predicted == odd.predicted_ext).all()   # at a fixed h/eps a discrete floor


def test_a_planted_wrong_expectation_is_listed(catalogue_orders):
    results, orders = catalogue_orders[0], catalogue_orders[1].copy()
    sel = ((orders.treatment == "ghost-antisymmetric") & (orders.operator == "interpolation")
           & (orders.region == "band") & (orders.norm == "linf"))
    assert sel.sum() == 1
    before = report.disagreements(orders)
    orders.loc[sel, "predicted"] = 1.0
    odd = report.disagreements(orders)
    assert len(odd) == len(before) + 1
    planted = odd[(odd.treatment == "ghost-antisymmetric") & (odd.operator == "interpolation")]
    assert len(planted) == 1
    assert planted.predicted_ext.iloc[0] == 2.0 and planted.predicted.iloc[0] == 1.0
    text = report.markdown(results[results.role == "main"], orders, [])
    listed = text.split("orders disagree")[1].split("\n## ")[0]
    assert "ghost-antisymmetric" in listed and "None." not in listed
    assert "(pred +1 · ext +2)" in text


@pytest.mark.parametrize("kind, m_n, m_t", [("no-slip", 2, 2), ("free-slip", 2, 1)])
def test_a_vector_extension_is_split_along_the_normal(make_scene_dict, kind, m_n, m_t):
    """§4.5, §4.9 on the unit square: the wall's condition mirror is odd in every component on
    a no-slip wall, odd in the normal one and even in the tangential one on a free-slip wall;
    the divergence is predicted min(m*(v_n) - 1, m*(v_t), 2) = 1 for both."""
    scene = make_scene_dict(2, field={"u": None, "v": ["sin(x + 0.3)*exp(y)", "cos(2*x) + x*y"],
                                      "vector_boundary": kind},
                            discretization={"kernels": ["wendland-c4"], "h": [0.08, 0.04, 0.02],
                                            "h_over_eps": 2.0},
                            study={"operators": ["divergence/standard"],
                                   "treatments": ["ghost-condition"]})
    h, dev, dev_t, scale, _, _ = _deviations(scene, "ghost-condition", "vector")
    t = boundary.get_treatment("ghost-condition")
    form = operators.get_operator("divergence", "standard")
    got_n, got_t, predicted = smoothness.predict(t, form, h, dev, dev_t, scale)
    assert abs(got_n - m_n) < 0.1 and abs(got_t - m_t) < 0.1, (got_n, got_t)
    assert predicted["linf"][0] == 1 and predicted["l2"][0] == 1.5


def _deviations(sc, treatment: str, kind: str = "scalar", kernel: str = "wendland-c4"):
    """(h, max |D|, max |D_t|, scale, weighted-mean |D|, weighted-mean |D_t|) of ``treatment``
    over the levels of the scene ``sc`` (a Scene or a scene dict), for its ``kind`` field."""
    sc = scene_from_dict(sc) if isinstance(sc, dict) else sc
    field = study.fields(sc)[kind]
    t = boundary.get_treatment(treatment)
    rows = []
    for level in sc.levels:
        s = study.prepare(sc, kernel, level.h, level.eps)
        maps = boundary.value_maps(t, s, field, boundary.Conditions.of(sc.field))
        rows.append((level.h, *smoothness.deviation(s, t, maps, field)))
    return np.array(rows).T


@pytest.mark.parametrize("domain, u, m_mean", [
    ({"kind": "rectangle", "bounds": [[0.0, 1.0], [0.0, 1.0]], "periodic": [True, False]},
     "sin(2*pi*x + 0.3) + exp(0.7*y)", 2),
    ({"kind": "lshape", "bounds": None}, "exp(0.3*x + 0.2*y) + sin(1.8*x - 1.2*y + 0.3)", 1),
])
def test_takedas_tangential_offset_cancels_in_a_radial_weight_only_on_a_smooth_wall(
        make_scene_dict, domain, u, m_mean):
    """§4.22: Takeda's chord misses the offset t u_t along the wall, so max |D| = O(h) (m* = 1)
    wherever the trace varies. On a flat wall the sources are symmetric about each target's
    normal and the kernel-weighted mean of D is O(h^2): interpolation and Morris are predicted
    O(h^2) and O(1), the gradient (which sees t u_t) O(1). At the L-shape's corners the mean
    stays O(h): interpolation O(h), Morris O(1/h)."""
    scene = make_scene_dict(2, domain=domain, field={"u": u},
                            discretization={"kernels": ["wendland-c4"], "h": [0.2, 0.1, 0.05],
                                            "h_over_eps": 4.0},
                            study={"treatments": ["takeda"]})
    h, dev, _, scale, mean, _ = _deviations(scene, "takeda")
    assert abs(smoothness.jump_order(h, dev, scale)[0] - 1) < 0.2
    assert abs(smoothness.jump_order(h, mean, scale)[0] - m_mean) < 0.2
    t = boundary.get_treatment("takeda")
    predicted = {(o, v): smoothness.predict(t, operators.get_operator(o, v), h, dev,
                                            np.full(3, np.nan), scale, mean)[2]["linf"][0]
                 for o, v in [("interpolation", "plain"), ("laplacian", "morris"),
                              ("gradient", "standard")]}
    assert predicted == {("interpolation", "plain"): m_mean, ("laplacian", "morris"): m_mean - 2,
                         ("gradient", "standard"): 0}


@pytest.mark.parametrize("treatment, m_t, predicted", [
    ("ghost-condition", 2, 1), ("marrone2011", 2, 1), ("takeda", 1, 0)])
def test_an_odd_tangential_deviation_costs_the_divergence_an_order(treatment, m_t, predicted):
    """§4.16, §4.17 on catalogue-2d-vector (no-slip, the wall's velocity varying along it):
    Takeda's chord misses t d_x u in the tangential component, max |D(v_t)| = O(h) but its
    weighted means O(h^2); the divergence's tangential derivative sees the odd part, so the
    prediction is m*(v_t) - 1 = 0 (observed: inconsistent). The mirror rules' tangential
    deviations are even (their means of the same order) and keep min(m*(v_n) - 1, m*(v_t)) = 1."""
    h, dev, dev_t, scale, mean, mean_t = _deviations(
        load_scene(library.scene_file("catalogue-2d-vector")), treatment, "vector")
    t = boundary.get_treatment(treatment)
    assert abs(smoothness.jump_order(h, dev_t, scale)[0] - m_t) < 0.2
    assert abs(smoothness.jump_order(h, mean_t, scale)[0] - 2) < 0.2
    for variant in ("difference", "corrected"):
        form = operators.get_operator("divergence", variant)
        got = smoothness.predict(t, form, h, dev, dev_t, scale, mean, mean_t)[2]["linf"][0]
        assert got == predicted


@pytest.mark.parametrize("domain", [
    {"kind": "annulus", "center": [0.0, 0.0], "inner": 0.5, "outer": 1.5},
    {"kind": "lshape"}], ids=["annulus", "lshape"])
@pytest.mark.parametrize("data, m", [("neumann", 3), ("dirichlet", 1)])
def test_the_even_mirror_on_a_circle_and_at_corners(make_scene_dict, domain, data, m):
    """§4.25: with Neumann data the corrected even mirror u(x_m) + 2 d u_n is C^2 across a
    circle (in polar coordinates it is the flat wall's rule along each radius) and across the
    L's edges, its corner ghosts with §4.12's cross term: m* = 3 (Morris O(h)); with Dirichlet
    data the even mirror jumps in u_n, m* = 1."""
    d = make_scene_dict(2, field={"u": "exp(0.3*x + 0.2*y) + sin(1.8*x - 1.2*y + 0.3)",
                                  "boundary": data},
                        discretization={"kernels": ["wendland-c4"], "h": [0.2, 0.1, 0.05],
                                        "h_over_eps": 2.0},
                        study={"operators": ["laplacian/morris"],
                               "treatments": ["ghost-symmetric"]})
    d["domain"] = domain
    h, dev, _, scale, _, _ = _deviations(d, "ghost-symmetric")
    got = smoothness.jump_order(h, dev, scale)[0]
    assert abs(got - m) < 0.25, f"m* = {got:.3f}, theory {m}"


@pytest.mark.parametrize("treatment", ["truncation", "shepard", "ghost-constant",
                                       "ghost-antisymmetric", "takeda", "morris1997"])
def test_a_treatment_that_does_not_read_the_data_ignores_its_kind(make_scene_dict, evaluate,
                                                                  treatment):
    """The Neumann scenes' rows of these treatments are their Dirichlet twins' bit for bit
    (reference/expected.toml gates both with one entry): on the annulus, every operator of the
    treatment takes the same values whatever the data's kind."""
    values = []
    for data in ("dirichlet", "neumann"):
        d = make_scene_dict(2, field={"boundary": data},
                            discretization={"kernels": ["wendland-c4"], "h": [0.2, 0.1],
                                            "h_over_eps": 2.0},
                            study={"treatments": [treatment]})
        d["domain"] = {"kind": "annulus", "center": [0.0, 0.0], "inner": 0.5, "outer": 1.5}
        sc = scene_from_dict(d)
        s = study.prepare(sc, "wendland-c4", 0.2, 0.1)
        field = study.fields(sc)["scalar"]
        values.append([evaluate(s, treatment, op, var, field, data == "neumann")
                       for op, var in (("interpolation", "plain"), ("gradient", "standard"),
                                       ("laplacian", "morris"))])
    for a, b in zip(*values):
        assert np.array_equal(a, b)
