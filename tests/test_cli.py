"""The command line: every bad input is one line on stderr and exit code 2; run writes a report."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from cli_scenes import HOLDS, TINY

from sphverify.cli import main

ROOT = Path(__file__).resolve().parent.parent

GOOD = TINY


def _write(tmp_path, text, name="scene.toml") -> str:
    p = tmp_path / name
    p.write_text(text)
    return str(p)


BAD = [
    (GOOD.replace('name = "tiny"', 'name = "tiny"\ncolour = "red"'), "colour: unknown key"),
    (GOOD.replace('bounds = [0.0, 1.0]', 'bounds = [0.0, 1.0]\nshape = 1'), "domain.shape"),
    (GOOD.replace("dim = 1", 'dim = "one"'), "dim: expected int"),
    (GOOD.replace('"wendland-c2"]', '"wendland-c9"]'),
     "unknown kernel 'wendland-c9' (valid: cubic"),
    (GOOD.replace('"shepard"]', '"mirror"]'), "unknown treatment 'mirror'"),
    (GOOD.replace('"gradient/corrected"', '"gradient/fancy"'), "unknown variant 'fancy'"),
    (GOOD.replace('"gradient/corrected"', '"curl"'), "unknown operator 'curl'"),
    # ran the gradient family as if no '/' were there
    (GOOD.replace('"gradient/corrected"', '"gradient/"'), "no variant after '/'"),
    (GOOD.replace("h_over_eps = 4.0", "h_over_eps = 0.5"), "smaller than the particle spacing"),
    (GOOD.replace('u = "exp(0.9*x) + sin(2*x + 0.3)"', 'u = "__import__(\'os\')"'), "field.u"),
    (GOOD.replace('"gradient/corrected"', '"divergence"'), "needs a vector field v"),
    (GOOD.replace('"truncation", "shepard"', '"none"'), "needs a fully periodic domain"),
    (GOOD.replace('bounds = [0.0, 1.0]', 'bounds = [0.0, 1.0]\nperiodic = true').replace(
        'u = "exp(0.9*x) + sin(2*x + 0.3)"', 'u = "sin(2*pi*x)"'), "needs a domain with walls"),
    (GOOD.replace("h_over_eps = 4.0", "h_over_eps = 4.0\neps = [0.1]"), "exactly one refinement"),
    (GOOD.replace("h = [0.08, 0.04, 0.02]", "h = [0.08, 0.04, 1e-7]"), "particles"),
    ("name = [", "not valid TOML"),
]


@pytest.mark.parametrize("text, message", BAD)
def test_bad_scene_is_one_line_and_exit_2(tmp_path, capsys, text, message):
    out = tmp_path / "out"
    code = main(["run", _write(tmp_path, text), "--out", str(out), "--executor", "serial"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("sphverify: error:")
    assert message in err
    assert not out.exists(), "a bad scene must not leave a report behind"


@pytest.mark.parametrize("argv, message", [
    (["run", "no-such-scene"], "unknown scene 'no-such-scene'"),
    (["run", "missing.toml"], "no such scene file"),
    (["--bogus"], "unrecognized arguments"),
    (["gate", "--results", "/nonexistent"], "no orders.csv"),
    (["bench", "--sizes", "many"], "--sizes"),
    (["bench", "--sizes", "0"], "outside 100"),          # a traceback until a 1 x 1 lattice
    (["bench", "--sizes", "1e4,1e9"], "outside 100"),    # ran out of memory
    (["bench", "--sizes", "inf"], "--sizes"),
    (["bench", "--sizes", "1e3,1000"], "1000 is given twice"),   # timed and fitted twice
    (["bench", "--sizes", "1000", "--json", "/proc/x.json"], "a system path"),   # after the
    (["bench", "--sizes", "1000", "--json", "/no/such/dir/x.json"], "no folder"),  # timing
    (["run", "periodic-1d", "--max-dofs", "1e400"], "positive whole number"),    # OverflowError
    (["run", "periodic-1d", "--max-memory", "1e400"], "more than any machine has"),  # the same
    (["run", "periodic-1d", "--max-memory", "-5G"], "expected a size like 8G"),  # not "expected
    (["run", "periodic-1d", "--max-dofs", "-3"], "positive whole number"),       # one argument"
    (["run", "--", "-5"], "unknown scene '-5'"),              # after "--": a scene, not a value
    (["run", "periodic-1d", "--quiet", "-5"], "unrecognized arguments: -5"),     # a flag's
])
def test_bad_command_line_is_one_line_and_exit_2(capsys, argv, message):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err


def test_a_scene_and_expectations_with_a_byte_order_mark_are_read(tmp_path, capsys):
    """Windows editors may begin UTF-8 files with a BOM; tomllib refuses it ("not valid TOML")."""
    scene = tmp_path / "bom.toml"
    scene.write_bytes(b"\xef\xbb\xbf" + GOOD.encode())
    out = tmp_path / "out"
    assert main(["run", str(scene), "--out", str(out), "--executor", "serial",
                 "--no-figures"]) == 0
    expected = tmp_path / "expected.toml"
    expected.write_bytes(b"\xef\xbb\xbf" + HOLDS.encode())
    capsys.readouterr()
    assert main(["gate", "--results", str(out), "--expected", str(expected),
                 "--scenes", str(scene)]) == 0, capsys.readouterr()


def test_gate_with_bad_expectations_exits_2(tmp_path, capsys):
    results = tmp_path / "r"
    results.mkdir()
    (results / "orders.csv").write_text("scene,verdict\n")
    code = main(["gate", "--results", str(results), "--expected", _write(tmp_path, "x = [")])
    assert code == 2 and "not valid TOML" in capsys.readouterr().err


def test_run_writes_the_report_and_gate_exit_codes(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", _write(tmp_path, GOOD), "--out", str(out), "--executor", "serial"]) == 0
    for name in ("results.csv", "orders.csv", "report.md"):
        assert (out / name).exists()
    assert list((out / "figures").glob("*.png"))
    results = pd.read_csv(out / "results.csv")
    for col in ("scene", "dim", "kernel", "operator", "variant", "treatment", "level", "h", "eps",
                "n_particles", "err_linf_band", "err_l2_band", "err_linf_interior",
                "err_l2_interior", "err_linf_all", "err_l2_all", "ref_err", "time_s", "status"):
        assert col in results.columns
    assert (results.role == "main").sum() == 3 * 2 * 2
    # one companion measurement (twice h/eps), for the one flat case: truncated interpolation
    companion = results[results.role == "companion"]
    assert len(companion) == 1 and companion.treatment.iloc[0] == "truncation"
    assert companion.operator.iloc[0] == "interpolation"
    report = (out / "report.md").read_text()
    assert "## tiny — wendland-c2, path h/eps=4" in report
    holds = _write(tmp_path, HOLDS, "holds.toml")
    fails = _write(tmp_path, """[[expect]]
scene = "tiny"
operator = "interpolation"
treatment = "truncation"
region = "band"
norm = "linf"
verdict = "consistent"
order = 2.0
source = "deliberately wrong"
""", "fails.toml")
    capsys.readouterr()
    scene = ["--scenes", str(tmp_path / "scene.toml")]
    assert main(["gate", "--results", str(out), "--expected", holds, *scene]) == 0
    assert main(["gate", "--results", str(out), "--expected", fails, *scene]) == 1
    assert "FAIL scene=tiny" in capsys.readouterr().out
    # strict: the rows that no expectation covers are shortfalls too
    assert main(["gate", "--results", str(out), "--expected", holds, *scene, "--strict"]) == 1
    assert "not covered by any expectation" in capsys.readouterr().out
    # the results of another suite are refused: its cases are missing, this scene is extra
    assert main(["gate", "--results", str(out), "--expected", holds]) == 1
    text = capsys.readouterr().out
    assert "missing case: scene=flat-wall-1d" in text and "not in the suite" in text


def test_the_gate_refuses_orders_that_do_not_follow_from_their_results(tmp_path, capsys):
    """A verdict edited by hand in a current orders.csv passed: the code and scene hashes were
    right. The gate computes every verdict again from results.csv and refuses a difference."""
    out = tmp_path / "out"
    scene = _write(tmp_path, GOOD)
    assert main(["run", scene, "--out", str(out), "--executor", "serial", "--no-figures"]) == 0
    holds = _write(tmp_path, HOLDS, "holds.toml")
    gate = ["gate", "--results", str(out), "--expected", holds, "--scenes", scene]
    orders = pd.read_csv(out / "orders.csv", dtype=str, keep_default_na=False)
    results = (out / "results.csv").read_bytes()
    capsys.readouterr()
    assert main(gate) == 0
    band = (orders.treatment == "truncation") & (orders.region == "band") & (orders.norm == "linf")
    edits = {"verdict": orders.assign(verdict=orders.verdict.where(~band, "consistent")),
             "order": orders.assign(order=orders.order.where(
                 ~(orders.order != ""), (orders.order.replace("", "0").astype(float) + 0.05)
                 .astype(str))),
             "dropped": orders[~band],
             "added": pd.concat([orders, orders[band].assign(treatment="mine")])}
    for what, edited in edits.items():
        edited.to_csv(out / "orders.csv", index=False)
        assert main(gate) == 2, what
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "do not follow from results.csv" in err, (what, err)
    orders.to_csv(out / "orders.csv", index=False)
    assert main(gate) == 0
    for content, message in ((None, "no results.csv beside orders.csv"),
                             (b"a,b\n1,2\n", "not the results.csv of a run"),
                             (b"\x00\x01", "is binary")):
        (out / "results.csv").unlink(missing_ok=True)
        if content is not None:
            (out / "results.csv").write_bytes(content)
        capsys.readouterr()
        assert main(gate) == 2, message
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, err
    (out / "results.csv").write_bytes(results)
    assert main(gate) == 0


def test_module_entry_point_prints_no_traceback(tmp_path):
    bad = _write(tmp_path, GOOD.replace('"wendland-c2"]', '"nope"]'))
    proc = subprocess.run([sys.executable, "-m", "sphverify", "run", bad, "--out",
                           str(tmp_path / "o")], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1


def test_non_periodic_field_on_a_periodic_domain_is_rejected(tmp_path, capsys):
    text = GOOD.replace('bounds = [0.0, 1.0]', 'bounds = [0.0, 1.0]\nperiodic = true').replace(
        '"truncation", "shepard"', '"none"')
    assert main(["run", _write(tmp_path, text), "--out", str(tmp_path / "o")]) == 2
    assert "not periodic across axis 0" in capsys.readouterr().err


FEM = """
name = "disc"
dim = 2
[domain]
kind = "disc"
center = [0.0, 0.0]
radius = 1.0
[field]
kind = "poisson"
f = "0"
dirichlet = "exp(x)*sin(y)"
[discretization]
kernels = ["wendland-c4"]
h = [0.3, 0.2, 0.15]
h_over_eps = 3.0
[study]
operators = ["gradient/corrected"]
treatments = ["shepard"]
"""


def test_run_vtu_and_cache_commands(tmp_path, capsys, monkeypatch):
    import meshio

    monkeypatch.setenv("SPHVERIFY_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "out"
    assert main(["run", _write(tmp_path, FEM), "--out", str(out), "--vtu", "--executor",
                 "serial", "--no-figures"]) == 0
    files = sorted((out / "vtu").glob("*.vtu"))
    assert len(files) == 3 and not (out / ".vtu-partial").exists()
    mesh = meshio.read(files[0])
    assert "error gradient-corrected" in mesh.point_data and "band" in mesh.point_data
    capsys.readouterr()
    assert main(["cache", "--list"]) == 0
    assert "1 cached reference(s)" in capsys.readouterr().out
    assert main(["cache", "--clear"]) == 0
    assert "removed 1" in capsys.readouterr().out


@pytest.mark.parametrize("content, message", [
    ("this is not a mesh", "cannot read mesh file"),
])
def test_unreadable_mesh_is_one_line_and_exit_2(tmp_path, capsys, content, message):
    mesh = tmp_path / "bad.msh"
    mesh.write_text(content)
    text = FEM.replace('kind = "disc"\ncenter = [0.0, 0.0]\nradius = 1.0',
                       f'kind = "mesh"\nfile = "{mesh}"')
    assert main(["run", _write(tmp_path, text), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err


def test_max_dofs_reaches_the_reference_guard(tmp_path, capsys, monkeypatch):
    """A max_dofs above the ceiling is refused in one line; --max-dofs lifts the ceiling (it is
    handed to the FEM guard, and to the workers, through SPHVERIFY_MAX_DOFS)."""
    monkeypatch.delenv("SPHVERIFY_MAX_DOFS", raising=False)   # restored after the test
    text = FEM.replace('dirichlet = "exp(x)*sin(y)"', 'dirichlet = "exp(x)*sin(y)"\nmax_dofs = 5e7')
    scene = _write(tmp_path, text)
    out = ["--out", str(tmp_path / "o"), "--executor", "serial", "--no-figures"]
    assert main(["run", scene, *out]) == 2
    err = capsys.readouterr().err
    assert "max_dofs" in err and err.count("\n") == 1
    assert main(["run", scene, *out, "--max-dofs", "abc"]) == 2
    assert "--max-dofs" in capsys.readouterr().err
    assert main(["run", scene, *out, "--max-dofs", "6e7"]) == 0


def test_a_run_option_before_run_is_not_undone_by_the_subcommand(tmp_path, capsys, monkeypatch):
    """`python -m sphverify --no-cache run X` once ran from the cache, and `--executor serial`
    before `run` ran in processes: the subcommand's own copy of each run option reset it to its
    default. Both placements now mean the same."""
    from sphverify.cli import _parser

    monkeypatch.setenv("SPHVERIFY_CACHE", str(tmp_path / "cache"))
    scene = _write(tmp_path, GOOD)
    rest = ["--out", str(tmp_path / "out"), "--quiet", "--no-figures"]
    for argv, cached in ((["run", scene], False), (["--no-cache", "run", scene], False),
                         (["run", scene, "--no-cache"], False), (["run", scene], True)):
        assert main([*argv, *rest]) == 0
        assert ("from the cache" in capsys.readouterr().out) == cached, argv
    for argv in (["--executor", "serial", "--max-memory", "2G", "run", scene],
                 ["run", scene, "--executor", "serial", "--max-memory", "2G"]):
        args = _parser().parse_args(argv)
        assert (args.executor, args.max_memory) == ("serial", 2 * 1024**3), argv


def test_the_suite_takes_an_output_folder(tmp_path, capsys, monkeypatch):
    """`python -m sphverify --suite full --out DIR` once failed with "invalid choice: 'DIR'":
    --out belonged to `run` alone. The suite now writes into DIR (by default reports/), and
    `run` by default into out/."""
    from sphverify import library
    from sphverify.cli import _parser

    parse = _parser().parse_args
    assert parse(["run", "x"]).out is None and parse(["--out", "F", "run", "x"]).out == "F"
    monkeypatch.setenv("SPHVERIFY_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(library, "suite", lambda name="default": [_write(tmp_path, GOOD)])
    out = tmp_path / "suite-out"
    assert main(["--suite", "full", "--out", str(out), "--quiet", "--no-figures"]) == 0
    assert (out / "report.md").exists() and (out / "results.csv").exists()
    capsys.readouterr()


@pytest.mark.parametrize("argv", [["run", "periodic-1d", "--no-figures", "--executor", "serial"],
                                  ["cache"]])
def test_a_cache_folder_that_is_a_file_is_one_line(tmp_path, capsys, argv):
    """run stored its first task under it: NotADirectoryError and a traceback."""
    afile = tmp_path / "afile"
    afile.write_text("")
    out = tmp_path / "out"
    assert main(argv + ["--out", str(out)] * (argv[0] == "run") + ["--cache", str(afile)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "the cache folder" in err and "is a file" in err
    assert not out.exists()
