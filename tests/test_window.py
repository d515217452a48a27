"""A scene's window (sphverify.window): the operators at the targets inside the box are those of
the whole domain's run bit for bit, with every source the targets cannot reach left out; its
refusals; the memory estimate it gives."""

import numpy as np
import pytest

from sphverify import boundary, budget, operators
from sphverify.boundary.values import as_maps
from sphverify.scene import SceneError, scene_from_dict
from sphverify.study.closure import assemble, evaluate
from sphverify.study.level import fields, has_interior, prepare


def _with(data: dict, **study) -> dict:
    return data | {"study": data["study"] | study}


CHANNEL = {
    "name": "w-channel", "dim": 2,
    "domain": {"kind": "rectangle", "bounds": [[0.0, 4.0], [0.0, 1.0]],
               "periodic": [True, False]},
    "field": {"kind": "analytic",
              "u": "exp(0.9*y) + sin(2*y + 0.3) + 0.2*sin(2*pi*x)",
              "v": ["exp(0.9*y) + 0.05*sin(2*pi*x)", "sin(pi*y)*(1 + 0.1*cos(2*pi*x))"],
              "vector_boundary": "no-slip"},
    "discretization": {"kernels": ["wendland-c4"], "h": [0.2, 0.1], "h_over_eps": 2.0},
    "study": {"operators": ["interpolation", "gradient/corrected", "laplacian/morris",
                            "divergence/difference"],
              "treatments": ["shepard", "ghost-antisymmetric", "takeda", "adami2012",
                             "marrone2011", "boundary-integral"]},
}
LSHAPE = {
    "name": "w-lshape", "dim": 2, "domain": {"kind": "lshape"},
    "field": {"kind": "analytic", "u": "exp(0.3*x + 0.2*y) + sin(1.8*x - 1.2*y + 0.3)",
              "boundary": "dirichlet"},
    "discretization": {"kernels": ["wendland-c4"], "h": [0.1, 0.05], "h_over_eps": 1.0},
    "study": {"operators": ["interpolation", "gradient/standard", "laplacian/morris"],
              "treatments": ["ghost-antisymmetric", "adami2012", "marrone2011"],
              "levels": ["continuous"], "targets": "band", "quadrature": 2},
}


def _values(scene, gauss, band_only=False):
    """(targets, {(operator, variant, treatment): values}) on the finest level."""
    lv = scene.levels[-1]
    s = prepare(scene, scene.kernels[0], lv.h, lv.eps, gauss, band_only=band_only)
    flds, cond = fields(scene), boundary.Conditions.of(scene.field)
    out = {}
    for op, var in scene.operators:
        form = operators.get_operator(op, var)
        for t in scene.treatments:
            tr = boundary.get_treatment(t)
            f = flds[form.acts_on]
            maps = as_maps(boundary.value_maps(tr, s, f, cond))
            a = assemble(form, s, boundary.source_blocks(tr, s, cond), maps, f)
            out[(op, var, t)] = evaluate(a, maps, f.value(s.y), f.value(s.x))
    return s, out


@pytest.mark.parametrize("data, window, gauss, band_only", [
    (CHANNEL, [[3.9, 4.0], [0.0, 0.35]], None, False),      # at the periodic face, one wall
    (CHANNEL, [[1.3, 1.55], [0.0, 1.0]], None, False),      # a column across both walls
    (LSHAPE, [[-0.15, 0.15], [-0.15, 0.15]], 5, True),      # about the re-entrant corner
    (_with(CHANNEL | {"discretization": CHANNEL["discretization"] | {"h_over_eps": 1.0}},
           levels=["continuous"], targets="band", quadrature=2,
           treatments=["ghost-antisymmetric", "adami2012", "marrone2011", "boundary-integral"]),
     [[3.8, 4.0], [0.0, 1.0]], 5, True),                    # a box's Gauss nodes, axis by axis
    (LSHAPE, {"origin": [0.0, 0.0], "h": [[-2.0, 2.0], [-2.0, 2.0]]}, 5, True),   # scaled with h
])
def test_the_targets_inside_the_window_get_the_whole_domains_values(data, window, gauss,
                                                                   band_only):
    whole = scene_from_dict(data)
    part = scene_from_dict(_with(data, window=window))
    s_all, v_all = _values(whole, gauss, band_only)
    s_win, v_win = _values(part, gauss, band_only)
    assert 0 < len(s_win.x) < len(s_all.x)
    assert len(s_win.y) < len(s_all.y)                 # sources out of reach are left out
    if "layer" in {k for t in part.treatments for k in boundary.get_treatment(t).sources}:
        assert s_win.layer()[0].n < s_all.layer()[0].n
    where = {tuple(p): i for i, p in enumerate(s_all.x)}
    rows = np.array([where[tuple(p)] for p in s_win.x])
    for key, got in v_win.items():
        assert np.array_equal(got, v_all[key][rows]), key


def test_a_window_without_a_band_particle_is_refused():
    with pytest.raises(SceneError, match=r"study.window: holds no band particle at level 0"):
        scene_from_dict(_with(CHANNEL, window=[[1.4, 1.6], [0.45, 0.55]]))


@pytest.mark.parametrize("window, message", [
    ([[0.0, 1.0]], r"study.window: expected one \[lo, hi\] per axis \(2\)"),
    ([[0.5, 0.4], [0.0, 1.0]], r"study.window\[0\]: expected lo < hi, got \[0.5, 0.4\]"),
    ([[0.0, "a"], [0.0, 1.0]], r"study.window\[0\]\[1\]: expected a finite number"),
    ([[0.0, float("inf")], [0.0, 1.0]], r"study.window\[0\]\[1\]: expected a finite number"),
    ("box", r"study.window: expected list"),
    ({"origin": [0.0], "h": [[0.0, 1.0], [0.0, 1.0]]},
     r"study.window.origin: expected 2 coordinates, got 1"),
    ({"origin": [0.0, 0.0], "h": [[0.0, 1.0]]},
     r"study.window.h: expected one \[lo, hi\] per axis \(2\)"),
    ({"origin": [0.0, 0.0], "h": [[1.0, 0.0], [0.0, 1.0]]},
     r"study.window.h\[0\]: expected lo < hi, got \[1, 0\]"),
    ({"origin": [0.0, "x"], "h": [[0.0, 1.0], [0.0, 1.0]]},
     r"study.window.origin\[1\]: expected a finite number"),
    ({"origin": [0.0, 0.0]}, r"study.window.h: missing"),
    ({"origin": [0.0, 0.0], "h": [[0.0, 1.0], [0.0, 1.0]], "scale": 2},
     r"study.window.scale: unknown key \(valid: h, origin\)"),
])
def test_a_malformed_window_is_one_line(window, message):
    with pytest.raises(SceneError, match=message):
        scene_from_dict(_with(CHANNEL, window=window))


def test_a_scaled_window_holds_the_same_scaled_targets_at_every_level():
    # docs/theory.md §4.24: about a corner the lattice aligns, the targets (x - x0)/h repeat
    data = {"name": "w-corner", "dim": 3,
            "domain": {"kind": "box", "bounds": [[0.0, 0.2], [0.0, 0.2], [0.0, 0.2]]},
            "field": {"kind": "analytic", "u": "exp(0.9*x + 0.6*y + 0.7*z)",
                      "boundary": "dirichlet"},
            "discretization": {"kernels": ["wendland-c4"], "h": [0.05, 0.025],
                               "h_over_eps": 4.0},
            "study": {"operators": ["interpolation"], "treatments": ["ghost-antisymmetric"],
                      "targets": "band",
                      "window": {"origin": [0.0, 0.0, 0.0], "h": [[0.0, 2.0]] * 3}}}
    scene = scene_from_dict(data)
    scaled = []
    for lv in scene.levels:
        s = prepare(scene, "wendland-c4", lv.h, lv.eps, band_only=True)
        scaled.append(np.array(sorted(map(tuple, np.round(s.x / lv.h, 12)))))
    assert len(scaled[0]) == 8**3
    assert np.array_equal(scaled[0], scaled[1])
    fixed = scene_from_dict(_with(data, window=[[0.0, 0.1]] * 3))     # 2h at the coarse level
    lv = fixed.levels[-1]
    assert len(prepare(fixed, "wendland-c4", lv.h, lv.eps, band_only=True).x) > 8**3


def test_the_spectra_refuse_a_window():
    with pytest.raises(SceneError, match=r"study.window: the spectra .* need the operators at "
                                         "every particle"):
        scene_from_dict(_with(CHANNEL, window=[[1.3, 1.55], [0.0, 1.0]],
                              stability=["laplacian/morris"]))


def test_the_interior_is_the_windows():
    inner = scene_from_dict(_with(CHANNEL, window=[[1.3, 1.55], [0.0, 1.0]]))
    edge = scene_from_dict(_with(CHANNEL, window=[[1.3, 1.55], [0.0, 0.15]]))
    assert has_interior(inner, "wendland-c4") and not has_interior(edge, "wendland-c4")


def test_the_estimate_of_a_window_is_below_the_whole_domains_and_above_the_pairs():
    part = scene_from_dict(_with(LSHAPE, window=[[-0.15, 0.15], [-0.15, 0.15]]))
    whole = scene_from_dict(LSHAPE)
    lv = part.levels[-1]
    got = budget.estimates(part)[-1]
    assert got.bytes < budget.estimates(whole)[-1].bytes
    s = prepare(part, part.kernels[0], lv.h, lv.eps, 5, band_only=True)
    lay = s.layer()[0]
    counted = s.fluid.pairs.n_pairs + s.layer()[1].pairs.n_pairs
    from sphverify.boundary import dummy
    counted += dummy.shepard_weights(s, lay.y).nnz
    counted += dummy.mls_weights(s, lay.foot - lay.depth[:, None] * lay.normal).nnz
    assert got.pairs > counted


def test_a_users_treatment_keeps_every_source(monkeypatch):
    # a plugin's values may draw on the fluid farther than window.REACH supports: with one in
    # the scene the window chooses the targets alone
    from sphverify import window

    assert window.prune(["shepard", "adami2012"])
    assert not window.prune(["shepard", "a-users-own"])          # not one of the package's
    part = scene_from_dict(_with(CHANNEL, window=[[1.3, 1.55], [0.0, 1.0]]))
    lv = part.levels[-1]
    cut = prepare(part, "wendland-c4", lv.h, lv.eps)
    monkeypatch.setattr(window, "prune", lambda treatments: False)
    kept = prepare(part, "wendland-c4", lv.h, lv.eps)
    assert len(kept.x) == len(cut.x) and len(cut.y) < len(kept.y)
    assert kept.window is None and len(kept.y) == round(4.0 / lv.eps) * round(1.0 / lv.eps)
