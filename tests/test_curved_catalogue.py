"""The catalogue's rows that a curved wall and a corner change (docs/theory.md §4.22): each
derivation checked against the lattice sums of the harness's own operators."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import integrate

import sphverify as sv
from sphverify import library, study
from sphverify.fields import AnalyticField
from sphverify.kernels import get_kernel

ONE = AnalyticField.from_text("1 + 0*x", 2)


def _library_scene(name: str):
    """(scene, its scalar field) of the scene library."""
    sc = sv.load_scene(library.scene_file(name))
    return sc, AnalyticField.from_text(sc.field["u"], 2)


def _laplacian_error(evaluate, setup, treatment, field):
    return (evaluate(setup, treatment, "laplacian", "morris", field)[:, 0]
            - field.laplacian(setup.x)[:, 0])


def _flat_wall_moments(kernel, h: float, d: float) -> tuple[float, float]:
    """(oint t^2 W dS, gamma) for a target at distance d from a flat wall, by quadrature."""
    def w(x, y):
        return kernel.value(np.atleast_1d(np.hypot(x, y)), h, 2)[0]

    reach = kernel.support(h)
    moment = integrate.quad(lambda t: t * t * w(t, d), -reach, reach, limit=200)[0]
    gamma = integrate.dblquad(lambda y, x: w(x, y - d), -reach, reach, 0.0, reach + d)[0]
    return moment, gamma


@pytest.mark.parametrize("ratio", [4.0, 8.0])
def test_boundary_integral_laplacian_carries_the_trace_along_the_wall(make_scene_dict, evaluate,
                                                                     ratio):
    """§4.22 item 3: on a flat wall the wall term with the trace at its nodes adds
    u_ss oint t^2 W dS / (gamma d) at distance d. For u = sin 2 pi x + exp(0.9 y) the first row's
    error is that term (over 50: it grows like 1/s) to 4 % of its size at h = 0.1, and the rest
    falls by half or more at h = 0.05, at h/eps = 4 and 8."""
    u = "sin(2*pi*x) + exp(0.9*y)"
    field = AnalyticField.from_text(u, 2)
    kernel = get_kernel("wendland-c4")
    sc = sv.scene_from_dict(make_scene_dict(
        2, domain={"kind": "rectangle", "bounds": [[0.0, 1.0], [0.0, 1.0]],
                   "periodic": [True, False]},
        field={"u": u},
        discretization={"kernels": ["wendland-c4"], "h": [0.1, 0.05], "h_over_eps": ratio},
        study={"operators": ["laplacian/morris"], "treatments": ["boundary-integral-analytic"]}))
    residual = []
    for h in (0.1, 0.05):
        s = study.prepare(sc, "wendland-c4", h, h / ratio)
        err = _laplacian_error(evaluate, s, "boundary-integral-analytic", field)
        d = h / (2 * ratio)
        row = np.isclose(s.x[:, 1], d)
        moment, gamma = _flat_wall_moments(kernel, h, d)
        u_ss = -(2 * np.pi) ** 2 * np.sin(2 * np.pi * s.x[row, 0])
        predicted = u_ss * moment / (gamma * d)
        assert np.abs(predicted).max() > 50
        residual.append(np.abs(err[row] - predicted).max() / np.abs(predicted).max())
    assert residual[0] < 0.04
    assert residual[1] < 0.5 * residual[0]


def test_takeda_on_a_circle_misses_the_curvature_term(evaluate):
    """§4.22 item 1: on a circle Takeda's Morris error is -(1 - gamma)(lap u + kappa u_n) and
    Takeda/gamma's -(1 - gamma) kappa u_n / gamma, to O(h): at the first ring of both circles of
    catalogue-annulus the residual is under 4 % of the error at h = 0.05 and falls with h."""
    sc, field = _library_scene("catalogue-annulus")
    residual = {}
    for h in (0.1, 0.05):
        s = study.prepare(sc, "wendland-c6", h, h / 4)
        x = s.x
        gamma = evaluate(s, "truncation", "interpolation", "plain", ONE)[:, 0]   # sum V W
        r = np.linalg.norm(x, axis=1)
        radial = x / r[:, None]
        du_dr = np.einsum("ni,ni->n", field.gradient(x)[:, 0, :], radial)
        lap = field.laplacian(x)[:, 0]
        inner, outer = r < 0.5 + h / 8 + 1e-9, r > 1.5 - h / 8 - 1e-9
        kappa = np.where(inner, -1 / 0.5, 1 / 1.5)          # signed: concave towards the fluid
        u_n = np.where(inner, du_dr, -du_dr)                # into the fluid
        ring = inner | outer
        predicted = {
            "takeda": -(1 - gamma) * (lap + kappa * u_n),
            "takeda-gamma": -(1 - gamma) * kappa * u_n / gamma,
        }
        for treatment, p in predicted.items():
            e = _laplacian_error(evaluate, s, treatment, field)[ring]
            assert np.abs(e).max() > 0.5                    # O(1), not O(h)
            residual[treatment, h] = np.abs(e - p[ring]).max() / np.abs(e).max()
    for treatment in ("takeda", "takeda-gamma"):
        assert residual[treatment, 0.05] < 0.04
        assert residual[treatment, 0.05] < 0.7 * residual[treatment, 0.1]


def test_takeda_at_a_corner_jumps_in_the_first_derivative(evaluate):
    """§4.22 item 2: near the L-shape's corners the chord's tangential offset does not cancel:
    Takeda's and Takeda/gamma's Morris errors grow like 1/h there (x 1.8 or more per halving)
    while along the edges, more than 4h from every vertex, Takeda's stays O(1) and Takeda/gamma's
    falls; the interpolation is O(h) at the corners and O(h^2) along the edges."""
    sc, field = _library_scene("catalogue-lshape")
    vertices = np.array([[-1, -1], [0, -1], [0, 0], [1, 0], [1, 1], [-1, 1]], float)
    err = {}
    for h in (0.1, 0.05):
        s = study.prepare(sc, "wendland-c4", h, h / 4)
        x = s.x
        to_vertex = np.linalg.norm(x[:, None, :] - vertices[None], axis=2).min(axis=1)
        band = s.targets()[2] < 2 * h
        near, far = band & (to_vertex < 2 * h), band & (to_vertex > 4 * h)
        for treatment in ("takeda", "takeda-gamma"):
            e = np.abs(_laplacian_error(evaluate, s, treatment, field))
            err[treatment, "near", h], err[treatment, "far", h] = e[near].max(), e[far].max()
        e = np.abs(evaluate(s, "takeda", "interpolation", "plain", field)[:, 0]
                   - field.value(x)[:, 0])
        err["interpolation", "near", h], err["interpolation", "far", h] = e[near].max(), \
            e[far].max()
    ratio = {k[:2]: err[k[0], k[1], 0.1] / err[k[0], k[1], 0.05] for k in err if k[2] == 0.1}
    assert ratio["takeda", "near"] < 1 / 1.8 and ratio["takeda-gamma", "near"] < 1 / 1.8
    assert 0.9 < ratio["takeda", "far"] < 1.1
    assert ratio["takeda-gamma", "far"] > 1.4
    assert 1.8 < ratio["interpolation", "near"] < 2.3
    assert ratio["interpolation", "far"] > 3.2


def test_the_corrected_mirrors_morris_on_the_arcs_is_the_continuum_and_falls_per_ring():
    """§4.25: on catalogue-annulus-arc-neumann-continuous the corrected even mirror's Morris
    error is the continuum's, not the quadrature's (cells h/4 and h/8 give the same values to
    6e-7 of the largest error at h = 0.05), and at fixed points of the wall the second ring's
    (s = 3/2) falls as h^2 (its O(h) coefficient is small): the first ring's slow fall is that
    ring's own pair of terms."""
    from sphverify import boundary, operators
    from sphverify.study.closure import assemble, evaluate

    sc = sv.load_scene(library.scene_file("catalogue-annulus-arc-neumann-continuous"))
    field = study.fields(sc)["scalar"]
    conditions = boundary.Conditions.of(sc.field)
    form = operators.get_operator("laplacian", "morris")
    t = boundary.get_treatment("ghost-symmetric")

    def errors(level, quad):
        s = study.prepare(sc, sc.kernels[0], level.h, level.eps, 5, quad=quad, band_only=True)
        blocks, maps = boundary.closure(t, s, field, conditions)
        got = evaluate(assemble(form, s, blocks, maps, field), maps, field.value(s.y),
                       field.value(s.x))[:, 0]
        return s.x, got - field.laplacian(s.x)[:, 0]

    second = []
    for level in sc.levels[:2]:
        x, err = coarse = errors(level, 4)
        r = np.hypot(x[:, 0], x[:, 1])
        depth = np.minimum(np.abs(r - 0.5), np.abs(1.5 - r)) / level.h
        ring = np.isclose(depth, 1.5) & (r > 1.0)
        order = np.argsort(x[ring, 1])
        second.append(np.interp([-0.075, 0.0, 0.075], x[ring, 1][order], err[ring][order]))
    slope = np.log2(np.abs(second[0] / second[1]))
    assert np.all(np.abs(slope - 2.0) < 0.15), slope
    coarse = coarse[1]                                # h = 0.05, cells h/4; then h/8
    fine = errors(sc.levels[1], 8)[1]
    assert np.abs(coarse - fine).max() < 1e-6 * np.abs(coarse).max() + 1e-12
