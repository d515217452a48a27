"""The vector catalogue at a flat wall in 2-D (docs/theory.md §4.17): the interior floors of the
angular Laplacians recomputed by exact lattice sums, Takeda's ghosts giving a tangential
derivative nothing, the angular weight's O(1/h) coefficient, and the band verdicts of a reduced
run of catalogue-2d-vector against reference/expected.toml."""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp
import tomllib
from lattice import cartesian_2d
from scipy import integrate

import sphverify
from sphverify import gate, library, study
from sphverify.fields import AnalyticField
from sphverify.kernels import get_kernel
from sphverify.scene import scene_from_dict

RATIO, H_FINEST = 3.0, 0.025


def _lattice_defects(kernel: str, ratio: float) -> tuple[float, float]:
    """(delta2, e4) of the 2-D cartesian lattice (docs/theory.md §3.4, §3.5): delta2 =
    sum V K x^2 - 1, e4 = 4 sum V K x^2 y^2 / r^2 - 1, from the kernel's shape alone."""
    kk, x, y, r = cartesian_2d(kernel, ratio)
    return float(np.sum(kk * x**2)) - 1.0, 4.0 * float(np.sum(kk * x**2 * y**2 / r**2)) - 1.0


def _scene(name: str) -> dict:
    with open(library.scene_file(name), "rb") as f:
        return tomllib.load(f)


def _floor_entry(scene: str, variant: str) -> float:
    hits = [e for e in tomllib.loads(library.expected().read_text())["expect"]
            if e["scene"] == scene and e.get("variant") == variant and "floor" in e]
    assert len(hits) == 1
    return hits[0]["floor"]


def _angular_floor(v: list[str], share: float) -> float:
    """max over the interior at H_FINEST of the lattice error of ``share`` * Cleary + (1 -
    share) * Morris on the quadratic part of v (docs/theory.md §4.17)."""
    delta2, e4 = _lattice_defects("wendland-c4", RATIO)
    x, y = sp.symbols("x y")
    u, w = (sp.sympify(e) for e in v)
    X, Y = np.meshgrid(np.linspace(0.0, 1.0, 401),
                       np.linspace(2 * H_FINEST, 1 - 2 * H_FINEST, 801), indexing="ij")

    def d(f, *by):
        return np.broadcast_to(sp.lambdify((x, y), sp.diff(f, *by), "numpy")(X, Y), X.shape)
    uxx, uyy, uxy = d(u, x, x), d(u, y, y), d(u, x, y)
    wxx, wyy, wxy = d(w, x, x), d(w, y, y), d(w, x, y)
    ex = (1 - share) * delta2 * (uxx + uyy) + share * (e4 * (uyy + 2 * wxy - uxx)
                                                       + 4 * delta2 * uxx)
    ey = (1 - share) * delta2 * (wxx + wyy) + share * (e4 * (wxx + 2 * uxy - wyy)
                                                       + 4 * delta2 * wyy)
    return float(np.hypot(ex, ey).max())


@pytest.mark.parametrize("scene, variant, share", [
    ("catalogue-2d-vector", "espanol-revenga", 1.0 / 6.0),
    ("catalogue-2d-vector-free-slip", "espanol-revenga", 1.0 / 6.0),
    ("catalogue-2d-stokes", "cleary", 1.0),
])
def test_interior_floors_of_the_angular_laplacians(scene, variant, share):
    """§3.5, §4.17: Espanol-Revenga is 5/6 Morris + 1/6 Cleary; its floor at h/eps = 3 and the
    Cleary one on the Stokes velocity are the expectations' floors."""
    delta2, e4 = _lattice_defects("wendland-c4", RATIO)
    assert e4 == pytest.approx(-1.2423e-2, rel=1e-4)
    assert _angular_floor(_scene(scene)["field"]["v"], share) == pytest.approx(
        _floor_entry(scene, variant), rel=1e-4)


def test_takeda_ghosts_give_a_tangential_derivative_nothing(make_scene_dict, evaluate):
    """§4.17: Takeda's ghost value does not depend on the ghost's position along the wall, so the
    divergence of (u(x, y), 0) equals the truncated one at every particle (round-off aside),
    where the odd mirror's differs."""
    scene = scene_from_dict(make_scene_dict(
        2, domain={"kind": "rectangle", "bounds": [[0.0, 1.0], [0.0, 1.0]],
                   "periodic": [True, False]},
        field={"u": None, "v": ["(1 + y)*sin(2*pi*x) + exp(y)", "0"],
               "vector_boundary": "no-slip"},
        discretization={"kernels": ["wendland-c4"], "h": [0.1, 0.05], "h_over_eps": RATIO},
        study={"operators": ["divergence/difference"],
               "treatments": ["truncation", "takeda", "ghost-antisymmetric"]}))
    s = study.prepare(scene, "wendland-c4", 0.1, 0.1 / RATIO)
    field = AnalyticField.from_text(scene.field["v"], 2)
    cut, tak, odd = (evaluate(s, t, "divergence", "difference", field)[:, 0]
                     for t in ("truncation", "takeda", "ghost-antisymmetric"))
    scale = np.abs(cut).max()
    assert np.abs(tak - cut).max() < 1e-12 * scale
    assert np.abs(odd - cut).max() > 0.1 * scale


def test_angular_weight_pairs_the_tangential_offset_at_order_one_over_h():
    """§4.17: C(s) = int over q_y < -s of K q_x^2 q_y / |q|^2 is nonzero in the band, largest at
    the wall (it multiplies B u_x(0)/h in Takeda's Cleary and Espanol-Revenga error), and
    vanishes beyond the support."""
    k = get_kernel("wendland-c4")
    R = k.radius_scale

    def C(s):
        def inner(qy):
            half = np.sqrt(max(R**2 - qy**2, 0.0))
            def f(qx):
                r = np.hypot(qx, qy)
                return -k.derivative(r, 1.0, 2) / r * qx**2 * qy / r**2
            return integrate.quad(f, -half, half)[0]
        return integrate.quad(inner, -R, -s)[0]
    values = [C(s) for s in (1 / 6, 0.5, 1.0)]
    assert values[0] < values[1] < values[2] < 0.0, values      # largest at the wall
    assert C(R) == 0.0


@pytest.fixture(scope="module")
def reduced_orders():
    """catalogue-2d-vector on its own levels, with four treatments and the two divergences."""
    d = _scene("catalogue-2d-vector")
    d["study"] = {"operators": ["divergence/difference", "divergence/corrected"],
                  "treatments": ["truncation", "ghost-antisymmetric", "takeda", "adami2012"]}
    return study.run(scene_from_dict(d)).orders


def test_reduced_run_meets_the_band_expectations(reduced_orders):
    """§4.17: truncation O(1) (difference) and O(h) (corrected), the odd mirror O(h), Takeda's
    tangential O(1), Adami's m* = 1: the expectations of these rows hold. The extension's own
    prediction of Takeda's rows is O(1) too (§4.16: its tangential deviation is odd along the
    wall); it once read m*(v_t) = 1 as order 1."""
    band = reduced_orders[(reduced_orders.region == "band") & (reduced_orders.norm == "linf")]
    assert len(band) == 8
    exps = [e for e in gate.load_expected(library.expected())
            if "catalogue-2d-vector" in e.match.get("scene", ())
            and e.match.get("region") == ("band",) and e.match.get("operator") == ("divergence",)]
    short = [s for s in gate.check(band, exps) if not s.startswith("missing result")]
    assert short == []
    covered = gate.predicted(band, exps)
    assert covered.predicted.notna().all()
    takeda = band[band.treatment == "takeda"]
    assert (takeda.verdict == "inconsistent").all() and (takeda.predicted_ext == 0).all()


def test_the_espanol_revenga_interior_floor_is_saturated_by_its_lattice_defect():
    """The audit's rows (catalogue-2d-vector, interior L-inf): the floor is the lattice's
    0.035 (§4.17), but at the companion's h = 0.05 the smoothing error is larger than the floor
    and partly cancels it on the main level, so the errors alone read 'floor x 1.3':
    inconsistent. The lattice defects of the two sets decide instead (docs/verdicts.md): the
    defect accounts for the floor and falls by more than half at twice h/eps -- saturated, and
    the row meets its expectation."""
    d = _scene("catalogue-2d-vector")
    d["study"] = {"operators": ["laplacian/espanol-revenga"], "treatments": ["truncation"]}
    o = sphverify.run(scene_from_dict(d)).orders
    row = o[(o.region == "interior") & (o.norm == "linf")].iloc[0]
    assert row.verdict == "saturated", row.evidence
    assert "twice h/eps at h = 0.05: the lattice defect" in row.evidence
    exps = [e for e in gate.load_expected(library.expected())
            if "catalogue-2d-vector" in e.match.get("scene", ())
            and e.match.get("region") == ("interior",)
            and e.match.get("variant") == ("espanol-revenga",)]
    assert len(exps) == 1
    assert gate.check(o[(o.region == "interior") & (o.norm == "linf")], exps) == []
