"""A treatment registered in a user's module, outside the package, reaches process workers and
the command line (sphverify.plugins)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import sphverify as sv
from sphverify import boundary, plugins

ROOT = Path(__file__).resolve().parents[1]
MODULE = "sphverify_test_user_mirror"
SOURCE = textwrap.dedent('''
    """A user's treatment: the odd mirror under another name, in a module of its own."""
    import sphverify as sv
    from sphverify.boundary import Treatment
    from sphverify.boundary.mirror import antisymmetric, extension


    def _values(ctx, part, field, conditions):
        return extension(antisymmetric, ctx.images, len(ctx.y), ctx.domain, field, conditions)


    sv.register_treatment(Treatment("user-odd-mirror", "the odd mirror, from a user module",
                                    sources=("mirror",), values=_values))
''')
SCENE = textwrap.dedent('''
    name = "user-plugin"
    dim = 1
    [domain]
    kind = "interval"
    bounds = [0.0, 1.0]
    [field]
    u = "exp(0.9*x) + sin(2*x + 0.3)"
    [discretization]
    kernels = ["wendland-c2"]
    h = [0.1, 0.05]
    h_over_eps = 2.3
    [study]
    operators = ["interpolation", "gradient/standard"]
    treatments = ["ghost-antisymmetric", "user-odd-mirror"]
''')


@pytest.fixture
def user_module(tmp_path, monkeypatch):
    """The module on sys.path (spawned workers inherit it), imported here; removed after."""
    (tmp_path / f"{MODULE}.py").write_text(SOURCE)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delenv(plugins.ENV, raising=False)
    yield tmp_path
    boundary.TREATMENTS.pop("user-odd-mirror", None)
    if MODULE in plugins._MODULES:
        plugins._MODULES.remove(MODULE)
    sys.modules.pop(MODULE, None)


def _same_numbers(results: pd.DataFrame) -> None:
    cols = ["err_linf_band", "err_l2_all"]
    res = results.set_index(["operator", "variant", "h"]).sort_index()
    mine = res[res.treatment == "user-odd-mirror"][cols].to_numpy()
    ref = res[res.treatment == "ghost-antisymmetric"][cols].to_numpy()
    assert len(mine) == 4
    np.testing.assert_array_equal(mine, ref)


def test_registration_in_a_user_module_names_it_for_the_workers(user_module):
    __import__(MODULE)
    assert "user-odd-mirror" in boundary.TREATMENTS
    assert MODULE in plugins.modules()
    assert os.environ[plugins.ENV].split(",")[-1] == MODULE


def test_user_treatment_runs_in_process_workers(user_module):
    """The registration is made in this process; the spawned workers import the module named
    in SPHVERIFY_PLUGINS and give the same numbers as the built-in odd mirror."""
    __import__(MODULE)
    import tomllib

    scene = sv.scene_from_dict(tomllib.loads(SCENE))
    _same_numbers(sv.run(scene, executor="processes").results)


def test_task_names_its_plugins(user_module, monkeypatch):
    """A task may carry the modules itself (executors on other machines): run_task imports them
    before it validates the scene."""
    import tomllib

    from sphverify import study

    task = study.tasks(sv.scene_from_dict(tomllib.loads(SCENE.replace(
        ', "user-odd-mirror"', ''))))[0]
    task["scene"]["study"]["treatments"] = ["user-odd-mirror"]
    with pytest.raises(sv.SceneError, match="unknown treatment 'user-odd-mirror'"):
        study.run_task(task)
    rows = study.run_task(task | {"plugins": [MODULE]})
    assert {r["treatment"] for r in rows} == {"user-odd-mirror"}


def _cli(args, env_plugins: str, tmp_path: Path, extra_path: Path):
    env = dict(os.environ, PYTHONPATH=f"{extra_path}{os.pathsep}{ROOT}")
    env[plugins.ENV] = env_plugins
    return subprocess.run([sys.executable, "-m", "sphverify", *args], capture_output=True,
                          text=True, env=env, cwd=tmp_path, timeout=600)


def test_user_treatment_through_the_command_line(user_module, tmp_path):
    """``SPHVERIFY_PLUGINS=module python -m sphverify run scene.toml``: the parent validates the
    scene with the plugin, the process workers compute it."""
    scene = tmp_path / "user.toml"
    scene.write_text(SCENE)
    out = _cli(["--no-figures", "run", str(scene), "--out", str(tmp_path / "out")], MODULE,
               tmp_path, user_module)
    assert out.returncode == 0, out.stderr
    _same_numbers(pd.read_csv(tmp_path / "out" / "results.csv"))


def test_a_plugin_that_cannot_be_imported_is_one_line(user_module, tmp_path):
    scene = tmp_path / "user.toml"
    scene.write_text(SCENE)
    out = _cli(["run", str(scene), "--out", str(tmp_path / "out")], "no_such_plugin_module",
               tmp_path, user_module)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "plugin 'no_such_plugin_module' cannot be imported" in lines[0]
    assert not (tmp_path / "out").exists()
