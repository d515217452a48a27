"""Operators as matrices: exactness (reproducing properties) and the interior continuous limit.

Every value here goes through the harness's own path (study.prepare -> source blocks and value
maps -> assemble -> affine, see conftest.operator_matrix): the matrices the stability analysis uses.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.distance import cdist

import sphverify as sv
from sphverify import operators, study
from sphverify.fields import AnalyticField
from sphverify.kernels import get_kernel

U_LIN = "1.7 + 0.3*x - 2.1*y"
V_LIN = ["0.4 + 1.1*x - 0.5*y", "-0.2 + 0.7*x + 2.3*y"]     # div = 1.1 + 2.3


@pytest.fixture(scope="module", params=["wendland-c2", "cubic"])
def jittered_2d(request, make_scene_dict):
    """A jittered (+-0.25 eps) 2-D rectangle, h/eps = 2.3: many band particles, corners too."""
    d = make_scene_dict(2, domain={"bounds": [[0.0, 1.0], [0.0, 0.6]]},
                        field={"u": U_LIN, "v": V_LIN},
                        discretization={"kernels": [request.param], "h": [0.1, 0.05],
                                        "h_over_eps": 2.3, "lattice": "jittered", "seed": 3},
                        study={"operators": ["gradient"], "treatments": ["truncation"]})
    scene = sv.scene_from_dict(d)
    lv = scene.levels[0]
    s = study.prepare(scene, request.param, lv.h, lv.eps)
    assert s.images is None                     # truncation and Shepard build no images
    assert 0 < s.band.sum() < len(s.x)
    return request.param, lv.h, s


def test_shepard_interpolation_of_a_constant_is_exact(jittered_2d, evaluate):
    """sum_j V_j c W_ij / gamma_i = c at every particle, band included (atol 1e-13)."""
    _, _, s = jittered_2d
    got = evaluate(s, "shepard", "interpolation", "plain", AnalyticField.from_text("2.5", 2))
    np.testing.assert_allclose(got[:, 0], 2.5, rtol=0, atol=1e-13)
    plain = evaluate(s, "truncation", "interpolation", "plain", AnalyticField.from_text("2.5", 2))
    assert np.max(np.abs(plain[s.band, 0] - 2.5)) > 0.5      # without Shepard it is far off


def test_truncation_interpolation_row_sums_are_gamma(jittered_2d, matrix):
    """Rows of M (interpolation, truncation) sum to gamma_i = sum_j V_j W(|x_i - x_j|), computed
    here by brute force over all pairs (rtol 1e-12); gamma drops well below 1 in the band."""
    kname, h, s = jittered_2d
    M, c = matrix(s, "truncation", "interpolation", "plain", AnalyticField.from_text("1.0", 2))
    gamma = get_kernel(kname).value(cdist(s.x, s.x), h, 2) @ s.volume
    np.testing.assert_allclose(np.asarray(M.sum(axis=1)).ravel(), gamma, rtol=1e-12, atol=0)
    np.testing.assert_allclose(c, 0.0, rtol=0, atol=0)
    assert gamma[s.band].min() < 0.5                           # corners: about a quarter


@pytest.mark.parametrize("treatment", ["truncation", "shepard"])
def test_corrected_gradient_of_linear_field_is_exact(jittered_2d, evaluate, treatment):
    """Bonet-Lok corrected gradient reproduces linear fields at every particle (atol 1e-11)."""
    _, _, s = jittered_2d
    got = evaluate(s, treatment, "gradient", "corrected", AnalyticField.from_text(U_LIN, 2))
    np.testing.assert_allclose(got, np.tile([0.3, -2.1], (len(s.x), 1)), rtol=0, atol=1e-11)
    plain = evaluate(s, treatment, "gradient", "difference", AnalyticField.from_text(U_LIN, 2))
    assert np.max(np.abs(plain - [0.3, -2.1])) > 0.1          # the uncorrected form is not


@pytest.mark.parametrize("treatment", ["truncation", "shepard"])
def test_corrected_divergence_of_linear_field_is_exact(jittered_2d, evaluate, treatment):
    """Corrected divergence of a linear vector field (component-major input), atol 1e-11."""
    _, _, s = jittered_2d
    got = evaluate(s, treatment, "divergence", "corrected", AnalyticField.from_text(V_LIN, 2))
    assert got.shape == (len(s.x), 1)
    np.testing.assert_allclose(got[:, 0], 3.4, rtol=0, atol=1e-11)


@pytest.mark.parametrize("treatment", ["truncation", "shepard"])
def test_difference_gradient_of_a_constant_is_zero(jittered_2d, matrix, treatment):
    """sum V_j (c - c) grad W_ij = 0 up to round-off of the matrix sums: |M c + a| <= 1e-13 times
    the largest absolute row sum of M (the scale of the cancelling terms)."""
    _, _, s = jittered_2d
    field = AnalyticField.from_text("2.5", 2)
    M, c = matrix(s, treatment, "gradient", "difference", field)
    u = np.full(len(s.x), 2.5)
    scale = 2.5 * float(np.abs(M).sum(axis=1).max())
    assert scale > 1.0
    np.testing.assert_allclose(M @ u + c, 0.0, rtol=0, atol=1e-13 * scale)
    Ms, cs = matrix(s, treatment, "gradient", "standard", field)
    assert np.max(np.abs(Ms @ u + cs)) > 1.0                   # the standard form is not zero


def test_matrix_shapes_are_component_major(jittered_2d, matrix):
    """M maps the fluid unknowns (component-major) to the result: shapes (n_out n, n_in n)."""
    _, _, s = jittered_2d
    n = len(s.x)
    scalar, vector = AnalyticField.from_text(U_LIN, 2), AnalyticField.from_text(V_LIN, 2)
    shapes = {("interpolation", "plain"): (n, n), ("gradient", "standard"): (2 * n, n),
              ("divergence", "standard"): (n, 2 * n), ("laplacian", "morris"): (n, n),
              ("laplacian", "cleary"): (2 * n, 2 * n)}
    for (op, var), shape in shapes.items():
        field = vector if operators.get_operator(op, var).acts_on == "vector" else scalar
        M, c = matrix(s, "truncation", op, var, field)
        assert M.shape == shape and c.shape == (shape[0],)


def test_get_operator_unknown_lists_the_valid_forms():
    with pytest.raises(KeyError) as excinfo:
        operators.get_operator("gradient", "fancy")
    msg = str(excinfo.value)
    for op, var in operators.OPERATORS:
        assert f"{op}/{var}" in msg


def test_corrected_gradient_exact_in_1d_with_antisymmetric_ghosts(make_scene_dict, evaluate):
    """In 1-D the antisymmetric ghost value 2 g - u_i is the linear extension, so the corrected
    gradient stays exact with ghosts too (atol 1e-11)."""
    d = make_scene_dict(field={"u": "0.7 - 1.3*x"},
                        discretization={"lattice": "jittered", "seed": 5},
                        study={"treatments": ["ghost-antisymmetric"]})
    scene = sv.scene_from_dict(d)
    lv = scene.levels[1]
    s = study.prepare(scene, "wendland-c2", lv.h, lv.eps)
    assert s.images is not None and s.images.n > 0
    got = evaluate(s, "ghost-antisymmetric", "gradient", "corrected",
                   AnalyticField.from_text("0.7 - 1.3*x", 1))
    np.testing.assert_allclose(got[:, 0], -1.3, rtol=0, atol=1e-11)


# --- interior continuous limit (docs/theory.md §2) ---------------------------------------------
# M2 per coordinate, in units of h^2 (notes tables 1.1 / 1.2, Wendland converted to H = 2h).
M2_1D = {"cubic": 1 / 3, "wendland-c2": 8 / 21}


@pytest.fixture(scope="module", params=["cubic", "wendland-c2"])
def fine_1d(request, make_scene_dict):
    """[0, 1], h = 0.1, h/eps = 40.5 (non-integer: B-splines are exact on a lattice at integer
    h/eps, notes 3.4), so the discrete part ~(eps/h)^3 is far below the smoothing error."""
    d = make_scene_dict(field={"u": "exp(x)"},
                        discretization={"kernels": [request.param], "h": [0.1, 0.05],
                                        "h_over_eps": 40.5})
    scene = sv.scene_from_dict(d)
    lv = scene.levels[0]
    s = study.prepare(scene, request.param, lv.h, lv.eps)
    assert len(s.x) == 405
    return request.param, lv.h, s


@pytest.mark.parametrize("operator,variant,factor", [
    ("gradient", "standard", 0.5), ("gradient", "difference", 0.5),
    ("interpolation", "plain", 0.5), ("laplacian", "morris", 0.25)])
def test_interior_smoothing_error_matches_taylor(fine_1d, evaluate, operator, variant, factor):
    """Interior error of e^x: interpolation and gradient (M2/2) h^2 e^x, Morris Laplacian
    (M2/4) h^2 e^x (notes 3.3; all derivatives of e^x are e^x); rtol 1e-2 (next term O(h^4),
    about 1e-3 relative here)."""
    kname, h, s = fine_1d
    got = evaluate(s, "truncation", operator, variant, AnalyticField.from_text("exp(x)", 1))
    x = s.x[~s.band, 0]
    err = got[~s.band, 0] - np.exp(x)
    np.testing.assert_allclose(err, factor * M2_1D[kname] * h**2 * np.exp(x), rtol=1e-2, atol=0)


@pytest.mark.parametrize("kernel", ["gaussian", "gaussian-truncated", "quintic"])
def test_gradient_forms_coincide_in_the_interior_of_an_aligned_lattice(kernel, make_scene_dict,
                                                                       evaluate):
    """eps = 2 h^2 at h = 0.01 puts the support 3h at exactly 150 spacings: with a symmetric pair
    set sum_j V_j grad W_ij = 0 in the interior, so the standard, difference and symmetric
    gradients are one number there (atol 1e-12; the audit found 2.957e-3, 1.407e-3 and 5.526e-3
    for the Gaussian when the cut pairs were kept on one side only)."""
    d = make_scene_dict(discretization={"kernels": [kernel], "h": [0.02, 0.01],
                                        "h_over_eps": None, "eps_exponent": 2.0,
                                        "eps_coefficient": 2.0},
                        study={"operators": ["gradient"], "treatments": ["truncation"]})
    scene = sv.scene_from_dict(d)
    lv = scene.levels[1]
    s = study.prepare(scene, kernel, lv.h, lv.eps)
    f = AnalyticField.from_text(d["field"]["u"], 1)
    got = {v: evaluate(s, "truncation", "gradient", v, f)[~s.band]
           for v in ("standard", "difference", "symmetric")}
    np.testing.assert_allclose(got["difference"], got["standard"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(got["symmetric"], got["standard"], rtol=0, atol=1e-12)


def test_rowcombine_is_the_numpy_row_combination_bit_for_bit(jittered_2d):
    """Block.rowcombine (the corrected forms' L_i sum) gives the bits of numpy's
    sum(weights[rows, k] * data[k]) for 1, 2 and 3 terms."""
    _, _, s = jittered_2d
    b = operators.block(s.x, s.x, s.volume, get_kernel("wendland-c2"), 0.1)
    rng = np.random.default_rng(5)
    data = [rng.standard_normal(b.pairs.n_pairs) for _ in range(3)]
    weights = rng.standard_normal((b.n_targets, 3))
    for m in (1, 2, 3):
        want = sum(weights[b.pairs.rows, k] * data[k] for k in range(m))
        assert np.array_equal(b.rowcombine(weights[:, :m], data[:m]), want)
