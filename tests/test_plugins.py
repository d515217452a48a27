"""Plugins: a module that registers a treatment, named on the command line (--plugin) or by an
installed entry point, is known in the process that validates the scene and in every worker
that runs a task (spawned processes import it before their task)."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
import tomllib

import sphverify as sv
from sphverify import boundary, plugins
from sphverify.study import TIMINGS

ROOT = Path(__file__).resolve().parent.parent

PLUGIN = '''"""A test plugin: mirror ghosts that carry u = 0 (a deliberately poor extension)."""
import numpy as np

import sphverify as sv
from sphverify.boundary.mirror import extension


def _zero(wall, pre, g, dn, kind, conditions):
    return np.zeros(len(pre)), np.zeros_like(g)


def _values(ctx, part, field, conditions):
    return extension(_zero, ctx.images, len(ctx.y), ctx.domain, field, conditions)


sv.register_treatment(sv.Treatment("ghost-zero", "ghosts carry u = 0 (test plugin)",
                                   sources=("mirror",), values=_values))
'''

SCENE = """
name = "plugin-1d"
dim = 1
[domain]
kind = "interval"
bounds = [0.0, 1.0]
[field]
kind = "analytic"
u = "exp(0.9*x) + sin(2*x + 0.3)"
[discretization]
kernels = ["wendland-c2"]
h = [0.08, 0.04, 0.02]
h_over_eps = 4.0
[study]
operators = ["interpolation", "gradient/standard"]
treatments = ["ghost-zero", "ghost-antisymmetric"]
"""


@pytest.fixture
def plugin_dir(tmp_path, monkeypatch):
    """A folder with the plugin module ``svtest_ghost_zero`` on sys.path, and this process's
    plugin memory and treatment registry restored afterwards."""
    folder = tmp_path / "plugins"
    folder.mkdir()
    (folder / "svtest_ghost_zero.py").write_text(PLUGIN)
    (tmp_path / "scene.toml").write_text(SCENE)
    monkeypatch.syspath_prepend(str(folder))
    monkeypatch.setattr(plugins, "_given", [])
    monkeypatch.setattr(plugins, "_hashes", {})
    monkeypatch.setattr(boundary, "TREATMENTS", dict(boundary.TREATMENTS))
    monkeypatch.delitem(sys.modules, "svtest_ghost_zero", raising=False)
    return folder


def _cli(tmp_path: Path, *args: str, pythonpath: list[Path]):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(str(p) for p in [*pythonpath, ROOT])}
    return subprocess.run([sys.executable, "-m", "sphverify", *args], cwd=tmp_path, env=env,
                          capture_output=True, text=True)


def test_a_plugin_treatment_runs_in_spawned_workers_as_in_this_process(plugin_dir, tmp_path):
    plugins.load(["svtest_ghost_zero"])
    assert "ghost-zero" in boundary.TREATMENTS
    assert plugins.hashes()["svtest_ghost_zero"] == hashlib.sha256(
        b"svtest_ghost_zero.py\0" + PLUGIN.encode() + b"\0").hexdigest()
    scene = sv.load_scene(tmp_path / "scene.toml")
    serial = sv.run(scene).results
    spawned = sv.run(scene, executor="processes").results
    assert set(serial.treatment) == {"ghost-zero", "ghost-antisymmetric"}
    timings = list(TIMINGS)
    pd.testing.assert_frame_equal(serial.drop(columns=timings), spawned.drop(columns=timings))
    main = serial[(serial.role == "main") & (serial.operator == "interpolation")]
    zero, anti = (main[main.treatment == t] for t in ("ghost-zero", "ghost-antisymmetric"))
    assert (zero.err_linf_band.to_numpy() > 10 * anti.err_linf_band.to_numpy()).all()


def test_the_command_line_loads_a_plugin_for_itself_and_its_workers(plugin_dir, tmp_path):
    without = _cli(tmp_path, "run", "scene.toml", "--out", "o", pythonpath=[plugin_dir])
    assert without.returncode == 2 and "unknown treatment 'ghost-zero'" in without.stderr
    assert without.stderr.count("\n") == 1
    run = _cli(tmp_path, "run", "scene.toml", "--out", "o", "--plugin", "svtest_ghost_zero",
               "--executor", "processes", "--no-figures", pythonpath=[plugin_dir])
    assert run.returncode == 0, run.stderr
    results = pd.read_csv(tmp_path / "o" / "results.csv")
    assert ((results.treatment == "ghost-zero") & (results.role == "main")).sum() == 3 * 2
    listed = _cli(tmp_path, "list", "--plugin", "svtest_ghost_zero", pythonpath=[plugin_dir])
    assert "ghost-zero" in listed.stdout


def test_an_installed_entry_point_is_loaded_without_being_named(plugin_dir, tmp_path):
    meta = plugin_dir / "svtest_ghost_zero-0.1.dist-info"
    meta.mkdir()
    (meta / "METADATA").write_text("Metadata-Version: 2.1\nName: svtest-ghost-zero\n"
                                   "Version: 0.1\n")
    (meta / "entry_points.txt").write_text(f"[{plugins.GROUP}]\nzero = svtest_ghost_zero\n")
    run = _cli(tmp_path, "run", "scene.toml", "--out", "o", "--executor", "processes",
               "--no-figures", pythonpath=[plugin_dir])
    assert run.returncode == 0, run.stderr
    assert (pd.read_csv(tmp_path / "o" / "results.csv").treatment == "ghost-zero").any()


@pytest.mark.parametrize("argv, message", [
    (["--plugin", "svtest_no_such_module"],
     "cannot load the plugin 'svtest_no_such_module' (ModuleNotFoundError"),
    (["--plugin", ".relative"], "a plugin is a module name"),
])
def test_a_plugin_that_cannot_be_loaded_is_one_line_and_exit_2(capsys, argv, message):
    from sphverify.cli import main

    assert main(["list", *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err


def test_a_plugin_that_raises_on_import_is_one_line(plugin_dir, capsys):
    (plugin_dir / "svtest_broken.py").write_text("raise RuntimeError('half-written plugin')\n")
    with pytest.raises(plugins.PluginError, match="RuntimeError: half-written plugin"):
        plugins.load(["svtest_broken"])


def test_a_registration_in_an_imported_module_reaches_the_workers(plugin_dir, tmp_path):
    """No --plugin, no entry point: the module that registers is imported by the user's own
    code (plugins.note names it), and a process pool still knows its treatment."""
    __import__("svtest_ghost_zero")
    assert plugins.given() == ["svtest_ghost_zero"]
    assert "svtest_ghost_zero" in plugins.hashes()
    scene = sv.load_scene(tmp_path / "scene.toml")
    spawned = sv.run(scene, executor="processes").results
    assert (spawned.treatment == "ghost-zero").any()


def test_a_registration_in_main_or_in_the_package_names_no_plugin(monkeypatch):
    monkeypatch.setattr(plugins, "_given", [])
    for module in ("__main__", "sphverify.boundary.takeda", None):
        plugins.note(module)
    assert plugins.given() == []


@pytest.mark.parametrize("registration, registry, key", [
    ('from sphverify.kernels import get_kernel\nk = get_kernel("cubic")\n'
     'sv.register_kernel(sv.Kernel("cubic", k.radius_scale, k.w, k.dwdq, k.norm))', "kernel",
     "cubic"),
    ('sv.register_treatment(sv.Treatment("shepard", "a copy", sources=()))', "treatment",
     "shepard"),
    ('from sphverify.operators import get_operator, register_operator\n'
     'register_operator(get_operator("interpolation", "plain"))', "operator",
     "interpolation/plain"),
    ('from sphverify.domains import get_domain\nsv.register_domain(get_domain("rectangle"))',
     "domain kind", "rectangle"),
])
def test_a_plugin_cannot_replace_an_entry_of_the_package(plugin_dir, monkeypatch, registration,
                                                         registry, key):
    """A plugin that registered "cubic" or "shepard" replaced the package's own, silently: its
    rows carried the built-in name and the package's code hash, which the gate trusts."""
    from sphverify import domains, kernels, operators

    for module, name in ((kernels, "KERNELS"), (operators, "OPERATORS"), (domains, "DOMAINS")):
        monkeypatch.setattr(module, name, dict(getattr(module, name)))
    before = (dict(kernels.KERNELS), dict(boundary.TREATMENTS), dict(operators.OPERATORS),
              dict(domains.DOMAINS))
    (plugin_dir / "svtest_replace.py").write_text(f"import sphverify as sv\n{registration}\n")
    monkeypatch.delitem(sys.modules, "svtest_replace", raising=False)
    with pytest.raises(plugins.PluginError, match=f"the {registry} '{key}' is the package's "
                                                  "own: a plugin cannot replace it"):
        plugins.load(["svtest_replace"])
    assert (kernels.KERNELS, boundary.TREATMENTS, operators.OPERATORS, domains.DOMAINS) == before


def test_plugins_given_before_and_after_the_subcommand_are_all_loaded(plugin_dir, capsys):
    """`--plugin A list --plugin B` once loaded B alone: the subcommand's list replaced the
    one given before it. A module that cannot load, named before the subcommand, is now the
    one line and exit 2 it should be."""
    from sphverify.cli import main

    assert main(["--plugin", "svtest_no_such_module", "list", "--plugin",
                 "svtest_ghost_zero"]) == 2
    assert "cannot load the plugin 'svtest_no_such_module'" in capsys.readouterr().err
    assert main(["--plugin", "svtest_ghost_zero", "list", "--plugin", "svtest_ghost_zero"]) == 0
    assert "ghost-zero" in capsys.readouterr().out


BOOM = '''"""A test plugin whose ghost rule raises."""
import sphverify as sv
from sphverify.boundary.mirror import extension


def _boom(wall, pre, g, dn, kind, conditions):
    raise RuntimeError("my rule is broken")


def _values(ctx, part, field, conditions):
    return extension(_boom, ctx.images, len(ctx.y), ctx.domain, field, conditions)


sv.register_treatment(sv.Treatment("ghost-boom", "raises (test plugin)", sources=("mirror",),
                                   values=_values))
'''


def test_a_plugin_treatment_that_raises_fails_its_rows_and_the_run_goes_on(plugin_dir,
                                                                           monkeypatch):
    """It ended the run with the plugin's traceback; the other treatments' rows were lost."""
    (plugin_dir / "svtest_ghost_boom.py").write_text(BOOM)
    monkeypatch.delitem(sys.modules, "svtest_ghost_boom", raising=False)
    import importlib

    importlib.import_module("svtest_ghost_boom")
    data = tomllib.loads(SCENE)
    data["study"]["treatments"] = ["ghost-boom", "ghost-antisymmetric"]
    scene = sv.scene_from_dict(data)
    rows = sv.run(scene).results
    boom, odd = rows[rows.treatment == "ghost-boom"], rows[rows.treatment == "ghost-antisymmetric"]
    assert len(boom) and (boom.status == "failed: RuntimeError in a plugin's code: "
                                         "my rule is broken").all()
    assert len(odd) and (odd.status == "ok").all()


def test_an_error_in_the_packages_own_code_is_raised_not_hidden_in_rows(monkeypatch):
    from sphverify.study import measure

    def broken(*args, **kwargs):
        raise RuntimeError("a bug of ours")

    monkeypatch.setattr(measure, "_measure", broken)
    scene = sv.scene_from_dict({**tomllib.loads(SCENE), "study": {
        "operators": ["interpolation"], "treatments": ["ghost-antisymmetric"]}})
    with pytest.raises(RuntimeError, match="a bug of ours"):
        sv.run(scene)
