"""The lattice defect (docs/theory.md §3.8): the fixed-ratio floor computed from an operator's own
coefficients, against independent lattice sums, and its use as evidence in the verdicts."""

from __future__ import annotations

import math

import numpy as np
import pytest

import sphverify as sv
from sphverify import operators, study
from sphverify.analysis import DEFECT_ALONE, NO_COMPANION, Companion, classify
from sphverify.defect import taylor_defect
from sphverify.fields import AnalyticField
from sphverify.kernels import get_kernel


def _defect(scene_dict: dict, level: int, treatment: str, op: str, variant: str,
            vector: bool = False) -> np.ndarray:
    scene = sv.scene_from_dict(scene_dict)
    lv = scene.levels[level]
    s = study.prepare(scene, scene.kernels[0], lv.h, lv.eps)
    field = AnalyticField.from_text(scene_dict["field"]["v" if vector else "u"], scene.dim)
    blocks, maps = sv.boundary.closure(sv.boundary.get_treatment(treatment), s, field, False)
    form = operators.get_operator(op, variant)
    assembled = operators.assemble(form, blocks, s.x)
    exact = form.exact(field, s.x).reshape(len(s.x), -1)
    return taylor_defect(assembled, field, s.x, exact, form.order, ~s.band), s


def test_periodic_floor_equals_the_1d_lattice_moment(make_scene_dict):
    """cubic spline at h/eps = 1.3 on a periodic interval: D = (m1 - 1) u' for the gradient and
    (m1 - 1) u'' for the Morris Laplacian, m1 = sum_j eps xi_j^2 K(xi_j) (theory §3.2)."""
    d = make_scene_dict(domain={"periodic": True},
                        field={"u": "sin(2*pi*x) + 0.5*cos(4*pi*x)"},
                        discretization={"kernels": ["cubic"], "h": [0.05, 0.025],
                                        "h_over_eps": 1.3},
                        study={"operators": ["gradient", "laplacian"], "treatments": ["none"]})
    k = get_kernel("cubic")
    xi = np.arange(1, 4) / 1.3
    m1 = 2.0 * float(np.sum(xi**2 * -k.derivative(xi, 1.0, 1) / xi)) / 1.3
    f = AnalyticField.from_text(d["field"]["u"], 1)
    for op, variant, order in (("gradient", "standard", 1), ("laplacian", "morris", 2)):
        got, s = _defect(d, 1, "none", op, variant)
        deriv = f.gradient(s.x)[:, 0, 0] if order == 1 else f.laplacian(s.x)[:, 0]
        np.testing.assert_allclose(got, abs(m1 - 1.0) * np.abs(deriv), rtol=1e-9, atol=1e-12)


def test_cleary_defect_is_the_fourth_moment_formula(make_scene_dict):
    """square, h/eps = 4, wendland-c4: D = |((a - 2b) v_xx + b v_yy, ...)| of theory §3.5 for the
    harmonic, divergence-free v = (cos x e^y, sin x e^y), at every interior particle."""
    from tests.test_expected import cleary_defects

    d = make_scene_dict(2, field={"v": ["cos(x)*exp(y)", "sin(x)*exp(y)"]},
                        discretization={"kernels": ["wendland-c4"], "h": [0.15, 0.075],
                                        "h_over_eps": 4.0},
                        study={"operators": ["laplacian/cleary"], "treatments": ["truncation"]})
    got, s = _defect(d, 1, "truncation", "laplacian", "cleary", vector=True)
    a, b = cleary_defects("wendland-c4", 0.075 / s.eps)  # the ratio after rounding to the box
    x, y = s.x[:, 0], s.x[:, 1]
    e = np.exp(y)
    ex = (a - 2 * b) * (-np.cos(x) * e) + b * (np.cos(x) * e)
    ey = (a - 2 * b) * (np.sin(x) * e) + b * (-np.sin(x) * e)
    inner = ~s.band
    np.testing.assert_allclose(got[inner], np.hypot(ex, ey)[inner], rtol=1e-6)
    assert np.isnan(got[s.band]).all()


def test_the_corrected_gradient_has_no_floor_even_on_a_disordered_set(make_scene_dict):
    d = make_scene_dict(2, discretization={"kernels": ["wendland-c2"], "h": [0.15, 0.1],
                                           "h_over_eps": 2.3, "lattice": "jittered", "seed": 5},
                        study={"operators": ["gradient"], "treatments": ["truncation"]})
    corrected, _ = _defect(d, 1, "truncation", "gradient", "corrected")
    difference, s = _defect(d, 1, "truncation", "gradient", "difference")
    inner = ~s.band
    assert np.nanmax(corrected) < 1e-11
    assert np.nanmax(difference[inner]) > 1e-3        # the disorder's O(1) first-moment defect


H = 0.08 / 2.0 ** np.arange(4)


def test_a_floor_the_defect_accounts_for_is_saturated_one_it_does_not_is_inconsistent():
    flat = np.full(4, 2e-3)
    assert classify(H, flat, defect=1.9e-3).verdict == "saturated"
    assert classify(H, flat, defect=1e-5).verdict == "inconsistent"
    assert classify(H, flat, defect=1e-3).verdict == "flat"
    assert classify(H, flat).verdict == "flat"
    fit = classify(H, flat, defect=1.9e-3)
    assert "lattice defect" in fit.evidence and math.isnan(fit.order)


def test_the_defect_alone_does_not_decide_for_a_kernel_cut_with_a_jump():
    """A Gaussian cut at 3h: the continuous operator's moment error (docs/theory.md §6.1) is
    in the defect too, so the defect accounting for the floor says nothing about whether it is
    the particle sum's: flat, with no companion -- which asks the study for one."""
    flat = np.full(4, 2e-3)
    fit = classify(H, flat, defect=1.9e-3, smooth_cut=False)
    assert fit.verdict == "flat" and NO_COMPANION in fit.evidence
    assert classify(H, flat, defect=1.9e-3, smooth_cut=True).verdict == "saturated"


def _companion(err_c, defect_c, defect_main):
    return Companion("ratio", float(H[-1]), err_c, 2e-3, defect_c, defect_main)


@pytest.mark.parametrize("defect_c, verdict", [(1.2e-4, "saturated"), (0.9e-3, "saturated"),
                                               (1.3e-3, "flat"), (1.8e-3, "inconsistent")])
def test_the_ratio_companion_reads_a_floor_off_the_two_defects(defect_c, verdict):
    """The audit's case (catalogue-2d-vector, interior): at the companion's h the smoothing
    error is larger than the floor and of the other sign, so the companion's error, 2.6e-3, is
    above the main one, 2e-3 (the errors alone: floor x 1.3, inconsistent). The defect accounts
    for the floor (0.95 of it); whether it falls at twice h/eps decides."""
    flat = np.full(4, 2e-3)
    fit = classify(H, flat, companion=_companion(2.6e-3, defect_c, 1.9e-3))
    assert fit.verdict == verdict and "the lattice defect" in fit.evidence
    assert "twice h/eps" in fit.evidence


def test_the_ratio_companion_keeps_the_errors_where_the_defect_is_not_the_floor():
    """A defect of a third of the floor is not the floor's limit: the errors decide (floor x
    1.3), and without defects they decide as before."""
    flat = np.full(4, 2e-3)
    fit = classify(H, flat, companion=_companion(2.6e-3, 1e-5, 0.6e-3))
    assert fit.verdict == "inconsistent" and "floor x 1.3" in fit.evidence
    fit = classify(H, flat, companion=Companion("ratio", float(H[-1]), 0.4e-3, 2e-3))
    assert fit.verdict == "saturated" and "floor x 0.2" in fit.evidence


def test_a_floor_told_apart_by_the_defect_alone_asks_for_a_companion(make_scene_dict):
    """The first round's defect verdict is provisional: the study measures twice h/eps for it
    when that is affordable (docs/verdicts.md), so the defect's continuous share shows."""
    import pandas as pd

    from sphverify.scene import scene_from_dict
    from sphverify.study.rounds import companion_tasks

    sc = scene_from_dict(make_scene_dict(1))
    key = {"scene": sc.name, "kernel": sc.kernels[0], "operator": "gradient",
           "variant": "standard", "treatment": sc.treatments[0], "level": "discrete",
           "path": "fixed-ratio", "region": "interior", "norm": "linf"}
    results = pd.DataFrame([{"scene": sc.name, "kernel": sc.kernels[0], "role": "main",
                             "h": lv.h, "n_particles": 100} for lv in sc.levels])
    for verdict, evidence, asked in [
            ("saturated", f"flat: order +0.01; {DEFECT_ALONE} is 0.95 x the floor", True),
            ("inconsistent", f"flat: order +0.01; {DEFECT_ALONE} is 0.01 x the floor", True),
            ("flat", f"flat: order +0.01; {NO_COMPANION}", True),
            ("saturated", "flat: order +0.01; twice h/eps at h = 0.01: floor x 0.2", False),
            ("consistent", "", False)]:
        orders = pd.DataFrame([key | {"verdict": verdict, "evidence": evidence}])
        tasks = companion_tasks([sc], results, orders)
        assert bool(tasks) == asked, evidence
        if asked:
            assert tasks[0]["eps_factor"] == 0.5 and tasks[0]["role"] == "companion"


def test_a_converging_sequence_above_its_floor_is_not_yet_asymptotic():
    """E = h^2 converging, with a predicted discretisation floor of 40 % of the finest error:
    the floor is within the error, so the order is not the asymptotic one."""
    e = H**2
    assert classify(H, e, defect=0.1 * e[-1]).verdict == "consistent"
    fit = classify(H, e, defect=0.4 * e[-1])
    assert fit.verdict == "not-asymptotic" and "lattice defect" in fit.evidence


@pytest.mark.parametrize("kernel", ["wendland-c2", "quintic"])
def test_3d_interior_floor_of_the_truncated_interpolation(kernel, make_scene_dict):
    """3-D cartesian lattice at h/eps = 3: D = |delta_0 u|, delta_0 = sum_j V W_j - 1 (theory
    §3.4): 5.2e-5 for wendland-c2 and -5.2e-8 for the quintic spline."""
    d = make_scene_dict(3, discretization={"kernels": [kernel], "h": [0.3, 0.15],
                                           "h_over_eps": 3.0},
                        study={"operators": ["interpolation"], "treatments": ["truncation"]})
    got, s = _defect(d, 1, "truncation", "interpolation", "plain")
    k = get_kernel(kernel)
    n = int(k.radius_scale * 3) + 2
    g = np.arange(-n, n + 1) / 3.0
    r = np.sqrt(sum(c**2 for c in np.meshgrid(g, g, g, indexing="ij"))).ravel()
    delta0 = float(np.sum(k.value(r, 1.0, 3)) / 27.0 - 1.0)
    u = AnalyticField.from_text(d["field"]["u"], 3).value(s.x)[:, 0]
    inner = ~s.band
    assert inner.any()
    np.testing.assert_allclose(got[inner], abs(delta0) * np.abs(u[inner]), rtol=1e-6)


def _numpy_moments(op, dim, order):
    """The moments by numpy products and row sums, term by term (the formula of defect.py)."""
    out = []
    for row in op.entries:
        cells = []
        for e in row:
            m = e.diag.copy() if order == 0 else np.zeros((len(e.diag),) + (dim,) * order)
            for b, coef in zip(op.blocks, e.coef):
                rows = b.pairs.rows
                xi = -np.asarray(b.dx)
                if order == 0:
                    m += np.bincount(rows, coef, len(m))
                for k in range(dim if order else 0):
                    ck = coef * xi[:, k]
                    if order == 1:
                        m[:, k] += np.bincount(rows, ck, len(m))
                    for l in range(k, dim if order == 2 else k):
                        m[:, k, l] += np.bincount(rows, ck * xi[:, l], len(m))
                        m[:, l, k] = m[:, k, l]
            cells.append(m)
        out.append(cells)
    return out


@pytest.mark.parametrize("treatment", ["ghost-antisymmetric", "shepard"])
@pytest.mark.parametrize("op,variant", [("gradient", "corrected"), ("laplacian", "morris"),
                                        ("divergence", "difference")])
def test_compiled_moments_equal_the_numpy_sums(make_scene_dict, treatment, op, variant):
    """The compiled moment pass (one pass per block, every component at once) gives the sums of
    numpy's per-component products to round-off on a jittered set with mirror images."""
    from sphverify.defect import _moments

    d = make_scene_dict(2, domain={"bounds": [[0.0, 1.0], [0.0, 0.6]]},
                        field={"u": "x*y", "v": ["x*y", "x - y*y"]},
                        discretization={"kernels": ["wendland-c2"], "h": [0.1, 0.05],
                                        "h_over_eps": 2.3, "lattice": "jittered", "seed": 3},
                        study={"operators": [op], "treatments": [treatment]})
    scene = sv.scene_from_dict(d)
    lv = scene.levels[0]
    s = study.prepare(scene, "wendland-c2", lv.h, lv.eps)
    field = AnalyticField.from_text(d["field"]["v" if op == "divergence" else "u"], 2)
    blocks, _ = sv.boundary.closure(sv.boundary.get_treatment(treatment), s, field, False)
    assembled = operators.assemble(operators.get_operator(op, variant), blocks, s.x)
    for order in (0, 1, 2):
        got, want = _moments(assembled, 2, order), _numpy_moments(assembled, 2, order)
        for g_row, w_row in zip(got, want):
            for g, w in zip(g_row, w_row):
                scale = np.max(np.abs(w))
                assert np.max(np.abs(g - w)) <= 1e-12 * scale


def test_a_companion_is_made_at_the_finest_level_whose_memory_estimate_fits(make_scene_dict):
    """The companion's level is the finest whose repeat at twice h/eps fits the run's memory
    limit by its estimate, not by its particle pairs alone: on a box walled on every face the
    boundary integrals' wall quadrature had a companion estimated at 21.5 GiB run past an 8 GiB
    limit."""
    import pandas as pd

    from sphverify import budget
    from sphverify.scene import scene_from_dict
    from sphverify.study.rounds import companion_tasks

    sc = scene_from_dict(make_scene_dict(1))
    key = {"scene": sc.name, "kernel": sc.kernels[0], "operator": "gradient",
           "variant": "standard", "treatment": sc.treatments[0], "level": "discrete",
           "path": "fixed-ratio", "region": "interior", "norm": "linf",
           "verdict": "flat", "evidence": f"flat: order +0.01; {NO_COMPANION}"}
    results = pd.DataFrame([{"scene": sc.name, "kernel": sc.kernels[0], "role": "main",
                             "h": lv.h, "n_particles": 100} for lv in sc.levels])
    orders = pd.DataFrame([key])
    finest = companion_tasks([sc], results, orders)[0]
    size = budget.estimate(sc, finest).bytes
    below = companion_tasks([sc], results, orders, max_memory=0.999 * size)
    assert finest["resolution"] == len(sc.levels) - 1
    assert [t["resolution"] for t in below] == [finest["resolution"] - 1]
    assert budget.estimate(sc, below[0]).bytes <= 0.999 * size
    assert companion_tasks([sc], results, orders, max_memory=1.0) == []


def test_a_companion_measures_just_the_cases_that_need_it(make_scene_dict):
    """Two flat cases, (truncation, gradient) and (shepard, Morris): the companion task holds
    those two pairs, not every treatment with every operator of them, and its rows are the
    rows of the task without the restriction, bit for bit."""
    import pandas as pd

    from sphverify.scene import scene_from_dict
    from sphverify.study.measure import TIMINGS, run_task
    from sphverify.study.rounds import companion_tasks

    sc = scene_from_dict(make_scene_dict(1, study={
        "operators": ["gradient/standard", "laplacian/morris"],
        "treatments": ["truncation", "shepard"]}))
    base = {"scene": sc.name, "kernel": sc.kernels[0], "level": "discrete",
            "path": "fixed-ratio", "region": "band", "norm": "linf", "verdict": "flat",
            "evidence": f"flat: order +0.01; {NO_COMPANION}"}
    orders = pd.DataFrame([base | {"treatment": "truncation", "operator": "gradient",
                                   "variant": "standard"},
                           base | {"treatment": "shepard", "operator": "laplacian",
                                   "variant": "morris"}])
    results = pd.DataFrame([{"scene": sc.name, "kernel": sc.kernels[0], "role": "main",
                             "h": lv.h, "n_particles": 100} for lv in sc.levels])
    [task] = companion_tasks([sc], results, orders)
    assert task["cases"] == [["shepard", "laplacian/morris"], ["truncation", "gradient/standard"]]
    rows = run_task(task)
    every = run_task({k: v for k, v in task.items() if k != "cases"})
    assert len(every) == 4
    assert sorted((r["treatment"], r["operator"]) for r in rows) == [
        ("shepard", "laplacian"), ("truncation", "gradient")]
    strip = lambda r: {k: v for k, v in r.items() if k not in TIMINGS}  # noqa: E731
    kept = [strip(r) for r in every if [r["treatment"], f"{r['operator']}/{r['variant']}"]
            in task["cases"]]
    assert sorted(map(str, (strip(r) for r in rows))) == sorted(map(str, kept))
