"""The timing columns of a result row: set-up, assembly and evaluation apart, the evaluation
time the median of repeats (no one-off cost of a first call in it)."""

from __future__ import annotations

import time

import pytest

import sphverify as sv
from sphverify import study


def _clock(monkeypatch, durations: list[float], calls: list[int]):
    """A fake perf_counter: call k of ``fn`` lasts durations[k] seconds."""
    now = [0.0]
    monkeypatch.setattr(time, "perf_counter", lambda: now[0])

    def fn():
        now[0] += durations[len(calls)]
        calls.append(1)
    return fn


def test_median_leaves_out_a_slow_first_call(monkeypatch):
    calls: list[int] = []
    fn = _clock(monkeypatch, [0.1, 0.01, 0.01, 9.0], calls)
    assert study.median_seconds(fn) == pytest.approx(0.01)      # 3 calls by default
    assert len(calls) == 3
    calls.clear()
    fn = _clock(monkeypatch, [0.3, 0.01, 0.01, 0.02, 0.01, 9.0], calls)
    assert study.median_seconds(fn, repeats=5, budget=0.5) == pytest.approx(0.01)
    assert len(calls) == 5


def test_median_stops_at_the_budget_and_makes_one_call_at_least(monkeypatch):
    calls: list[int] = []
    fn = _clock(monkeypatch, [0.2, 0.4, 5.0], calls)
    assert study.median_seconds(fn, budget=0.5) == pytest.approx(0.3)
    assert len(calls) == 2
    calls.clear()
    fn = _clock(monkeypatch, [2.0, 5.0], calls)
    assert study.median_seconds(fn, budget=0.5) == pytest.approx(2.0)
    assert len(calls) == 1


def test_rows_carry_setup_assembly_and_evaluation_apart(make_scene_dict):
    res = sv.run(sv.scene_from_dict(make_scene_dict(
        study={"operators": ["laplacian/morris"], "treatments": ["truncation", "shepard"]}))
    ).results
    for c in study.TIMINGS:
        assert (res[c] > 0).all(), c
    assert res.time_s.to_numpy() == pytest.approx(
        (res.setup_s + res.assembly_s + res.eval_s).to_numpy(), rel=1e-12)
    # one set-up per level, shared by the treatments of that level
    assert (res.groupby("h").setup_s.nunique() == 1).all()


@pytest.mark.parametrize("role, repeats", [("main", 3), ("companion", 1), ("map", 1)])
def test_only_a_main_row_times_its_evaluation_by_repeats(make_scene_dict, monkeypatch, role,
                                                         repeats):
    """A companion or a map cell is evidence for a verdict, never a point of the
    work-precision figures or the cost table: its one evaluation is its time."""
    from sphverify.study import measure

    asked = []

    def median(fn, repeats=3, budget=0.25):
        asked.append(repeats)
        fn()
        return 1.0

    monkeypatch.setattr(measure, "median_seconds", median)
    scene = make_scene_dict(study={"operators": ["laplacian/morris"],
                                   "treatments": ["truncation", "shepard"]})
    rows = measure.run_task({"scene": scene, "kernel": scene["discretization"]["kernels"][0],
                             "level": "discrete", "resolution": 0, "role": role})
    assert len(rows) == 2 and asked == [repeats] * 2
    assert all(r["role"] == role and r["eval_s"] == 1.0 for r in rows)
