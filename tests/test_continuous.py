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


@pytest.mark.parametrize("treatment", ["adami2012", "marrone2011"])
def test_dummy_layers_at_the_continuous_level_are_nested_adaptive_quadrature(treatment):
    # the dummies' values are integrals over the fluid (Adami: the Shepard average at the dummy;
    # Marrone: the linear MLS value at its mirror point), then 2 u(0) - that (Dirichlet data):
    # scipy's adaptive quadrature of both nested integrals gives the continuous interpolation
    # at the first band targets, independently of the Gauss nodes (measured <= 1.2e-10 of the
    # error, wendland-c4, h = 0.02 and 0.01)
    from scipy.integrate import quad

    from sphverify.kernels import get_kernel

    h = 0.02
    scene = _scene("exp(0.9*x) + sin(2*x + 0.3)", [h, h / 2], treatment, "interpolation")
    kern = get_kernel("wendland-c4")
    r = kern.support(h)
    s = study.prepare(scene, "wendland-c4", h, h / 5.0, gauss=5)
    field = study.fields(scene)["scalar"]
    t = boundary.get_treatment(treatment)
    form = operators.get_operator("interpolation", "plain")
    got = study.evaluate(operators.assemble(form, boundary.source_blocks(t, s), s.x),
                         boundary.value_maps(t, s, field, False), field.value(s.y),
                         field.value(s.x))[:, 0]

    def u(y):
        return np.exp(0.9 * y) + np.sin(2 * y + 0.3)

    def w(d):
        return float(kern.value(np.array([abs(d)]), h, 1)[0])

    def integral(f, a, b, at):
        return quad(f, a, b, points=[p for p in at if a < p < b], limit=200, epsabs=1e-16,
                    epsrel=1e-12)[0]

    def dummy_value(z):
        if treatment == "adami2012":      # the Shepard average of the fluid at the dummy
            knots = (z + h,)
            return integral(lambda y: u(y) * w(z - y), 0.0, z + r, knots) / integral(
                lambda y: w(z - y), 0.0, z + r, knots)
        p = -z                            # Marrone: linear MLS at the mirror point
        knots = (p - h, p, p + h)
        m = [integral(lambda y, k=k: (y - p) ** k * w(p - y), 0.0, p + r, knots) for k in range(3)]
        f = [integral(lambda y, k=k: (y - p) ** k * u(y) * w(p - y), 0.0, p + r, knots)
             for k in range(2)]
        c = np.linalg.solve([[m[0], m[1]], [m[1], m[2]]], [1.0, 0.0])
        return c[0] * f[0] + c[1] * f[1]

    for i in np.flatnonzero(s.x[:, 0] < h)[:2]:
        x = s.x[i, 0]
        want = (integral(lambda y, x=x: u(y) * w(x - y), 0.0, x + r, (x - h, x, x + h))
                + integral(lambda z, x=x: (2 * u(0.0) - dummy_value(z)) * w(x - z), x - r,
                           0.0, (x - h,)))
        assert abs(got[i] - want) <= 1e-8 * abs(want - u(x)), (x, got[i], want)
