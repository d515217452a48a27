"""Many machines: the tasks on a Dask cluster (a LocalCluster of two worker processes here) give
the rows of a serial run, from the Python API (a distributed.Client as executor) and from the
command line (--executor dask --scheduler ADDRESS); plugins reach the cluster's workers too.
Skipped where Dask's distributed package is not installed (the optional extra [dask])."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

import sphverify as sv
from sphverify import boundary, executors, plugins
from sphverify.cli import main
from sphverify.study import TIMINGS

ROOT = Path(__file__).resolve().parent.parent

try:
    import distributed
except ImportError:
    distributed = None

needs_dask = pytest.mark.skipif(distributed is None, reason="the [dask] extra is not installed")


@pytest.fixture(scope="module")
def cluster():
    if distributed is None:
        pytest.skip("the [dask] extra is not installed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as c:
        yield c


def _scene(make_scene_dict) -> sv.Scene:
    return sv.scene_from_dict(make_scene_dict(
        2, discretization={"kernels": ["wendland-c2", "cubic"], "h": [0.2, 0.1, 0.05],
                           "h_over_eps": 2.5, "lattice": "jittered", "seed": 3},
        study={"operators": ["interpolation", "gradient/corrected", "laplacian/morris"],
               "treatments": ["truncation", "shepard", "ghost-antisymmetric"]}))


def _strip(df: pd.DataFrame) -> pd.DataFrame:
    return df.drop(columns=list(TIMINGS)).reset_index(drop=True)


@needs_dask
def test_a_local_cluster_of_two_workers_gives_the_serial_rows(cluster, make_scene_dict):
    scene = _scene(make_scene_dict)
    with distributed.Client(cluster) as client:
        on_dask = sv.run(scene, executor=client)
        workers = client.run(os.getpid)
    serial = sv.run(scene)
    assert len(workers) == 2 and os.getpid() not in workers.values()
    assert on_dask.n_tasks == serial.n_tasks > 6          # the companion round ran there too
    pd.testing.assert_frame_equal(_strip(serial.results), _strip(on_dask.results))
    pd.testing.assert_frame_equal(serial.orders, on_dask.orders)


@needs_dask
def test_the_command_line_runs_on_a_scheduler_with_a_plugin(cluster, tmp_path, monkeypatch):
    from test_plugins import PLUGIN, SCENE

    # the cluster's workers may be threads of this process: what they load and register (the
    # plugin names it, plugins.note) must not reach the tasks of later tests
    monkeypatch.setattr(plugins, "_given", [])
    monkeypatch.setattr(plugins, "_hashes", {})
    monkeypatch.setattr(boundary, "TREATMENTS", dict(boundary.TREATMENTS))

    (tmp_path / "svtest_dask_zero.py").write_text(PLUGIN)
    (tmp_path / "scene.toml").write_text(SCENE)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), str(ROOT)])}

    def cli(out: str, *extra: str):
        proc = subprocess.run([sys.executable, "-m", "sphverify", "run", "scene.toml", "--out",
                               out, "--no-figures", "--no-cache", "--plugin", "svtest_dask_zero",
                               *extra], cwd=tmp_path, env=env, capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
        return pd.read_csv(tmp_path / out / "results.csv")

    with distributed.Client(cluster) as client:      # the workers have never seen the plugin
        assert not any(client.run(lambda: "svtest_dask_zero" in sys.modules).values())
        on_dask = cli("d", "--executor", "dask", "--scheduler", cluster.scheduler_address)
        assert all(client.run(lambda: "svtest_dask_zero" in sys.modules).values())
    serial = cli("s", "--executor", "serial")
    assert (on_dask.treatment == "ghost-zero").any()
    pd.testing.assert_frame_equal(_strip(serial), _strip(on_dask))


@needs_dask
def test_an_unreachable_scheduler_is_one_line_and_exit_2(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(executors, "CONNECT_SECONDS", 1)
    code = main(["run", "periodic-1d", "--out", str(tmp_path / "o"), "--executor", "dask",
                 "--scheduler", "tcp://127.0.0.1:9"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert "cannot reach the Dask scheduler at tcp://127.0.0.1:9" in err
    assert not (tmp_path / "o").exists()


@pytest.mark.skipif(distributed is not None, reason="distributed is installed")
def test_without_the_extra_dask_is_one_line_and_exit_2(tmp_path, capsys):
    code = main(["run", "periodic-1d", "--out", str(tmp_path / "o"), "--executor", "dask",
                 "--scheduler", "tcp://127.0.0.1:9"])
    err = capsys.readouterr().err
    assert code == 2 and "pip install 'sphverify[dask]'" in err and err.count("\n") == 1


@pytest.mark.parametrize("argv, message", [
    (["--executor", "dask"], "--executor dask needs --scheduler ADDRESS"),
    (["--scheduler", "tcp://127.0.0.1:9"], "--scheduler goes with --executor dask"),
])
def test_executor_options_that_do_not_fit_are_one_line(tmp_path, capsys, argv, message):
    assert main(["run", "periodic-1d", "--out", str(tmp_path / "o"), *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err
