"""Same scene, same numbers: a run on one thread and a run on two write the same tables.

The scene is large enough (1.5e6 neighbour pairs at the finest level) that the threaded loops
are used on two threads. Only the timing column may differ.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pandas as pd

from sphverify.study import TIMINGS

SCENE = """
name = "determinism-1d"
dim = 1
[domain]
kind = "interval"
bounds = [0.0, 1.0]
[field]
kind = "analytic"
u = "exp(0.9*x) + sin(2*x + 0.3)"
[discretization]
kernels = ["wendland-c2"]
h = [0.04, 0.02, 0.01]
eps_exponent = 2.0
eps_coefficient = 2.0
[study]
operators = ["gradient", "laplacian"]
treatments = ["shepard", "ghost-antisymmetric"]
"""


def _run(tmp: Path, threads: int) -> Path:
    out = tmp / f"t{threads}"
    env = dict(os.environ, NUMBA_NUM_THREADS=str(threads))
    subprocess.run([sys.executable, "-m", "sphverify", "run", str(tmp / "scene.toml"), "--out",
                    str(out), "--executor", "serial", "--no-figures", "--no-cache"], check=True,
                   env=env, capture_output=True, text=True)   # no cache: both runs compute
    return out


def test_one_and_two_threads_write_the_same_tables(tmp_path):
    (tmp_path / "scene.toml").write_text(SCENE)
    one, two = _run(tmp_path, 1), _run(tmp_path, 2)
    for name in ("results.csv", "orders.csv"):
        a, b = pd.read_csv(one / name), pd.read_csv(two / name)
        a, b = (t.drop(columns=[c for c in TIMINGS if c in t]) for t in (a, b))
        assert len(a) > 20
        pd.testing.assert_frame_equal(a, b, check_exact=True)


def test_figures_drawn_by_the_pool_are_the_figures_drawn_here(tmp_path, monkeypatch):
    """report.Drawing gives the same PNG bytes whether a spawned pool draws the figures or this
    process does (a kernel x two paths' worth of figures, the pool forced by the threshold)."""
    import sphverify as sv
    from sphverify import report
    from tests.cli_scenes import TINY

    scene = tmp_path / "tiny.toml"
    scene.write_text(TINY.replace('kernels = ["wendland-c2"]',
                                  'kernels = ["wendland-c2", "cubic", "wendland-c4"]'))
    study = sv.run([sv.load_scene(scene)], executor="serial", cache=False)
    folders = {}
    with monkeypatch.context() as m:          # 6 figures on 2 workers
        m.setattr(report, "FIGURES_PER_WORKER", 1)
        m.setattr(os, "cpu_count", lambda: 2)
        folders["pool"] = report.write_report(study, tmp_path / "pool") / "figures"
    monkeypatch.setattr(report, "FIGURES_PER_WORKER", 10**6)   # all of them here
    folders["here"] = report.write_report(study, tmp_path / "here") / "figures"
    pool, here = (sorted(p.name for p in folders[k].iterdir()) for k in ("pool", "here"))
    assert pool == here and len(pool) >= 6
    assert all((folders["pool"] / f).read_bytes() == (folders["here"] / f).read_bytes()
               for f in pool)


def test_every_task_runs_blas_on_one_thread(monkeypatch):
    """A threaded BLAS sums a dot product in an order set by its thread count, and the FEM
    references' conjugate gradients stop at another iterate (poisson-disc's errors moved by 1e-7
    of themselves between one and two threads): every task of a run, in any executor, runs
    BLAS and LAPACK on one thread."""
    from threadpoolctl import threadpool_info

    from sphverify.study import sweep

    monkeypatch.setattr(sweep, "run_task", lambda task: threadpool_info())
    inside = sweep._run_one({})
    assert inside and {pool["num_threads"] for pool in inside} == {1}
