"""``[study] targets = "band"``: the operators evaluated at the band particles alone (docs/theory.md
§4.20). The band's values are those of the whole run, the sources cut to the nodes two supports
from a wall change none of them, the interior is not reported, and the memory estimate counts the
band's pairs."""

from __future__ import annotations

import numpy as np
import pytest
import tomllib

from sphverify import budget, library, study
from sphverify.scene import SceneError, scene_from_dict


def _scene(targets: str, **study_keys) -> dict:
    with open(library.scene_file("catalogue-2d-vector-continuous"), "rb") as f:
        d = tomllib.load(f)
    d["discretization"] = {**d["discretization"], "h": [0.1, 0.05]}
    d["study"] = {**d["study"], "targets": targets,
                  "treatments": ["truncation", "ghost-antisymmetric", "boundary-integral"],
                  **study_keys}
    return d


@pytest.fixture(scope="module")
def both():
    return {t: study.run(scene_from_dict(_scene(t))).results for t in ("all", "band")}


def test_the_band_rows_are_the_whole_runs(both):
    """Same band errors (every norm) to round-off: the nodes beyond two supports of a wall are
    in no band target's support, and the band targets are the same particles."""
    keys = ["operator", "variant", "treatment", "h"]
    full, band = (both[t].sort_values(keys).reset_index(drop=True) for t in ("all", "band"))
    assert len(full) == len(band) == 18
    assert (full.n_band == band.n_band).all() and (band.n_particles == band.n_band).all()
    for col in ("err_linf_band", "err_l2_band", "ref_err_band"):
        np.testing.assert_allclose(band[col], full[col], rtol=1e-9, atol=0.0)


def test_the_interior_is_not_reported(both):
    band = both["band"]
    assert band[["err_linf_interior", "err_l2_interior", "err_linf_all"]].isna().all(axis=None)
    assert both["all"]["err_linf_interior"].notna().all()


def test_the_estimate_counts_the_bands_pairs(both):
    """The band is a layer of the support's depth on each wall (2 rows of 10 at h = 0.1, of 20 at
    h = 0.05, per wall): the estimate's targets are the band's, and its pairs fall with them; every
    task of the scene file's five levels fits the default memory limit."""
    full = budget.estimates(scene_from_dict(_scene("all")))
    band = budget.estimates(scene_from_dict(_scene("band")))
    counts = both["band"].groupby("h").n_band.max()
    for a, b, h in zip(full, band, (0.1, 0.05)):
        assert b.particles == pytest.approx(counts[h], rel=0.01)
        assert b.pairs < 1.1 * a.pairs * b.particles / a.particles
    whole = scene_from_dict(tomllib.loads(library.scene_file(
        "catalogue-2d-vector-continuous").read_text()))
    assert max(e.bytes for e in budget.estimates(whole)) < budget.parse_size("8G")


@pytest.mark.parametrize("keys, message", [
    ({"targets": "wall"}, "study.targets: unknown targets 'wall' (valid: all, band)"),
    ({"targets": "band", "stability": ["laplacian/morris"]},
     "the spectra and the heat runs need the operators at every particle"),
])
def test_bad_targets_are_one_line(keys, message):
    d = _scene(keys.pop("targets"), **keys)
    with pytest.raises(SceneError) as e:
        scene_from_dict(d)
    assert message in str(e.value) and "\n" not in str(e.value)
