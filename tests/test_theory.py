"""docs/theory.md, recomputed: every numbered claim that carries a number, checked here by an
independent route (scipy quadrature on the kernel's smooth pieces, Gauss-Legendre rules split at
every breakpoint, exact lattice sums). Only the kernel shapes are taken from the harness
(``sphverify.kernels``); operators, ghosts and lattices are rebuilt from their definitions.
Test names carry the section of docs/theory.md they check."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
import sympy
from scipy.integrate import quad

from sphverify.kernels import get_kernel

PI = math.pi
SPHERE = {1: 2.0, 2: 2.0 * PI, 3: 4.0 * PI}          # surface of the unit sphere in R^d
E9 = math.exp(-9.0)
BSPLINES = ("cubic", "quintic")
WENDLAND = ("wendland-c2", "wendland-c4", "wendland-c6")
SMOOTHNESS = {"cubic": 2, "quintic": 4, "wendland-c2": 2, "wendland-c4": 4, "wendland-c6": 6}


# --- kernel shapes at h = 1 --------------------------------------------------------------------
def _w(name: str, d: int):
    k = get_kernel(name)
    return lambda q: k.value(np.abs(np.asarray(q, float)), 1.0, d)


def _dw(name: str, d: int):
    k = get_kernel(name)
    return lambda q: k.derivative(np.abs(np.asarray(q, float)), 1.0, d)


def _knots(name: str) -> list[float]:
    """Radii where the kernel's polynomial piece changes (inside the support)."""
    return [1.0, 2.0][: int(get_kernel(name).radius_scale) - 1] if name in BSPLINES else []


def _radius(name: str) -> float:
    return get_kernel(name).radius_scale


def _kfun(name: str, d: int):
    """K(q) = -W'(q)/q, with its limit -W''(0) at q = 0."""
    dw = _dw(name, d)

    def kq(q):
        q = np.abs(np.asarray(q, float))
        safe = np.where(q > 1e-7, q, 1e-7)
        return -dw(safe) / safe
    return kq


def _radial(name: str, d: int, f) -> float:
    """int over R^d of f(|q|) dq, by quad on the kernel's pieces."""
    val, _ = quad(lambda r: SPHERE[d] * r ** (d - 1) * float(f(r)), 0.0, _radius(name),
                  points=_knots(name) or None, epsabs=1e-14, epsrel=1e-13, limit=400)
    return val


def _gl_pieces(breaks, a: float, b: float, n: int = 24):
    """Gauss-Legendre nodes and weights on [a, b], split at every point of ``breaks`` inside."""
    cuts = np.unique(np.clip(np.concatenate([[a, b], np.asarray(breaks, float)]), a, b))
    g, gw = np.polynomial.legendre.leggauss(n)
    lo, hi = cuts[:-1, None], cuts[1:, None]
    x = 0.5 * (hi - lo) * (g + 1.0) + lo
    return x.ravel(), (0.5 * (hi - lo) * gw).ravel()


def _bernoulli_periodic(n: int, x: np.ndarray) -> np.ndarray:
    """B~_n(x) = B_n(frac x), the periodic Bernoulli function."""
    t = np.mod(x, 1.0)
    poly = sympy.Poly(sympy.bernoulli(n, sympy.Symbol("t")), sympy.Symbol("t"))
    return np.polyval([float(c) for c in poly.all_coeffs()], t)


# ================================================================================================
# §1  Kernel moments
# ================================================================================================
# (M2, mu4, W(0), k(0) = -W''(0), kappa0 = int K dq) in units of h, exactly (docs/theory.md §1.3)
MOMENTS = {
    ("cubic", 1): ("1/3", "3/10", "2/3", "2", math.log(16)),
    ("cubic", 2): ("31/98", "635/2352", 10 / (7 * PI), 30 / (7 * PI), "20/7"),
    ("cubic", 3): ("3/10", "17/70", 1 / PI, 3 / PI, "3"),
    ("quintic", 1): ("1/2", "7/10", "11/20", "1", math.log(729 * 3 ** 0.75 / 256)),
    ("quintic", 2): ("2771/5736", "27479/42064", 231 / (239 * PI), 420 / (239 * PI), "462/239"),
    ("quintic", 3): ("7/15", "64/105", 11 / (20 * PI), 1 / PI, "2"),
    ("wendland-c2", 1): ("8/21", "8/21", "5/8", "15/8", "5/2"),
    ("wendland-c2", 2): ("5/18", "7/33", 7 / (4 * PI), 35 / (4 * PI), "7/2"),
    ("wendland-c2", 3): ("4/15", "32/165", 21 / (16 * PI), 105 / (16 * PI), "7/2"),
    ("wendland-c4", 1): ("4/15", "32/165", "3/4", "21/8", "7/2"),
    ("wendland-c4", 2): ("7/33", "18/143", 9 / (4 * PI), 21 / (2 * PI), "9/2"),
    ("wendland-c4", 3): ("8/39", "32/273", 495 / (256 * PI), 1155 / (128 * PI), "55/12"),
    ("wendland-c6", 1): ("8/39", "32/273", "55/64", "495/128", "55/12"),
    ("wendland-c6", 2): ("6/35", "99/1190", 39 / (14 * PI), 429 / (28 * PI), "39/7"),
    ("wendland-c6", 3): ("1/6", "4/51", 1365 / (512 * PI), 15015 / (1024 * PI), "91/16"),
}


def _num(v) -> float:
    return float(Fraction(v)) if isinstance(v, str) else float(v)


@pytest.mark.parametrize("name, d", sorted(MOMENTS))
def test_1_3_moments_of_the_registered_kernels(name, d):
    m2, mu4, w0, k0, kappa0 = (_num(v) for v in MOMENTS[(name, d)])
    w, kq = _w(name, d), _kfun(name, d)
    assert _radial(name, d, w) == pytest.approx(1.0, abs=1e-12)
    assert _radial(name, d, lambda r: r * r * w(r)) / d == pytest.approx(m2, rel=1e-11)
    r4 = _radial(name, d, lambda r: r**4 * w(r))
    assert (r4 if d == 1 else 3 * r4 / (d * (d + 2))) == pytest.approx(mu4, rel=1e-11)
    assert float(w(0.0)) == pytest.approx(w0, rel=1e-13)
    assert float(2 * kq(1e-6) - kq(2e-6)) == pytest.approx(k0, rel=1e-8)   # k = k0 + O(q)
    assert _radial(name, d, kq) == pytest.approx(kappa0, rel=1e-8)


@pytest.mark.parametrize("d, m2, mu4, w0", [(1, 0.499791, 0.747807, 0.564202),
                                           (2, 0.499445, 0.745418, 0.318349),
                                           (3, 0.498746, 0.741349, 0.179666)])
def test_1_3_moments_of_the_truncated_gaussian(d, m2, mu4, w0):
    w, kq = _w("gaussian-truncated", d), _kfun("gaussian-truncated", d)
    assert _radial("gaussian-truncated", d, lambda r: r * r * w(r)) / d == pytest.approx(
        m2, abs=1e-6)
    r4 = _radial("gaussian-truncated", d, lambda r: r**4 * w(r))
    assert (r4 if d == 1 else 3 * r4 / (d * (d + 2))) == pytest.approx(mu4, abs=1e-6)
    assert float(w(0.0)) == pytest.approx(w0, abs=1e-6)
    assert float(kq(1e-7)) == pytest.approx(2 * w0, abs=1e-5)          # K = 2 W
    assert _radial("gaussian-truncated", d, kq) == pytest.approx(2.0, rel=1e-9)


@pytest.mark.parametrize("name", ["cubic", "wendland-c4", "gaussian"])
@pytest.mark.parametrize("d", [1, 2, 3])
def test_1_2_moment_identities(name, d):
    # int K r^2 = d (integration by parts); int K z1^2 z2^2 = M2 (d >= 2); int K z^4 = 3 M2 (1-D)
    w, kq = _w(name, d), _kfun(name, d)
    m0 = _radial(name, d, w)
    m2 = _radial(name, d, lambda r: r * r * w(r)) / d
    boundary = SPHERE[d] * _radius(name) ** d / d * float(w(_radius(name) - 1e-12))
    assert _radial(name, d, lambda r: r * r * kq(r)) == pytest.approx(d * (m0 - boundary),
                                                                      rel=1e-9)
    k4 = _radial(name, d, lambda r: r**4 * kq(r))
    r = _radius(name)
    cut = SPHERE[d] * r ** (d + 2) * float(w(r - 1e-12))        # the cut's surface term
    if d == 1:
        assert k4 == pytest.approx(3 * m2 - cut, rel=1e-9)
    else:
        assert k4 / (d * (d + 2)) == pytest.approx(m2 - cut / (d * (d + 2)), rel=1e-9)


# ================================================================================================
# §2  Interior smoothing error of the continuous operators
# ================================================================================================
def _line_integral(name: str, f, x: float, h: float) -> float:
    """int f(y) dy over the support of W_h(x - y), split at the kernel's breakpoints."""
    r = _radius(name) * h
    pts = [x] + [x + s * c * h for c in _knots(name) for s in (-1, 1)]
    y, wt = _gl_pieces(pts, x - r, x + r, 30)
    return float(np.sum(wt * f(y)))


@pytest.mark.parametrize("name", ["cubic", "quintic", "wendland-c4"])
def test_2_1_to_2_4_interior_expansions_1d(name):
    # a quintic polynomial: the expansions below are exact (the next terms carry u^(6) = 0)
    c = np.array([0.4, -1.1, 0.7, 0.3, -0.9, 0.25])
    P = np.polynomial.Polynomial(c)
    d1, d2, d3, d4, d5 = (P.deriv(n) for n in range(1, 6))
    m2, mu4 = (_num(v) for v in MOMENTS[(name, 1)][:2])
    w, dw, kq = _w(name, 1), _dw(name, 1), _kfun(name, 1)
    h, x = 0.37, 0.61
    interp = _line_integral(name, lambda y: P(y) * w((x - y) / h) / h, x, h)
    grad = _line_integral(name, lambda y: P(y) * np.sign(x - y) * dw((x - y) / h) / h**2, x, h)
    morris = _line_integral(name, lambda y: 2 * (P(y) - P(x)) * kq((x - y) / h) / h**3, x, h)
    assert interp == pytest.approx(P(x) + m2 / 2 * h**2 * d2(x) + mu4 / 24 * h**4 * d4(x),
                                   rel=1e-12)
    assert grad == pytest.approx(d1(x) + m2 / 2 * h**2 * d3(x) + mu4 / 24 * h**4 * d5(x),
                                 rel=1e-12)
    assert morris == pytest.approx(d2(x) + m2 / 4 * h**2 * d4(x), rel=1e-12)


def _polar_2d(name: str, h: float, f) -> float:
    """int over R^2 of f(z1, z2, r) with the kernel's breakpoints in r (trapezoid in angle, exact
    for the trigonometric polynomials of a polynomial field)."""
    th = np.linspace(0.0, 2 * PI, 48, endpoint=False)
    r, wr = _gl_pieces([c * h for c in _knots(name)], 0.0, _radius(name) * h, 30)
    R, T = np.meshgrid(r, th, indexing="ij")
    vals = f(R * np.cos(T), R * np.sin(T), R) * R
    return float(np.sum(wr[:, None] * vals) * (2 * PI / len(th)))


@pytest.mark.parametrize("name", ["cubic", "wendland-c4"])
def test_2_4_2_5_interior_expansions_2d_morris_and_cleary(name):
    X, Y = sympy.symbols("x y")
    v = [X**4 * Y - 2 * X * Y**3 + X**2, Y**5 / 3 + X**3 * Y**2 - X * Y]     # not solenoidal
    lap = [sympy.diff(c, X, 2) + sympy.diff(c, Y, 2) for c in v]
    div = sympy.diff(v[0], X) + sympy.diff(v[1], Y)
    lap2 = [sympy.diff(c, X, 2) + sympy.diff(c, Y, 2) for c in lap]
    lapdiv = sympy.diff(div, X, 2) + sympy.diff(div, Y, 2)
    m2 = _num(MOMENTS[(name, 2)][0])
    h, x0, y0 = 0.29, 0.31, -0.17
    at = {X: x0, Y: y0}
    fv = [sympy.lambdify((X, Y), c, "numpy") for c in v]
    kq = _kfun(name, 2)

    def dv(c, z1, z2):
        return fv[c](x0 + z1, y0 + z2) - fv[c](x0, y0)

    morris = _polar_2d(name, h, lambda z1, z2, r: 2 * dv(0, z1, z2) * kq(r / h) / h**4)
    assert morris == pytest.approx(float(lap[0].subs(at) + m2 / 4 * h**2 * lap2[0].subs(at)),
                                   rel=1e-11)
    for a, za in enumerate("xy"):
        def cleary(z1, z2, r, a=a):
            proj = dv(0, z1, z2) * z1 + dv(1, z1, z2) * z2
            return 8 * kq(r / h) / h**4 * proj * (z1, z2)[a] / r**2
        got = _polar_2d(name, h, cleary)
        grad_div = sympy.diff(div, (X, Y)[a])
        grad_lapdiv = sympy.diff(lapdiv, (X, Y)[a])
        c4 = 4 * m2 / (4 * 6)                               # (d+2) M2 / (4 (d+4)), d = 2
        want = lap[a] + 2 * grad_div + c4 * h**2 * (lap2[a] + 4 * grad_lapdiv)
        assert got == pytest.approx(float(want.subs(at)), rel=1e-10), za


# ================================================================================================
# §3  Discretisation error on lattices
# ================================================================================================
@pytest.mark.parametrize("name", BSPLINES)
@pytest.mark.parametrize("ratio", [1, 2, 3, 4])
def test_3_3_bspline_partition_of_unity_and_polynomial_reproduction(name, ratio):
    # h/eps integer: sum_j eps W_h(x - x_j) = 1 for EVERY x, and the gradient sum of a
    # polynomial of degree < order equals the continuous integral
    w, dw = _w(name, 1), _dw(name, 1)
    eps = 1.0 / ratio
    j = np.arange(-40, 41)
    order = 4 if name == "cubic" else 6
    for x in (0.0, 0.137, 0.5 * eps, 0.731):
        z = x - j * eps
        assert np.sum(eps * w(z)) == pytest.approx(1.0, abs=1e-13)
        for p in range(order):
            disc = np.sum(eps * (j * eps) ** p * np.sign(z) * dw(z))
            cont = _line_integral(name, lambda y, p=p, x=x: y**p * np.sign(x - y) * dw(x - y),
                                  x, 1.0)
            assert disc == pytest.approx(cont, abs=1e-12)


def _piecewise_f(name: str, kind: str):
    """Exact piecewise polynomials, on q > 0, of the 1-D lattice integrands (§3.2):
    kind "first": f = -q W'(q) (gradient of a linear field); kind "zeroth": f = W(q)."""
    w, dw = _w(name, 1), _dw(name, 1)
    edges = [0.0, *_knots(name), _radius(name)]
    pieces = []
    for a, b in zip(edges[:-1], edges[1:]):
        q = a + (b - a) * (0.5 - 0.5 * np.cos(np.linspace(0, PI, 40)))
        vals = -q * dw(q) if kind == "first" else w(q)
        pieces.append((a, b, np.polynomial.Polynomial.fit(q, vals, 12).convert()))
    return pieces


def _euler_maclaurin(pieces, rho: float) -> float:
    """(1/rho) sum_j f(j/rho) - int f for the even extension of f (docs §3.2, eq. (3.1)):
    sum over breakpoints b and orders m of (-1)^m [f^(m)]_b B~_(m+1)(b rho) / ((m+1)! rho^(m+1)),
    with b and -b paired and the origin's even jumps vanishing."""
    total = 0.0
    for m in range(13):
        c = math.factorial(m + 1) * rho ** (m + 1)
        right0 = pieces[0][2].deriv(m)(0.0) if m else pieces[0][2](0.0)
        if m % 2 == 1:                                       # origin: [f^(m)]_0 = 2 f^(m)(0+)
            total += -2 * right0 * float(sympy.bernoulli(m + 1)) / c
        for (_, b, left), nxt in zip(pieces, pieces[1:] + [None]):
            lv = left.deriv(m)(b) if m else left(b)
            rv = 0.0 if nxt is None else (nxt[2].deriv(m)(b) if m else nxt[2](b))
            total += 2 * (-1) ** m * (rv - lv) * _bernoulli_periodic(m + 1, b * rho) / c
    return float(total)


@pytest.mark.parametrize("name", BSPLINES + WENDLAND)
@pytest.mark.parametrize("kind", ["first", "zeroth"])
def test_3_2_euler_maclaurin_formula_is_exact_for_piecewise_polynomial_kernels(name, kind):
    pieces = _piecewise_f(name, kind)
    f = (lambda q: -np.abs(q) * _dw(name, 1)(q)) if kind == "first" else _w(name, 1)
    for rho in (2.3, 3.0, 3.71, 4.0, 5.45, 9.13):
        j = np.arange(-int(_radius(name) * rho) - 2, int(_radius(name) * rho) + 3)
        lattice = np.sum(f(j / rho)) / rho - 1.0
        assert lattice == pytest.approx(_euler_maclaurin(pieces, rho), abs=1e-12)
        if name == "wendland-c2" and kind == "first" and rho == int(rho):
            assert lattice == pytest.approx(-1 / (16 * rho**4), rel=1e-9)   # example, §3.2


def _jump_terms(pieces, m: int, rho: float) -> tuple[float, float]:
    """The order-m terms of eq. (3.1) at rho, and a bound on their size over all rho."""
    value, bound = 0.0, 0.0
    bmax = float(np.max(np.abs(_bernoulli_periodic(m + 1, np.linspace(0, 1, 2001)))))
    c = math.factorial(m + 1) * rho ** (m + 1)
    if m % 2 == 1:
        right0 = pieces[0][2].deriv(m)(0.0)
        value -= 2 * right0 * float(sympy.bernoulli(m + 1)) / c
        bound += 2 * abs(right0) * bmax / c
    for (_, b, left), nxt in zip(pieces, pieces[1:] + [None]):
        jump = (0.0 if nxt is None else nxt[2].deriv(m)(b)) - left.deriv(m)(b)
        value += 2 * (-1) ** m * jump * _bernoulli_periodic(m + 1, b * rho) / c
        bound += 2 * abs(jump) * bmax / c
    return float(value), bound


@pytest.mark.parametrize("name", BSPLINES + WENDLAND)
def test_3_2_first_moment_defect_scales_like_ratio_to_minus_beta_plus_one(name):
    # D(rho) = lattice first moment - 1 = the oscillating term of order rho^-(beta+1) (jumps of
    # f^(beta) at the knots and the support edge; none at the origin) + O(rho^-(beta+2))
    beta = SMOOTHNESS[name]
    pieces = _piecewise_f(name, "first")
    def f(q):
        return -np.abs(q) * _dw(name, 1)(q)
    assert all(_jump_terms(pieces, m, 7.3)[1] < 1e-9 for m in range(beta))   # no lower order
    for rho in (20.17, 31.3, 47.7):
        j = np.arange(-int(_radius(name) * rho) - 2, int(_radius(name) * rho) + 3)
        D = np.sum(f(j / rho)) / rho - 1.0
        lead, lead_bound = _jump_terms(pieces, beta, rho)
        _, next_bound = _jump_terms(pieces, beta + 1, rho)
        assert abs(D - lead) < 1.5 * next_bound + 1e-16, rho
        assert abs(D) < lead_bound + 1.5 * next_bound


def _lattice(d: int, rho: float, radius: float) -> np.ndarray:
    """Points of the cartesian lattice of spacing 1/rho (h = 1) within ``radius``, without 0."""
    n = int(np.ceil(radius * rho)) + 1
    ax = np.arange(-n, n + 1)
    g = np.stack(np.meshgrid(*([ax] * d), indexing="ij"), -1).reshape(-1, d) / rho
    r = np.linalg.norm(g, axis=1)
    return g[(r > 0) & (r < radius)]


def _fourth_moment(name: str, d: int, rho: float) -> tuple[float, float]:
    """(T_xxyy, M_xx) = sum_j V K_ij (z_x z_y)^2 / r^2 and sum_j V K_ij z_x^2 on the lattice."""
    g = _lattice(d, rho, _radius(name))
    r = np.linalg.norm(g, axis=1)
    kv = _kfun(name, d)(r) * rho ** (-d)
    return float(np.sum(kv * (g[:, 0] * g[:, 1]) ** 2 / r**2)), float(np.sum(kv * g[:, 0] ** 2))


def _harmonic4_zeta_2d() -> float:
    """G = analytic continuation of sum'_{j in Z^2} (x^4 - 6x^2y^2 + y^4)/|j|^2, by the theta
    series:  G = pi int_1^inf (1 + t^3) theta(t) dt,  theta(t) = sum H4(j) exp(-pi t |j|^2)."""
    ax = np.arange(-8, 9)
    X, Y = (a.ravel() for a in np.meshgrid(ax, ax, indexing="ij"))
    H, r2 = X**4 - 6 * X**2 * Y**2 + Y**4, X**2 + Y**2
    def theta(t):
        return float(np.sum(H * np.exp(-PI * t * r2)))
    return PI * quad(lambda t: (1 + t**3) * theta(t), 1.0, np.inf, epsabs=1e-15)[0]


@pytest.mark.parametrize("ratio, value", [(3, -1.2423e-2), (4, -3.9601e-3), (10, -1.0187e-4)])
def test_3_5_cleary_fourth_moment_defect_wendland_c4(ratio, value):
    # the audit's -1.242e-2, -3.96e-3, -1.0e-4 confirmed (the last is -1.019e-4)
    txxyy, _ = _fourth_moment("wendland-c4", 2, ratio)
    assert 4 * txxyy - 1 == pytest.approx(value, rel=2e-4)


def test_3_5_cleary_defect_asymptote_is_universal():
    # 4 T_xxyy - 1 -> -(G/2) k(0) (eps/h)^4, G = 0.6097885..., k(0) = -W''(0) (§1.3)
    G = _harmonic4_zeta_2d()
    assert G == pytest.approx(0.6097885, rel=1e-6)
    for name, rho, tol in (("wendland-c4", 40, 1e-4), ("wendland-c6", 20, 1e-4),
                           ("quintic", 20, 2e-3), ("wendland-c2", 30, 3e-2)):
        k0 = _num(MOMENTS[(name, 2)][3])
        txxyy, _ = _fourth_moment(name, 2, rho)
        assert (4 * txxyy - 1) * rho**4 == pytest.approx(-G / 2 * k0, rel=tol), name


def test_3_5_cleary_defect_3d_scales_like_ratio_to_minus_five():
    vals = [(5 * _fourth_moment("wendland-c4", 3, rho)[0] - 1) * rho**5 for rho in (8, 16)]
    assert vals[0] == pytest.approx(-1.0797, rel=2e-3)
    assert vals[1] == pytest.approx(vals[0], rel=1e-3)


def test_3_5_discrete_cleary_error_on_a_solenoidal_quadratic_field():
    # L_x - exact = eps4 (d_yy u_x - 3 d_xx u_x) + 4 delta2 d_xx u_x, eps4 = 4 T_xxyy - 1
    rho = 3.0
    g = _lattice(2, rho, 2.0)
    r = np.linalg.norm(g, axis=1)
    kv = _kfun("wendland-c4", 2)(r) * rho**-2
    def ux(x, y):  # div u = 0
        return x * x + 3 * x * y - y * y
    def uy(x, y):
        return -2 * x * y - 1.5 * y * y
    x0, y0 = 0.3, -0.2
    du = np.stack([ux(x0 + g[:, 0], y0 + g[:, 1]) - ux(x0, y0),
                   uy(x0 + g[:, 0], y0 + g[:, 1]) - uy(x0, y0)], 1)
    cleary_x = np.sum(8 * kv * np.sum(du * g, 1) * g[:, 0] / r**2)
    exact_x = 2.0 - 2.0 + 2 * 0.0                          # lap u_x + 2 d_x div u = 2 - 2 = 0
    txxyy, mxx = _fourth_moment("wendland-c4", 2, rho)
    e4, d2 = 4 * txxyy - 1, mxx - 1
    assert cleary_x - exact_x == pytest.approx(e4 * (-2 - 3 * 2) + 4 * d2 * 2, rel=1e-10)


def test_3_4_second_moment_defect_2d_falls_faster_than_the_1d_rate():
    # multi-D: the lattice second-moment defect of wendland-c4 (beta = 4) falls at least like
    # (eps/h)^(beta+1); measured envelope ~ (eps/h)^7 (the origin term, §3.4)
    d = [abs(_fourth_moment("wendland-c4", 2, rho)[1] - 1) for rho in (5, 10, 20)]
    slopes = [math.log(a / b) / math.log(2) for a, b in zip(d, d[1:])]
    assert min(slopes) > 6.0


def _jitter_rms(name: str, rho: float, a: float = 0.25, n: int = 48) -> tuple[float, float]:
    """Exact RMS (expectation over the jitter, by Gauss-Legendre) of the 1-D zeroth moment
    S = sum_j eps dW(x_0 - x_j) and first-moment defect F = sum_j eps (x_j - x_0) dW - 1, with
    x_j = j eps + U(-a eps, a eps) for every particle including the target (h = 1)."""
    eps = 1.0 / rho
    g, gw = np.polynomial.legendre.leggauss(n)
    dl, wl = a * eps * g, 0.5 * gw                       # uniform on [-a eps, a eps]
    j = np.arange(-int(_radius(name) * rho) - 2, int(_radius(name) * rho) + 3)
    j = j[j != 0]
    dw = _dw(name, 1)
    mom = []
    for d0 in dl:
        z = -j[:, None] * eps + d0 - dl[None, :]           # (neighbour, its jitter)
        s = eps * np.sign(z) * dw(z)
        f = -eps * np.abs(z) * dw(z)
        rows = []
        for t in (s, f):
            m = t @ wl
            v = (t * t) @ wl - m * m
            rows.append((m, v))
        mom.append(rows)
    out = []
    for k, shift in ((0, 0.0), (1, 1.0)):
        e2 = sum(w0 * ((np.sum(r[k][0]) - shift) ** 2 + np.sum(r[k][1]))
                 for w0, r in zip(wl, mom))
        out.append(math.sqrt(e2))
    return out[0], out[1]


@pytest.mark.parametrize("name", ["cubic", "wendland-c4"])
def test_3_6_jittered_moments_fall_like_ratio_to_minus_three_halves(name):
    # RMS S -> a sqrt(I/3) (eps/h)^(3/2) / h with I = int W''^2, and RMS F -> a sqrt(J/3)
    # (eps/h)^(3/2) with J = int ((q W')')^2: at fixed h/eps the first grows like 1/h (standard
    # gradient, Morris Laplacian), the second is O(1) (difference form); both fall with h/eps
    a = 0.25
    q, wq = _gl_pieces(_knots(name), 0.0, _radius(name), 40)
    e = 1e-5
    d2w = (_dw(name, 1)(q + e) - _dw(name, 1)(q - e)) / (2 * e)
    def qd(t):
        return t * _dw(name, 1)(t)
    dqw = (qd(q + e) - qd(q - e)) / (2 * e)
    I, J = 2 * np.sum(wq * d2w**2), 2 * np.sum(wq * dqw**2)
    for rho, tol in ((16.3, 2e-3), (32.7, 5e-4)):
        s, f = _jitter_rms(name, rho, a)
        assert s == pytest.approx(a * math.sqrt(I / 3) * rho**-1.5, rel=tol)
        assert f == pytest.approx(a * math.sqrt(J / 3) * rho**-1.5, rel=tol)


# ================================================================================================
# §4  Near a flat wall, continuous level (1-D; wall at y = 0, fluid y > 0, target x = s h)
# ================================================================================================
A, B, C = 0.9, 2.0, 0.3                     # u = exp(A y) + sin(B y + C): every derivative != 0


def _u(y, n: int = 0):
    """The test field's n-th derivative."""
    return A**n * np.exp(A * y) + B**n * np.sin(B * y + C + n * PI / 2)


U0, U1, U2, U3 = (float(_u(0.0, n)) for n in range(4))


class _Wall:
    """Continuous SPH operators of a 1-D kernel next to the wall, by Gauss-Legendre quadrature
    split at every breakpoint (the wall, the target, the kernel's knots and support)."""

    def __init__(self, name: str):
        self.name, self.R, self.knots = name, _radius(name), _knots(name)
        self.w, self.dw, self.kq = _w(name, 1), _dw(name, 1), _kfun(name, 1)

    def nodes(self, x: float, h: float, a: float, b: float, n: int = 24):
        lo, hi = max(a, x - self.R * h), min(b, x + self.R * h)
        if hi <= lo:
            return np.zeros(0), np.zeros(0)
        pts = [0.0, x] + [x + s * c * h for c in self.knots for s in (-1, 1)]
        return _gl_pieces([p for p in pts if lo < p < hi], lo, hi, n)

    def W(self, z, h):
        return self.w(z / h) / h

    def dW(self, z, h):                       # d/dx W_h(x - y) at z = x - y
        return np.sign(z) * self.dw(z / h) / h**2

    def K(self, z, h):
        return self.kq(z / h) / h**3

    def gamma(self, x, h):
        y, wt = self.nodes(x, h, 0.0, np.inf)
        return float(np.sum(wt * self.W(x - y, h)))

    def ops(self, x: float, h: float, ext=None) -> dict:
        """interpolation, the four gradient forms and the Morris Laplacian at x, summed over the
        fluid and (if ``ext``) over y < 0 with the extended values ext(y, x)."""
        parts = [(*self.nodes(x, h, 0.0, np.inf), None)]
        if ext is not None:
            parts.append((*self.nodes(x, h, -np.inf, 0.0), ext))
        s = dict(I=0.0, G=0.0, one=0.0, mom=0.0, L=0.0)
        ux = float(_u(x))
        for y, wt, e in parts:
            v = _u(y) if e is None else e(y, x)
            s["I"] += np.sum(wt * v * self.W(x - y, h))
            s["G"] += np.sum(wt * v * self.dW(x - y, h))
            s["one"] += np.sum(wt * self.dW(x - y, h))
            s["mom"] += np.sum(wt * (y - x) * self.dW(x - y, h))
            s["L"] += 2 * np.sum(wt * (v - ux) * self.K(x - y, h))
        gd = s["G"] - ux * s["one"]
        return dict(I=s["I"], Gstd=s["G"], Gdiff=gd, Gsym=s["G"] + ux * s["one"],
                    Gcorr=gd / s["mom"], L=s["L"])

    def shepard_mean(self, yg: np.ndarray, h: float, values) -> np.ndarray:
        """Shepard average over the fluid of values(y) around each point of yg."""
        out = np.empty(len(yg))
        for i, p in enumerate(yg):
            y, wt = self.nodes(p, h, 0.0, np.inf)
            ww = wt * self.W(p - y, h)
            out[i] = np.sum(ww * values(y)) / np.sum(ww)
        return out

    def mls(self, ym: np.ndarray, h: float) -> np.ndarray:
        """First-order (linear) moving-least-squares interpolation of u over the fluid at ym."""
        out = np.empty(len(ym))
        for i, p in enumerate(ym):
            y, wt = self.nodes(p, h, 0.0, np.inf)
            ww = wt * self.W(p - y, h)
            m0, m1, m2 = (np.sum(ww * (y - p) ** k) for k in range(3))
            s0, s1 = np.sum(ww * _u(y)), np.sum(ww * _u(y) * (y - p))
            out[i] = (m2 * s0 - m1 * s1) / (m0 * m2 - m1 * m1)
        return out


RULES = {   # extension y < 0 -> value, first jumping order m, and the jump [u~^(m)] (§4.5)
    "ghost-constant": (lambda y, x: U0 + 0 * y, 1, U1),
    "ghost-symmetric/dirichlet": (lambda y, x: _u(-y), 1, 2 * U1),
    "ghost-symmetric/neumann": (lambda y, x: _u(-y) + 2 * y * U1, 3, 2 * U3),
    "ghost-antisymmetric": (lambda y, x: 2 * U0 - _u(-y), 2, 2 * U2),
}


def _treatment(k: _Wall, name: str, x: float, h: float) -> dict:
    """The continuous operators of each treatment of docs §4 at x."""
    g = k.gamma(x, h)
    if name in RULES:
        return k.ops(x, h, RULES[name][0])
    if name in ("truncation", "shepard"):
        d = k.ops(x, h)
        return d if name == "truncation" else {o: v if o == "Gcorr" else v / g
                                               for o, v in d.items()}
    if name == "boundary-integral":
        d = k.ops(x, h)
        return dict(I=d["I"] / g, Gstd=(d["Gstd"] - U0 * k.W(x, h)) / g,
                    L=(d["L"] - 2 * (float(_u(x)) - U0) * k.W(x, h) / x) / g,   # Takeda-BI
                    Lneumann=(d["L"] - 2 * U1 * k.W(x, h)) / g)                 # naive term
    if name in ("takeda", "takeda-gamma", "morris1997"):
        cap = 1.5 if name == "morris1997" else np.inf
        d = k.ops(x, h, lambda y, x: U0 - np.minimum(cap, -y / x) * (_u(x) - U0))
        return {"L": d["L"] / g} if name == "takeda-gamma" else d
    if name == "adami-velocity":
        return k.ops(x, h, lambda y, x: 2 * U0 - k.shepard_mean(y, h, _u))
    if name == "adami-pressure":
        return k.ops(x, h, lambda y, x: k.shepard_mean(y, h, _u))
    if name == "adami-pressure-neumann":       # + dp/dn (distance to the kernel-mean point)
        return k.ops(x, h, lambda y, x: k.shepard_mean(y, h, _u)
                     + U1 * (y - k.shepard_mean(y, h, lambda t: t)))
    if name == "marrone-antisymmetric":
        return k.ops(x, h, lambda y, x: 2 * U0 - k.mls(-y, h))
    raise KeyError(name)


EXACT = dict(I=0, Gstd=1, Gdiff=1, Gsym=1, Gcorr=1, L=2, Lneumann=2)

# predicted band orders (L-inf), docs §4.10
BAND_ORDERS = {
    "truncation": dict(I=0, Gstd=-1, Gdiff=0, Gsym=-1, Gcorr=1, L=-1),
    "shepard": dict(I=1, Gstd=-1, Gdiff=0, Gsym=-1, Gcorr=1, L=-1),
    "ghost-constant": dict(I=1, Gstd=0, Gdiff=0, Gsym=0, Gcorr=0, L=-1),
    "ghost-symmetric/dirichlet": dict(I=1, Gstd=0, Gdiff=0, Gsym=0, Gcorr=0, L=-1),
    "ghost-symmetric/neumann": dict(I=2, Gstd=2, Gdiff=2, Gsym=2, Gcorr=2, L=1),
    "ghost-antisymmetric": dict(I=2, Gstd=1, Gdiff=1, Gsym=1, Gcorr=1, L=0),
    "boundary-integral": dict(I=1, Gstd=1, L=1, Lneumann=0),
    "takeda": dict(I=2, Gstd=1, L=0),
    "takeda-gamma": dict(L=1),
    "morris1997": dict(I=1, Gstd=0, L=-1),
    "adami-velocity": dict(I=1, Gstd=0, L=-1),
    "adami-pressure": dict(I=1, Gstd=0, L=-1),
    "adami-pressure-neumann": dict(I=2, Gstd=1),
    "marrone-antisymmetric": dict(I=2, Gstd=1, L=0),
}
BAND_S = np.linspace(0.0, 2.0, 9)[:-1] + 0.031          # evaluation points x = s h, s < 2


def _band_errors(k: _Wall, treatment: str, h: float) -> dict:
    rows = [(s * h, _treatment(k, treatment, s * h, h)) for s in BAND_S]
    return {o: max(abs(r[o] - float(_u(x, EXACT[o]))) for x, r in rows) for o in rows[0][1]}


@pytest.mark.parametrize("treatment", sorted(BAND_ORDERS))
def test_4_10_band_orders_at_the_continuous_level(treatment):
    k = _Wall("wendland-c4")
    e1, e2 = (_band_errors(k, treatment, h) for h in (0.004, 0.002))
    for op, want in BAND_ORDERS[treatment].items():
        got = math.log(e1[op] / e2[op]) / math.log(2.0)
        assert got == pytest.approx(want, abs=0.15), op


@pytest.mark.parametrize("d", [2, 3])
def test_4_1_flat_wall_reduces_to_the_marginal_kernel(d):
    # Wbar(z) = int W(sqrt(z^2 + |t|^2)) dt over the wall's plane; Kbar = int K dt = -Wbar'/z,
    # and Wbar has the moments of W (mass 1, second moment M2)
    name = "wendland-c4"
    w, kq = _w(name, d), _kfun(name, d)
    R = _radius(name)

    def marginal(f, z):
        return quad(lambda t: SPHERE[d - 1] * t ** (d - 2) * float(f(math.hypot(z, t))), 0.0,
                    math.sqrt(max(R * R - z * z, 0.0)), epsabs=1e-14, limit=200)[0]
    for z in (0.1, 0.7, 1.4):
        e = 1e-5
        slope = (marginal(w, z + e) - marginal(w, z - e)) / (2 * e)
        assert marginal(kq, z) == pytest.approx(-slope / z, rel=1e-7)
    m0 = 2 * quad(lambda z: marginal(w, z), 0, R, epsabs=1e-13)[0]
    m2 = 2 * quad(lambda z: z * z * marginal(w, z), 0, R, epsabs=1e-13)[0]
    assert m0 == pytest.approx(1.0, rel=1e-9)
    assert m2 == pytest.approx(_num(MOMENTS[(name, d)][0]), rel=1e-8)


def test_4_5_jumps_of_the_mirror_extensions():
    # [u~^(m)] = u^(m)(0+) - u~^(m)(0-), from one-sided fits of the extension (docs §4.5 table)
    want = {"ghost-constant": [0, U1, U2, U3], "ghost-symmetric/dirichlet": [0, 2 * U1, 0, 2 * U3],
            "ghost-symmetric/neumann": [0, 0, 0, 2 * U3], "ghost-antisymmetric": [0, 0, 2 * U2, 0]}
    y = -np.linspace(0.0, 0.05, 30)
    for rule, jumps in want.items():
        fit = np.polynomial.Polynomial.fit(y, RULES[rule][0](y, 1.0), 8).convert()
        for m, jm in enumerate(jumps):
            left = fit.deriv(m)(0.0) if m else fit(0.0)
            assert float(_u(0.0, m)) - left == pytest.approx(jm, abs=1e-6), (rule, m)


def _profiles(k: _Wall, m: int, s: float) -> tuple[float, float, float]:
    """a_m(s), a_m'(s), b_m(s) of the extension lemma (docs §4.2), kernel at h = 1."""
    q, wt = k.nodes(s, 1.0, s, np.inf, 30)
    fac = math.factorial
    a = np.sum(wt * (s - q) ** m * k.W(q, 1.0)) / fac(m)
    da = -float(k.W(s, 1.0)) if m == 0 else np.sum(wt * (s - q) ** (m - 1) * k.W(q, 1.0)) / fac(
        m - 1)
    b = 2 * np.sum(wt * (s - q) ** m * k.K(q, 1.0)) / fac(m)
    return float(a), float(da), float(b)


@pytest.mark.parametrize("rule", sorted(RULES))
def test_4_2_leading_error_is_the_jump_times_a_kernel_profile(rule):
    # error = -[u~^(m)] h^(m-k) (a_m, a_m', b_m)(s) (+ the interior smoothing term when m-k = 2)
    k = _Wall("wendland-c4")
    ext, m, jump = RULES[rule]
    m2 = _num(MOMENTS[("wendland-c4", 1)][0])
    h = 0.002
    for col, (op, order) in enumerate((("I", 0), ("Gstd", 1), ("L", 2))):
        if m - order > 2:
            continue                                   # capped by the interior error (§4.3)
        got, pred = [], []
        for s in BAND_S:
            x = s * h
            got.append(k.ops(x, h, ext)[op] - float(_u(x, order)))
            lead = -jump * h ** (m - order) * _profiles(k, m, s)[col]
            if m - order == 2:
                lead += (m2 / 2 if order < 2 else m2 / 4) * h * h * float(_u(x, order + 2))
            pred.append(lead)
        got, pred = np.array(got), np.array(pred)
        assert np.max(np.abs(got - pred)) < 0.03 * np.max(np.abs(pred)), op


def test_4_4_closed_forms_at_the_wall():
    k = _Wall("cubic")                                  # W(0) = 2/3
    h = 1e-3
    trunc = k.ops(0.0, h)
    sym = k.ops(0.0, h, RULES["ghost-symmetric/dirichlet"][0])
    anti = k.ops(0.0, h, RULES["ghost-antisymmetric"][0])
    const = k.ops(0.0, h, RULES["ghost-constant"][0])
    # truncated gradient: u(0) W(0)/h - u'(0)/2;  truncated Morris: 2 u'(0) W(0)/h - u''(0)/2
    assert trunc["Gstd"] - U1 == pytest.approx(U0 * 2 / (3 * h) - U1 / 2, abs=5e-3)
    assert trunc["L"] - U2 == pytest.approx(2 * U1 * 2 / (3 * h) - U2 / 2, abs=5e-3)
    # the even extension has zero gradient at the wall, the odd one zero Laplacian (every h)
    assert sym["Gstd"] == pytest.approx(0.0, abs=1e-10)
    assert anti["L"] == pytest.approx(0.0, abs=1e-7)
    # the constant extension: gradient error -u'(0)/2 + O(h), Morris 2 u'(0) W(0)/h
    assert const["Gstd"] - U1 == pytest.approx(-U1 / 2, abs=5e-3)
    assert const["L"] - U2 == pytest.approx(2 * U1 * 2 / (3 * h) - U2 / 2, abs=5e-3)
    # odd extension: gradient error 2 mu1+ h u''(0); Neumann mirror: Morris (4/3) mu1+ h u'''(0)
    k4 = _Wall("wendland-c4")
    q, wt = k4.nodes(0.0, 1.0, 0.0, np.inf)
    mu1 = float(np.sum(wt * q * k4.W(q, 1.0)))
    assert mu1 == pytest.approx(5 / 24, rel=1e-12)
    hh = 2.5e-3
    anti4 = k4.ops(0.0, hh, RULES["ghost-antisymmetric"][0])
    neu4 = k4.ops(0.0, hh, RULES["ghost-symmetric/neumann"][0])
    assert anti4["Gstd"] - U1 == pytest.approx(2 * mu1 * hh * U2, rel=0.02)
    assert neu4["L"] - U2 == pytest.approx(4 / 3 * mu1 * hh * U3, rel=0.002)
    # e^y, h = 1e-3: the truncated gradient error 666.1667 (cubic, at the wall)
    y, wt = k.nodes(0.0, h, 0.0, np.inf)
    g = np.sum(wt * np.exp(y) * k.dW(-y, h))
    assert g - 1.0 == pytest.approx(666.1667, abs=1e-3)


# reference values (cubic kernel, exact integrals): u = e^y for A1, u = sin y + y^2/2 for A2, A3
A1 = {(0.1, 0): 4.838382e-02, (0.05, 0): 2.375623e-02, (0.025, 0): 1.177161e-02,
      (0.1, 1): 7.351404e-03, (0.05, 1): 3.117523e-03, (0.025, 1): 1.428599e-03}
A2 = {(0.1, .5): -1.349236e-02, (0.05, .5): -6.767974e-03, (0.025, .5): -3.386713e-03,
      (0.1, 1): -3.384747e-03, (0.05, 1): -1.727423e-03, (0.025, 1): -8.681012e-04}
A3 = {(0.1, .5): -2.087306e-01, (0.05, .5): -2.087670e-01, (0.025, .5): -2.087715e-01,
      (0.1, 1): -2.250557e-02, (0.05, 1): -2.257831e-02, (0.025, 1): -2.258742e-02}


def test_4_13_reference_values_A1_to_A3():
    k = _Wall("cubic")
    def f(y):
        return np.sin(y) + y * y / 2
    def f2(y):
        return 1.0 - np.sin(y)
    for (h, s), want in A1.items():
        x = s * h
        y, wt = k.nodes(x, h, 0.0, np.inf)
        G = (np.sum(wt * np.exp(y) * k.dW(x - y, h)) - k.W(x, h)) / k.gamma(x, h)
        assert G - np.exp(x) == pytest.approx(want, rel=1e-6)
    for (h, s), want in A2.items():
        x = s * h
        y, wt = k.nodes(x, h, 0.0, np.inf)
        L = 2 * np.sum(wt * (f(y) - f(x)) * k.K(x - y, h)) - 2 * f(x) * k.W(x, h) / x
        assert L / k.gamma(x, h) - f2(x) == pytest.approx(want, rel=1e-6)
    for (h, s), want in A3.items():
        x = s * h
        parts = [k.nodes(x, h, 0.0, np.inf), k.nodes(x, h, -np.inf, 0.0)]
        vals = [f, lambda y: -f(-y)]                    # odd about g = f(0) = 0
        L = sum(2 * np.sum(wt * (v(y) - f(x)) * k.K(x - y, h)) for (y, wt), v in zip(parts, vals))
        assert L - f2(x) == pytest.approx(want, rel=1e-6)


def test_4_7_takeda_error_is_minus_u2_times_the_missing_mass():
    # Morris with Takeda ghosts: error -u''(0) (1 - gamma(s)) + O(h); divided by gamma: O(h)
    k = _Wall("cubic")
    h = 1e-3
    for s, missing in ((0.5, 0.2005), (1.0, 0.04167)):
        x = s * h
        err = _treatment(k, "takeda", x, h)["L"] - float(_u(x, 2))
        assert 1 - k.gamma(x, h) == pytest.approx(missing, abs=6e-5)
        assert err == pytest.approx(-U2 * (1 - k.gamma(x, h)), abs=5e-3)


def test_4_7_morris1997_cap_gives_an_order_one_over_h_error():
    # where the cap is active (s < R/(1+beta)): error 2 u'(0) Q_1((1+beta) s) / h + O(1),
    # Q_1(t) = int_t^R (q - t) K(q) dq
    k = _Wall("wendland-c4")
    h = 1e-3
    for s in (0.1, 0.25, 0.4):
        t = 2.5 * s
        q, wt = k.nodes(t, 1.0, t, np.inf)
        q1 = float(np.sum(wt * (q - t) * k.K(q, 1.0)))
        err = _treatment(k, "morris1997", s * h, h)["L"] - float(_u(s * h, 2))
        assert err * h == pytest.approx(2 * U1 * q1, abs=2e-3)


def test_4_6_morris_with_the_naive_neumann_term_keeps_an_order_one_error():
    # (Morris over the fluid - 2 u'(0) W_h(x)) / gamma: error u''(0) s W(s) / gamma(s) + O(h)
    k = _Wall("wendland-c4")
    h = 1e-3
    for s in (0.25, 0.7, 1.3):
        x = s * h
        err = _treatment(k, "boundary-integral", x, h)["Lneumann"] - float(_u(x, 2))
        assert err == pytest.approx(U2 * s * float(k.W(s, 1.0)) / k.gamma(s, 1.0), abs=1e-2)


def test_4_8_adami_ghost_value_jumps_by_order_h():
    # u~(0-) = 2 u(0) - (Shepard mean at the wall) = u(0) - 2 h mu1+ u'(0) + O(h^2),
    # mu1+ = int_0^R q W(q) dq: a value jump O(h) u'(0), hence the O(1/h) Laplacian
    k = _Wall("wendland-c4")
    q, wt = k.nodes(0.0, 1.0, 0.0, np.inf)
    mu1 = float(np.sum(wt * q * k.W(q, 1.0)))
    for h in (1e-2, 5e-3):
        ghost = 2 * U0 - k.shepard_mean(np.array([-1e-12]), h, _u)[0]
        assert (ghost - U0) / h == pytest.approx(-2 * mu1 * U1, rel=2e-2)


def test_4_12_corner_neumann_ghost_deviation():
    # the C^2 double extension of a Neumann-corrected mirror at a corner (walls x = 0, y = 0)
    # is u(a,b) - 2a u_x(0,b) - 2b u_y(a,0) + 4ab u_xy(0,0) (a, b the distances); without the
    # last term the corner quadrant is off by 4ab u_xy(0,0) and the Morris Laplacian at the
    # corner has the O(1) error -(4/pi) u_xy(0,0), whatever the kernel
    X, Y = sympy.symbols("x y")
    u = sympy.exp(X + 2 * Y) + X * Y
    ux, uy, uxy = sympy.diff(u, X), sympy.diff(u, Y), sympy.diff(u, X, Y)
    a, b = -X, -Y                                     # corner quadrant x, y < 0
    full = (u.subs({X: a, Y: b}) - 2 * a * ux.subs({X: 0, Y: b}) - 2 * b * uy.subs({X: a, Y: 0})
            + 4 * a * b * uxy.subs({X: 0, Y: 0}))
    side = u.subs(Y, -Y) - 2 * (-Y) * uy.subs(Y, 0)   # the y < 0, x > 0 ghosts
    for n in range(3):                                # C^2 across x = 0 inside y < 0
        jump = sympy.diff(full, X, n) - sympy.diff(side, X, n)
        assert abs(float(jump.subs({X: 0, Y: -0.3}))) < 1e-12
    for name in ("cubic", "wendland-c4"):
        r = _radial(name, 2, lambda q, n=name: q**2 * _kfun(n, 2)(q)) / (2 * PI)   # int r^3 K dr
        # 2 int_quadrant (-4 z1 z2) K dz = -8 (int_0^R r^3 K dr) (int_0^(pi/2) cos sin) = -4 r
        assert -4 * r == pytest.approx(-4 / PI, rel=1e-10)


# ================================================================================================
# §5  Discrete level near the wall
# ================================================================================================
def test_5_1_boundary_integral_gradient_two_scale_trap():
    # discrete BI gradient (particles at (j+1/2) eps, discrete gamma, exact boundary term) minus
    # the continuous one = eps^2/(24 gamma) [(u'(0) + u'(x)) W_h'(x) - u(0) W_h''(x)] + O(eps^4/h^5)
    k = _Wall("wendland-c4")
    h = 1.0
    def d2w(z, e=1e-5):
        return (k.dW(z + e, h) - k.dW(z - e, h)) / (2 * e)
    for rho, tol in ((10.0, 1e-2), (20.0, 2.5e-3)):
        eps = h / rho
        y = (np.arange(int(5 * rho)) + 0.5) * eps
        dev, scale = 0.0, 0.0
        for x in y[y < k.R * h]:
            g_d = eps * np.sum(k.W(x - y, h))
            bi_d = (eps * np.sum(_u(y) * k.dW(x - y, h)) - U0 * k.W(x, h)) / g_d
            cont = _treatment(k, "boundary-integral", x, h)["Gstd"]
            pred = eps**2 / (24 * k.gamma(x, h)) * (
                (U1 + cont) * k.dW(x, h) - U0 * d2w(x))
            dev, scale = max(dev, abs(bi_d - cont - pred)), max(scale, abs(pred))
        assert dev < tol * scale


def _hexagonal_corner(name: str, h: float, rho: float):
    """sum_j V_j grad W_ij over fluid + mirror ghosts (both walls, corner ghosts) for the
    particles within the support of the corner (0, 0) of the unit square, on the hexagonal
    lattice of the harness: rows dy = 1/round(2/(sqrt 3 eps)) apart, even rows at (i + 1/4) dx,
    odd rows at (i + 3/4) dx.  Returns targets, the sums, and the cell volume dx dy."""
    eps, R = h / rho, _radius(name) * h
    nx, ny = round(1 / eps), round(1 / (eps * math.sqrt(3) / 2))
    dx, dy = 1 / nx, 1 / ny
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    p = np.stack([((i + 0.25 + 0.5 * (j % 2)) * dx).ravel(), ((j + 0.5) * dy).ravel()], 1)
    p = p[(p[:, 0] < 3 * R) & (p[:, 1] < 3 * R)]
    src = np.concatenate([p, p * [-1, 1], p * [1, -1], p * [-1, -1]])
    tgt = p[(p[:, 0] < R) & (p[:, 1] < R)]
    dw = _dw(name, 2)
    sums = []
    for t in tgt:
        z = t - src
        r = np.linalg.norm(z, axis=1)
        m = (r > 0) & (r < R)
        sums.append(np.sum((dx * dy * dw(r[m] / h) / h**3 / r[m])[:, None] * z[m], 0))
    return tgt, np.array(sums), dx * dy


@pytest.mark.parametrize("name, tol", [("quintic", 0.01), ("wendland-c4", 0.025),
                                       ("cubic", 0.025)])
def test_5_3_hexagonal_corner_acts_like_half_a_particle_at_the_corner(name, tol):
    # sum_j V_j grad W_ij = (V/2) grad W_h(x_i - corner) (1 + O((eps/h)^2)) near the corner
    h = 0.05
    tgt, sums, vol = _hexagonal_corner(name, h, 8.0)
    r = np.linalg.norm(tgt, axis=1)
    half = 0.5 * vol * (_dw(name, 2)(r / h) / h**3 / r)[:, None] * tgt
    peak = np.max(np.linalg.norm(half, axis=1))
    assert np.max(np.linalg.norm(sums - half, axis=1)) < tol * peak
    # its maximum: (sqrt 3 / 4) max|W'| eps^2 / h^3 (0.1114 for the quintic: the audit's 0.112)
    q = np.linspace(0.0, _radius(name), 20001)
    const = math.sqrt(3) / 4 * np.max(np.abs(_dw(name, 2)(q)))
    eps = h / 8.0
    measured = np.max(np.linalg.norm(sums, axis=1)) * h**3 / eps**2
    assert measured == pytest.approx(const, rel=tol)
    if name == "quintic":
        assert const == pytest.approx(0.1114, abs=1e-4)


# ================================================================================================
# §6  The Gaussian
# ================================================================================================
def test_6_1_truncated_gaussian_mass_defect_and_cut_floors():
    erf3 = math.erf(3.0)
    mass = {1: erf3, 2: 1 - E9, 3: erf3 - 6 * E9 / math.sqrt(PI)}      # of pi^(-d/2) e^(-q^2)
    defect = {1: 2.209e-5, 2: 1.234e-4, 3: 4.399e-4}
    floor = {1: 4.178e-4, 2: 1.111e-3, 3: 2.508e-3}                   # 6 C e^-9, ...
    for d in (1, 2, 3):
        m = SPHERE[d] * quad(lambda r, d=d: r ** (d - 1) * math.exp(-r * r), 0, 3)[0]
        m /= PI ** (d / 2)
        assert m == pytest.approx(mass[d], rel=1e-12)
        assert 1 - m == pytest.approx(defect[d], rel=1e-3)
        # renormalised ("gaussian-truncated"): the continuous gradient of a linear field,
        # analytic derivative only, is (1 - F) grad u with F = C_d e^-9 S_d 3^d / d
        cd = 1 / (PI ** (d / 2) * mass[d])
        F = cd * E9 * SPHERE[d] * 3**d / d
        assert F == pytest.approx(floor[d], rel=1e-3)
        kq = _kfun("gaussian-truncated", d)
        first = _radial("gaussian-truncated", d, lambda r, kq=kq: r * r * kq(r)) / d  # K z_1^2
        assert 1 - first == pytest.approx(F, rel=1e-9)
    assert 6 * E9 / (math.sqrt(PI) * erf3) == pytest.approx(4.18e-4, rel=1e-3)   # the audit's


def test_6_3_gaussian_with_zero_value_and_slope_at_the_cut():
    # C''(exp(-q^2) - e^-9 (10 - q^2)): value and slope vanish at q = 3 (beta = 1)
    erf3 = math.erf(3.0)
    norm = {1: 1 / (math.sqrt(PI) * erf3 - 42 * E9), 2: 1 / (PI * (1 - 50.5 * E9)),
            3: 1 / (PI**1.5 * erf3 - 171.6 * PI * E9)}
    for d in (1, 2, 3):
        m = SPHERE[d] * quad(lambda r, d=d: r ** (d - 1) * (math.exp(-r * r) - E9 * (10 - r * r)),
                             0, 3)[0]
        assert 1 / m == pytest.approx(norm[d], rel=1e-12)
    g = sympy.exp(-sympy.Symbol("q") ** 2) - sympy.exp(-9) * (10 - sympy.Symbol("q") ** 2)
    assert float(g.subs("q", 3)) == pytest.approx(0.0, abs=1e-15)
    assert float(sympy.diff(g, "q").subs("q", 3)) == pytest.approx(0.0, abs=1e-15)


def test_6_2_shifted_gaussian_constants_and_kink():
    erf3 = math.erf(3.0)
    norm = {1: 1 / (math.sqrt(PI) * erf3 - 6 * E9), 2: 1 / (PI * (1 - 10 * E9)),
            3: 1 / (PI**1.5 * erf3 - 42 * PI * E9)}
    values = {1: 0.5644379, 2: 0.3187032, 3: 0.1801178}
    for d in (1, 2, 3):
        m = SPHERE[d] * quad(lambda r, d=d: r ** (d - 1) * (math.exp(-r * r) - E9), 0, 3)[0]
        assert 1 / m == pytest.approx(norm[d], rel=1e-12)
        assert norm[d] == pytest.approx(values[d], rel=1e-6)
    # W'(3-) = -6 C' e^-9 != 0: a kink (beta = 0); the 1-D gradient lattice error is
    # D(rho) = -36 C' e^-9 B~_1(3 rho)/rho - 96 C' e^-9 B~_2(3 rho)/rho^2 + O(rho^-3)
    c1 = norm[1]

    def f(q):                                              # -q W'(q)
        return 2 * c1 * q * q * np.exp(-q * q) * (np.abs(q) < 3)

    for rho in (10.37, 20.61, 40.13):
        j = np.arange(-int(3 * rho) - 2, int(3 * rho) + 3)
        D = np.sum(f(j / rho)) / rho - 1.0
        lead = (-36 * c1 * E9 * _bernoulli_periodic(1, 3 * rho) / rho
                - 96 * c1 * E9 * _bernoulli_periodic(2, 3 * rho) / rho**2)
        assert abs(D - lead) < 2e-3 / rho**3


# ================================================================================================
# §7  Reference errors carried through an operator
# ================================================================================================
@pytest.mark.parametrize("name, d", [("cubic", 1), ("wendland-c4", 2), ("quintic", 2),
                                     ("wendland-c2", 3)])
def test_7_2_morris_absolute_row_sum_is_four_kappa0_over_h2(name, d):
    # sum_j |coef_ij| = 4 sum_(j != i) V K_ij = 4 (kappa0 - k(0) (eps/h)^d) / h^2 + lattice error:
    # the self pair carries no coefficient, the integral a cell's worth V K(0)
    rho = 6.37 if d == 3 else 12.37
    g = _lattice(d, rho, _radius(name))
    lattice = 4 * np.sum(_kfun(name, d)(np.linalg.norm(g, axis=1))) * rho ** (-d)
    kappa0, k0 = _num(MOMENTS[(name, d)][4]), _num(MOMENTS[(name, d)][3])
    assert lattice == pytest.approx(4 * (kappa0 - k0 * rho ** (-d)), rel=1e-3)


# ================================================================================================
# §8  MPS
# ================================================================================================
def _ideal(d: int, re: float) -> np.ndarray:
    return _lattice(d, 1.0, re)                          # l0 = 1


@pytest.mark.parametrize("d, re, n0, lam", [
    (1, 2.1, 2.3, 1.130435), (1, 3.1, 5.366667, 1.714286),
    (2, 2.1, 6.539697, 1.388351), (2, 3.1, 18.976417, 2.448472),
    (3, 2.1, 14.418575, 1.701738), (3, 3.1, 54.321209, 3.243422)])
def test_8_3_n0_and_lambda_on_the_ideal_lattice(d, re, n0, lam):
    r = np.linalg.norm(_ideal(d, re), axis=1)
    w = re / r - 1
    assert np.sum(w) == pytest.approx(n0, rel=1e-6)
    assert np.sum(w * r * r) / np.sum(w) == pytest.approx(lam, rel=1e-6)
    if d == 2:      # MPS / (SPH twin with analytic normalisation): int w / n0, int w r^2 / (lam n0)
        factor = PI * re**2 / n0 if re == 2.1 else PI * re**4 / 6 / (lam * n0)
        assert factor == pytest.approx(2.119 if re == 2.1 else 1.041, abs=1e-3)


@pytest.mark.parametrize("d", [2, 3])
def test_8_2_dictionary_kernels_are_normalised(d):
    re = 1.7
    wg = {2: lambda r: 2 / (PI * re**2) * (re / r - 1 - np.log(re / r)),
          3: lambda r: 9 / (2 * PI * re**3) * (re / r - 1 - np.log(re / r))}[d]
    wl = {2: lambda r: 6 * (re - r) ** 2 / (PI * re**4),
          3: lambda r: 15 * (re - r) ** 2 / (2 * PI * re**5)}[d]
    for f in (wg, wl):
        assert SPHERE[d] * quad(lambda r, f=f: r ** (d - 1) * f(r), 0, re)[0] == pytest.approx(1.0)
    assert 2 * quad(lambda r: 3 * (re - r) ** 2 / (2 * re**3), 0, re)[0] == pytest.approx(1.0)
    # continuum lambda = int w r^2 / int w: re^2/6 (2-D), 3 re^2/10 (3-D)
    num = quad(lambda r: r ** (d + 1) * (re / r - 1), 0, re)[0]
    den = quad(lambda r: r ** (d - 1) * (re / r - 1), 0, re)[0]
    assert num / den == pytest.approx({2: re**2 / 6, 3: 3 * re**2 / 10}[d], rel=1e-10)


def _linear(x, y):
    return 0.3 + 1.2 * x - 0.7 * y


def _quadratic(x, y):                                     # lap = 2 * 2 + 2 * 3
    return _linear(x, y) + 2 * x * x - 0.5 * x * y + 3 * y * y


def test_8_3_mps_laplacian_exact_for_quadratics_and_gradient_for_linear_fields():
    d, re_l, re_g = 2, 3.1, 2.1
    x0, y0 = 0.4, -0.9
    for l0 in (0.1, 0.013):
        zl, zg = _ideal(d, re_l) * l0, _ideal(d, re_g) * l0
        rl, rg = np.linalg.norm(zl, axis=1), np.linalg.norm(zg, axis=1)
        wl, wg = re_l * l0 / rl - 1, re_g * l0 / rg - 1
        n0l, n0g = np.sum(wl), np.sum(wg)
        lam = np.sum(wl * rl * rl) / n0l
        dq = _quadratic(x0 + zl[:, 0], y0 + zl[:, 1]) - _quadratic(x0, y0)
        lap = 2 * d / (lam * n0l) * np.sum(dq * wl)
        assert lap == pytest.approx(10.0, rel=1e-12)
        dp = (_linear(x0 + zg[:, 0], y0 + zg[:, 1]) - _linear(x0, y0))[:, None]
        grad = d / n0g * np.sum(dp * zg * (wg / rg**2)[:, None], 0)
        assert grad == pytest.approx([1.2, -0.7], rel=1e-12)


def test_8_4_mps_laplacian_on_jittered_particles_grows_like_one_over_l0():
    # the same normalised jitter pattern (+-l0/4) at every l0: error = A/l0 + B + O(l0)
    d, re = 2, 3.1
    rng = np.random.default_rng(7)
    base = _lattice(d, 1.0, re + 1.0)
    base = np.concatenate([np.zeros((1, d)), base])
    jit = [rng.uniform(-0.25, 0.25, base.shape) for _ in range(40)]
    r = np.linalg.norm(_ideal(d, re), axis=1)
    n0 = np.sum(re / r - 1)
    lam = np.sum((re / r - 1) * r * r) / n0
    def phi(x, y):  # lap = -1.49 phi
        return np.sin(x + 0.3) * np.cos(0.7 * y)
    rms = []
    for l0 in (0.02, 0.01, 0.005):
        errs = []
        for dj in jit:
            p = (base + dj) * l0 + [0.2, 0.1]
            z = p[1:] - p[0]
            rr = np.linalg.norm(z, axis=1)
            w = np.where(rr < re * l0, re * l0 / rr - 1, 0.0)
            lap = 2 * d / (lam * l0 * l0 * n0) * np.sum((phi(*p[1:].T) - phi(*p[0])) * w)
            errs.append(lap + 1.49 * phi(*p[0]))
        rms.append(math.sqrt(np.mean(np.square(errs))))
    assert rms[0] > 1.0                                     # O(1/l0), not small
    assert rms[1] / rms[0] == pytest.approx(2.0, rel=0.02)
    assert rms[2] / rms[1] == pytest.approx(2.0, rel=0.01)


# ================================================================================================
# §10  Stability of the closed operators
# ================================================================================================

def _box_particles(d: int, n: int, jitter: float = 0.0, seed: int = 0):
    """Cell centres of [0, 1]^d, n per axis, moved by U(-jitter eps, jitter eps)."""
    eps = 1.0 / n
    ax = (np.arange(n) + 0.5) * eps
    x = np.stack(np.meshgrid(*([ax] * d), indexing="ij"), -1).reshape(-1, d)
    return x + jitter * eps * np.random.default_rng(seed).uniform(-1, 1, x.shape), eps


def _mirrors(x: np.ndarray, radius: float) -> list[tuple[np.ndarray, int, np.ndarray]]:
    """(images, reflections, sources) for every combination of the walls of [0, 1]^d within
    ``radius``: per axis none, x -> -x or x -> 2 - x (two at a corner of a square)."""
    out = []
    for combo in np.ndindex(*([3] * x.shape[1])):      # per axis: 0 none, 1 lower, 2 upper
        if not any(combo):
            continue
        y, near = x.copy(), np.ones(len(x), bool)
        for a, c in enumerate(combo):
            if c:
                near &= (x[:, a] if c == 1 else 1.0 - x[:, a]) < radius
                y[:, a] = -x[:, a] if c == 1 else 2.0 - x[:, a]
        out.append((y[near], sum(1 for c in combo if c), np.flatnonzero(near)))
    return out


def _morris_matrix(name: str, x: np.ndarray, eps: float, h: float, b: float | None,
                   shepard: bool = False) -> np.ndarray:
    """The Morris Laplacian on the particles of [0, 1]^d, dense: fluid pairs, and with b the
    mirror ghosts u_g = b^k u_s (k reflections; b = None: no ghosts), rows divided by gamma_i
    (fluid only) for Shepard. Built from the definitions (§1.1, §10.1), not by the harness."""
    d = x.shape[1]
    R = _radius(name) * h
    K, w = _kfun(name, d), _w(name, d)
    V = eps**d

    def coef(a, y):
        r = np.linalg.norm(a[:, None, :] - y[None, :, :], axis=2)
        c = 2 * V * K(r / h) / h ** (d + 2)
        return np.where((r < R) & (r > 0), c, 0.0), r
    C, r = coef(x, x)
    M = C - np.diag(C.sum(axis=1))
    if b is not None:
        for y, k, s in _mirrors(x, R):
            Cg, _ = coef(x, y)
            M -= np.diag(Cg.sum(axis=1))
            np.add.at(M.T, s, (b**k) * Cg.T)
    if shepard:
        gamma = (V * w(r / h) / h**d * (r < R)).sum(axis=1)
        M = M / gamma[:, None]
    return M


@pytest.mark.parametrize("d, n, jitter", [(1, 40, 0.3), (2, 12, 0.0), (2, 12, 0.3)])
def test_10_1_gershgorin_symmetry_and_null_space_of_the_morris_laplacian(d, n, jitter):
    x, eps = _box_particles(d, n, jitter, seed=3)
    h = 2.2 * eps
    for rule, b, null in (("truncation", None, 1), ("symmetric", 1.0, 1), ("constant", 0.0, 0),
                          ("antisymmetric", -1.0, 0)):
        M = _morris_matrix("wendland-c2", x, eps, h, b)
        assert np.abs(M - M.T).max() <= 1e-12 * np.abs(M).max(), rule     # symmetric
        lam = np.linalg.eigvalsh(M)
        rho = np.abs(lam).max()
        assert lam.max() <= 1e-10 * rho, rule                            # NSD
        assert int((np.abs(lam) <= 1e-8 * rho).sum()) == null, rule
    S = _morris_matrix("wendland-c2", x, eps, h, None, shepard=True)     # D^-1 L
    lam = np.linalg.eigvals(S)
    rho = np.abs(lam).max()
    assert np.abs(lam.imag).max() <= 1e-9 * rho and lam.real.max() <= 1e-10 * rho
    assert np.abs(S - S.T).max() > 1e-6 * np.abs(S).max()               # not symmetric


def test_10_1_an_over_reflecting_mirror_has_a_positive_eigenvalue():
    lams = []
    for n in (20, 40, 80):
        x, eps = _box_particles(1, n)
        M = _morris_matrix("wendland-c2", x, eps, 2.2 * eps, 3.0)
        one = np.ones(n)
        quotient = one @ M @ one / n
        lam = np.linalg.eigvalsh(0.5 * (M + M.T))
        assert quotient > 0 and lam.max() >= quotient * (1 - 1e-12)
        lams.append(lam.max())
    ratios = np.array(lams[1:]) / np.array(lams[:-1])
    np.testing.assert_allclose(ratios, 4.0, rtol=0.02)                  # ~ 1/h^2


def _symbol_radius(name: str, rho: float) -> float:
    """rho h^2 of the Morris Laplacian on the 1-D periodic lattice (h = 1): the largest of
    2 sum_j eps K(x_j)(1 - cos k x_j) over k in [0, pi rho]."""
    g = _lattice(1, rho, _radius(name))[:, 0]
    kv = np.linspace(0.0, np.pi * rho, 20001)
    weights = _kfun(name, 1)(np.abs(g)) / rho
    return float((2 * (weights[None, :] * (1 - np.cos(kv[:, None] * g[None, :]))).sum(1)).max())


@pytest.mark.parametrize("name, d", [(n, d) for n in ("cubic", "quintic", "wendland-c2",
                                                      "wendland-c4", "wendland-c6")
                                     for d in (1, 2, 3)])
def test_10_2_fourier_transform_of_k_is_not_negative(name, d):
    from scipy.special import j0, spherical_jn

    K, R = _kfun(name, d), _radius(name)
    kernel = {1: lambda r, s: 2 * np.cos(s * r), 2: lambda r, s: 2 * PI * r * j0(s * r),
              3: lambda r, s: 4 * PI * r * r * spherical_jn(0, s * r)}[d]
    values = [quad(lambda r, s=s: float(K(r)) * kernel(r, s), 0.0, R, limit=400,
                   points=_knots(name) or None)[0] for s in np.linspace(0.0, 40.0, 161)]
    kappa0 = _num(MOMENTS[(name, d)][4])
    assert values[0] == pytest.approx(kappa0, rel=1e-9)
    assert min(values) >= -1e-9 * kappa0


@pytest.mark.parametrize("name", ["cubic", "wendland-c2", "wendland-c4", "quintic"])
def test_10_2_explicit_limit_tends_to_one_over_kappa0(name):
    kappa0 = _num(MOMENTS[(name, 1)][4])
    for rho in (3.0, 5.0):                 # the bound: rho h^2 <= 4 sum_(j != i) V K_ij
        g = _lattice(1, rho, _radius(name))[:, 0]
        assert _symbol_radius(name, rho) <= 4 * float(np.sum(_kfun(name, 1)(np.abs(g)))) / rho
    assert 2.0 / _symbol_radius(name, 16.0) == pytest.approx(1.0 / kappa0, rel=1e-2)


def test_10_2_stability_functions_of_the_theta_schemes():
    def R(theta, z):
        return (1 + (1 - theta) * z) / (1 - theta * z)
    z_pos = np.linspace(0.01, 50.0, 500)
    assert (np.abs(R(0.5, z_pos)) > 1).all()                          # CN shows Re z > 0
    assert (np.abs(R(1.0, z_pos[z_pos > 2])) < 1).all()               # BE hides dt lambda > 2
    assert (np.abs(R(1.0, z_pos[z_pos < 2])) > 1).all()
    y = np.linspace(-50.0, 50.0, 101)
    np.testing.assert_allclose(np.abs(R(0.5, 1j * y)), 1.0, rtol=1e-14)
    z_neg = -z_pos
    assert (np.abs(R(0.5, z_neg)) < 1).all() and (np.abs(R(1.0, z_neg)) < 1).all()
    assert (np.abs(R(0.0, z_neg)) <= 1)[z_pos <= 2].all() and (np.abs(R(0.0, z_neg)) > 1)[
        z_pos > 2].all()                                              # explicit: dt <= 2/rho


def test_10_3_divgrad_annihilates_the_alternating_modes():
    name, n = "wendland-c2", 12
    eps, h = 1.0 / n, 2.0 / n                                         # h/eps = 2
    ax = (np.arange(n) + 0.5) * eps
    x = np.stack(np.meshgrid(ax, ax, indexing="ij"), -1).reshape(-1, 2)
    z = x[:, None, :] - x[None, :, :]
    z -= np.round(z)                                                  # periodic unit square
    r = np.linalg.norm(z, axis=2)
    inside = (r > 0) & (r < _radius(name) * h)
    dW = np.where(inside, _dw(name, 2)(r / h) / h**3, 0.0)
    grad = dW[..., None] * z / np.where(r > 0, r, 1.0)[..., None] * eps**2   # V grad_i W_ij
    idx = np.arange(n)
    modes = [np.outer((-1.0) ** (s1 * idx), (-1.0) ** (s2 * idx)).ravel()
             for s1 in (0, 1) for s2 in (0, 1)]
    Kmat = np.where(inside, _kfun(name, 2)(r / h) / h**4, 0.0) * eps**2
    for u in modes:
        for sign in (-1.0, 0.0, 1.0):                                 # difference, standard, sym
            G = np.einsum("ija,j->ia", grad, u) + sign * u[:, None] * grad.sum(axis=1)
            assert np.abs(G).max() <= 1e-12 * np.abs(grad).sum(axis=1).max()
        lap = 2 * (Kmat @ u - Kmat.sum(axis=1) * u)
        if u.std() > 0:                                               # the Morris Laplacian sees it
            odd = np.abs(u[None, :] - u[:, None]) > 0
            np.testing.assert_allclose(lap, -4 * (Kmat * odd).sum(axis=1) * u, rtol=1e-12)
            assert np.abs(lap).min() > 0


def _heat_1d(name: str, n: int, b: float, steps: int) -> float:
    """Crank-Nicolson for u_t = u_xx + f on [0, 1] with the Morris Laplacian and mirror ghosts
    u_g = b u_s + (1 - b) g (b = -1: 2g - u_s; b = 0: g), cell-centred particles at h = 3 eps;
    the max error at T against the exact u = exp(-t) cos(2x + 0.3) + x^2/2 + t."""
    T, eps = 0.1, 1.0 / n
    h = 3 * eps
    x = (np.arange(n) + 0.5) * eps

    def u(x, t):
        return np.exp(-t) * np.cos(2 * x + 0.3) + 0.5 * x * x + t

    def f(x, t):
        return 3 * np.exp(-t) * np.cos(2 * x + 0.3)
    K = _kfun(name, 1)
    R = _radius(name) * h

    def c(a, y):
        r = np.abs(a[:, None] - y[None, :])
        return np.where((r > 0) & (r < R), 2 * eps * K(r / h) / h**3, 0.0)
    C = c(x, x)
    M = C - np.diag(C.sum(1))
    ghosts = [(-x, 0.0), (2.0 - x, 1.0)]                               # images, wall
    for y, _ in ghosts:
        Cg = c(x, y)
        M += b * Cg - np.diag(Cg.sum(1))

    def data(t):
        return sum(c(x, y) @ np.full(n, (1 - b) * u(wall, t)) for y, wall in ghosts) + f(x, t)
    dt = T / steps
    eye = np.eye(n)
    A, B = eye - 0.5 * dt * M, eye + 0.5 * dt * M
    v = u(x, 0.0)
    for k in range(steps):
        v = np.linalg.solve(A, B @ v + 0.5 * dt * (data(k * dt) + data((k + 1) * dt)))
    return float(np.abs(v - u(x, T)).max())


def test_10_4_heat_orders_of_the_odd_and_the_constant_mirror():
    ns = np.array([30, 60, 120, 240])
    hs = 3.0 / ns
    for b, order in ((-1.0, 2.0), (0.0, 1.0)):
        err = np.array([_heat_1d("wendland-c4", n, b, n // 3) for n in ns])   # dt ~ h
        p = np.polyfit(np.log(hs[-3:]), np.log(err[-3:]), 1)[0]
        assert p == pytest.approx(order, abs=0.15), (b, err)


# ================================================================================================
# §4.14  Curved walls, polygon corners, MPS near a wall, a one-sided corrected Laplacian
# ================================================================================================
def test_4_14_reflection_through_a_circle_is_t_to_minus_t():
    # y = 2 foot(x) - x through the closest point of the circle |x| = R: the angle is kept and
    # r = R - t goes to R + t; the map's Jacobian determinant is ((R + t)/(R - t)) in 2-D
    # (the volume factor of the ghosts), by finite differences of the map itself
    R = 1.3
    rng = np.random.default_rng(3)
    theta, t = rng.uniform(0, 2 * PI, 20), rng.uniform(0.01, 0.3, 20)

    def reflect(p):
        r = np.linalg.norm(p, axis=-1, keepdims=True)
        return 2 * R * p / r - p
    x = np.stack([(R - t) * np.cos(theta), (R - t) * np.sin(theta)], 1)
    y = reflect(x)
    np.testing.assert_allclose(np.linalg.norm(y, axis=1), R + t, rtol=1e-14)
    np.testing.assert_allclose(np.arctan2(y[:, 1], y[:, 0]) % (2 * PI), theta % (2 * PI),
                               atol=1e-12)
    e = 1e-6
    J = np.stack([(reflect(x + e * np.eye(2)[a]) - reflect(x - e * np.eye(2)[a])) / (2 * e)
                  for a in range(2)], axis=-1)
    np.testing.assert_allclose(np.abs(np.linalg.det(J)), (R + t) / (R - t), rtol=1e-7)


def _rings(inner: float, outer: float, dr: float):
    """The polar lattice of docs/theory.md §4.14, rebuilt: rings at inner + (k + 1/2) dr,
    round(2 pi r / dr) arcs each, alternate rings turned by half an arc, volume r dtheta dr."""
    pts, vols = [], []
    for k in range(round((outer - inner) / dr)):
        r = inner + (k + 0.5) * dr
        n = max(3, round(2 * PI * r / dr))
        th = (np.arange(n) + 0.5 * (k % 2)) * 2 * PI / n
        pts.append(r * np.stack([np.cos(th), np.sin(th)], 1))
        vols.append(np.full(n, 2 * PI / n * r * dr))
    return np.concatenate(pts), np.concatenate(vols)


@pytest.mark.parametrize("name,second,zeroth", [("wendland-c4", 1.3e-5, 4.5e-6),
                                                ("wendland-c6", 1.8e-6, 1.0e-6)])
def test_4_14_polar_lattice_defects(name, second, zeroth):
    # the table of §4.14: in the middle of the annulus 0.5 < r < 1.5 at h/eps = 4, the largest
    # |sum V K z (x) z - I| and h |sum V grad W| over sampled particles, the same at two h
    # (fixed-ratio floors), to 15 %
    for h in (0.1, 0.05):
        x, V = _rings(0.5, 1.5, (1.5 - 0.5) / round(1.0 / (h / 4)))
        mid = np.flatnonzero(np.abs(np.linalg.norm(x, axis=1) - 1.0) < 0.05)[::25]
        kq = _kfun(name, 2)
        m2 = m0 = 0.0
        for i in mid:
            z = x - x[i]
            r = np.linalg.norm(z, axis=1)
            sel = (r > 0) & (r < _radius(name) * h)
            wk = V[sel] * kq(r[sel] / h) / h**4             # V K_h(r), K_h = h^-(d+2) K(r/h)
            m2 = max(m2, np.abs(np.einsum("j,ja,jb->ab", wk, z[sel], z[sel]) - np.eye(2)).max())
            m0 = max(m0, h * np.abs(np.einsum("j,ja->a", wk, z[sel])).max())
        assert m2 == pytest.approx(second, rel=0.15)
        assert m0 == pytest.approx(zeroth, rel=0.15)


def test_4_14_re_entrant_corner_jump_on_the_bisector():
    # walls x = 0 (fluid x < 0) and y = 0 (fluid y > 0) meeting at a re-entrant corner; the
    # missing quadrant x > 0, y < 0 is filled by each edge's extension on its own side of the
    # bisector: their difference at (s, -s) is O(s^2) for the odd mirror, s^2 (u_yy - u_xx);
    # O(s) for the constant ghost; O(s^3) for the Neumann-corrected mirror
    X, Y, S = sympy.symbols("x y s")
    u = sympy.exp(X + 2 * Y) + sympy.sin(3 * X - Y)
    at = {X: S, Y: -S}

    def mirror_x(e):      # across x = 0: the point (x, y) takes the value at (-x, y)
        return e.subs(X, -X)

    def mirror_y(e):
        return e.subs(Y, -Y)
    g1, g2 = u.subs(X, 0), u.subs(Y, 0)                   # wall values at the feet
    odd = (2 * g1 - mirror_x(u)) - (2 * g2 - mirror_y(u))
    series = sympy.series(odd.subs(at), S, 0, 3).removeO()
    expected = S**2 * (sympy.diff(u, Y, 2) - sympy.diff(u, X, 2)).subs({X: 0, Y: 0})
    assert sympy.simplify(series - expected) == 0
    const = sympy.series((g1 - g2).subs(at), S, 0, 2).removeO()
    assert const.coeff(S, 1) != 0
    # Neumann-corrected: u(mirror) + 2 d du/dn (d the distance to the wall, n outward)
    ux, uy = sympy.diff(u, X), sympy.diff(u, Y)
    n1 = mirror_x(u) + 2 * X * ux.subs(X, 0)              # across x = 0, outward +x
    n2 = mirror_y(u) + 2 * Y * uy.subs(Y, 0)              # across y = 0, outward -y
    neu = sympy.series((n1 - n2).subs(at), S, 0, 4).removeO()
    assert neu.coeff(S, 1) == 0 and sympy.simplify(neu.coeff(S, 2)) == 0
    assert neu.coeff(S, 3) != 0


def test_4_14_mps_min_term_vanishes_on_a_centrosymmetric_set():
    # (d/n0) sum_j z w / r^2 over the ideal lattice (re = 2.1 l0): 0 by symmetry; over the half
    # that a wall leaves at the first row (z_y >= 0, the row eps/2 from the wall) it is O(1/l0)
    re, d = 2.1, 2
    g = _lattice(d, 1.0, re)
    r = np.linalg.norm(g, axis=1)
    w = re / r - 1
    n0 = w.sum()
    full = d / n0 * np.einsum("j,ja->a", w / r**2, g)
    assert np.abs(full).max() < 1e-14
    half = g[:, 1] >= 0
    cut = d / n0 * np.einsum("j,ja->a", (w / r**2)[half], g[half])
    assert abs(cut[0]) < 1e-14 and cut[1] > 0.2            # per unit l0: O(1/l0)


@pytest.mark.parametrize("name,s_star", [("wendland-c2", 0.335), ("wendland-c4", 0.286),
                                         ("wendland-c6", 0.252), ("cubic", 0.321),
                                         ("quintic", 0.394)])
def test_4_14_fatehi_manzari_singular_distance(name, s_star):
    # T(s) = int K z^2 - (int K z^3)(int K z)/(int K z^2) over z in (-s, R) (1-D, h = 1):
    # T(R) = 1, T(0) < 0, and its root s* (to 1e-3)
    from scipy.optimize import brentq

    kq, R = _kfun(name, 1), _radius(name)

    def T(s):
        pts = [p for p in (-2.0, -1.0, 1.0, 2.0) if -s < p < R]
        m = [quad(lambda z, n=n: float(kq(z)) * z**n, -s, R, points=pts or None,
                  limit=200)[0] for n in (1, 2, 3)]
        return m[1] - m[2] * m[0] / m[1]
    assert T(R) == pytest.approx(1.0, abs=1e-8)
    assert T(0.0) < 0
    assert brentq(T, 0.05, R - 0.05) == pytest.approx(s_star, abs=1e-3)
