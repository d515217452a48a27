"""The numbers in reference/expected.toml come from theory, not from runs: each predicted floor
is recomputed here by an independent lattice sum (docs/theory.md §3), and every entry is
well-formed and cites a section of docs/theory.md or a paper."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import tomllib
from lattice import cartesian_2d

from sphverify.gate import load_expected
from sphverify.kernels import get_kernel

ROOT = Path(__file__).resolve().parent.parent
EXPECTED = ROOT / "reference" / "expected.toml"
ENTRIES = tomllib.loads(EXPECTED.read_text())["expect"]


def _floor(scene: str, operator: str, variant: str | None = None, norm: str = "linf") -> float:
    hits = [e for e in ENTRIES if scene in ([e["scene"]] if isinstance(e["scene"], str)
                                            else e["scene"])
            and e.get("operator") == operator and e.get("norm") == norm
            and (variant is None or e.get("variant") == variant) and "floor" in e]
    assert len(hits) == 1, f"one floor entry for {scene} {operator} {variant} {norm}"
    return hits[0]["floor"]


def _grid(lo: float, hi: float, n: int = 4001) -> np.ndarray:
    return np.linspace(lo, hi, n)


def lattice_moment_1d(kernel: str, ratio: float) -> float:
    """m1 = sum_j eps xi_j^2 K(xi_j), K = -W'(r)/r, over a uniform 1-D lattice (theory §3.1)."""
    k = get_kernel(kernel)
    eps = 1.0 / ratio
    xi = np.arange(1, int(np.ceil(k.radius_scale * ratio)) + 1) * eps
    return 2.0 * float(np.sum(eps * xi**2 * -k.derivative(xi, 1.0, 1) / xi))


def cleary_defects(kernel: str, ratio: float) -> tuple[float, float]:
    """(a, b) = (4 T_xxxx - 3, 4 T_xxyy - 1), T_abcd = sum_j V K x_a x_b x_c x_d / r^2 over the
    2-D cartesian lattice (theory §3.3)."""
    kk, x, y, r = cartesian_2d(kernel, ratio)
    return (4.0 * float(np.sum(kk * x**4 / r**2)) - 3.0,
            4.0 * float(np.sum(kk * x**2 * y**2 / r**2)) - 1.0)


def test_periodic_fixed_ratio_floors():
    """u = sin(2 pi x) + 0.5 cos(4 pi x), cubic spline at h/eps = 1.3."""
    d = lattice_moment_1d("cubic", 1.3) - 1.0
    assert d == pytest.approx(0.022373, rel=1e-4)
    x = _grid(0.0, 1.0, 400001)
    up = 2 * np.pi * np.cos(2 * np.pi * x) - 2 * np.pi * np.sin(4 * np.pi * x)
    upp = -4 * np.pi**2 * np.sin(2 * np.pi * x) - 8 * np.pi**2 * np.cos(4 * np.pi * x)
    assert _floor("periodic-1d-fixed-ratio", "gradient") == pytest.approx(
        d * np.abs(up).max(), rel=1e-4)
    assert _floor("periodic-1d-fixed-ratio", "laplacian") == pytest.approx(
        d * np.abs(upp).max(), rel=1e-4)


def _cleary_floor(a: float, b: float, hess, lo: float, hi: float) -> float:
    """max over [lo, hi]^2 of |((a - 2b) vx_xx + b vx_yy, (a - 2b) vy_yy + b vy_xx)| for a
    divergence-free v (theory §3.3)."""
    x, y = np.meshgrid(_grid(lo, hi, 1201), _grid(lo, hi, 1201), indexing="ij")
    vx_xx, vx_yy, vy_xx, vy_yy = hess(x, y)
    ex = (a - 2 * b) * vx_xx + b * vx_yy
    ey = (a - 2 * b) * vy_yy + b * vy_xx
    return float(np.hypot(ex, ey).max())


def test_cleary_lattice_defects_match_the_audit():
    """4 T_xxyy - 1 for wendland-c4: -1.242e-2 at h/eps = 3, -3.96e-3 at 4, -1.0e-4 at 10."""
    for ratio, b in ((3, -1.242e-2), (4, -3.96e-3), (10, -1.019e-4)):
        assert cleary_defects("wendland-c4", ratio)[1] == pytest.approx(b, rel=2e-3)


def test_cleary_interior_floors():
    a, b = cleary_defects("wendland-c4", 4.0)
    lo = 2 * 0.01875                                   # the finest level's interior
    w = 2 * np.pi

    def channel(x, y):                                 # v = (cos(wx) e^y, w sin(wx) e^y)
        e = np.exp(y)
        return (-w**2 * np.cos(w * x) * e, np.cos(w * x) * e,
                -w**3 * np.sin(w * x) * e, w * np.sin(w * x) * e)

    def square(x, y):                                  # v = (cos x e^y, sin x e^y)
        e = np.exp(y)
        return -np.cos(x) * e, np.cos(x) * e, -np.sin(x) * e, np.sin(x) * e

    # channel-2d is periodic in x: its interior spans every x; square-2d has four walls
    xs = _cleary_floor(a, b, channel, lo, 1 - lo)
    assert _floor("channel-2d", "laplacian", "cleary") == pytest.approx(xs, rel=1e-3)
    assert _floor("square-2d", "laplacian", "cleary") == pytest.approx(
        _cleary_floor(a, b, square, lo, 1 - lo), rel=1e-3)


def test_jittered_difference_floor():
    """RMS of the random first-moment defect of the difference gradient, jitter +-eps/4,
    cubic spline at h/eps = 2.3, by Monte Carlo on sets independent of the scene's."""
    k = get_kernel("cubic")
    eps = 1.0 / 2.3
    n = int(2.0 / eps) + 3
    j = np.arange(-n, n + 1)
    rng = np.random.default_rng(2024)
    x = j * eps + rng.uniform(-0.25, 0.25, (40000, len(j))) * eps
    xi = x[:, [n]] - x
    keep = (np.abs(xi) < 2.0) & (j != 0)
    g = np.where(keep, eps * -xi * k.derivative(np.abs(xi), 1.0, 1) * np.sign(xi), 0.0).sum(1)
    rms = float(np.sqrt(np.mean((g - 1.0) ** 2)))
    norm_du = 2 * np.pi                     # ||u'||_2 of sin(2 pi x) + 0.5 cos(4 pi x) on [0, 1]
    assert _floor("periodic-1d-jittered", "gradient", "difference", "l2") == pytest.approx(
        rms * norm_du, rel=0.02)


def test_every_entry_is_valid_and_cites_theory_or_a_paper():
    exps = load_expected(EXPECTED)
    assert len(exps) == len(ENTRIES) > 10
    theory = (ROOT / "docs" / "theory.md").read_text() if (ROOT / "docs" / "theory.md").exists() \
        else ""
    for e in exps:
        sections = re.findall(r"§(\d+(?:\.\d+)?)", e.source)
        paper = re.search(r"[A-Z][a-z]+.* (19|20)\d\d", e.source)
        assert sections or paper, f"no section or paper in: {e.source}"
        for s in sections:
            assert re.search(rf"^#+ {re.escape(s)}[ .]", theory, re.M), \
                f"docs/theory.md has no section {s} (cited by: {e.describe()})"


def _region_growth(scene_name: str) -> dict[str, float]:
    """delta = ln(C(h_fine)/C(h_coarse)) / ln(h_coarse/h_fine) over the fit window (the finest
    three levels), C(h) = max over the interior at h of the leading term's derivative (theory
    §2.7): lap u, grad lap u, lap lap u, and the third derivatives of v for the divergence."""
    import itertools

    import sympy as sp

    from sphverify.fields import parse_expression
    from sphverify.scene import load_scene

    sc = load_scene(ROOT / "reference" / "scenes" / f"{scene_name}.toml")
    d = sc.dim
    xs = sp.symbols("x y z")[:d]

    def lap(e):
        return sum(sp.diff(e, s, 2) for s in xs)

    terms = {}
    scalar = sc.field.get("u") or sc.field.get("problem", {}).get("exact")
    if scalar:
        u = parse_expression(scalar, d)
        terms |= {"interpolation": [lap(u)], "gradient": [sp.diff(lap(u), s) for s in xs],
                  "laplacian": [lap(lap(u))]}
    if "v" in sc.field:
        v = [parse_expression(t, d) for t in sc.field["v"]]
        terms["divergence"] = [sp.diff(c, *k) for c in v
                               for k in itertools.product(xs, repeat=3)]
    hs = [lv.h for lv in sc.levels][-3:]
    periodic = sc.domain.get("periodic", [False] * d)
    out = {}
    for op, exprs in terms.items():
        fns = [sp.lambdify(xs, e, "numpy") for e in exprs]
        for k in sc.kernels:
            reach = get_kernel(k).radius_scale
            c = []
            for h in hs:
                n = {1: 801, 2: 401, 3: 41}[d]           # grids include the region's ends
                axes = [_grid(0.0, 1.0, n) if periodic[i]
                        else _grid(reach * h, 1 - reach * h, n) for i in range(d)]
                pts = np.meshgrid(*axes, indexing="ij")
                val = np.sqrt(sum(np.broadcast_to(f(*pts), pts[0].shape) ** 2 for f in fns))
                c.append(float(val.max()))
            out[f"{op} {k}"] = np.log(c[-1] / c[0]) / np.log(hs[0] / hs[-1])
    return out


@pytest.mark.parametrize("scene", ["flat-wall-1d", "channel-2d", "square-2d", "poisson-box3d"])
def test_interior_region_growth_explains_the_tolerance(scene):
    """The walled interiors are expected at order 2 +- 0.3: the growth of the interior lowers
    the observed order by delta (theory §2.7), which stays below 0.25 for these fields."""
    import fnmatch

    entries = [e for e in ENTRIES if e.get("region") == "interior" and e.get("order") == 2.0
               and any(fnmatch.fnmatchcase(scene, p) for p in
                       (e["scene"] if isinstance(e["scene"], list) else [e["scene"]]))]
    assert entries
    growth = _region_growth(scene)
    for e in entries:
        ops = e["operator"] if isinstance(e["operator"], list) else [e["operator"]]
        delta = max(v for k, v in growth.items() if k.split()[0] in ops)
        assert 0.15 + delta <= e["tol"] <= max(0.3, 0.15 + delta + 0.05), (e["operator"], delta)
    if scene == "square-2d":
        assert growth["interpolation wendland-c4"] == pytest.approx(0.22, abs=0.01)


def _disc_growth(expr: str, window: list[float], reach: float) -> float:
    """delta of §2.7 on the unit disc: the interior at h is r < 1 - reach h."""
    import sympy as sp

    x, y = sp.symbols("x y")
    f = sp.lambdify((x, y), sp.sympify(expr), "numpy")
    theta = np.linspace(0.0, 2 * np.pi, 721)
    c = []
    for h in (window[0], window[-1]):
        r = np.linspace(0.0, 1.0 - reach * h, 401)
        rr, tt = np.meshgrid(r, theta, indexing="ij")
        c.append(float(np.abs(f(rr * np.cos(tt), rr * np.sin(tt))).max()))
    return float(np.log(c[1] / c[0]) / np.log(window[0] / window[-1]))


def test_disc_interior_tolerances_follow_the_region_growth():
    """poisson-disc: -lap u = f = 1 + x^2 y, so the interior's leading terms are known in closed
    form (theory §2.7): -f for interpolation, -grad f for the gradients, -lap f = -2y for the
    Morris Laplacian. Each interior entry's tolerance covers 0.15 + delta, and exceeds it by less
    than 0.05 where it is wider than the walled interiors' 0.3."""
    from sphverify.scene import load_scene

    sc = load_scene(ROOT / "reference" / "scenes" / "poisson-disc.toml")
    window = [lv.h for lv in sc.levels][-3:]
    reach = get_kernel(sc.kernels[0]).radius_scale
    growth = {"interpolation": _disc_growth("1 + x**2*y", window, reach),
              "gradient": _disc_growth("sqrt((2*x*y)**2 + (x**2)**2)", window, reach),
              "laplacian": _disc_growth("2*y", window, reach)}
    for e in ENTRIES:
        if e["scene"] == "poisson-disc" and e.get("region") == "interior":
            delta = growth[e["operator"]]
            assert 0.15 + delta <= e["tol"] <= max(0.3, 0.15 + delta + 0.05), (e["operator"],
                                                                                 delta)
    assert growth["gradient"] == pytest.approx(0.25, abs=0.01)


def test_lshape_corner_exponent():
    """theory §4.15: alpha = pi/omega for the re-entrant angle omega = 3 pi/2 of the L-shape,
    hence the band orders 1 + alpha - 1 and -1 + alpha - 1 of its entries."""
    alpha = np.pi / (1.5 * np.pi)
    orders = {(e["operator"], e["verdict"]): e.get("order") for e in ENTRIES
              if e["scene"] == "poisson-lshape" and "order" in e}
    assert orders[("interpolation", "consistent")] == pytest.approx(alpha, abs=1e-4)
    assert orders[("laplacian", "divergent")] == pytest.approx(alpha - 2, abs=1e-4)


def test_stokes_manufactured_cleary_floor():
    """theory §3.5 with the manufactured velocity's second derivatives, h/eps = 3."""
    import sympy as sp

    x, y = sp.symbols("x y")
    vx = 2 * x**2 * (1 - x)**2 * y * (1 - y) * (1 - 2 * y)
    vy = -2 * x * (1 - x) * (1 - 2 * x) * y**2 * (1 - y)**2
    a, b = cleary_defects("wendland-c4", 3.0)
    terms = [sp.lambdify((x, y), e) for e in (sp.diff(vx, x, 2), sp.diff(vx, y, 2),
                                                 sp.diff(vy, x, 2), sp.diff(vy, y, 2))]

    def hess(px, py):
        return tuple(t(px, py) for t in terms)

    lo = 2 * 0.0375
    assert _floor("stokes-manufactured", "laplacian") == pytest.approx(
        _cleary_floor(a, b, hess, lo, 1 - lo), rel=1e-3)


def _morris_lattice_defects(kernel: str, ratio: float) -> tuple[float, float]:
    """(delta2, delta0) of the 2-D cartesian lattice at h/eps = ratio (theory §3.4): the Morris
    Laplacian of a quadratic is (1 + delta2) lap u, delta2 = sum_j V_j (-W'/r) x_j^2 - 1, and
    Shepard's gamma is 1 + delta0, delta0 = sum_j V_j W_j - 1 (h = 1)."""
    k = get_kernel(kernel)
    eps = 1.0 / ratio
    m = np.arange(-int(np.ceil(k.radius_scale * ratio)), int(np.ceil(k.radius_scale * ratio)) + 1)
    x, y = (a.ravel() * eps for a in np.meshgrid(m, m, indexing="ij"))
    r = np.hypot(x, y)
    on = (r > 0) & (r < k.radius_scale)
    delta2 = float(np.sum(eps**2 * -k.derivative(r[on], 1.0, 2) / r[on] * x[on]**2)) - 1.0
    delta0 = float(np.sum(eps**2 * k.value(r[r < k.radius_scale], 1.0, 2))) - 1.0
    return delta2, delta0


def _hard_floor(scene: str, treatment: str) -> float:
    hits = [e for e in ENTRIES if e["scene"] == scene and "floor" in e
            and treatment in ([e["treatment"]] if isinstance(e["treatment"], str)
                              else e["treatment"])]
    assert len(hits) == 1
    return hits[0]["floor"]


@pytest.mark.parametrize("scene, ratio, h", [("hard-few-neighbours", 1.1, 0.0125),
                                             ("hard-mixed-walls", 2.0, 0.025)])
def test_hard_case_morris_floors(scene, ratio, h):
    """The unit square's interior at the finest h (one support radius, 2h, from the walls),
    particles at the cell centres: floor |delta2| max|lap u| (Shepard: with 1/(1 + delta0))."""
    delta2, delta0 = _morris_lattice_defects("wendland-c4", ratio)
    n = round(ratio / h)
    c = (np.arange(n) + 0.5) / n
    x, y = (a.ravel() for a in np.meshgrid(c, c, indexing="ij"))
    inner = np.minimum.reduce([x, 1 - x, y, 1 - y]) >= 2 * h
    lap = np.abs(0.97 * np.exp(0.9 * x + 0.4 * y) - 5 * np.sin(2 * x - y + 0.3))[inner].max()
    assert _hard_floor(scene, "truncation") == pytest.approx(abs(delta2) * lap, rel=1e-4)
    shepard = abs((1 + delta2) / (1 + delta0) - 1) * lap
    assert _hard_floor(scene, "shepard") == pytest.approx(shepard, rel=1e-4)


def test_reentrant_corner_floor_in_its_rationale():
    delta2, _ = _morris_lattice_defects("wendland-c4", 2.5)
    assert delta2 == pytest.approx(-2.976e-4, rel=1e-3)
