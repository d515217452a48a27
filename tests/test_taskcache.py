"""Resumable, cached sweeps: a task's rows are kept under a content hash of what they depend on;
a re-run reuses them, an edit reruns exactly the tasks it touches, a damaged entry is measured
again, and a sweep killed with -9 half way resumes with no row lost and none twice."""

from __future__ import annotations

import copy
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import sphverify as sv
from sphverify import provenance, study, taskcache

ROOT = Path(__file__).resolve().parent.parent


def _keys(scene_dict: dict, version: dict | None = None) -> dict[tuple, str]:
    """(kernel, h, level) -> key of every main task of the scene."""
    sc = sv.scene_from_dict(scene_dict)
    version = version or taskcache.code_version(provenance.code_hash())
    return {(t["kernel"], sc.levels[t["resolution"]].h, t["level"]): taskcache.key(sc, t, version)
            for t in study.tasks(sc)}


@pytest.fixture
def base(make_scene_dict):
    """Two kernels, three levels; consistent cases only, so no companion round: six tasks."""
    return make_scene_dict(discretization={"kernels": ["wendland-c2", "cubic"],
                                           "h": [0.1, 0.05, 0.025]},
                           study={"operators": ["gradient/corrected"], "treatments": ["shepard"]})


def test_description_and_name_change_no_key(base):
    before = _keys(base)
    edited = copy.deepcopy(base) | {"name": "renamed", "description": "another text"}
    assert _keys(edited) == before


def test_a_new_level_or_kernel_adds_keys_and_keeps_the_others(base):
    before = _keys(base)
    more = copy.deepcopy(base)
    more["discretization"]["h"] = [0.2, 0.1, 0.05, 0.025]
    more["discretization"]["kernels"] = ["wendland-c2", "cubic", "quintic"]
    after = _keys(more)
    assert {k: after[k] for k in before} == before
    assert len(after) == 4 * 3 and len(set(after.values())) == len(after)


@pytest.mark.parametrize("section, change", [
    ("field", {"u": "exp(0.8*x)"}),
    ("domain", {"bounds": [0.0, 1.5]}),
    ("study", {"treatments": ["truncation", "shepard"]}),
    ("study", {"operators": ["gradient/standard", "laplacian/morris"]}),
    ("discretization", {"h_over_eps": 2.5}),
])
def test_a_change_of_what_a_task_reads_changes_every_key(base, section, change):
    changed = copy.deepcopy(base)
    changed[section] |= change
    assert set(_keys(changed).values()).isdisjoint(_keys(base).values())


def test_the_code_version_and_the_plugins_are_in_the_key(base):
    version = taskcache.code_version(provenance.code_hash())
    other_code = taskcache.code_version("0.1.0+000000000000")
    with_plugin = taskcache.code_version(provenance.code_hash(), {"my_walls": "ab" * 32})
    edited_plugin = taskcache.code_version(provenance.code_hash(), {"my_walls": "cd" * 32})
    keys = [set(_keys(base, v).values()) for v in (version, other_code, with_plugin,
                                                   edited_plugin)]
    assert all(a.isdisjoint(b) for i, a in enumerate(keys) for b in keys[i + 1:])
    assert version["libraries"]["numpy"] == np.__version__


def test_rows_round_trip_exactly_and_a_damaged_entry_is_measured_again(tmp_path, capsys):
    rows = [{"scene": "s", "n": 3, "err": 0.1 + 0.2, "nan": float("nan"), "ok": True,
             "count": np.int64(7), "status": "ok"}]
    k = "ab" * 32
    assert taskcache.store(tmp_path, k, rows)
    got = taskcache.load(tmp_path, k)
    assert list(got[0]) == list(rows[0])                     # the column order is kept
    assert got[0]["err"] == 0.1 + 0.2 and np.isnan(got[0]["nan"]) and got[0]["count"] == 7
    path = tmp_path / k[:2] / f"{k}.json"
    path.write_text(path.read_text().replace("0.30000000000000004", "0.3"))
    assert taskcache.load(tmp_path, k) is None and not path.exists()
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "damaged (checksum or key mismatch)" in err
    assert taskcache.store(tmp_path, k, [rows[0] | {"status": "failed: x"}]) is False
    assert taskcache.load(tmp_path, k) is None
    assert taskcache.entries(tmp_path) == (0, 0)


def test_a_rerun_reuses_every_task_and_an_edit_reruns_only_what_it_touches(base, tmp_path):
    first = sv.run(sv.scene_from_dict(base), cache=tmp_path)
    assert first.reused == 0 and first.n_tasks == 6
    again = sv.run(sv.scene_from_dict(base), cache=tmp_path)
    assert again.reused == again.n_tasks == first.n_tasks
    pd.testing.assert_frame_equal(first.results, again.results)     # time_s included
    pd.testing.assert_frame_equal(first.orders, again.orders)
    edited = copy.deepcopy(base) | {"description": "edited"}
    relabelled = sv.run(sv.scene_from_dict(edited), cache=tmp_path)
    assert relabelled.reused == first.n_tasks
    assert set(relabelled.results.scene_hash) == {provenance.scene_hash(edited)}
    finer = copy.deepcopy(base)
    finer["discretization"]["h"] = [0.1, 0.05, 0.025, 0.0125]
    grown = sv.run(sv.scene_from_dict(finer), cache=tmp_path)
    assert (grown.n_tasks, grown.reused) == (8, 6)
    fresh = sv.run(sv.scene_from_dict(finer))
    pd.testing.assert_frame_equal(grown.results.drop(columns=list(study.TIMINGS)),
                                  fresh.results.drop(columns=list(study.TIMINGS)))


RESUME = """
name = "resume-2d"
dim = 2
[domain]
kind = "rectangle"
bounds = [[0.0, 1.0], [0.0, 1.0]]
[field]
kind = "analytic"
u = "exp(0.9*x)*cos(0.7*y) + sin(2*x + 0.3*y + 0.3)"
[discretization]
kernels = ["wendland-c2", "wendland-c4"]
h = [0.05, 0.045, 0.04, 0.035, 0.03, 0.025]
h_over_eps = 3.0
[study]
operators = ["gradient/corrected", "laplacian/morris"]
treatments = ["shepard", "ghost-antisymmetric"]
"""


def _sweep(tmp_path: Path, out: str, cache: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "sphverify", "run", str(tmp_path / "resume.toml"), "--out",
         str(tmp_path / out), "--no-figures", "--cache", str(cache), *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": str(ROOT)})


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="POSIX signals")
def test_a_sweep_killed_half_way_resumes_without_losing_or_repeating_a_row(tmp_path):
    (tmp_path / "resume.toml").write_text(RESUME)
    cache = tmp_path / "cache"
    proc = _sweep(tmp_path, "killed", cache)
    deadline = time.monotonic() + 120
    while taskcache.entries(cache / "tasks")[0] < 4 and proc.poll() is None \
            and time.monotonic() < deadline:
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=30)
    kept = taskcache.entries(cache / "tasks")[0]
    assert 4 <= kept < 12, f"the kill came at {kept} of 12 main tasks: not half way"
    assert not (tmp_path / "killed").exists()                 # no report of a killed run

    resumed = _sweep(tmp_path, "resumed", cache)
    out, err = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, err
    assert f"({kept} from the cache)" in out
    whole = _sweep(tmp_path, "whole", tmp_path / "fresh", "--no-cache")
    _, err = whole.communicate(timeout=300)
    assert whole.returncode == 0, err

    a, b = (pd.read_csv(tmp_path / d / "results.csv") for d in ("resumed", "whole"))
    case = ["kernel", "operator", "variant", "treatment", "level", "h", "eps", "role"]
    assert not a.duplicated(case).any() and len(a) == len(b)
    timings = list(study.TIMINGS)
    pd.testing.assert_frame_equal(a.drop(columns=timings), b.drop(columns=timings))
    pd.testing.assert_frame_equal(*(pd.read_csv(tmp_path / d / "orders.csv")
                                    for d in ("resumed", "whole")))


def test_the_cache_command_counts_and_clears_the_tasks(tmp_path, capsys):
    from sphverify.cli import main

    assert taskcache.store(tmp_path / "tasks", "ab" * 32, [{"status": "ok", "x": 1.0}])
    assert main(["cache", "--cache", str(tmp_path)]) == 0
    assert f"1 cached task(s), 0.0 MB, in {tmp_path / 'tasks'}" in capsys.readouterr().out
    assert main(["cache", "--clear", "--cache", str(tmp_path)]) == 0
    assert "removed 1 cached task(s)" in capsys.readouterr().out
    assert taskcache.entries(tmp_path / "tasks") == (0, 0)
