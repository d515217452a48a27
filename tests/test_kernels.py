"""Kernels: normalisation, moments, derivatives, support and the registry (docs/theory.md §1)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad

import sphverify as sv
from sphverify.kernels import KERNELS, Kernel, get_kernel, register_kernel

BUILTIN = ("cubic", "quintic", "gaussian", "gaussian-truncated", "wendland-c2", "wendland-c4",
           "wendland-c6")
DIMS = (1, 2, 3)
SPHERE = {1: 2.0, 2: 2.0 * math.pi, 3: 4.0 * math.pi}     # surface of the unit sphere in R^d
H = 0.37                                                   # not 1, so the h-scaling is tested

# Per-coordinate second moment int x_1^2 W dx in units of h^2 (notes tables 1.1 / 1.2; the
# Wendland values there are in units of H = 2h, multiplied by 4 here).
M2 = {
    "cubic": (1 / 3, 31 / 98, 3 / 10),
    "quintic": (1 / 2, 2771 / 5736, 7 / 15),
    "wendland-c2": (8 / 21, 5 / 18, 4 / 15),
    "wendland-c4": (4 / 15, 7 / 33, 8 / 39),
    "wendland-c6": (8 / 39, 6 / 35, 1 / 6),
}


def _breaks(kernel: Kernel, h: float) -> list[float]:
    """Piece boundaries (q = 1, 2, ...) inside the support, for the quadrature."""
    return [k * h for k in range(1, int(kernel.radius_scale))]


def _radial(kernel: Kernel, dim: int, h: float, integrand) -> float:
    """int_0^R S_d r^(d-1) integrand(r) dr, piece by piece."""
    R = kernel.support(h)
    val, _ = quad(lambda r: SPHERE[dim] * r ** (dim - 1) * integrand(r), 0.0, R,
                  points=_breaks(kernel, h) or None, epsabs=1e-14, epsrel=1e-13, limit=400)
    return val


def _w(kernel, dim, h):
    return lambda r: float(kernel.value(np.array([r]), h, dim)[0])


def _dw(kernel, dim, h):
    return lambda r: float(kernel.derivative(np.array([r]), h, dim)[0])


def test_registry_holds_the_builtin_kernels():
    assert set(BUILTIN) <= set(KERNELS)
    for name in BUILTIN:
        k = get_kernel(name)
        assert k.name == name
        assert k.radius_scale == (3.0 if name in ("quintic", "gaussian", "gaussian-truncated")
                                  else 2.0)


@pytest.mark.parametrize("dim", DIMS)
@pytest.mark.parametrize("name", BUILTIN)
def test_integral_of_w_is_one(name, dim):
    """int W_h dx = 1 (rtol 1e-8), by quadrature in radial coordinates."""
    k = get_kernel(name)
    np.testing.assert_allclose(_radial(k, dim, H, _w(k, dim, H)), 1.0, rtol=1e-8, atol=0)


@pytest.mark.parametrize("dim", DIMS)
@pytest.mark.parametrize("name", sorted(M2))
def test_second_moment_matches_the_notes(name, dim):
    """int x_1^2 W_h dx = M2 h^2 with the exact constants of notes tables 1.1/1.2 (rtol 1e-8)."""
    k = get_kernel(name)
    w = _w(k, dim, H)
    m2 = _radial(k, dim, H, lambda r: r * r * w(r)) / dim
    np.testing.assert_allclose(m2, M2[name][dim - 1] * H**2, rtol=1e-8, atol=0)


@pytest.mark.parametrize("dim", DIMS)
@pytest.mark.parametrize("name", [n for n in BUILTIN if n != "gaussian-truncated"])
def test_gradient_moment_is_minus_identity(name, dim):
    """int x_k dW/dx_l dx = -delta_kl (rtol 1e-6); radially the diagonal is S_d/d int r^d W'."""
    k = get_kernel(name)
    dw = _dw(k, dim, H)
    diag = _radial(k, dim, H, lambda r: r * dw(r)) / dim
    np.testing.assert_allclose(diag, -1.0, rtol=1e-6, atol=0)


@pytest.mark.parametrize("dim", DIMS)
def test_truncated_gaussian_gradient_moment_misses_the_jump_term(dim):
    """The truncated Gaussian jumps at 3h, so its analytic gradient moment is
    -1 + S_d R^d W(R-)/d, not -1 (docs/theory.md: the O(1) gradient floor); rtol 1e-6."""
    k = get_kernel("gaussian-truncated")
    R = k.support(H)
    diag = _radial(k, dim, H, lambda r: r * _dw(k, dim, H)(r)) / dim
    jump = k.norm[dim] * H**-dim * math.exp(-9.0)
    expected = -1.0 + SPHERE[dim] * R**dim * jump / dim
    assert 1e-5 < expected + 1.0 < 1e-2
    np.testing.assert_allclose(diag, expected, rtol=1e-6, atol=0)


def _cartesian_grid(R: float, dim: int, panels: int = 24, order: int = 6):
    """Composite Gauss-Legendre points and weights on [-R, R]^dim."""
    g, gw = np.polynomial.legendre.leggauss(order)
    edges = np.linspace(-R, R, panels + 1)
    half = 0.5 * (edges[1:] - edges[:-1])
    mid = 0.5 * (edges[1:] + edges[:-1])
    x1 = (mid[:, None] + half[:, None] * g[None, :]).ravel()
    w1 = (half[:, None] * gw[None, :]).ravel()
    mesh = np.meshgrid(*[x1] * dim, indexing="ij")
    wts = np.meshgrid(*[w1] * dim, indexing="ij")
    return np.stack([m.ravel() for m in mesh], axis=1), np.prod([w.ravel() for w in wts], axis=0)


@pytest.mark.parametrize("dim", DIMS)
@pytest.mark.parametrize("name", ["cubic", "wendland-c2", "quintic"])
def test_cartesian_moments(name, dim):
    """In Cartesian coordinates (a check on the radial reasoning): mass 1, first moment 0,
    and the full gradient-moment matrix int x_k dW/dx_l = -delta_kl, off-diagonals included.
    Composite Gauss quadrature of piecewise-polynomial kernels (the kinks at r = R limit it):
    atol 1e-6 on mass and gradient moments; first moment atol 1e-12 (symmetric points, even W)."""
    k = get_kernel(name)
    x, wt = _cartesian_grid(k.support(H), dim)
    r = np.sqrt(np.einsum("ij,ij->i", x, x))
    W = k.value(r, H, dim)
    np.testing.assert_allclose(wt @ W, 1.0, rtol=0, atol=1e-6)
    np.testing.assert_allclose(wt @ (x * W[:, None]), np.zeros(dim), rtol=0, atol=1e-12)
    grad = np.where(r > 0, k.derivative(r, H, dim) / np.where(r > 0, r, 1.0), 0.0)[:, None] * x
    moment = np.einsum("i,ik,il->kl", wt, x, grad)
    np.testing.assert_allclose(moment, -np.eye(dim), rtol=0, atol=1e-6)


@pytest.mark.parametrize("dim", DIMS)
@pytest.mark.parametrize("name", BUILTIN)
def test_derivative_matches_central_difference(name, dim):
    """dW/dr against (W(r+d) - W(r-d)) / 2d, d = 1e-6 h, inside the support (atol 1e-6)."""
    k = get_kernel(name)
    h = 0.8
    R = k.support(h)
    r = np.linspace(0.01 * h, R - 0.01 * h, 241)
    d = 1e-6 * h
    fd = (k.value(r + d, h, dim) - k.value(r - d, h, dim)) / (2 * d)
    np.testing.assert_allclose(k.derivative(r, h, dim), fd, rtol=0, atol=1e-6)
    assert np.max(np.abs(fd)) > 1e-2                      # the comparison is not 0 == 0
    np.testing.assert_allclose(k.derivative(np.array([0.0]), h, dim), [0.0], rtol=0, atol=1e-14)


@pytest.mark.parametrize("dim", DIMS)
@pytest.mark.parametrize("name", BUILTIN)
def test_zero_beyond_the_support(name, dim):
    k = get_kernel(name)
    h = 0.05
    R = k.support(h)
    outside = R * np.array([1.0, 1.0 + 1e-12, 1.001, 1.5, 10.0])
    assert np.all(k.value(outside, h, dim) == 0.0)
    assert np.all(k.derivative(outside, h, dim) == 0.0)
    inside = R * np.array([0.0, 0.5, 0.99])
    assert np.all(k.value(inside, h, dim) > 0.0)
    assert np.all(k.value(R * np.array([0.9, 0.99]), h, dim) < k.value(np.array([0.0]), h, dim))


@pytest.mark.parametrize("h", [1.0, 0.05])
def test_wendland_c2_1d_formula(h):
    """docs/theory.md §1: wendland-c2 in 1-D is 5/(8h) (1 - q/2)^3 (1 + 3q/2), q = r/h <= 2
    (rtol 1e-13)."""
    q = np.array([0.0, 0.3, 1.0, 1.7, 1.99])
    expected = 5 / (8 * h) * (1 - q / 2) ** 3 * (1 + 1.5 * q)
    np.testing.assert_allclose(get_kernel("wendland-c2").value(q * h, h, 1), expected,
                               rtol=1e-13, atol=0)


def test_wendland_c2_uses_the_multi_d_shape_in_2d():
    """2-D: 7/(4 pi h^2) (1 - q/2)^4 (1 + 2q) (docs/theory.md §1.3), not the 1-D shape."""
    h, q = 0.2, np.array([0.0, 0.5, 1.5])
    expected = 7 / (4 * math.pi * h**2) * (1 - q / 2) ** 4 * (1 + 2 * q)
    np.testing.assert_allclose(get_kernel("wendland-c2").value(q * h, h, 2), expected,
                               rtol=1e-13, atol=0)


def test_get_kernel_unknown_lists_the_valid_names():
    with pytest.raises(KeyError) as excinfo:
        get_kernel("nope")
    msg = str(excinfo.value)
    assert "nope" in msg
    for name in KERNELS:
        assert name in msg


def _np_cubic_w(q):
    q = np.asarray(q, float)
    return np.where(q < 1, 0.25 * (2 - q) ** 3 - (1 - q) ** 3,
                    np.where(q < 2, 0.25 * (2 - q) ** 3, 0.0))


def _np_cubic_dw(q):
    q = np.asarray(q, float)
    return np.where(q < 1, -0.75 * (2 - q) ** 2 + 3 * (1 - q) ** 2,
                    np.where(q < 2, -0.75 * (2 - q) ** 2, 0.0))


@pytest.fixture
def user_kernel():
    """A user kernel (the M4 spline written in plain numpy), removed from KERNELS afterwards."""
    name = "test-user-cubic"
    assert name not in KERNELS
    k = register_kernel(Kernel(name, 2.0, _np_cubic_w, _np_cubic_dw,
                               {1: 2 / 3, 2: 10 / (7 * math.pi), 3: 1 / math.pi}))
    yield k
    KERNELS.pop(name, None)


def test_register_kernel_is_usable_by_name_in_a_scene(user_kernel, make_scene_dict):
    """A registered kernel runs in a scene and gives the built-in cubic's errors (rtol 1e-12)."""
    assert get_kernel(user_kernel.name) is user_kernel
    d = make_scene_dict(discretization={"kernels": [user_kernel.name, "cubic"],
                                        "h": [0.1, 0.05], "h_over_eps": 2.3},
                        study={"operators": ["interpolation", "gradient/standard"],
                               "treatments": ["truncation", "ghost-antisymmetric"]})
    res = sv.run(sv.scene_from_dict(d)).results
    cols = ["err_linf_band", "err_l2_all", "err_linf_interior"]
    key = ["operator", "variant", "treatment", "h"]
    mine = res[res.kernel == user_kernel.name].sort_values(key)
    ref = res[res.kernel == "cubic"].sort_values(key)
    assert len(mine) == len(ref) == 8
    assert (mine.status == "ok").all()
    np.testing.assert_allclose(mine[cols].to_numpy(), ref[cols].to_numpy(), rtol=1e-12, atol=0)


@pytest.mark.parametrize("change, message", [
    ({"radius_scale": -1.0}, "radius_scale must be a positive number"),
    ({"radius_scale": float("nan")}, "radius_scale must be a positive number"),
    ({"norm": {}}, "norm must map dimensions 1, 2, 3"),
    ({"norm": {4: 1.0}}, "norm must map dimensions 1, 2, 3"),
    ({"norm": {2: float("inf")}}, "norm must map dimensions 1, 2, 3"),
    ({"name": ""}, "a kernel needs a name"),
])
def test_a_kernel_no_sum_could_use_is_refused_when_it_is_made(change, message):
    """A plugin kernel with support -1 h ran and failed every corrected row ("Singular
    matrix")."""
    import dataclasses

    with pytest.raises(ValueError, match=message):
        dataclasses.replace(get_kernel("wendland-c2"), **change)


def test_a_scene_in_a_dimension_its_kernel_has_no_normalisation_for_is_refused(
        make_scene_dict, monkeypatch):
    """Such a plugin kernel raised KeyError: 1 from the first task, a traceback."""
    import dataclasses

    from sphverify import kernels
    from sphverify.scene import SceneError, scene_from_dict

    c = get_kernel("wendland-c2")
    monkeypatch.setitem(kernels.KERNELS, "only-3d",
                        dataclasses.replace(c, name="only-3d", norm={3: c.norm[3]}))
    with pytest.raises(SceneError, match="kernel 'only-3d' has no normalisation in 1-D"):
        scene_from_dict(make_scene_dict(discretization={"kernels": ["only-3d"]}))
