"""The study runner: model only what a scene needs, one search per particle set, determinism,
executors, and the results/orders contract (README.md)."""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from unittest import mock

import numpy as np
import pandas as pd
import pytest

import sphverify as sv
import sphverify.boundary.context
import sphverify.neighbors
import sphverify.study
from sphverify import boundary, operators, study
from sphverify.fields import AnalyticField
from sphverify.kernels import get_kernel
from sphverify.study import TIMINGS

RESULT_COLUMNS = ["scene", "dim", "kernel", "operator", "variant", "treatment", "level", "h",
                  "eps", "n_particles", "err_linf_band", "err_l2_band", "err_linf_interior",
                  "err_l2_interior", "err_linf_all", "err_l2_all", "ref_err", "time_s", "status"]
ORDER_COLUMNS = ["scene", "kernel", "operator", "variant", "treatment", "level", "region", "norm",
                 "order", "order_stderr", "verdict", "predicted"]
THREE_OPS = ["interpolation", "gradient/standard", "laplacian/morris"]


@pytest.fixture
def user_treatment():
    """A user treatment without ghosts (Shepard under another name), removed afterwards."""
    name = "test-user-shepard"
    assert name not in boundary.TREATMENTS
    t = sv.register_treatment(boundary.Treatment(name, "test copy of shepard",
                                                 renormalise="discrete"))
    yield t
    boundary.TREATMENTS.pop(name, None)


def _count_searches(d: dict) -> tuple[mock.Mock, sv.Study]:
    with mock.patch.object(sphverify.neighbors, "search",
                           wraps=sphverify.neighbors.search) as spy:
        result = sv.run(sv.scene_from_dict(d))
    return spy, result


def test_one_search_per_level_without_images(make_scene_dict, user_treatment):
    """Walls, no ghosts, 3 treatments x 3 operators: one search (fluid-fluid) per level."""
    d = make_scene_dict(study={"operators": THREE_OPS,
                               "treatments": ["truncation", "shepard", user_treatment.name]})
    spy, result = _count_searches(d)
    assert spy.call_count == 2                                 # 2 levels x 1 set
    for call, h in zip(spy.call_args_list, (0.1, 0.05), strict=True):
        x, y, radius = call.args[:3]
        assert x is y
        assert radius == pytest.approx(get_kernel("wendland-c2").support(h), rel=1e-15)
    assert len(result.results) == 2 * 3 * 3
    # the user treatment is the Shepard treatment under another name: the same numbers
    res = result.results.set_index(["operator", "variant", "h"])
    cols = ["err_linf_band", "err_l2_all"]
    np.testing.assert_allclose(res[res.treatment == user_treatment.name][cols].to_numpy(),
                               res[res.treatment == "shepard"][cols].to_numpy(), rtol=0, atol=0)


def test_two_searches_per_level_with_ghosts(make_scene_dict):
    d = make_scene_dict(discretization={"kernels": ["wendland-c2", "cubic"]},
                        study={"operators": THREE_OPS,
                               "treatments": ["truncation", "shepard", "ghost-antisymmetric"]})
    spy, _ = _count_searches(d)
    assert spy.call_count == 2 * 2 * 2                         # kernels x levels x 2 sets
    calls = spy.call_args_list
    for fluid, images in zip(calls[0::2], calls[1::2], strict=True):
        assert fluid.args[0] is fluid.args[1]
        assert images.args[0] is fluid.args[0]
        assert 0 < len(images.args[1]) < len(fluid.args[0])


@pytest.mark.parametrize("periodic,treatments", [
    ([True, False], ["truncation", "shepard", "ghost-symmetric"]),
    ([True, False], ["truncation", "shepard", "test-user-shepard"]),
    ([True, True], ["none"])])
def test_two_searches_per_level_with_periodic_images(make_scene_dict, user_treatment, periodic,
                                                     treatments):
    d = make_scene_dict(2, domain={"periodic": periodic},
                        field={"u": "sin(2*pi*x)*cos(2*pi*y)"},
                        discretization={"h": [0.1, 0.07], "h_over_eps": 2.0},
                        study={"operators": THREE_OPS, "treatments": treatments})
    spy, result = _count_searches(d)
    assert spy.call_count == 2 * 2
    assert (result.results.status == "ok").all()


def _wrap_registry(monkeypatch) -> dict:
    """Replace every OPERATORS entry by a copy whose build is a Mock wrapping the original."""
    spies = {}
    for key, form in list(operators.OPERATORS.items()):
        spies[key] = mock.Mock(wraps=form.build)
        monkeypatch.setitem(operators.OPERATORS, key, dataclasses.replace(form, build=spies[key]))
    return spies


def test_gradient_scene_never_assembles_the_laplacian(make_scene_dict, monkeypatch):
    spies = _wrap_registry(monkeypatch)
    d = make_scene_dict(study={"operators": ["gradient/standard"],
                               "treatments": ["truncation", "ghost-antisymmetric"]})
    sv.run(sv.scene_from_dict(d))
    assert spies[("laplacian", "morris")].call_count == 0
    called = {k for k, s in spies.items() if s.call_count}
    assert called == {("gradient", "standard")}
    assert spies[("gradient", "standard")].call_count == 2 * 2   # treatments x levels


def test_laplacian_scene_assembles_it_once_per_treatment_and_level(make_scene_dict, monkeypatch):
    spies = _wrap_registry(monkeypatch)
    d = make_scene_dict(study={"operators": ["laplacian"],
                               "treatments": ["truncation", "shepard", "ghost-constant"]})
    sv.run(sv.scene_from_dict(d))
    assert spies[("laplacian", "morris")].call_count == 3 * 2
    assert spies[("laplacian", "cleary")].call_count == 0      # vector form, scalar-only scene
    assert spies[("gradient", "standard")].call_count == 0


def _count_images(d: dict) -> tuple[mock.Mock, list]:
    returned, original = [], sphverify.boundary.context.images

    def record(*args, **kwargs):
        returned.append(original(*args, **kwargs))
        return returned[-1]

    with mock.patch.object(sphverify.boundary.context, "images", side_effect=record) as spy:
        sv.run(sv.scene_from_dict(d))
    return spy, returned


def test_truncation_builds_no_images(make_scene_dict):
    d = make_scene_dict(2, study={"operators": THREE_OPS, "treatments": ["truncation", "shepard"]})
    spy, _ = _count_images(d)
    assert spy.call_count == 0


def test_ghost_treatment_builds_images_once_per_level(make_scene_dict):
    d = make_scene_dict(study={"operators": THREE_OPS,
                               "treatments": ["truncation", "ghost-constant",
                                              "ghost-antisymmetric"]})
    spy, images = _count_images(d)
    assert spy.call_count == 2
    assert all(c.kwargs["walls"] for c in spy.call_args_list)
    assert all(img.wall_mask().all() and img.n > 0 for img in images)


def test_periodic_truncation_builds_periodic_images_but_no_ghosts(make_scene_dict):
    d = make_scene_dict(2, domain={"periodic": [True, False]}, field={"u": "sin(2*pi*x) + y"},
                        study={"operators": ["gradient/standard"], "treatments": ["truncation"]})
    spy, images = _count_images(d)
    assert spy.call_count == 2
    assert all(c.kwargs["walls"] is False for c in spy.call_args_list)
    assert all(img.n > 0 and not img.wall_mask().any() for img in images)


# --- determinism and executors ----------------------------------------------------------------
def _jittered_scene(make_scene_dict, seed: int = 11) -> sv.Scene:
    return sv.scene_from_dict(make_scene_dict(
        2, domain={"bounds": [[0.0, 1.0], [0.0, 0.5]], "periodic": [True, False]},
        field={"u": "sin(2*pi*x) + cos(3*y)", "v": ["cos(2*pi*x) + y", "sin(2*pi*x)*y"]},
        discretization={"kernels": ["wendland-c2"], "h": [0.1, 0.05],
                        "h_over_eps": 2.3, "lattice": "jittered", "seed": seed},
        study={"operators": ["gradient/corrected", "divergence/difference", "laplacian"],
               "treatments": ["truncation", "ghost-antisymmetric"]}))


@pytest.fixture(scope="module")
def serial_study(make_scene_dict):
    return sv.run(_jittered_scene(make_scene_dict))


def _strip(df: pd.DataFrame) -> pd.DataFrame:
    return df.drop(columns=list(TIMINGS)).reset_index(drop=True)


def test_same_scene_same_numbers(make_scene_dict, serial_study):
    again = sv.run(_jittered_scene(make_scene_dict))
    pd.testing.assert_frame_equal(_strip(serial_study.results), _strip(again.results))
    pd.testing.assert_frame_equal(serial_study.orders, again.orders)


def test_seed_is_explicit_in_the_particles(make_scene_dict, serial_study):
    """The jittered set depends on the scene's seed only: same seed, same set; other seed, other."""
    scene = _jittered_scene(make_scene_dict)
    lv = scene.levels[0]
    a = study.prepare(scene, "wendland-c2", lv.h, lv.eps).x
    b = study.prepare(scene, "wendland-c2", lv.h, lv.eps).x
    c = study.prepare(_jittered_scene(make_scene_dict, seed=12), "wendland-c2", lv.h, lv.eps).x
    np.testing.assert_array_equal(a, b)
    assert a.shape == c.shape and np.abs(a - c).max() > 0.1 * lv.eps
    n = serial_study.results.n_particles.iloc[0]
    assert n == len(a)


def test_results_and_orders_follow_the_contract(serial_study):
    res, orders = serial_study.results, serial_study.orders
    assert set(RESULT_COLUMNS) <= set(res.columns)
    assert set(ORDER_COLUMNS) <= set(orders.columns)
    # one row per kernel x level x treatment x operator; "laplacian" expands to morris (on u)
    # and cleary (on the vector field v)
    ops = set(zip(res.operator, res.variant, strict=True))
    assert ops == {("gradient", "corrected"), ("divergence", "difference"),
                   ("laplacian", "morris"), ("laplacian", "cleary")}
    assert len(res) == 1 * 2 * 2 * 4
    assert set(res.level) == {"discrete"} and (res.status == "ok").all()
    assert set(orders.region) <= {"band", "interior", "all"}
    assert set(orders.norm) == {"linf", "l2"}
    # eps is the spacing actually used (L / round(L / eps) on each axis)
    for h, eps in zip(res.h, res.eps, strict=True):
        want = max(1.0 / round(1.0 / (h / 2.3)), 0.5 / round(0.5 / (h / 2.3)))
        assert eps == pytest.approx(want, rel=1e-12)


def test_reported_errors_are_those_of_the_operator_matrix(make_scene_dict, evaluate):
    """The numbers in results come from the same operator as study.affine's matrix M u + c:
    recompute one row's errors from M (rtol 1e-10)."""
    d = make_scene_dict(discretization={"lattice": "jittered", "seed": 4},
                        study={"operators": ["gradient/difference", "laplacian"],
                               "treatments": ["ghost-antisymmetric"]})
    scene = sv.scene_from_dict(d)
    res = sv.run(scene).results
    u = AnalyticField.from_text(d["field"]["u"], 1)
    lv = scene.levels[1]
    s = study.prepare(scene, "wendland-c2", lv.h, lv.eps)
    for op, var, exact in (("gradient", "difference", u.gradient(s.x)[:, 0, :]),
                           ("laplacian", "morris", u.laplacian(s.x))):
        err = np.abs(evaluate(s, "ghost-antisymmetric", op, var, u) - exact)[:, 0]
        row = res[(res.operator == op) & (res.h == lv.h)].iloc[0]
        np.testing.assert_allclose([row.err_linf_band, row.err_linf_interior, row.err_linf_all],
                                   [err[s.band].max(), err[~s.band].max(), err.max()],
                                   rtol=1e-10, atol=0)
        np.testing.assert_allclose(row.err_l2_all, np.sqrt(np.sum(s.volume * err**2)),
                                   rtol=1e-10, atol=0)
        assert row.n_particles == len(s.x)


def test_processes_equal_serial(make_scene_dict, serial_study):
    parallel = sv.run(_jittered_scene(make_scene_dict), executor="processes")
    pd.testing.assert_frame_equal(_strip(serial_study.results), _strip(parallel.results))
    pd.testing.assert_frame_equal(serial_study.orders, parallel.orders)


@pytest.mark.slow   # ~5-10 s: the spawned child imports numba, scipy, sympy afresh
def test_spawned_process_executor_equals_serial(make_scene_dict, serial_study):
    """Any Executor works: a spawn-context process pool (not forked) gives the serial numbers."""
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=1, mp_context=ctx) as pool:
        parallel = sv.run(_jittered_scene(make_scene_dict), executor=pool)
    pd.testing.assert_frame_equal(_strip(serial_study.results), _strip(parallel.results))
    pd.testing.assert_frame_equal(serial_study.orders, parallel.orders)


def test_a_numerical_failure_is_a_failed_row_not_a_traceback(monkeypatch):
    """A singular Bonet-Lok moment matrix (forced here) fails its rows, the rest runs on, and
    the orders table reports the failed case as no-data rather than dropping it."""
    from sphverify import operators

    key = ("gradient", "corrected")
    form = operators.OPERATORS[key]

    def singular(blocks, dim, x):
        raise np.linalg.LinAlgError("Singular matrix")

    monkeypatch.setitem(operators.OPERATORS, key, dataclasses.replace(form, build=singular))
    scene = sv.scene_from_dict({
        "name": "f", "dim": 1, "domain": {"kind": "interval", "bounds": [0.0, 1.0]},
        "field": {"kind": "analytic", "u": "exp(x)"},
        "discretization": {"kernels": ["cubic"], "h": [0.1, 0.05, 0.025], "h_over_eps": 2.5},
        "study": {"operators": ["gradient/corrected", "interpolation"],
                  "treatments": ["shepard"]}})
    study = sv.run(scene)
    r = study.results
    failed = r[r.variant == "corrected"]
    assert (failed.status == "failed: Singular matrix").all() and failed.err_linf_all.isna().all()
    assert (r[r.operator == "interpolation"].status == "ok").all()
    o = study.orders
    assert (o[o.variant == "corrected"].verdict == "no-data").all()
    assert (o[o.operator == "interpolation"].verdict != "no-data").all()


def test_the_worker_environment_is_set_for_the_pool_and_taken_back(monkeypatch):
    """Spawned workers start without numpy's huge-page advice and with glibc keeping freed
    memory (allocator.WORKER_ENVIRONMENT); a value the user set is kept, and the parent's
    environment is as before once the pool is gone."""
    from sphverify.study import sweep

    monkeypatch.delenv("NUMPY_MADVISE_HUGEPAGE", raising=False)
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "12345")
    monkeypatch.delenv("MALLOC_MMAP_THRESHOLD_", raising=False)
    with sweep._mapper("processes", 1, None):
        assert os.environ["NUMPY_MADVISE_HUGEPAGE"] == "0"
        assert os.environ["MALLOC_MMAP_THRESHOLD_"] == str(2**31 - 1)   # glibc: above any array
        assert os.environ["MALLOC_TRIM_THRESHOLD_"] == "12345"
    assert "NUMPY_MADVISE_HUGEPAGE" not in os.environ
    assert "MALLOC_MMAP_THRESHOLD_" not in os.environ
    assert os.environ["MALLOC_TRIM_THRESHOLD_"] == "12345"
