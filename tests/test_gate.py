"""The gate: exit codes, missing results, and planted mutations that it must catch."""

from __future__ import annotations

import dataclasses
import fnmatch
from pathlib import Path

import numpy as np
import pytest

import sphverify as sv
from sphverify import operators
from sphverify.gate import GateError, check, load_expected

ROOT = Path(__file__).resolve().parent.parent
EXPECTED = ROOT / "reference" / "expected.toml"


def _scene() -> sv.Scene:
    """flat-wall-1d with one kernel: the near-wall rows of docs/theory.md §4.10, in seconds."""
    data = sv.load_scene(ROOT / "reference/scenes/flat-wall-1d.toml").to_dict()
    data = {**data, "discretization": {**data["discretization"], "kernels": ["wendland-c2"]}}
    return sv.scene_from_dict(data)


def _expectations():
    """The expectations that apply to the discrete flat-wall-1d scene (never an empty list)."""
    exps = [e for e in load_expected(EXPECTED)
            if any(fnmatch.fnmatchcase("flat-wall-1d", p) for p in e.match.get("scene", "*"))
            and {"*", "wendland-c2"} & set(e.match.get("kernel", ("*",)))]
    assert len(exps) > 10
    return exps


@pytest.fixture(scope="module")
def baseline():
    return sv.run(_scene()).orders


def test_unmutated_operators_meet_every_expectation(baseline):
    assert check(baseline, _expectations()) == []


def _mutated(monkeypatch, key, build):
    form = operators.OPERATORS[key]
    monkeypatch.setitem(operators.OPERATORS, key, dataclasses.replace(form, build=build(form)))


def test_wrong_sign_of_the_kernel_gradient_fails_the_gate(monkeypatch):
    def flip(form):
        def build(blocks, dim, x):
            op = form.build(blocks, dim, x)
            for row in op.entries:
                for e in row:
                    e.coef[:] = [-c for c in e.coef]
                    e.diag[:] = -e.diag
            return op
        return build

    for variant in ("standard", "difference", "symmetric", "corrected"):
        _mutated(monkeypatch, ("gradient", variant), flip)
    short = check(sv.run(_scene()).orders, _expectations())
    assert any("operator=gradient" in s and "ghost-antisymmetric" in s for s in short)


def test_dropped_volume_fails_the_gate(monkeypatch):
    original = operators.block

    def no_volume(x, y, volume, kernel, h):
        return original(x, y, np.ones_like(volume), kernel, h)

    monkeypatch.setattr(operators, "block", no_volume)
    short = check(sv.run(_scene()).orders, _expectations())
    assert any("operator=interpolation" in s and "treatment=shepard" not in s for s in short)


def test_a_missing_result_is_a_failure(baseline):
    short = check(baseline[baseline.operator != "laplacian"], _expectations())
    assert any(s.startswith("missing result") and "laplacian" in s for s in short)


def test_order_tolerance_is_two_sided(baseline):
    e = next(e for e in _expectations()
             if e.order == 1.0 and "shepard" in e.match.get("treatment", ()))
    tight = dataclasses.replace(e, order=1.5, tol=0.1)
    assert check(baseline, [tight])
    loose = dataclasses.replace(e, order=0.5, tol=0.1)
    assert check(baseline, [loose])


E = "[[expect]]\nsource = 'x'\n"


@pytest.mark.parametrize("text, message", [
    ("[[expect]]\nverdict = 'consistent'\n", "needs a source"),
    (E + "verdict = 'great'\n", "verdict must be one of"),
    (E + "verdict = 'inconsistent'\nbogus = 1\n", "unknown key 'bogus'"),
    (E + "verdict = 'consistent'\norder = 1\nmin_order = 1\n", "unknown key 'min_order'"),
    (E + "verdict = 'consistent'\n", "needs an order"),
    (E + "verdict = 'inconsistent'\norder = 0\n", "has no order"),
    (E + "verdict = 'saturated'\n", "needs its floor"),
    (E + "verdict = 'consistent'\norder = 1\nfloor = 1\n", "has no floor"),
    (E + "verdict = 'saturated'\nfloor = 1\nfloor_rel = 1\n", "not both"),
    (E + "verdict = 'consistent'\norder = 1\ntol = inf\n", "tol must be a finite number"),
    (E + "verdict = 'consistent'\norder = 1\ntol = 'a'\n", "tol must be a finite number"),
    (E + "verdict = 'consistent'\norder = 1\ntol = -0.1\n", "tol must be positive"),
    (E + "verdict = 'consistent'\norder = nan\n", "order must be a finite number"),
    (E + "verdict = 'inconsistent'\nkernel = '[!g]*'\n", "not the pattern"),
    (E + "verdict = 'inconsistent'\nscene = 5\n", "scene must be a string or a list"),
    (E + "verdict = 'inconsistent'\nscene = []\n", "scene must be a string or a list"),
    ("expect = 5\n", "expect must be an array of tables"),
    ("expect = [5]\n", "expected a table"),
    ("x = [", "not valid TOML"),
    ("", "no [[expect]] entries"),
])
def test_bad_expectations_are_one_line_errors(tmp_path, text, message):
    p = tmp_path / "e.toml"
    p.write_text(text)
    with pytest.raises(GateError, match=message.replace("[", r"\[")) as info:
        load_expected(p)
    assert "\n" not in str(info.value)


def test_an_expectations_folder_is_refused(tmp_path):
    with pytest.raises(GateError, match="is a folder"):
        load_expected(tmp_path)


def test_completeness_coverage_and_provenance(baseline):
    from sphverify.gate import completeness, coverage, provenance

    scene = _scene()
    assert completeness(baseline, [scene]) == []
    short = completeness(baseline[baseline.kernel != "wendland-c2"], [scene])
    assert short and all(s.startswith("missing case") for s in short)
    # deleting the Laplacian rows of one treatment is found, row by row
    cut = baseline[~((baseline.operator == "laplacian") & (baseline.treatment == "shepard"))]
    assert len(completeness(cut, [scene])) == 6        # 3 regions x 2 norms
    # the expectations of flat-wall-1d leave none of its headline rows uncovered
    assert coverage(baseline, _expectations()).empty
    assert len(coverage(baseline, _expectations()[:3])) > 0
    provenance(baseline, [scene], baseline.code.iloc[0])
    with pytest.raises(GateError, match="run the suite again"):
        provenance(baseline, [scene], "0.0.0+stale")
    edited = sv.scene_from_dict({**scene.to_dict(), "description": "edited"})
    with pytest.raises(GateError, match="another version of its scene file"):
        provenance(baseline, [edited], baseline.code.iloc[0])


def test_predicted_column_filled_from_expectations(baseline):
    from sphverify.gate import predicted

    out = predicted(baseline, _expectations())
    row = out[(out.operator == "gradient") & (out.variant == "standard")
              & (out.treatment == "truncation") & (out.region == "band") & (out.norm == "linf")]
    assert row.predicted.tolist() == [-1.0]
    # an inconsistent case is predicted at order 0; a floor verdict has no order to predict
    diff = out[(out.variant == "difference") & (out.treatment == "truncation")
               & (out.region == "band") & (out.norm == "linf")]
    assert diff.predicted.tolist() == [0.0]
    assert out.loc[out.region == "all", "predicted"].isna().all()


def test_a_domain_without_an_interior_expects_no_interior_rows():
    """hard/thin-channel (0.1 wide, support 0.12) has no particle one support from both walls:
    its cases have band and all rows only, and completeness does not ask for an interior
    (it once reported every interior row of such a scene missing)."""
    from sphverify import library, study
    from sphverify.gate import expected_cases
    from sphverify.scene import load_scene

    thin = load_scene(library.scene_file("hard/thin-channel"))
    square = load_scene(library.scene_file("hard/mixed-walls"))
    assert not study.has_interior(thin, "wendland-c4")
    assert study.has_interior(square, "wendland-c4")
    assert set(expected_cases([thin]).region) == {"band", "all"}
    assert set(expected_cases([square]).region) == {"band", "interior", "all"}


def test_a_scene_evaluated_at_the_band_alone_expects_band_rows_only():
    """catalogue-lshape-continuous (targets = "band") has band rows only: completeness once
    reported each of its interior and all rows missing (192 shortfalls under --suite full)."""
    from sphverify import library
    from sphverify.gate import expected_cases
    from sphverify.scene import load_scene

    band = load_scene(library.scene_file("catalogue-lshape-continuous"))
    whole = load_scene(library.scene_file("catalogue-annulus-continuous"))
    assert band.targets == "band" and whole.targets == "all"
    assert set(expected_cases([band]).region) == {"band"}
    assert set(expected_cases([whole]).region) == {"band", "interior", "all"}
