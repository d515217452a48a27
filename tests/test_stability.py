"""Stability: operator spectra (sphverify.stability) and heat time stepping (sphverify.heat).

A treatment built to be unstable is found so by the spectrum and by the time stepping, a stable
one is not; implicit stepping with the odd mirror converges to the FEM heat reference at the
orders of docs/theory.md §10.4 in space and in time; a scene asks for all of it by
``[study] stability`` and nothing is computed unless it asks."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import scipy.sparse as sp

import sphverify as sv
from sphverify import boundary, heat, stability, study
from sphverify.analysis import fit_power_law
from sphverify.references import fem
from sphverify.scene import SceneError

EXACT = "exp(-t)*cos(2*x + 0.3) + 0.5*x*x + t"     # u, u_x, u_xx nonzero at both walls
FAST = "exp(-4*t)*cos(2*x + 0.3) + 0.5*x*x"         # a time error that dominates


def _heat_scene(make_scene_dict, treatments, h=(0.1, 0.05, 0.025), exact=EXACT, time=0.1,
                **fem):
    return sv.scene_from_dict(make_scene_dict(
        discretization={"h": list(h), "h_over_eps": 3.0, "kernels": ["wendland-c4"]},
        study={"operators": ["laplacian/morris"], "treatments": treatments,
               "stability": ["laplacian/morris"],
               "heat": {"exact": exact, "time": time, "degree": 2, "mesh_size": 0.0125,
                        **fem}}))


@pytest.fixture
def over_reflecting():
    """A mirror whose wall term is three times too strong: u_g = 3 u_i - 2 g (|b| = 3 > 1,
    docs/theory.md §10.1: a positive eigenvalue)."""
    name = "test-over-reflecting"

    def rule(wall, pre, g, dn, kind, conditions):
        return np.full(len(pre), 3.0), -2.0 * g

    def values(ctx, part, field, conditions):
        return boundary.extension(rule, ctx.images, len(ctx.y), ctx.domain, field, conditions)

    t = sv.register_treatment(boundary.Treatment(name, "u_g = 3 u_i - 2 g", sources=("mirror",),
                                                 values=values))
    yield t.name
    boundary.TREATMENTS.pop(name, None)


def test_an_unstable_treatment_is_unstable_in_the_spectrum_and_in_time(make_scene_dict,
                                                                       over_reflecting):
    scene = _heat_scene(make_scene_dict, [over_reflecting, "ghost-antisymmetric"])
    result = sv.run(scene)
    spec, runs = result.stability, result.heat
    bad, good = spec.treatment == over_reflecting, spec.treatment == "ghost-antisymmetric"
    assert (spec[bad].n_right > 0).all() and (spec[bad].max_real > 0).all()
    assert (spec[bad].dt_max == 0).all()
    assert (spec[good].n_right == 0).all() and (spec[good].max_real < 0).all()
    # the runs: forward Euler and Crank-Nicolson amplify (|R(z)| > 1 for z > 0); backward
    # Euler damps a positive eigenvalue once dt lambda > 2 (§10.2), so it is not asked
    for scheme in ("explicit", "crank-nicolson"):
        r = runs[(runs.treatment == over_reflecting) & (runs.scheme == scheme)]
        assert r.unstable.all() and (r.growth > heat.GROWTH_LIMIT).all(), scheme
    assert not runs[runs.treatment == "ghost-antisymmetric"].unstable.any()
    assert (runs[runs.treatment == "ghost-antisymmetric"].growth <= 1.0 + 1e-12).all()
    v = stability.verdicts(spec, runs).set_index("treatment").verdict
    assert v[over_reflecting] == "unstable" and v["ghost-antisymmetric"] == "convergent"


def test_an_overflow_is_a_row_that_says_so():
    """A run that overflows stops and says so, instead of carrying NaN to T."""
    M = sp.identity(5, format="csr") * 1e300
    u, growth, done, status = heat.theta_steps(M, lambda t: np.zeros(5), np.ones(5), 1.0,
                                               100, 0.0)
    assert growth == np.inf and done < 100 and "not finite" in status


def test_crank_nicolson_with_the_odd_mirror_converges_at_order_two_in_space(make_scene_dict):
    """§10.4: the odd mirror's O(1) Laplacian error in the band (§4.5) is an O(h^2) error of
    the solution; with dt ~ h, Crank-Nicolson's O(dt^2) keeps it."""
    scene = _heat_scene(make_scene_dict, ["ghost-antisymmetric"],
                        h=(0.1, 0.05, 0.025, 0.0125))
    runs = sv.run(scene).heat
    cn = runs[runs.scheme == "crank-nicolson"].sort_values("h", ascending=False)
    assert (cn.err_T_all > 10 * cn.ref_err_T_all).all()
    p, _ = fit_power_law(cn.h, cn.err_T_all)
    assert p == pytest.approx(2.0, abs=0.15)
    assert (cn.err_T_band == cn.err_T_all).all()     # the wall's band carries the largest error


@pytest.mark.parametrize("scheme, order", [("backward-euler", 1.0), ("crank-nicolson", 2.0)])
def test_implicit_steps_converge_in_time_at_their_order(make_scene_dict, scheme, order):
    """At a fixed fine h, the error at T against the FEM reference falls with dt like dt
    (backward Euler) and dt^2 (Crank-Nicolson) while the time error dominates."""
    h = 0.0125
    scene = _heat_scene(make_scene_dict, ["ghost-antisymmetric"], h=(h, 2 * h), exact=FAST,
                        time=0.5, dt=0.5 / 1024)
    setup = study.prepare(scene, "wendland-c4", h, h / 3.0)
    space = heat.SpaceTime(FAST, 1)
    reference = fem.solve_reference(fem.ReferenceProblem.from_dict(scene.heat))
    steps = (4, 8, 16) if scheme == "backward-euler" else (2, 4, 8)
    rows = [heat.heat_row(setup, "ghost-antisymmetric", "morris", space, 0.5, scheme,
                          reference, False, 0.0, 1.0, 1.0, h, steps=n) for n in steps]
    err = np.array([r["err_T_all"] for r in rows])
    assert (err > 10 * np.array([r["ref_err_T_all"] for r in rows])).all()
    p, _ = fit_power_law(0.5 / np.array(steps), err)
    assert p == pytest.approx(order, abs=0.15)


def test_a_run_of_more_steps_than_the_limit_is_a_row_that_says_so(make_scene_dict,
                                                                    monkeypatch):
    scene = _heat_scene(make_scene_dict, ["ghost-antisymmetric"], h=(0.1, 0.05))
    setup = study.prepare(scene, "wendland-c4", 0.1, 0.1 / 3.0)
    space = heat.SpaceTime(EXACT, 1)
    reference = fem.solve_reference(fem.ReferenceProblem.from_dict(scene.heat))
    monkeypatch.setattr(heat, "MAX_STEPS", 4)

    def row(steps):
        return heat.heat_row(setup, "ghost-antisymmetric", "morris", space, 0.1,
                             "crank-nicolson", reference, False, 0.0, 1.0, 1.0, 0.1, steps=steps)

    ran, refused = row(4), row(5)
    assert ran["status"] == "ok" and np.isfinite(ran["err_T_all"])
    assert refused["status"] == "not run: 5 steps to T = 0.1 (limit 4)"
    assert refused["steps_done"] == 0 and np.isnan(refused["err_T_all"])
    assert set(refused) == set(ran)


def test_truncation_is_stable_but_its_heat_solution_does_not_converge(make_scene_dict):
    """Stable but inconsistent must be visible as such: truncation's Laplacian sees no wall
    data (c = 0, a null space of constants, §10.1), so its solution misses the walls' values."""
    result = sv.run(_heat_scene(make_scene_dict, ["truncation"]))
    spec = result.stability
    assert (spec.n_right == 0).all() and (spec.n_null == 1).all()
    v = stability.verdicts(spec, result.heat).iloc[0]
    assert v.verdict == "inconsistent" and v.err_T > 0.1


def test_dense_and_sparse_spectra_agree(make_scene_dict):
    scene = sv.scene_from_dict(make_scene_dict(
        2, discretization={"h": [0.1, 0.05], "h_over_eps": 2.0},
        study={"treatments": ["shepard", "ghost-symmetric"]}))
    setup = study.prepare(scene, "wendland-c2", 0.1, 0.05)
    for treatment in ("shepard", "ghost-symmetric"):
        M, _ = stability.operator_matrix(setup, treatment, "laplacian/morris")
        dense, sparse = stability.spectrum(M), stability.spectrum(M, dense_max=0)
        assert dense["method"].startswith("dense") and sparse["method"].startswith("arpack")
        for key in ("spectral_radius", "dt_max", "min_abs"):
            assert sparse[key] == pytest.approx(dense[key], rel=1e-6), (treatment, key)
        for key in ("n_right", "n_null", "symmetric"):
            assert sparse[key] == dense[key], (treatment, key)
        assert dense["abscissa"] >= dense["max_real"] - 1e-9 * dense["spectral_radius"]


def test_a_matrix_with_a_nan_is_a_failed_row():
    M = sp.csr_matrix(np.array([[1.0, np.nan, 0], [0, 1.0, 0], [0, 0, 1.0]]))
    assert stability.spectrum(M)["status"].startswith("failed: the matrix has non-finite")


def test_nothing_is_computed_unless_a_scene_asks(make_scene_dict, monkeypatch, tmp_path):
    calls = []
    monkeypatch.setattr(stability, "spectrum", lambda *a, **k: calls.append(1))
    result = sv.run(sv.scene_from_dict(make_scene_dict(
        study={"operators": ["laplacian/morris"], "treatments": ["truncation"]})))
    assert result.stability.empty and result.heat.empty and not calls
    sv.write_report(result, tmp_path, figures=False)
    assert not (tmp_path / "stability.csv").exists()
    assert "## Stability" not in (tmp_path / "report.md").read_text()


def test_stability_csv_and_the_report_section(make_scene_dict, tmp_path):
    scene = sv.scene_from_dict(make_scene_dict(
        study={"operators": ["laplacian/morris"], "treatments": ["truncation", "shepard"],
               "stability": ["laplacian/morris", "divgrad/difference"]}))
    result = sv.run(scene)
    sv.write_report(result, tmp_path, figures=False)
    table = pd.read_csv(tmp_path / "stability.csv")
    for c in ("scene", "kernel", "operator", "variant", "treatment", "level", "h", "eps", "n",
              "max_real", "spectral_radius", "n_right", "method"):
        assert c in table, c
    assert len(table) == 2 * 2 * len(scene.levels)     # targets x treatments x resolutions
    assert (table.status == "ok").all()
    assert (table.heat == "-").all()
    assert not (tmp_path / "heat.csv").exists()
    text = (tmp_path / "report.md").read_text()
    assert "## Stability" in text and "### Spectra" in text and "### Heat runs" not in text


def test_stability_h_limits_the_spectra_to_its_levels(make_scene_dict):
    """``[study] stability_h`` names the levels whose spectra are computed: the coarse one
    here, and the operators still run on every level."""
    scene = sv.scene_from_dict(make_scene_dict(
        study={"operators": ["laplacian/morris"], "treatments": ["truncation"],
               "stability": ["laplacian/morris"], "stability_h": [0.1]}))
    result = sv.run(scene)
    assert sorted(set(result.stability.h)) == [0.1]
    assert sorted(set(result.results.h)) == [0.05, 0.1]


@pytest.mark.parametrize("study, message", [
    ({"stability": ["laplacian/morris"], "stability_h": [0.07]},
     r"study.stability_h\[0\]: 0.07 is not an h of the scene \(h = 0.1, 0.05\)"),
    ({"stability": ["laplacian/morris"], "stability_h": ["0.1"]},
     r"study.stability_h\[0\]: expected a number"),
    ({"stability": ["laplacian/morris"], "stability_h": [0.1, 0.1]},
     r"study.stability_h\[1\]: .* is given twice"),
    ({"stability_h": [0.1]}, r"study.stability_h: names the levels of the spectra"),
])
def test_bad_stability_h_is_a_one_line_error(make_scene_dict, study, message):
    with pytest.raises(SceneError, match=message):
        sv.scene_from_dict(make_scene_dict(study=study))


@pytest.mark.parametrize("value, message", [
    (["gradient/standard"], r"study.stability\[0\]: 'gradient/standard' is no stability"),
    (["laplacian/nope"], r"study.stability\[0\]: unknown operator 'laplacian/nope'"),
    (["divgrad"], r"study.stability\[0\]: 'divgrad' is no stability target"),
    ([1], r"study.stability\[0\]: expected a string"),
    (["laplacian/morris", "laplacian/morris"], r"study.stability\[1\]: .* is given twice"),
    ("laplacian/morris", r"study.stability: expected list"),
])
def test_bad_stability_entries_are_one_line_errors(make_scene_dict, value, message):
    with pytest.raises(SceneError, match=message):
        sv.scene_from_dict(make_scene_dict(study={"stability": value}))


@pytest.mark.parametrize("heat_table, message", [
    ({"exact": EXACT, "time": 0.1, "neumann": {"right": "1"}, "dirichlet": {"left": EXACT}},
     "walls of more than one kind need a ghost rule per wall"),
    ({"exact": "exp(-x)", "time": 0.1}, "needs 'exact', a solution in x and t"),
    ({"exact": EXACT}, "a heat problem needs a positive 'time'"),
    ({"exact": EXACT, "time": 0.1, "bogus": 1}, r"study.heat.bogus: unknown key"),
    # 1e9 ran on for hours: ~1e14 explicit steps, all of them past the steady state
    ({"exact": EXACT, "time": 1e9}, "past the steady state"),
])
def test_bad_heat_problems_are_one_line_errors(make_scene_dict, heat_table, message):
    with pytest.raises(SceneError, match=message):
        sv.scene_from_dict(make_scene_dict(
            study={"stability": ["laplacian/morris"], "heat": heat_table}))


def test_a_heat_problem_needs_a_laplacian_to_step(make_scene_dict):
    with pytest.raises(SceneError, match="study.heat: steps a Laplacian"):
        sv.scene_from_dict(make_scene_dict(
            study={"stability": ["divgrad/difference"], "heat": {"exact": EXACT, "time": 1}}))


@pytest.mark.parametrize("treatment, null", [("truncation", 1), ("shepard", 1),
                                             ("ghost-symmetric", 1), ("ghost-constant", 0),
                                             ("ghost-antisymmetric", 0)])
def test_the_morris_laplacian_of_every_treatment_is_stable(make_scene_dict, treatment, null):
    """docs/theory.md §10.1, measured by the harness on a jittered square with corners."""
    scene = sv.scene_from_dict(make_scene_dict(
        2, discretization={"h": [0.1, 0.05], "h_over_eps": 2.2, "lattice": "jittered",
                           "jitter": 0.3, "seed": 4},
        study={"treatments": [treatment]}))
    setup = study.prepare(scene, "wendland-c2", 0.1, scene.levels[0].eps)
    M, _ = stability.operator_matrix(setup, treatment, "laplacian/morris")
    r = stability.spectrum(M)
    assert r["status"] == "ok" and r["n_right"] == 0 and r["n_null"] == null
    assert r["symmetric"] == (treatment != "shepard")


def test_div_grad_has_the_alternating_null_modes_on_a_periodic_lattice(make_scene_dict):
    """§10.3: 2^d = 4 null vectors in 2-D, for every gradient form; the Morris Laplacian 1."""
    scene = sv.scene_from_dict(make_scene_dict(
        2, domain={"kind": "rectangle", "bounds": [[0.0, 1.0], [0.0, 1.0]], "periodic": True},
        field={"u": "sin(2*pi*x)*cos(2*pi*y)"},
        discretization={"h": [1 / 6, 1 / 12], "h_over_eps": 2.0},
        study={"treatments": ["none"]}))
    setup = study.prepare(scene, "wendland-c2", 1 / 6, 1 / 12)
    for target, null in (("divgrad/difference", 4), ("divgrad/standard", 4),
                         ("divgrad/corrected", 4), ("laplacian/morris", 1)):
        M, _ = stability.operator_matrix(setup, "none", target)
        assert stability.spectrum(M)["n_null"] == null, target


def test_the_explicit_limit_is_one_over_kappa0(make_scene_dict):
    """§10.2: dt_max / h^2 -> 1/kappa0 (wendland-c4 in 1-D: kappa0 = 7/2) at a large ratio."""
    scene = sv.scene_from_dict(make_scene_dict(
        domain={"kind": "interval", "bounds": [0.0, 1.0], "periodic": True},
        field={"u": "sin(2*pi*x)"}, study={"treatments": ["none"]},
        discretization={"h": [0.05, 0.025], "h_over_eps": 8.0, "kernels": ["wendland-c4"]}))
    setup = study.prepare(scene, "wendland-c4", 0.05, 0.05 / 8)
    row = stability.spectrum_row(setup, 0.05, "none", "laplacian/morris", False)
    assert row["dt_max_h2"] == pytest.approx(2.0 / 7.0, rel=1e-3)


def test_a_spectrum_that_did_not_converge_is_no_claim_of_stability():
    """No heat runs and an eigensolver that stopped short at one level: ``undecided``, not
    ``stable``; the same rows converged are ``stable``."""
    case = {"scene": "s", "kernel": "wendland-c4", "operator": "laplacian", "variant": "morris",
            "treatment": "shepard", "level": "discrete", "path": "fixed-ratio", "status": "ok",
            "n_right": 0, "max_real": -1e-3, "dt_max_h2": 0.1, "n_null": 0}
    rows = pd.DataFrame([case | {"h": 0.1, "converged": True},
                         case | {"h": 0.05, "converged": False}])
    assert stability.verdicts(rows, pd.DataFrame()).verdict.tolist() == ["undecided"]
    rows["converged"] = True
    assert stability.verdicts(rows, pd.DataFrame()).verdict.tolist() == ["stable"]


def test_spectra_and_heat_runs_on_the_process_pool_equal_serial(make_scene_dict):
    """study.run maps the stability tasks on its executor: the same tables as in this process
    (the wall times aside)."""
    scene = _heat_scene(make_scene_dict, ["ghost-antisymmetric", "shepard"], h=(0.1, 0.05))
    serial, pooled = sv.run(scene), sv.run(scene, executor="processes")
    for a, b in ((serial.stability, pooled.stability), (serial.heat, pooled.heat)):
        assert len(a) and list(a.columns) == list(b.columns)
        timed = [c for c in a.columns if c.endswith("seconds")]
        pd.testing.assert_frame_equal(a.drop(columns=timed), b.drop(columns=timed))


def test_a_fixed_h_path_is_judged_over_eps():
    """hard/thin-channel and hard/curved-wall refine eps at one h: the heat error's sequence is
    taken over eps (once, over the equal h, it crashed the report)."""
    case = {"scene": "s", "kernel": "wendland-c4", "operator": "laplacian", "variant": "morris",
            "treatment": "shepard", "level": "discrete", "path": "fixed-h", "h": 0.06}
    eps = [0.02, 0.01, 0.005]
    spec = pd.DataFrame([case | {"eps": e, "status": "ok", "n_right": 0, "max_real": -1.0,
                                 "dt_max_h2": 0.1, "n_null": 0, "converged": True} for e in eps])
    err = [0.3 + 2.0 * e**2 for e in eps]             # the continuous operator's error at this h
    runs = pd.DataFrame([case | {"eps": e, "scheme": "crank-nicolson", "unstable": False,
                                 "err_T_all": x, "ref_err_T_all": 1e-9} for e, x in zip(eps, err)])
    v = stability.verdicts(spec, runs).iloc[0]
    assert v.verdict == "inconsistent" and v.err_T == pytest.approx(err[-1])
    assert stability.verdicts(spec, runs.iloc[:0]).verdict.tolist() == ["stable"]  # no runs


def test_heat_with_one_kind_of_data_per_wall_is_refused_in_one_line(make_scene_dict):
    """Per-wall conditions ([field] boundary as a table) are taken by the spectra, not yet by
    the heat runs: one line, not a TypeError's text."""
    d = make_scene_dict(study={"stability": ["laplacian/morris"],
                               "heat": {"exact": EXACT, "time": 0.1}})
    d["field"]["boundary"] = {"default": "dirichlet", "x+": "neumann"}
    with pytest.raises(SceneError, match="one kind of wall data on every wall"):
        sv.scene_from_dict(d)


def test_eigenvalue_condition_numbers_match_lapack():
    """stability.condition (inverse iteration on one sparse LU) against the left and right
    eigenvectors of LAPACK's geev, on a non-normal matrix with real and complex eigenvalues."""
    import scipy.linalg as la
    rng = np.random.default_rng(5)
    A = np.diag(-np.arange(1.0, 21.0)) + np.triu(rng.standard_normal((20, 20)), 1) * 3.0
    A[0, 1], A[1, 0] = 4.0, -4.0                         # one complex pair
    lam, left, right = la.eig(A, left=True, right=True)
    kappa = (np.linalg.norm(left, axis=0) * np.linalg.norm(right, axis=0)
             / np.abs(np.sum(left.conj() * right, axis=0)))
    assert kappa.max() > 10.0                             # non-normal enough to matter
    for i in range(len(lam)):
        got = stability.condition(sp.csr_matrix(A), lam[i])
        assert got == pytest.approx(kappa[i], rel=1e-6), (lam[i], got, kappa[i])


def test_a_defective_eigenvalue_is_no_evidence_of_growth():
    """docs/theory.md §10.5: a 4 x 4 nilpotent Jordan block inside a stable matrix (turned by an
    orthogonal similarity) is computed with a positive real part far above RIGHT_TOL rho, and
    a condition number that puts it inside its error bound: not resolved, and the case is
    ``undecided``, not ``unstable``; the same matrix with the block's eigenvalue moved to +1e-2
    (well conditioned) is resolved."""
    n = 40
    rng = np.random.default_rng(1)
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))

    def turned(top):
        A = np.diag(np.r_[-np.arange(1.0, n - 3), np.full(4, top)])
        for k in range(3):
            A[n - 4 + k, n - 3 + k] = 10.0 if top == 0.0 else 0.0
        return sp.csr_matrix(Q @ A @ Q.T)

    defective = stability.spectrum(turned(0.0))
    assert defective["n_right"] >= 1 and defective["max_real"] > 10 * stability.RIGHT_TOL * 36
    assert not defective["right_resolved"] and defective["right_cond"] > 1e8
    genuine = stability.spectrum(turned(1e-2))
    assert genuine["right_resolved"] and genuine["right_cond"] < 10.0
    case = {"scene": "s", "kernel": "wendland-c4", "operator": "divgrad",
            "variant": "difference", "treatment": "t", "level": "discrete",
            "path": "fixed-ratio", "h": 0.1, "status": "ok", "dt_max_h2": 0.0, "n_null": 0,
            "converged": True}
    rows = pd.DataFrame([case | {k: defective[k] for k in ("n_right", "max_real",
                                                            "right_resolved")}])
    assert stability.verdicts(rows, pd.DataFrame()).verdict.tolist() == ["undecided"]
    rows["right_resolved"] = True
    assert stability.verdicts(rows, pd.DataFrame()).verdict.tolist() == ["unstable"]


def test_the_thin_channel_growth_is_resolved():
    """docs/theory.md §10.5: on hard/thin-channel's finest level (80 particles, both walls in
    every support) div grad/difference with the even mirror has positive real eigenvalues of
    ~3e-6 rho whose condition number is O(1): a resolved growth, so ``unstable`` stands."""
    from sphverify import library
    scene = sv.load_scene(library.scene_file("hard/thin-channel"))
    level = scene.levels[-1]
    setup = study.prepare(scene, scene.kernels[0], level.h, level.eps)
    M, _ = stability.operator_matrix(setup, "ghost-symmetric", "divgrad/difference")
    out = stability.spectrum(M)
    rho = out["spectral_radius"]
    assert 1e-6 * rho < out["max_real"] < 1e-5 * rho
    assert out["right_resolved"] and out["right_cond"] < 10.0


def test_spectra_and_heat_runs_are_kept_in_the_task_cache_and_reused_as_they_were(
        make_scene_dict, tmp_path, monkeypatch):
    scene = _heat_scene(make_scene_dict, ["truncation", "ghost-antisymmetric"], h=(0.1, 0.05))
    first = sv.run(scene, cache=tmp_path)
    assert len(first.stability) == 2 * 2 and len(first.heat) > 0

    def refused(task):
        raise AssertionError("a cached stability task ran again")

    monkeypatch.setattr(stability, "run_task", refused)
    again = sv.run(scene, cache=tmp_path)
    pd.testing.assert_frame_equal(again.stability, first.stability)
    pd.testing.assert_frame_equal(again.heat, first.heat)
    changed = _heat_scene(make_scene_dict, ["truncation", "ghost-antisymmetric"], h=(0.1, 0.05),
                          time=0.05)             # another heat problem: not the cached rows
    with pytest.raises(AssertionError, match="cached stability task ran again"):
        sv.run(changed, cache=tmp_path)
