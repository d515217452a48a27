"""Plugin domains: a module that registers a domain kind (``sv.register_domain``) makes scenes on
it run in this process, in spawned workers and from the command line (--plugin); what the kind
cannot give (a mesh, known walls) is refused at validation in one line."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import sphverify as sv
from sphverify import domains, plugins
from sphverify.study import TIMINGS

ROOT = Path(__file__).resolve().parent.parent

PLUGIN = '''"""A test plugin: the square |local x|, |local y| <= half about center, turned by angle
degrees: the interface truncation and Shepard need (no mirrors), and a mesh when it is not
turned (a rectangle)."""
from dataclasses import dataclass

import numpy as np

import sphverify as sv


@dataclass(frozen=True)
class TiltedSquare:
    center: tuple
    half: float
    angle: float

    dim = 2
    periodic = (False, False)

    def _local(self, x):
        c, s = np.cos(np.radians(self.angle)), np.sin(np.radians(self.angle))
        d = x - np.asarray(self.center)
        return np.stack([c * d[:, 0] + s * d[:, 1], c * d[:, 1] - s * d[:, 0]], axis=1)

    @property
    def lo(self):
        r = self.half * (abs(np.cos(np.radians(self.angle))) + abs(np.sin(np.radians(self.angle))))
        return tuple(float(c - r) for c in self.center)

    @property
    def hi(self):
        r = self.half * (abs(np.cos(np.radians(self.angle))) + abs(np.sin(np.radians(self.angle))))
        return tuple(float(c + r) for c in self.center)

    def contains(self, x):
        return np.abs(self._local(x)).max(axis=1) <= self.half

    def wall_distance(self, x):
        return self.half - np.abs(self._local(x)).max(axis=1)


sv.register_domain(sv.DomainKind(
    "tilted-square", 2, lambda t: TiltedSquare(tuple(t["center"]), t["half"], t["angle"]),
    keys={"center": sv.DomainKey("point"), "half": sv.DomainKey("positive"),
          "angle": sv.DomainKey("number", 0.0)},
    widths=lambda t, lo, hi: [("domain.half (twice)", 2.0 * t["half"])],
    mesh=lambda t: None if t["angle"] % 90 else {
        "kind": "rectangle", "bounds": [[c - t["half"], c + t["half"]] for c in t["center"]]},
    description="a square turned by angle degrees (test plugin)"))


class NoDistance:
    dim, lo, hi, periodic = 2, (0.0, 0.0), (1.0, 1.0), (False, False)

    def contains(self, x):
        return np.ones(len(x), bool)


def _refuse(t):
    raise ValueError("no square today\\nsecond line")


class BrokenInside(NoDistance):
    def contains(self, x):
        raise RuntimeError("my contains is broken")

    def wall_distance(self, x):
        return np.ones(len(x))


class ScalarDistance(NoDistance):
    def wall_distance(self, x):
        return 1.0


class FailsOnMany(NoDistance):
    """Right on the three points validation tries and on the finite-field probe's grid, wrong
    on the lattice the particles are made from: validation alone cannot catch it."""

    def __init__(self, attr):
        self.attr = attr

    def contains(self, x):
        if self.attr == "contains" and len(x) > 100:
            raise RuntimeError("not on so many points")
        return np.ones(len(x), bool)

    def wall_distance(self, x):
        if self.attr == "wall_distance" and len(x) > 100:
            return np.ones(3)
        return np.ones(len(x))


sv.register_domain(sv.DomainKind("no-distance", 2, lambda t: NoDistance()))
sv.register_domain(sv.DomainKind("fails-on-many", 2, lambda t: FailsOnMany("contains")))
sv.register_domain(sv.DomainKind("wrong-on-many", 2, lambda t: FailsOnMany("wall_distance")))
sv.register_domain(sv.DomainKind("broken-inside", 2, lambda t: BrokenInside()))
sv.register_domain(sv.DomainKind("scalar-distance", 2, lambda t: ScalarDistance()))
sv.register_domain(sv.DomainKind("failing", 2, _refuse))
sv.register_domain(sv.DomainKind("flat", 2, lambda t: TiltedSquare((0.0,), 0.5, 0.0)))
'''

SCENE = """
name = "tilted"
dim = 2
[domain]
kind = "tilted-square"
center = [0.1, -0.2]
half = 0.5
angle = 30.0
[field]
kind = "analytic"
u = "{u}"
[discretization]
kernels = ["wendland-c2"]
h = [0.16, 0.08, 0.04]
h_over_eps = 2.0
[study]
operators = ["interpolation/plain", "gradient/corrected"]
treatments = {treatments}
"""
_DOMAIN = 'kind = "tilted-square"\ncenter = [0.1, -0.2]\nhalf = 0.5\nangle = 30.0'


def _scene(u: str = "exp(0.5*x)*sin(y + 0.3)", treatments=("truncation", "shepard")) -> str:
    return SCENE.format(u=u, treatments="[" + ", ".join(f'"{t}"' for t in treatments) + "]")


@pytest.fixture
def plugin_dir(tmp_path, monkeypatch):
    """A folder with the plugin module ``svtest_tilted`` on sys.path, and this process's plugin
    memory and domain registry restored afterwards."""
    folder = tmp_path / "plugins"
    folder.mkdir()
    (folder / "svtest_tilted.py").write_text(PLUGIN)
    (tmp_path / "scene.toml").write_text(_scene())
    monkeypatch.syspath_prepend(str(folder))
    monkeypatch.setattr(plugins, "_given", [])
    monkeypatch.setattr(plugins, "_hashes", {})
    monkeypatch.setattr(domains, "DOMAINS", dict(domains.DOMAINS))
    monkeypatch.delitem(sys.modules, "svtest_tilted", raising=False)
    return folder


def _cli(tmp_path: Path, *args: str, pythonpath: list[Path]):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(str(p) for p in [*pythonpath, ROOT])}
    return subprocess.run([sys.executable, "-m", "sphverify", *args], cwd=tmp_path, env=env,
                          capture_output=True, text=True)


def test_a_plugin_domain_runs_in_spawned_workers_as_in_this_process(plugin_dir, tmp_path):
    __import__("svtest_tilted")          # registered from an imported module: plugins.note
    assert plugins.given() == ["svtest_tilted"]
    scene = sv.load_scene(tmp_path / "scene.toml")
    assert scene.domain == {"kind": "tilted-square", "center": [0.1, -0.2], "half": 0.5,
                            "angle": 30.0}
    serial = sv.run(scene).results
    spawned = sv.run(scene, executor="processes").results
    timings = list(TIMINGS)
    pd.testing.assert_frame_equal(serial.drop(columns=timings), spawned.drop(columns=timings))
    main = serial[serial.role == "main"]
    assert set(main.treatment) == {"truncation", "shepard"}
    assert set(main.operator) == {"interpolation", "gradient"}
    assert len(main) == 2 * 2 * 3 and (main.n_band > 0).all()
    # Shepard interpolation is first order at the walls (the gradient term it leaves), and
    # truncation's error there, u (1 - gamma), does not fall
    interp = main[main.operator == "interpolation"].sort_values("h")
    shepard, trunc = (interp[interp.treatment == t].err_linf_band.to_numpy()
                      for t in ("shepard", "truncation"))
    assert np.abs(np.log2(shepard[1:] / shepard[:-1]) - 1.0).max() < 0.15
    assert (trunc > 0.3).all() and (shepard < 0.2 * trunc).all()


def test_shepard_interpolation_of_a_constant_is_exact_on_a_plugin_domain(plugin_dir, tmp_path):
    plugins.load(["svtest_tilted"])
    (tmp_path / "const.toml").write_text(_scene(u="2.5", treatments=("shepard",)))
    rows = sv.run(sv.load_scene(tmp_path / "const.toml")).results
    rows = rows[(rows.role == "main") & (rows.operator == "interpolation")]
    assert len(rows) == 3
    assert (rows.err_linf_band <= 1e-13 * 2.5).all()
    assert (rows.err_linf_interior <= 1e-13 * 2.5).all()


def test_a_plugin_domain_with_a_mesh_takes_a_fem_field(plugin_dir, tmp_path):
    """Not turned, the square gives its mesh (a rectangle): the Poisson reference of an exact
    solution measures the same errors as the analytic field, within the reference's error."""
    plugins.load(["svtest_tilted"])
    analytic = _scene().replace("angle = 30.0", "angle = 90.0")
    (tmp_path / "analytic.toml").write_text(analytic)
    (tmp_path / "fem.toml").write_text(analytic.replace('kind = "analytic"\nu = ',
                                                        'kind = "poisson"\nexact = '))
    rows = [sv.run(sv.load_scene(tmp_path / f)).results.query("role == 'main'")
            for f in ("analytic.toml", "fem.toml")]
    assert len(rows[1]) == 2 * 2 * 3
    for region in ("band", "interior"):
        gap = np.abs(rows[1][f"err_linf_{region}"].to_numpy()
                     - rows[0][f"err_linf_{region}"].to_numpy())
        assert (gap <= rows[1][f"ref_err_{region}"].to_numpy() + 1e-12).all()
        assert (rows[1][f"ref_err_{region}"] < 1e-6).all()


def test_the_command_line_loads_a_plugin_domain_for_itself_and_its_workers(plugin_dir,
                                                                          tmp_path):
    without = _cli(tmp_path, "run", "scene.toml", "--out", "o", pythonpath=[plugin_dir])
    assert without.returncode == 2 and without.stderr.count("\n") == 1
    assert "domain.kind: unknown domain kind 'tilted-square' (valid: interval, rectangle, " \
           "box, disc, ball, annulus, lshape, mesh)" in without.stderr
    run = _cli(tmp_path, "run", "scene.toml", "--out", "o", "--plugin", "svtest_tilted",
               "--executor", "processes", "--no-figures", pythonpath=[plugin_dir])
    assert run.returncode == 0, run.stderr
    results = pd.read_csv(tmp_path / "o" / "results.csv")
    assert ((results.role == "main") & (results.treatment == "shepard")).sum() == 2 * 3
    listed = _cli(tmp_path, "list", "--plugin", "svtest_tilted", pythonpath=[plugin_dir])
    assert "tilted-square" in listed.stdout and "(test plugin)" in listed.stdout


@pytest.mark.parametrize("edit, message", [
    (lambda s: s.replace('kind = "analytic"\nu = "exp(0.5*x)*sin(y + 0.3)"',
                         'kind = "poisson"\nexact = "x*y"'),
     "field.kind: a 'poisson' reference is solved on a mesh of the domain, and the "
     "'tilted-square' domain kind gives none"),
    (lambda s: s.replace('"truncation", "shepard"', '"truncation", "ghost-antisymmetric"'),
     "study.treatments[1]: 'ghost-antisymmetric' builds sources outside the walls: it needs a "
     "domain whose walls are known (interval, rectangle, box, disc, ball, annulus, lshape), "
     "not a tilted-square"),
    (lambda s: s.replace("half = 0.5", "half = -0.5"), "domain.half: must be positive"),
    (lambda s: s.replace("center = [0.1, -0.2]", "center = [0.1]"),
     "domain.center: expected 2 coordinates, got [0.1]"),
    (lambda s: s.replace("angle = 30.0", "angle = true"),
     "domain.angle: expected int, got a boolean"),
    (lambda s: s.replace("angle = 30.0", "turn = 30.0"),
     "domain.turn: unknown key (valid: angle, center, half, kind)"),
    (lambda s: s.replace("half = 0.5", "half = 0.05"),
     "across domain.half (twice) = 0.1"),
    (lambda s: s.replace(_DOMAIN, 'kind = "no-distance"'),
     "domain.kind: the 'no-distance' geometry has no wall_distance (the geometry interface"),
    # a traceback from the finite-field probe, the first caller of contains
    (lambda s: s.replace(_DOMAIN, 'kind = "broken-inside"'),
     "domain.kind: the 'broken-inside' geometry's contains raised RuntimeError: my contains "
     "is broken"),
    # a traceback from particles.fill, in a task, past the checks of validation
    (lambda s: s.replace(_DOMAIN, 'kind = "fails-on-many"'),
     "the 'fails-on-many' geometry's contains raised RuntimeError: not on so many points"),
    (lambda s: s.replace(_DOMAIN, 'kind = "wrong-on-many"'),
     "the 'wrong-on-many' geometry's wall_distance gives shape (3,) for"),
    (lambda s: s.replace(_DOMAIN, 'kind = "scalar-distance"'),
     "domain.kind: the 'scalar-distance' geometry's wall_distance gives shape () for 3 points"),
    (lambda s: s.replace(_DOMAIN, 'kind = "failing"'),
     "domain: the 'failing' domain cannot be built (ValueError: no square today\\nsecond line)"),
    (lambda s: s.replace(_DOMAIN, 'kind = "flat"'),
     "domain.kind: the 'flat' geometry is not 2-D (dim 2, bounding box"),
])
def test_what_a_plugin_domain_cannot_give_is_one_line_and_exit_2(plugin_dir, tmp_path, capsys,
                                                                edit, message):
    from sphverify.cli import main

    (tmp_path / "bad.toml").write_text(edit(_scene()))
    assert main(["run", str(tmp_path / "bad.toml"), "--out", str(tmp_path / "o"),
                 "--plugin", "svtest_tilted", "--executor", "serial"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err
    assert not (tmp_path / "o").exists()


def test_the_built_in_kinds_are_registered_once_with_their_dimensions():
    assert {k: d.dim for k, d in domains.DOMAINS.items()} == {
        "interval": 1, "rectangle": 2, "box": 3, "disc": 2, "ball": 3, "annulus": 2,
        "lshape": 2, "mesh": None}
    assert [k for k, d in domains.DOMAINS.items() if not d.known_walls] == ["mesh"]
    with pytest.raises(KeyError, match=r"unknown domain kind 'ellipse' \(valid: interval, "):
        domains.get_domain("ellipse")
    with pytest.raises(ValueError, match="unknown key type 'vector'"):
        domains.DomainKey("vector")
