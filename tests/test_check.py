"""check DUMP --scene SCENE: another code's particles and operator values, scored like a scene.

The dumps are written here from sphverify's own operators (a corrected gradient and a Morris
Laplacian under the Shepard treatment on a 2-D square, whose errors and orders the study
measures itself): check must find the study's very errors, per region, at every level, and
its orders and verdicts; a deliberately wrong dump (the gradient 2 % too large, as a wrong
kernel normalisation would make it) must be found inconsistent. VTU, CSV and HDF5 dumps give
the same numbers."""

from __future__ import annotations

import math

import meshio
import numpy as np
import pandas as pd
import pytest

import sphverify as sv
from sphverify import boundary, operators, study
from sphverify.cli import main
from sphverify.dumps import DumpError, read_dump

SCENE = """
name = "square-check"
dim = 2
[domain]
kind = "rectangle"
bounds = [[0.0, 1.0], [0.0, 1.0]]
[field]
kind = "analytic"
u = "exp(0.9*x)*cos(0.7*y) + sin(2*x + 0.3*y + 0.3)"
[discretization]
kernels = ["wendland-c4"]
h = [0.12, 0.06, 0.03]
h_over_eps = 3.0
[study]
operators = ["gradient/corrected", "laplacian/morris"]
treatments = ["shepard"]
"""

NAMES = {("gradient", "corrected"): "grad_u", ("laplacian", "morris"): "lap_u"}


def _values(scene, level, spacing: float = 1.0):
    """Particles, volumes and the Shepard-treated operator values at one level (its particle
    spacing times ``spacing``)."""
    u = study.fields(scene)["scalar"]
    s = study.prepare(scene, "wendland-c4", level.h, level.eps * spacing)
    blocks, maps = boundary.closure(boundary.get_treatment("shepard"), s, u, False)
    out = {}
    for (op, var), name in NAMES.items():
        assembled = operators.assemble(operators.get_operator(op, var), blocks, s.x)
        out[name] = study.evaluate(assembled, maps, u.value(s.y), u.value(s.x))
    return s.x, s.volume, out


def _write(folder, scene, fmt: str, wrong: float = 1.0, companion: bool = False) -> list[str]:
    """One dump per level of ``scene`` in format ``fmt``, the gradient times ``wrong``; with
    ``companion``, one more at the finest h with half its particle spacing."""
    paths = []
    levels = [(lv, 1.0) for lv in scene.levels] + [(scene.levels[-1], 0.5)] * companion
    for i, (level, spacing) in enumerate(levels):
        x, volume, values = _values(scene, level, spacing)
        values["grad_u"] = values["grad_u"] * wrong
        path = folder / f"dump{i}.{fmt}"
        if fmt == "vtu":
            points = np.column_stack([x, np.zeros(len(x))])
            meshio.write(path, meshio.Mesh(points, [("vertex", np.arange(len(x))[:, None])],
                                           point_data={"volume": volume, **values,
                                                       "h": np.full(len(x), level.h)}))
        elif fmt == "csv":
            cols = {"x": x[:, 0], "y": x[:, 1], "mass": 2.0 * volume,
                    "density": np.full(len(x), 2.0), "grad_u_x": values["grad_u"][:, 0],
                    "grad_u_y": values["grad_u"][:, 1], "lap_u": values["lap_u"][:, 0]}
            body = pd.DataFrame(cols).to_csv(index=False, float_format="%.17g")
            path.write_text(f"# h = {level.h!r}\n{body}")
        else:
            h5py = pytest.importorskip("h5py")
            with h5py.File(path, "w") as f:
                f["x"], f["volume"] = x, volume
                for name, v in values.items():
                    f[name] = v
                f.attrs["h"] = level.h
        paths.append(str(path))
    return paths


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    path = tmp_path_factory.mktemp("scene") / "square-check.toml"
    path.write_text(SCENE)
    return path


@pytest.fixture(scope="module")
def own(scene):
    """The study's own measurement of the same operators."""
    return sv.run(sv.load_scene(scene))


@pytest.mark.parametrize("fmt", ["vtu", "csv", "h5"])
def test_dumps_of_sphverify_operators_score_as_the_study_measured_them(tmp_path, scene, own,
                                                                       fmt):
    dumps = _write(tmp_path, sv.load_scene(scene), fmt)
    out = tmp_path / "out"
    assert main(["check", *dumps, "--scene", str(scene), "--code", "mine", "--out",
                 str(out)]) == 0
    got = pd.read_csv(out / "results.csv")
    mine = own.results[own.results.role == "main"]
    for (op, var), name in NAMES.items():
        a = got[got.variant == name].sort_values("h").reset_index(drop=True)
        b = mine[(mine.operator == op) & (mine.variant == var)].sort_values("h").reset_index(
            drop=True)
        assert len(a) == 3 and (a.operator == op).all() and (a.treatment == "mine").all()
        np.testing.assert_array_equal(a.n_band, b.n_band)
        for col in ("err_linf_band", "err_linf_interior", "err_l2_all", "rel_linf_band"):
            np.testing.assert_allclose(a[col], b[col], rtol=1e-12, atol=0)
    orders = pd.read_csv(out / "orders.csv")
    theirs = own.orders[(own.orders.treatment == "shepard") & (own.orders.norm == "linf")]
    for (op, var), name in NAMES.items():
        for region in ("band", "interior"):
            o = orders[(orders.variant == name) & (orders.region == region)
                       & (orders.norm == "linf")].iloc[0]
            t = theirs[(theirs.operator == op) & (theirs.variant == var)
                       & (theirs.region == region)].iloc[0]
            assert o.verdict == t.verdict
            assert math.isclose(o.order, t.order, rel_tol=1e-9) or math.isnan(t.order)


def test_a_scenes_window_and_band_targets_choose_the_dumps_particles(tmp_path, scene):
    """A scene that measures within 2h of a corner (a window scaled with h) and at the band
    alone scores a whole-domain dump there alone: the study's own windowed rows, and nan for
    the interior and "all" (before, check ignored both and scored every particle)."""
    windowed = tmp_path / "square-check.toml"
    windowed.write_text(SCENE.replace(
        'treatments = ["shepard"]', 'treatments = ["shepard"]\ntargets = "band"\n'
        'window = {origin = [0.0, 0.0], h = [[0.0, 2.0], [0.0, 2.0]]}'))
    dumps = _write(tmp_path, sv.load_scene(scene), "vtu")        # every particle's values
    out = tmp_path / "out"
    assert main(["check", *dumps, "--scene", str(windowed), "--out", str(out)]) == 0
    got = pd.read_csv(out / "results.csv")
    mine = sv.run(sv.load_scene(windowed)).results
    for (op, var), name in NAMES.items():
        a = got[got.variant == name].sort_values("h").reset_index(drop=True)
        b = mine[(mine.operator == op) & (mine.variant == var) & (mine.role == "main")
                 ].sort_values("h").reset_index(drop=True)
        assert (a.n_band == 36).all() and (a.n_particles == 36).all()   # (2h / eps)^2
        np.testing.assert_array_equal(a.n_band, b.n_band)
        for col in ("err_linf_band", "err_l2_band"):
            np.testing.assert_allclose(a[col], b[col], rtol=1e-12, atol=0)
        assert a.err_linf_interior.isna().all() and a.err_l2_all.isna().all()


def test_a_deliberately_wrong_gradient_is_found_inconsistent(tmp_path, scene, capsys):
    dumps = _write(tmp_path, sv.load_scene(scene), "vtu", wrong=1.02, companion=True)
    expected = tmp_path / "expected.toml"
    expected.write_text("""[[expect]]
operator = "gradient"
region = ["band", "interior"]
norm = "linf"
verdict = "consistent"
order = 2.0
tol = 0.3
source = "the corrected gradient is exact for linear fields (docs/theory.md §2)"
""")
    code = main(["check", *dumps, "--scene", str(scene), "--out", str(tmp_path / "out"),
                 "--expected", str(expected)])
    printed = capsys.readouterr().out
    assert code == 1 and "FAIL " in printed
    orders = pd.read_csv(tmp_path / "out" / "orders.csv")
    grad = orders[(orders.variant == "grad_u") & (orders.norm == "linf")]
    assert set(grad.verdict) == {"inconsistent"}           # the companion did not lower it
    assert (grad.floor / grad.finest_err).between(0.5, 2.0).all()
    lap = orders[(orders.variant == "lap_u") & (orders.norm == "linf")]
    assert "inconsistent" not in set(lap.verdict)          # the Laplacian was left right
    results = pd.read_csv(tmp_path / "out" / "results.csv")
    assert (results.role == "companion").sum() == 2       # one per value array


def test_without_a_companion_a_flat_error_stays_flat(tmp_path, scene):
    dumps = _write(tmp_path, sv.load_scene(scene), "vtu", wrong=1.02)
    assert main(["check", *dumps, "--scene", str(scene), "--out", str(tmp_path / "out")]) == 0
    orders = pd.read_csv(tmp_path / "out" / "orders.csv")
    grad = orders[(orders.variant == "grad_u") & (orders.norm == "linf")]
    assert set(grad.verdict) == {"flat"}


@pytest.mark.parametrize("text, message", [
    ("x,y,volume\n0.5,0.5,0.01\n", "no operator values"),
    ("x,volume,grad_u_x,grad_u_y\n0.5,0.01,1,2\n", "no particle positions (x, y)"),
    ("x,y,grad_u_x,grad_u_y\n0.5,0.5,1,2\n", "no particle volumes"),
    ("x,y,volume,grad_u_x,grad_u_z\n0.5,0.5,0.01,1,2\n", "are not its components"),
    ("x,y,volume,lap_u\n0.5,0.5,0.01,abc\n", "a value is not a number"),
    # these three were scored: a report of particles that discretise nothing
    ("x,y,volume,lap_u\n0.5,0.5,0.01,1\n3.0,0.5,0.01,1\n", "1 of 2 particles lie outside"),
    ("x,y,volume,lap_u\n0.5,0.5,0.01,1\n0.5,0.5,0.01,1\n", "at the position of another"),
    ("x,y,volume,lap_u\n0.5,0.5,0.25,1\n", "smaller than the particle spacing eps = 0.5"),
])
def test_a_malformed_dump_is_one_line_and_exit_2(tmp_path, scene, capsys, text, message):
    dump = tmp_path / "bad.csv"
    dump.write_text(text)
    assert main(["check", str(dump), "--scene", str(scene), "--h", "0.1", "--out",
                 str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err and str(dump) in err
    assert not (tmp_path / "o").exists()


def test_a_dump_with_no_particle_where_the_scene_measures_is_one_line(tmp_path, capsys):
    windowed = tmp_path / "corner.toml"
    windowed.write_text(SCENE.replace(
        'treatments = ["shepard"]', 'treatments = ["shepard"]\n'
        'window = {origin = [0.0, 0.0], h = [[0.0, 2.0], [0.0, 2.0]]}'))
    dump = tmp_path / "middle.csv"               # two particles, far from the corner's 2h
    dump.write_text("x,y,volume,lap_u\n0.5,0.5,0.01,1\n0.6,0.5,0.01,1\n")
    assert main(["check", str(dump), "--scene", str(windowed), "--h", "0.1", "--out",
                 str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no particle of it is where the scene measures" in err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("name, text, args, message", [
    # meshio printed "Error: Couldn't read file ..." and called sys.exit(1): exit 1, no message
    ("bad.vtu", "<VTKFile>garbage", ["--h", "0.1"], "meshio cannot read it (Error: Couldn't"),
    # the second h was taken, and the first forgotten
    ("h2.csv", "# h = 0.1\n# h = 0.2\nx,y,volume,lap_u\n0.5,0.5,0.01,1\n", [],
     "two '# h' lines give two smoothing lengths, h = 0.1 and 0.2"),
    ("ha.csv", "# h = 0.1\nx,y,volume,h,lap_u\n0.5,0.5,0.01,0.2,1\n", [],
     "the array 'h' and the file's own h give two smoothing lengths"),
    ("hc.csv", "# h = 0.1\nx,y,volume,lap_u\n0.5,0.5,0.01,1\n", ["--h", "0.2"],
     "--h gives h = 0.2, the file carries h = 0.1"),
])
def test_an_unreadable_dump_or_one_of_two_h_is_one_line_and_exit_2(tmp_path, scene, capsys,
                                                                  name, text, args, message):
    dump = tmp_path / name
    dump.write_text(text)
    assert main(["check", str(dump), "--scene", str(scene), *args, "--out",
                 str(tmp_path / "o")]) == 2
    captured = capsys.readouterr()
    assert captured.err.count("\n") == 1 and message in captured.err, captured.err
    assert captured.out == "" and not (tmp_path / "o").exists()


def test_shapes_and_h_are_checked(tmp_path, scene):
    dump = tmp_path / "d.csv"
    dump.write_text("x,y,volume,grad_u\n0.5,0.5,0.01,1\n")
    d = read_dump(dump, 2)
    from sphverify import check

    with pytest.raises(DumpError, match="'grad_u' has 1 value"):
        check.score(sv.load_scene(scene), [d], "wendland-c4", h=[0.1])
    with pytest.raises(DumpError, match="no smoothing length h"):
        check.score(sv.load_scene(scene), [d], "wendland-c4")
    with pytest.raises(DumpError, match="a folder"):
        read_dump(tmp_path, 2)


def test_two_dumps_of_one_resolution_are_refused(tmp_path, scene, capsys):
    dumps = _write(tmp_path, sv.load_scene(scene), "csv")
    assert main(["check", dumps[0], dumps[0], "--scene", str(scene), "--out",
                 str(tmp_path / "o")]) == 2
    assert "the same particle spacing" in capsys.readouterr().err
