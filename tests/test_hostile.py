"""Hostile input and faults: one line and exit 2 before anything is computed or written, a
``failed:`` row and exit 1 for a field that is not finite where it is sampled, nothing written
outside ``--out``, no process and no folder left behind by a run that is killed or interrupted.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from cli_scenes import TINY

from sphverify import boundary, budget, library, paths
from sphverify.cli import main
from sphverify.kernels import KERNELS

ROOT = Path(__file__).resolve().parent.parent

GOOD = TINY

GOOD2 = """
name = "tiny2"
dim = 2
[domain]
kind = "rectangle"
bounds = [[0.0, 1.0], [0.0, 1.0]]
[field]
u = "exp(0.9*x)*cos(0.7*y)"
v = ["sin(x)*cos(y)", "-cos(x)*sin(y)"]
[discretization]
kernels = ["wendland-c2"]
h = [0.3, 0.2]
h_over_eps = 2.0
[study]
operators = ["interpolation", "divergence/difference"]
treatments = ["shepard"]
"""


def sub(old: str, new: str, text: str = GOOD) -> str:
    """``text`` with one piece replaced (the piece must be there: a typo fails loudly)."""
    assert old in text, old
    return text.replace(old, new)


def name(value: str) -> str:
    return sub('name = "tiny"', f"name = {value}")


def field(u: str) -> str:
    return sub('u = "exp(0.9*x) + sin(2*x + 0.3)"', f"u = {u}")


KERNEL = '"wendland-c2"]'
TREAT = '"truncation", "shepard"]'
OPS = '["interpolation", "gradient/corrected"]'
H = "h = [0.08, 0.04, 0.02]"
PATH = "h_over_eps = 4.0"
STUDY_END = 'treatments = ["truncation", "shepard"]'
BOUNDS = "bounds = [0.0, 1.0]"

# (id, scene text, extra arguments, exit code, message fragment)
HOSTILE = [
    # names that would reach file names or report headings
    ("name-parent-dirs", name('"../../escaped"'), [], 2, "name: '../../escaped' is not a usable"),
    ("name-absolute", name('"/x/abs"'), [], 2, "name: '/x/abs' is not a usable"),
    ("name-newline", name('"a\\nb"'), [], 2, "name: 'a\\nb' is not"),
    ("name-heading", name('"x\\n## injected"'), [], 2, "is not a usable name"),
    ("name-carriage-return", name('"a\\rb"'), [], 2, "is not a usable name"),
    ("name-nul", name('"a\\u0000b"'), [], 2, "'a\\x00b' is not a usable"),
    ("name-300-chars", name('"' + "a" * 300 + '"'), [], 2, "at most 80 characters"),
    ("name-empty", name('""'), [], 2, "name: '' is not a usable"),
    ("name-dot", name('"."'), [], 2, "name: '.' is not"),
    ("name-dotdot", name('".."'), [], 2, "name: '..' is not"),
    ("name-hidden", name('".hidden"'), [], 2, "starting with a letter or digit"),
    ("name-option", name('"-rf"'), [], 2, "name: '-rf' is not"),
    ("name-space", name('"a b"'), [], 2, "name: 'a b' is not"),
    ("name-backslash", name('"a\\\\b"'), [], 2, "is not a usable name"),
    ("name-slash", name('"a/b"'), [], 2, "name: 'a/b' is not"),
    ("name-non-ascii", name('"é"'), [], 2, "is not a usable name"),
    ("name-not-a-string", name("5"), [], 2, "name: expected str"),
    ("key-with-newline", GOOD.replace("dim = 1", 'dim = 1\n"a\\nb" = 1'), [], 2,
     "a\\nb: unknown key"),
    ("kernel-with-newline", sub(KERNEL, '"x\\n# injected"]'), [], 2, "unknown kernel 'x\\n#"),
    # duplicates and empty lists
    ("kernel-twice", sub(KERNEL, '"wendland-c2", "wendland-c2"]'), [], 2,
     "discretization.kernels[1]: 'wendland-c2' is given twice"),
    ("treatment-twice", sub(TREAT, '"truncation", "shepard", "truncation"]'), [], 2,
     "study.treatments[2]: 'truncation' is given twice"),
    ("operator-twice", sub(OPS, '["interpolation", "interpolation"]'), [], 2,
     "study.operators[1]: 'interpolation' is given twice"),
    ("operator-overlap", sub(OPS, '["gradient", "gradient/corrected"]'), [], 2,
     "'gradient/corrected' repeats gradient/corrected"),
    ("h-twice", sub(H, "h = [0.08, 0.04, 0.04]"), [], 2,
     "discretization.h[2]: 0.04 is given twice"),
    ("eps-twice", sub(H + "\n" + PATH, "h = [0.1]\neps = [0.02, 0.01, 0.02]"), [], 2,
     "discretization.eps[2]: 0.02 is given twice"),
    ("eps-same-lattice", sub(H + "\n" + PATH, "h = [0.1]\neps = [0.02, 0.0201]"), [], 2,
     "the same particles as level 0"),
    ("level-twice", sub(STUDY_END, STUDY_END + '\nlevels = ["discrete", "discrete"]'), [], 2,
     "study.levels[1]: 'discrete' is given twice"),
    ("levels-empty", sub(STUDY_END, STUDY_END + "\nlevels = []"), [], 2,
     "study.levels: name at least one level"),
    ("operators-empty", sub(OPS, "[]"), [], 2, "name at least one operator"),
    ("treatments-empty", sub(TREAT, "]"), [], 2,
     "name at least one operator and one treatment"),
    ("kernels-empty", sub('["wendland-c2"]', "[]"), [], 2, "name at least one kernel"),
    ("h-empty", sub(H, "h = []"), [], 2, "at least two resolutions"),
    ("eps-empty", sub(H + "\n" + PATH, "h = [0.1]\neps = []"), [], 2, "at least two resolutions"),
    ("h-40-levels", sub(H, "h = [" + ", ".join(f"{0.08 * 0.97**k:.6f}" for k in range(40)) + "]"),
     [], 2, "40 resolutions (limit 32)"),
    # domain against spacing
    ("domain-below-spacing", sub(BOUNDS, "bounds = [0.0, 0.001]"), [], 2,
     "leaves 0 particle(s) across domain.bounds[0] = 0.001"),
    ("domain-three-spacings", sub(BOUNDS, "bounds = [0.0, 0.06]"), [], 2,
     "leaves 3 particle(s) across"),
    ("rectangle-thin-axis", sub("bounds = [[0.0, 1.0], [0.0, 1.0]]",
                                "bounds = [[0.0, 1.0], [0.0, 0.1]]", GOOD2), [], 2,
     "across domain.bounds[1] = 0.1"),
    ("disc-tiny", sub('kind = "rectangle"\nbounds = [[0.0, 1.0], [0.0, 1.0]]',
                      'kind = "disc"\ncenter = [0.0, 0.0]\nradius = 0.01', GOOD2).replace(
        '"divergence/difference"', '"gradient/standard"'), [], 2, "across domain.radius"),
    ("annulus-thin", sub('kind = "rectangle"\nbounds = [[0.0, 1.0], [0.0, 1.0]]',
                         'kind = "annulus"\ncenter = [0.0, 0.0]\ninner = 1.0\nouter = 1.1', GOOD2
                         ).replace('"divergence/difference"', '"gradient/standard"'), [], 2,
     "across domain.outer - domain.inner"),
    # fields that are not finite, or not real, where they are sampled
    ("field-exp-overflow", field('"exp(1000*x)"'), [], 2, "field 'exp(1000*x)' is inf at x = ("),
    ("field-log-negative", field('"log(x-2)"'), [], 2, "field 'log(x-2)' is nan at x = (0)"),
    ("field-sqrt-negative", field('"sqrt(x-2)"'), [], 2, "field 'sqrt(x-2)' is nan"),
    ("field-pole-at-wall", field('"1/x"'), [], 2, "field '1/x' is inf at x = (0)"),
    ("field-pole-inside", field('"1/(x-0.5)"'), [], 2, "is inf at x = (0.5)"),
    ("field-gradient-infinite-at-wall", field('"sqrt(x)"'), [], 2,
     "field 'sqrt(x)' (its gradient) is inf at x = (0)"),
    ("field-huge-constant", field('"10**1000*x"'), [], 2, "overflows double precision"),
    ("field-exp-constant", field('"exp(1000)*x"'), [], 2, "constant 'exp(1000)' overflows"),
    ("field-float-overflow", field('"1e308*10*x"'), [], 2, "overflows double precision"),
    ("field-imaginary-unit", field('"sqrt(-1)*x"'), [], 2, "constant 'I' is complex"),
    ("field-log-minus-one", field('"log(-1) + x"'), [], 2, "is complex"),
    ("field-cube-root-negative", field('"(-8)**(1/3)*x"'), [], 2, "is complex"),
    ("field-float-power-negative", field('"(-1)**0.5*x"'), [], 2, "is complex"),
    ("field-inf-literal", field('"1e400*x"'), [], 2, "infinite"),
    ("field-huge-power", field('"x**100000"'), [], 2, "is too large"),
    ("field-vector-nan", sub('v = ["sin(x)*cos(y)", "-cos(x)*sin(y)"]',
                             'v = ["sin(x)*cos(y)", "log(y - 5)"]', GOOD2), [], 2,
     "field.v: field 'log(y - 5)' is nan"),
    ("field-nan-between-probes", field('"sqrt(cos(32*pi*x))"'), [], 1,
     "rows failed; first: tiny wendland-c2 interpolation/plain truncation h = 0.08: failed: "
     "field 'sqrt(cos(32*pi*x))' is nan at x = ("),
    # numbers TOML allows that a scene cannot use
    ("h-nan", sub(H, "h = [0.08, nan]"), [], 2, "discretization.h[1]: expected a finite number"),
    ("h-inf", sub(H, "h = [inf, 0.04]"), [], 2, "expected a finite number, got inf"),
    ("ratio-inf", sub(PATH, "h_over_eps = inf"), [], 2, "h_over_eps[0]: expected a finite"),
    ("jitter-nan", sub(PATH, PATH + '\nlattice = "jittered"\njitter = nan'), [], 2,
     "discretization.jitter"),
    ("quadrature-zero", sub(STUDY_END, STUDY_END + "\nquadrature = 0"), [], 2,
     "study.quadrature"),
    ("bounds-huge", sub(BOUNDS, "bounds = [-1e308, 1e308]"), [], 2, "domain: its extent overflows"),
    # resources
    ("h-over-eps-3000", sub(H + "\n" + PATH, "h = [0.5, 0.25]\nh_over_eps = 3000.0"), [], 2,
     "discretization (level 1): kernel wendland-c2, h = 0.25, eps = 8.33333e-05, discrete needs "
     "~1.4e+08 neighbour pairs"),
    ("memory-limit-small", GOOD, ["--max-memory", "16K"], 2, "for one task (--max-memory 16 KiB)"),
    ("memory-limit-not-a-size", GOOD, ["--max-memory", "lots"], 2,
     "--max-memory: expected a size like 8G"),
    ("memory-limit-zero", GOOD, ["--max-memory", "0"], 2, "--max-memory: expected a size"),
    ("particles-1e9", sub(H, "h = [0.08, 1e-8]"), [], 2, "particles (limit 4e+06)"),
    ("eps-exponent-tiny", sub(PATH, "eps_exponent = 8.0"), [], 2, "particles"),
    ("continuous-quadrature-huge", sub(STUDY_END, STUDY_END + '\nlevels = ["continuous"]\n'
                                                  "quadrature = 1000000"), [], 2,
     "study.quadrature: the continuous level at h = 0.08 needs"),
    ("continuous-memory", sub(STUDY_END, STUDY_END + '\nlevels = ["continuous"]'),
     ["--max-memory", "1M"], 2, "study.quadrature (continuous level 0)"),
    # TOML that is not a scene
    ("not-toml", "name = [", [], 2, "not valid TOML"),
    ("empty-file", "", [], 2, "name: missing"),
    ("nested-arrays", "a = " + "[" * 5000 + "]" * 5000, [], 2, "not valid TOML"),
    ("section-not-a-table", sub("[study]\n", "study = 5\n[x]\n"), [], 2, "unknown key"),
]


@pytest.fixture
def run_cli(tmp_path, capsys):
    """Run the command line in this process on a scene text; (exit code, stderr, out folder)."""
    def go(text: str, *args: str, executor: str = "serial"):
        scene = tmp_path / "scene.toml"
        scene.write_text(text)
        out = tmp_path / "out"
        code = main(["run", str(scene), "--out", str(out), "--executor", executor,
                     "--no-figures", *args])
        return code, capsys.readouterr().err, out
    return go


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith(".sphverify-"))


@pytest.mark.filterwarnings("error::RuntimeWarning")   # on a terminal: a second stderr line
@pytest.mark.parametrize("text, args, code, message", [c[1:] for c in HOSTILE],
                         ids=[c[0] for c in HOSTILE])
def test_hostile_scene_is_one_line_and_the_right_exit_code(run_cli, tmp_path, text, args, code,
                                                           message):
    got, err, out = run_cli(text, *args)
    assert got == code, err
    assert err.count("\n") == 1 and err.startswith("sphverify: "), err
    assert "Traceback" not in err
    assert message in err, err
    if code == 2:
        assert not out.exists(), "a refused scene must leave nothing behind"
    assert _leftovers(tmp_path) == []


def test_the_table_is_large():
    assert len(HOSTILE) >= 60


def test_a_field_that_is_nan_between_the_probes_fails_its_rows_with_the_point(run_cli):
    code, err, out = run_cli(field('"sqrt(cos(32*pi*x))"'))
    assert code == 1
    results = pd.read_csv(out / "results.csv")
    assert results.status.str.startswith(
        "failed: field 'sqrt(cos(32*pi*x))' is nan at x = (").all()
    x = float(results.status.iloc[0].split("x = (")[1].rstrip(")"))
    assert np.cos(32 * np.pi * x) < 0          # the point named is one where the field is NaN
    orders = pd.read_csv(out / "orders.csv")
    assert len(orders) and (orders.verdict == "no-data").all()


# ---- the scene path and the output folder ------------------------------------------------------

def _fifo(tmp_path):
    p = tmp_path / "fifo.toml"
    os.mkfifo(p)
    return p


def _big(tmp_path):
    p = tmp_path / "big.toml"
    p.write_text("# " + "x" * 2_000_000 + "\n" + GOOD)
    return p


def _binary(tmp_path):
    p = tmp_path / "binary.toml"
    p.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\xff\xfe")
    return p


def _link_to_zero(tmp_path):
    p = tmp_path / "zero.toml"
    p.symlink_to("/dev/zero")
    return p


@pytest.mark.parametrize("make, message", [
    (lambda t: t, "is a folder, not a scene file"),
    (lambda t: Path("/dev/zero"), "/dev/zero: not a regular file"),
    (_link_to_zero, "not a regular file"),
    (_fifo, "not a regular file (a device, FIFO or socket)"),
    (_big, "larger than a scene file can be (limit 1 MB)"),
    (_binary, "not valid TOML (not UTF-8 text)"),
    (lambda t: t / "absent.toml", "no such scene file"),
])
def test_a_scene_path_that_is_not_a_small_regular_file_is_refused_unread(tmp_path, capsys, make,
                                                                           message):
    code = main(["run", str(make(tmp_path)), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and message in err, err


def test_the_same_scene_twice_and_two_scenes_with_one_name_are_refused(tmp_path, capsys):
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    a.write_text(GOOD)
    b.write_text(GOOD.replace("h_over_eps = 4.0", "h_over_eps = 3.0"))
    out = tmp_path / "out"
    assert main(["run", str(a), str(a), "--out", str(out)]) == 2
    assert f"{a}: given twice" in capsys.readouterr().err
    assert main(["run", str(a), str(b), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"{b}: named 'tiny' like {a}" in err and err.count("\n") == 1
    assert not out.exists()


def _file(t):
    (t / "out").write_text("not a folder")


def _figures_link(t):
    (t / "out").mkdir()
    (t / "elsewhere").mkdir()
    (t / "out" / "figures").symlink_to(t / "elsewhere")


def _results_folder(t):
    (t / "out" / "results.csv").mkdir(parents=True)


@pytest.mark.parametrize("out, prepare, message", [
    ("out", _file, "is a file, not a folder"),
    ("out/deeper", _file, "is a file, not a folder"),
    ("/proc/sphverify-out", None, "a system folder"),
    ("/dev/null/out", None, "a system folder"),
    ("out", _figures_link, "is not a plain folder (a file or a link)"),
    ("out", _results_folder, "results.csv is a folder, not a file"),
])
def test_an_unusable_output_folder_is_refused_before_computing(tmp_path, capsys, out, prepare,
                                                                 message):
    if prepare is not None:
        prepare(tmp_path)
    scene = tmp_path / "scene.toml"
    scene.write_text(GOOD)
    target = out if out.startswith("/") else str(tmp_path / out)
    assert main(["run", str(scene), "--out", target, "--executor", "serial"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err
    assert not (tmp_path / "elsewhere").exists() or not any((tmp_path / "elsewhere").iterdir())


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes to read-only folders")
def test_a_read_only_output_folder_is_refused(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    out.chmod(0o500)
    scene = tmp_path / "scene.toml"
    scene.write_text(GOOD)
    try:
        assert main(["run", str(scene), "--out", str(out)]) == 2
        assert "cannot write to" in capsys.readouterr().err
    finally:
        out.chmod(0o700)


# ---- the gate's own input ---------------------------------------------------------------------

HEAD = ("scene,kernel,operator,variant,treatment,level,path,region,norm,order,verdict,floor,"
        "finest_err,finest_rel\n")
ROW = ("tiny,wendland-c2,interpolation,plain,truncation,discrete,h/eps=4,band,linf,0.01,"
       "inconsistent,1.0,1.0,0.5\n")
EXPECT = '[[expect]]\nscene = "tiny"\nverdict = "inconsistent"\nsource = "(1 - gamma) u"\n'
ORDERED = EXPECT.replace('"inconsistent"', '"consistent"') + "order = 1.0\n"


def _folder(path: Path) -> None:
    path.mkdir()


# (id, orders.csv: text, bytes or a maker; expected.toml: the same; exit code; message)
GATE = [
    ("orders-empty", b"", EXPECT, 2, "the orders file is empty"),
    ("orders-blank", "\n\n", EXPECT, 2, "the orders file is empty"),
    ("orders-binary", b"PK\x03\x04\x00\x00\x08\x00", EXPECT, 2, "is binary (it holds NUL"),
    ("orders-not-utf8", b"\xff\xfe\xfd", EXPECT, 2, "the orders file is not UTF-8 text"),
    ("orders-truncated", HEAD + ROW + ROW[:30], EXPECT, 2,
     "line 3 has 3 fields, the header 14 (a truncated or damaged file?)"),
    ("orders-cut-cell", HEAD + ROW.replace("truncation", ""), EXPECT, 2, "line 2 has no treatment"),
    ("orders-column-twice", HEAD.replace("norm", "scene") + ROW, EXPECT, 2,
     "a column name is given twice"),
    ("orders-bad-quote", HEAD + ROW.replace("tiny", '"ti"ny'), EXPECT, 2, "not a readable CSV"),
    ("orders-missing-column", HEAD.replace(",verdict", "") + ROW.replace(",inconsistent", ""),
     EXPECT, 2, "no column verdict"),
    ("orders-extra-fields", HEAD + ROW.replace("\n", ",x,y\n"), EXPECT, 2,
     "line 2 has 16 fields, the header 14"),
    ("orders-unknown-verdict", HEAD + ROW.replace("inconsistent", "splendid"), EXPECT, 2,
     "line 2: unknown verdict 'splendid'"),
    ("orders-order-not-a-number", HEAD + ROW.replace("0.01", "abc"), EXPECT, 2,
     "line 2: order 'abc' is not a number"),
    ("orders-a-folder", _folder, EXPECT, 2, "is a folder, not an orders file"),
    ("orders-header-only", HEAD, EXPECT, 2, "the orders file holds no rows"),
    # a case given twice passed: an edited file could carry one row that holds, one that fails
    ("orders-case-twice", HEAD + ROW + ROW.replace("inconsistent", "consistent"), EXPECT, 2,
     "line 3 repeats the case of line 2"),
    ("expect-a-number", HEAD + ROW, "expect = 5\n", 2, "expect must be an array of tables"),
    ("expect-list-of-numbers", HEAD + ROW, "expect = [5]\n", 2, "expect[0]: expected a table"),
    ("tol-a-string", HEAD + ROW, ORDERED + 'tol = "a"\n', 2, "tol must be a finite number"),
    ("tol-inf", HEAD + ROW, ORDERED + "tol = inf\n", 2, "tol must be a finite number, got inf"),
    ("tol-nan", HEAD + ROW, ORDERED + "tol = nan\n", 2, "tol must be a finite number, got nan"),
    ("tol-negative", HEAD + ROW, ORDERED + "tol = -0.1\n", 2, "tol must be positive"),
    ("tol-without-order", HEAD + ROW, EXPECT + "tol = 0.1\n", 2,
     "an 'inconsistent' case has no order"),
    # a tolerance widened until anything holds: order 1 +- 1e9, a floor anywhere in [0, 2x]
    ("tol-vacuous", HEAD + ROW, ORDERED + "tol = 1e9\n", 2, "tol = 1e+09 is too wide"),
    ("tol-half", HEAD + ROW, ORDERED + "tol = 0.5\n", 2, "(tol < 0.5)"),
    ("floor-tol-vacuous", HEAD + ROW, EXPECT + "floor = 1.0\nfloor_tol = 1.0\n", 2,
     "accepts a floor of zero"),
    ("floor-negative", HEAD + ROW, EXPECT + "floor = -1.0\n", 2, "floor must be positive"),
    ("order-inf", HEAD + ROW, EXPECT.replace('"inconsistent"', '"consistent"') + "order = inf\n",
     2, "order must be a finite number"),
    ("floor-nan", HEAD + ROW, EXPECT + "floor = nan\n", 2, "floor must be a finite"),
    ("scene-not-a-string", HEAD + ROW, EXPECT.replace('"tiny"', "5"), 2,
     "scene must be a string or a list"),
    ("source-not-a-string", HEAD + ROW, EXPECT.replace('"(1 - gamma) u"', "5"), 2,
     "needs a source"),
    ("expected-a-folder", HEAD + ROW, _folder, 2, "is a folder, not an expectations file"),
    ("expected-not-utf8", HEAD + ROW, b"\xff\xfe", 2, "expectations file is not UTF-8 text"),
    ("expected-nested", HEAD + ROW, "a = " + "[" * 5000 + "]" * 5000, 2, "nested too deeply"),
]


def _put(path: Path, content) -> None:
    if callable(content):
        content(path)
    elif isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)


@pytest.mark.parametrize("orders, expected, code, message", [g[1:] for g in GATE],
                         ids=[g[0] for g in GATE])
def test_bad_gate_input_is_one_line_and_exit_2(tmp_path, capsys, orders, expected, code,
                                               message):
    results = tmp_path / "results"
    results.mkdir()
    _put(results / "orders.csv", orders)
    _put(tmp_path / "expected.toml", expected)
    got = main(["gate", "--results", str(results), "--expected", str(tmp_path / "expected.toml")])
    captured = capsys.readouterr()
    assert got == code, captured.err
    text = captured.err if code == 2 else captured.out
    assert message in text, text
    if code == 2:
        assert captured.err.count("\n") == 1 and "Traceback" not in captured.err


def test_a_good_orders_file_passes_the_gate(tmp_path, capsys):
    """The table above is not refusing everything: the orders of a real run, well formed, hold
    (the gate also checks them against the scene they came from)."""
    scene = tmp_path / "scene.toml"
    scene.write_text(GOOD)
    out = tmp_path / "results"
    assert main(["run", str(scene), "--out", str(out), "--executor", "serial",
                 "--no-figures"]) == 0
    keys = ('operator = "interpolation"\ntreatment = "truncation"\nregion = "band"\n'
            'norm = "linf"\n')
    (tmp_path / "e.toml").write_text(EXPECT.replace("verdict", keys + "verdict", 1))
    assert main(["gate", "--results", str(out), "--expected", str(tmp_path / "e.toml"),
                 "--scenes", str(scene)]) == 0


# ---- nothing outside --out ---------------------------------------------------------------------

def _tree(root: Path) -> set[Path]:
    return {p for p in root.rglob("*")}


@pytest.mark.parametrize("hostile", ['"../../escaped"', '"/tmp/sphverify-abs"', '"a\\nb"',
                                     '"..\\u0000"'])
def test_a_hostile_scene_name_writes_nothing_anywhere(tmp_path, capsys, hostile):
    work = tmp_path / "a" / "b"
    work.mkdir(parents=True)
    scene = work / "scene.toml"
    scene.write_text(name(hostile))
    before = _tree(tmp_path)
    assert main(["run", str(scene), "--out", str(work / "out"), "--vtu"]) == 2
    assert _tree(tmp_path) == before
    assert not Path("/tmp/sphverify-abs").exists()


def test_hostile_kernel_and_treatment_names_stay_inside_out_and_out_of_headings(
        tmp_path, capsys, monkeypatch):
    """Names made in Python bypass the scene-name rule: the slug still keeps every file inside
    --out and one_line keeps every name on its line of report.md."""
    evil_kernel = "../../k\n# injected kernel"
    evil_treatment = "/tmp/t\n## injected treatment|"
    monkeypatch.setitem(KERNELS, evil_kernel,
                        dataclasses.replace(KERNELS["wendland-c2"], name=evil_kernel))
    monkeypatch.setitem(boundary.TREATMENTS, evil_treatment,
                        dataclasses.replace(boundary.TREATMENTS["shepard"], name=evil_treatment))
    work = tmp_path / "a" / "b"
    work.mkdir(parents=True)
    scene = work / "scene.toml"
    def toml(text):
        return text.encode("unicode_escape").decode()

    scene.write_text(sub(TREAT, f'"truncation", "{toml(evil_treatment)}"]').replace(
        KERNEL, f'"{toml(evil_kernel)}"]'))
    out = work / "out"
    before = _tree(tmp_path)
    assert main(["run", str(scene), "--out", str(out), "--vtu", "--executor", "serial"]) == 0
    written = _tree(tmp_path) - before
    assert written and all(p == out or out in p.parents for p in written), sorted(written)
    assert len(list((out / "vtu").glob("*.vtu"))) == 3 * 2
    assert len(list((out / "figures").glob("*.png"))) == 2
    report = (out / "report.md").read_text()
    assert not [line for line in report.splitlines() if "injected" in line
                and line.lstrip().startswith("#")
                and not line.startswith(("## tiny", "### tiny", "#### tiny"))]
    assert "\\n# injected kernel" in report


def test_slug_is_a_safe_file_name_and_keeps_the_usual_spelling():
    assert paths.slug("flat-wall-1d_wendland-c2_h/eps=4_discrete") == \
        "flat-wall-1d_wendland-c2_h-eps4_discrete"
    assert paths.slug("square_cubic_eps=2h^2_continuous") == "square_cubic_eps2h2_continuous"
    assert paths.slug("a/b") == paths.slug("a-b") == "a-b"     # the one spelling, documented
    names = ["../../x", "/abs", "a\nb", "a\x00b", "x" * 300, "", ".", "..", ".hidden", "-rf",
             "é", "a b", "a-b", "a\\b", "a b ", "x" * 301]
    slugs = [paths.slug(n) for n in names]
    for s in slugs:
        assert s and len(s) <= paths.SLUG_LENGTH + 9 and s[0] not in ".-"
        assert "/" not in s and "\0" not in s and "\n" not in s
        assert Path(s).name == s and s not in (".", "..")
    assert len(set(slugs)) == len(slugs)          # no two names become the same file


def test_one_line_escapes_control_characters():
    assert paths.one_line("a\nb\x00c\x1b") == "a\\nb\\x00c\\x1b"
    assert len(paths.one_line("x" * 1000)) == 300


# ---- temporary folders, Ctrl-C, SIGTERM, kill -9 -------------------------------------------

SLOW = """
name = "slow"
dim = 2
[domain]
kind = "rectangle"
bounds = [[0.0, 1.0], [0.0, 1.0]]
[field]
u = "exp(0.9*x)*cos(0.7*y)"
[discretization]
kernels = ["wendland-c2", "cubic"]
h = [0.1, 0.05, 0.025, 0.0125]
h_over_eps = 3.0
[study]
operators = ["interpolation", "gradient", "laplacian"]
treatments = ["truncation", "shepard", "ghost-antisymmetric"]
"""


def _children(pid: int) -> list[int]:
    out = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                stat = (p / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(p.name))
    return out


def _running(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


# The run starts as from a terminal, whatever this process's signal state: Ctrl-C and SIGTERM
# unblocked and handled by default (a blocked or ignored SIGINT is inherited across exec, and the
# test would then measure the test process, not the run).
FRESH_SIGNALS = ("import os, signal, sys; "
                 "signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM}); "
                 "signal.signal(signal.SIGINT, signal.SIG_DFL); "
                 "os.execv(sys.executable, [sys.executable] + sys.argv[1:])")


def _start_slow_run(tmp_path, *extra):
    """A run in its own session, returned once its pool (two workers and the resource
    tracker) is up and computing (with no task cache: the tasks a killed run finished would
    otherwise let the next one end before it is interrupted)."""
    scene = tmp_path / "slow.toml"
    scene.write_text(SLOW)
    proc = subprocess.Popen(
        [sys.executable, "-c", FRESH_SIGNALS, "-m", "sphverify", "run", str(scene),
         "--out", str(tmp_path / "out"), "--executor", "processes", "--no-figures",
         "--no-cache", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(ROOT)})
    deadline = time.monotonic() + 60
    while len(_children(proc.pid)) < 3 and time.monotonic() < deadline:
        time.sleep(0.1)
    children = _children(proc.pid)
    assert len(children) >= 2, "the pool did not start"
    time.sleep(1.0)                           # the workers are into their first tasks
    return proc, children


def _gone(pids: list[int], seconds: float = 10.0) -> list[int]:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and any(_running(p) for p in pids):
        time.sleep(0.1)
    return [p for p in pids if _running(p)]


linux_only = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="Linux /proc")


@linux_only
@pytest.mark.parametrize("how, code, line", [
    ("ctrl-c", 130, "sphverify: interrupted (Ctrl-C)\n"),
    ("sigterm", 143, "sphverify: terminated (SIGTERM)\n"),
])
def test_ctrl_c_and_sigterm_exit_with_one_line_and_take_the_workers_along(tmp_path, how, code,
                                                                          line):
    proc, children = _start_slow_run(tmp_path, "--vtu")
    if how == "ctrl-c":                       # a terminal sends it to the whole process group
        os.killpg(proc.pid, signal.SIGINT)
    else:
        os.kill(proc.pid, signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == code and err == line, err
    assert _gone(children) == []
    assert _leftovers(tmp_path) == [] and not (tmp_path / "out").exists()


@linux_only
def test_a_ctrl_c_while_the_workers_start_is_not_lost():
    """The parent blocks Ctrl-C while it starts workers (which inherit the mask and then
    ignore it). One that arrives meanwhile, with another thread alive as the pool's manager
    thread is, still ends in KeyboardInterrupt: taken by that thread and raised in the main one,
    or delivered when the window closes (ignoring it instead dropped it)."""
    import threading

    from sphverify.study.sweep import _sigint_blocked

    handler = signal.signal(signal.SIGINT, signal.default_int_handler)
    mask = signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    stop = threading.Event()
    other = threading.Thread(target=stop.wait, daemon=True)
    other.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            with _sigint_blocked():
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.05)
            time.sleep(0.05)
        assert signal.SIGINT not in signal.pthread_sigmask(signal.SIG_BLOCK, set())
    finally:
        stop.set()
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        signal.signal(signal.SIGINT, handler)


@linux_only
def test_kill_9_leaves_no_process_and_no_folder(tmp_path):
    proc, children = _start_slow_run(tmp_path, "--vtu")
    assert _leftovers(tmp_path), "the VTU files are staged beside --out while computing"
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=30)
    assert _gone(children) == [], "workers or the resource tracker outlived a killed run"
    deadline = time.monotonic() + 5
    while _leftovers(tmp_path) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert _leftovers(tmp_path) == [] and not (tmp_path / "out").exists()


@linux_only
def test_a_worker_that_dies_ends_the_run_with_one_line_and_exit_1(tmp_path):
    proc, children = _start_slow_run(tmp_path)
    workers = [p for p in children
               if b"resource_tracker" not in Path(f"/proc/{p}/cmdline").read_bytes()]
    os.kill(workers[0], signal.SIGKILL)          # what the kernel's OOM killer does
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 1
    assert err == "sphverify: failed: a worker process died (killed, or out of memory): " \
                  "no results\n"
    assert _gone(children) == [] and not (tmp_path / "out").exists()


def test_a_folder_left_by_a_dead_run_is_swept_and_a_live_one_is_kept(tmp_path, run_cli):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()
    stale = tmp_path / f".sphverify-{dead}-report-abc"
    live = tmp_path / f".sphverify-{os.getppid()}-report-def"
    for p in (stale, live):
        (p / "figures").mkdir(parents=True)
    code, err, out = run_cli(GOOD)
    assert code == 0, err
    assert not stale.exists() and live.exists()
    assert _leftovers(tmp_path) == [live.name]


def test_no_figures_keeps_an_existing_figures_folder(tmp_path, run_cli):
    figures = tmp_path / "out" / "figures"
    figures.mkdir(parents=True)
    (figures / "mine.txt").write_text("kept")
    (figures / "old.png").write_bytes(b"png")
    code, err, out = run_cli(GOOD)
    assert code == 0, err
    assert sorted(p.name for p in figures.iterdir()) == ["mine.txt", "old.png"]
    assert "![" not in (out / "report.md").read_text()


def test_figures_replace_the_old_pngs_only(tmp_path, capsys):
    figures = tmp_path / "out" / "figures"
    figures.mkdir(parents=True)
    (figures / "mine.txt").write_text("kept")
    (figures / "stale.png").write_bytes(b"png")
    scene = tmp_path / "scene.toml"
    scene.write_text(GOOD)
    assert main(["run", str(scene), "--out", str(tmp_path / "out"), "--executor", "serial"]) == 0
    names = sorted(p.name for p in figures.iterdir())
    assert "mine.txt" in names and "stale.png" not in names and len(names) == 3


# ---- the memory estimate -------------------------------------------------------------------

MEASURE = """
import sys
from sphverify import budget, study
from sphverify.scene import load_scene
scene = load_scene(sys.argv[1])
study.warm_up()
def status(key):
    for line in open("/proc/self/status"):
        if line.startswith(key):
            return int(line.split()[1]) * 1024
base = status("VmRSS")
open("/proc/self/clear_refs", "w").write("5")
i = int(sys.argv[2]) if len(sys.argv) > 2 else 0
study.run_task(study.tasks(scene)[i])
print(status("VmHWM") - base, budget.estimates(scene)[i].bytes)
"""


@linux_only
def test_the_memory_estimate_bounds_a_measured_task(tmp_path):
    """One task of ~8e5 pairs (2-D, three closings, gradients and a Laplacian): its measured
    peak is below the estimate, and not by more than a third."""
    scene = tmp_path / "m.toml"
    scene.write_text(sub("h = [0.3, 0.2]\nh_over_eps = 2.0", "h = [0.1, 0.05]\nh_over_eps = 5.0",
                         GOOD2).replace('["interpolation", "divergence/difference"]',
                                        '["gradient", "laplacian/morris"]').replace(
        '["shepard"]', '["truncation", "shepard", "ghost-antisymmetric"]'))
    proc = subprocess.run([sys.executable, "-c", MEASURE, str(scene)], capture_output=True,
                          text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=120)
    peak, estimate = map(float, proc.stdout.split())
    assert 0.67 * estimate < peak <= estimate, (peak, estimate)


@linux_only
def test_every_way_a_treatment_closes_the_support_is_charged():
    """catalogue-1d's finest task: 14 treatments closing the support in 8 ways, 5 of them
    renormalised, each with its own coefficient tables and scaled pair values. Counted by
    (ghosts, Shepard) as before, that was 4 closings and an estimate of 105 MB for a measured
    peak of 188-206 MB; each closing is now charged."""
    proc = subprocess.run([sys.executable, "-c", MEASURE,
                           str(library.scene_file("catalogue-1d")), "3"], capture_output=True,
                          text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=300)
    peak, estimate = map(float, proc.stdout.split())
    assert peak <= estimate, (peak, estimate)


def test_a_task_is_refused_only_when_it_alone_exceeds_the_limit(make_scene_dict):
    from sphverify.scene import SceneError, scene_from_dict

    scene = scene_from_dict(make_scene_dict(2, discretization={"h": [0.1, 0.05],
                                                               "h_over_eps": 4.0}))
    largest = max(e.bytes for e in budget.estimates(scene))
    budget.check([scene], int(largest) + 1)
    with pytest.raises(SceneError, match="for one task"):
        budget.check([scene], int(largest) - 1)


def test_a_task_is_charged_at_its_own_spacing_and_cases(make_scene_dict):
    """A companion at half the spacing holds ~4^d the pairs of its level; a subset of the
    cases, fewer coefficient tables."""
    from sphverify.scene import scene_from_dict

    scene = scene_from_dict(make_scene_dict(
        2, discretization={"h": [0.1, 0.05], "h_over_eps": 4.0},
        study={"operators": ["gradient/standard", "laplacian/morris"],
               "treatments": ["truncation", "shepard", "ghost-antisymmetric"]}))
    task = {"kernel": scene.kernels[0], "resolution": 0, "level": "discrete"}
    main = budget.estimate(scene, task)
    assert main.bytes == budget.estimates(scene)[0].bytes
    fine = budget.estimate(scene, task | {"eps_factor": 0.5})
    assert fine.pairs / main.pairs == pytest.approx(4.0**2)
    one = budget.estimate(scene, task | {"treatments": scene.treatments[:1],
                                         "operators": ["/".join(scene.operators[0])]})
    assert one.pairs <= main.pairs and one.bytes < main.bytes


@pytest.mark.parametrize("text, size", [("8G", 8 * 2**30), ("512M", 512 * 2**20),
                                        ("1.5T", int(1.5 * 2**40)), ("2GiB", 2 * 2**30),
                                        ("8e9", 8 * 10**9), ("64k", 64 * 2**10)])
def test_parse_size(text, size):
    assert budget.parse_size(text) == size


@linux_only
def test_the_wall_quadrature_and_the_dummy_interpolation_are_charged():
    """catalogue-box3d's coarsest task (3-D slab, 14 treatments): the boundary integrals' wall
    nodes (~1e3 per target near a wall) and the MLS/Shepard interpolation at the dummy layer
    are pairs the task holds. Without them the estimate was 125 MB for a peak of 1100 MB."""
    proc = subprocess.run([sys.executable, "-c", MEASURE,
                           str(library.scene_file("catalogue-box3d")), "0"], capture_output=True,
                          text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=300)
    peak, estimate = map(float, proc.stdout.split())
    assert peak <= estimate, (peak, estimate)
