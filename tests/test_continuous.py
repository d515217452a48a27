"""The continuous formulation (Gauss quadrature sources) against the derived numbers of
docs/theory.md §4.13 and §2, and its contrast with the discrete sums."""

from __future__ import annotations

import numpy as np
import pytest

import sphverify as sv
from sphverify import boundary, operators, study


def _scene(u: str, h: list[float], treatment: str, operator: str) -> sv.Scene:
    return sv.scene_from_dict({
        "name": "c", "dim": 1, "domain": {"kind": "interval", "bounds": [0.0, 1.0]},
        "field": {"kind": "analytic", "u": u},
        "discretization": {"kernels": ["cubic"], "h": h, "h_over_eps": 5.0},
        "study": {"operators": [operator], "treatments": [treatment],
                  "levels": ["discrete", "continuous"], "quadrature": 32}})


def _continuous_error(scene, h, treatment, op, variant):
    s = study.prepare(scene, "cubic", h, h / 5.0, gauss=5)
    field = study.fields(scene)["scalar"]
    t = boundary.get_treatment(treatment)
    form = operators.get_operator(op, variant)
    got = study.evaluate(operators.assemble(form, boundary.source_blocks(t, s), s.x),
                         boundary.value_maps(t, s, field, False), field.value(s.y),
                         field.value(s.x))
    return s.x[:, 0], (got - form.exact(field, s.x))[:, 0]


@pytest.mark.parametrize("h, expected", [(0.1, -2.087306e-01), (0.05, -2.087670e-01),
                                          (0.025, -2.087715e-01)])
def test_antisymmetric_morris_laplacian_matches_notes_A3(h, expected):
    # docs/theory.md §4.13 A3: u = sin y + y^2/2, M4 kernel, antisymmetric ghosts, error at x = h/2
    scene = _scene("sin(x) + x**2/2", [h, h / 2], "ghost-antisymmetric", "laplacian/morris")
    x, err = _continuous_error(scene, h, "ghost-antisymmetric", "laplacian", "morris")
    i = np.argmin(np.abs(x - h / 2))
    assert x[i] == pytest.approx(h / 2, abs=1e-12)          # h/eps = 5 puts a particle there
    assert err[i] == pytest.approx(expected, rel=2e-5)


def test_interior_gradient_matches_the_smoothing_error_of_notes_3_3():
    # docs/theory.md §2.2: M4 1-D, h = 0.1, x = 0.5, u = e^x: gradient error 2.7499e-3. Every
    # derivative of e^x is e^x, so the error at the nearest particle x is exactly
    # 2.7499e-3 e^(x - 0.5).
    scene = _scene("exp(x)", [0.1, 0.05], "truncation", "gradient/standard")
    x, err = _continuous_error(scene, 0.1, "truncation", "gradient", "standard")
    i = np.argmin(np.abs(x - 0.5))
    assert err[i] == pytest.approx(2.7499e-3 * np.exp(x[i] - 0.5), rel=1e-3)


def test_continuous_follows_theory_where_the_fixed_ratio_discrete_sum_saturates():
    scene = sv.scene_from_dict({
        "name": "c", "dim": 1, "domain": {"kind": "interval", "bounds": [0.0, 1.0]},
        "field": {"kind": "analytic", "u": "exp(0.9*x) + sin(2*x + 0.3)"},
        "discretization": {"kernels": ["cubic"], "h": [0.1, 0.05, 0.025, 0.0125],
                           "h_over_eps": 1.3},
        "study": {"operators": ["laplacian"], "treatments": ["truncation"],
                  "levels": ["discrete", "continuous"]}})
    o = sv.run(scene).orders
    row = o[(o.region == "interior") & (o.norm == "linf")].set_index("level")
    assert row.loc["continuous", "verdict"] == "consistent"
    assert row.loc["continuous", "order"] == pytest.approx(2.0, abs=0.15)
    assert row.loc["discrete", "verdict"] != "consistent"    # the Quinlan floor at h/eps = 1.3
    band = o[(o.region == "band") & (o.norm == "linf")].set_index("level")
    assert band.loc["continuous", "order"] == pytest.approx(-1.0, abs=0.15)   # docs/theory.md §4.4


def test_quadrature_error_estimate_is_in_ref_err():
    scene = _scene("sin(x) + x**2/2", [0.1, 0.05, 0.025], "truncation", "gradient/standard")
    r = sv.run(scene).results
    cont, disc = r[r.level == "continuous"], r[r.level == "discrete"]
    assert (cont.ref_err > 0).all() and (cont.ref_err < 1e-6 * cont.err_linf_all).all()
    assert (disc.ref_err == 0).all()
