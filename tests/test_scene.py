"""Scene validation: every bad input is one SceneError line naming the key path."""

from __future__ import annotations

import pytest

import sphverify as sv
from sphverify import boundary
from sphverify.kernels import KERNELS
from sphverify.scene import Level, SceneError, load_scene, scene_from_dict

VALID_TOML = """\
name = "flat-wall-1d"
dim = 1
[domain]
kind = "interval"
bounds = [0.0, 1.0]
[field]
kind = "analytic"
u = "cos(3*x) + x**2"
boundary = "dirichlet"
[discretization]
kernels = ["wendland-c2"]
h = [0.08, 0.04, 0.02, 0.01]
h_over_eps = 2.0
[study]
operators = ["interpolation", "gradient", "laplacian"]
treatments = ["truncation", "shepard", "ghost-antisymmetric"]
"""


def _set(table: str | None, **kv):
    def mutate(d):
        (d if table is None else d[table]).update(kv)
    return mutate


def _error(d: dict) -> str:
    with pytest.raises(SceneError) as excinfo:
        scene_from_dict(d)
    msg = str(excinfo.value)
    assert "\n" not in msg and msg.strip() == msg and msg
    return msg


# (id, dim, mutation, message prefix (the key path), substrings that must appear)
BAD = [
    ("unknown-top-level-key", 1, _set(None, colour="red"), "colour:", ["unknown key", "study"]),
    ("unknown-domain-key", 1, _set("domain", shape="x"), "domain.shape:",
     ["unknown key", "bounds", "kind", "periodic"]),
    ("dim-wrong-type", 1, _set(None, dim="1"), "dim:", ["expected int", "str"]),
    ("dim-boolean", 1, _set(None, dim=True), "dim:", ["boolean"]),
    ("dim-domain-mismatch", 1, _set(None, dim=2), "domain.kind:", ["1-D", "dim = 2"]),
    ("unknown-kernel", 1, _set("discretization", kernels=["cubic", "nope"]),
     "discretization.kernels[1]:", ["nope", *sorted(KERNELS)]),
    ("no-kernel", 1, _set("discretization", kernels=[]), "discretization.kernels:", ["kernel"]),
    ("unknown-treatment", 1, _set("study", treatments=["nope"]), "study.treatments[0]:",
     ["nope", *sorted(boundary.TREATMENTS)]),
    ("unknown-operator", 1, _set("study", operators=["gradient", "curl"]), "study.operators[1]:",
     ["curl", "divergence", "gradient", "interpolation", "laplacian"]),
    ("unknown-variant", 1, _set("study", operators=["gradient/fancy"]), "study.operators[0]:",
     ["fancy", "corrected", "difference", "standard", "symmetric"]),
    ("h-below-eps", 1, _set("discretization", h_over_eps=0.5), "discretization (level 0):",
     ["h = 0.1", "eps = 0.2"]),
    ("missing-field", 1, _set(None, field={"kind": "analytic"}), "field:", ["u", "v"]),
    ("divergence-without-v", 1, _set("study", operators=["divergence"]), "study.operators[0]:",
     ["divergence", "vector field v"]),
    ("none-on-walls", 1, _set("study", treatments=["truncation", "none"]),
     "study.treatments[1]:", ["'none'", "fully periodic"]),
    ("wall-treatment-periodic", 1,
     lambda d: (d["domain"].update(periodic=True), d["field"].update(u="sin(2*pi*x)")),
     "study.treatments[0]:", ["'truncation'", "walls"]),
    ("field-not-periodic", 1,
     lambda d: (d["domain"].update(periodic=True), d["study"].update(treatments=["none"])),
     "field.u:", ["periodic"]),
    ("bad-expression", 1, _set("field", u="__import__('os')"), "field.u:", ["__import__"]),
    ("syntax-error", 1, _set("field", u="x +* 2"), "field.u:", ["syntax"]),
    ("too-many-particles", 3, _set("discretization", h=[0.01, 0.005], h_over_eps=1.0),
     "discretization", ["8e+06", "particles"]),
    ("two-paths", 1, _set("discretization", eps_exponent=2.0), "discretization:",
     ["exactly one"]),
    ("one-level", 1, _set("discretization", h=[0.1]), "discretization:", ["two"]),
    ("negative-h", 1, _set("discretization", h=[0.1, -0.05]), "discretization.h:",
     ["positive"]),
    ("bounds-reversed", 1, _set("domain", bounds=[1.0, 0.0]), "domain.bounds[0]:", ["lo < hi"]),
    ("periodic-wrong-type", 1, _set("domain", periodic="yes"), "domain.periodic:", ["bool"]),
    ("jitter-without-jittered", 1, _set("discretization", jitter=0.2),
     "discretization.jitter:", ["jittered"]),
    ("hexagonal-in-1d", 1, _set("discretization", lattice="hexagonal"),
     "discretization.lattice:", ["2-D"]),
    ("vector-wrong-length", 2, _set("field", v=["x"]), "field.v:", ["2 expression"]),
    ("unknown-boundary", 1, _set("field", boundary="slippery"), "field.boundary:",
     ["dirichlet", "neumann"]),
    ("missing-name", 1, lambda d: d.pop("name"), "name:", ["missing"]),
]


@pytest.mark.parametrize("dim,mutate,prefix,parts", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_scene_is_one_line_naming_the_key(make_scene_dict, dim, mutate, prefix, parts):
    d = make_scene_dict(dim)
    scene_from_dict(d)                                     # the unmodified scene is valid
    mutate(d)
    msg = _error(d)
    assert msg.startswith(prefix), msg
    for part in parts:
        assert part in msg, (part, msg)


def test_dim_out_of_range(make_scene_dict):
    d = make_scene_dict()
    d["dim"] = 4
    msg = _error(d)
    assert msg.startswith("dim:") and "1, 2, 3" in msg


@pytest.mark.parametrize("table,key", [("discretization", "kernels"), ("study", "treatments")])
def test_name_list_with_a_non_string(make_scene_dict, table, key):
    d = make_scene_dict()
    d[table][key] = [["cubic"]]
    assert _error(d).startswith(f"{table}.{key}[0]:")


def test_zero_h_over_eps(make_scene_dict):
    d = make_scene_dict(discretization={"h_over_eps": 0})
    assert _error(d).startswith("discretization")


def test_negative_seed_is_rejected_in_one_line(make_scene_dict):
    """numpy's generators take no negative seed: validation refuses it, naming the key."""
    d = make_scene_dict(discretization={"lattice": "jittered", "seed": -1})
    with pytest.raises(SceneError) as info:
        scene_from_dict(d)
    assert str(info.value).startswith("discretization.seed") and "\n" not in str(info.value)


def test_valid_toml_scene_loads(tmp_path):
    path = tmp_path / "flat-wall-1d.toml"
    path.write_text(VALID_TOML)
    scene = load_scene(path)
    assert scene.name == "flat-wall-1d" and scene.dim == 1
    assert scene.levels == tuple(Level(h, h / 2.0) for h in (0.08, 0.04, 0.02, 0.01))
    assert scene.path == "h/eps=2"
    # "gradient" expands to every scalar variant, in registry order, without duplicates
    assert scene.operators == (("interpolation", "plain"), ("gradient", "corrected"),
                               ("gradient", "difference"), ("gradient", "standard"),
                               ("gradient", "symmetric"), ("laplacian", "morris"))
    assert scene.treatments == ("truncation", "shepard", "ghost-antisymmetric")
    assert scene_from_dict(scene.to_dict()) == scene        # round trip


def test_eps_exponent_path(make_scene_dict):
    d = make_scene_dict(discretization={"h_over_eps": None, "eps_exponent": 2.0,
                                        "eps_coefficient": 0.5, "h": [0.1, 0.05]})
    scene = scene_from_dict(d)
    assert [lv.eps for lv in scene.levels] == pytest.approx([0.005, 0.00125], rel=1e-14)
    assert scene.abscissa == "h"


def test_fixed_h_path_uses_eps_as_abscissa(make_scene_dict):
    d = make_scene_dict(discretization={"h_over_eps": None, "h": [0.1], "eps": [0.05, 0.02]})
    scene = scene_from_dict(d)
    assert scene.levels == (Level(0.1, 0.05), Level(0.1, 0.02))
    assert scene.path == "fixed-h" and scene.abscissa == "eps"


def test_non_toml_file(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("name = \"x\"\nthis is not toml [\n")
    with pytest.raises(SceneError) as excinfo:
        load_scene(path)
    msg = str(excinfo.value)
    assert "\n" not in msg and msg.startswith(str(path)) and "TOML" in msg


def test_binary_file(tmp_path):
    path = tmp_path / "binary.toml"
    path.write_bytes(b"\xff\xfe\x00\x01 not text")
    with pytest.raises(SceneError) as excinfo:
        load_scene(path)
    assert "\n" not in str(excinfo.value) and str(path) in str(excinfo.value)


def test_missing_file(tmp_path):
    with pytest.raises(SceneError, match="no such scene file"):
        load_scene(tmp_path / "absent.toml")


def test_file_errors_are_prefixed_with_the_path(tmp_path):
    path = tmp_path / "bad-kernel.toml"
    path.write_text(VALID_TOML.replace('"wendland-c2"', '"nope"'))
    with pytest.raises(SceneError) as excinfo:
        load_scene(path)
    msg = str(excinfo.value)
    assert msg.startswith(f"{path}: discretization.kernels[0]: unknown kernel 'nope'")
    assert "\n" not in msg


def test_scene_error_is_a_value_error():
    assert issubclass(sv.SceneError, ValueError)
