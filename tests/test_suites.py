"""Every scene of the library is in a suite, the default suite is part of the full one, and every
suite names only scenes that exist and load."""

from __future__ import annotations

from pathlib import Path

import pytest
import tomllib

from sphverify import library
from sphverify.scene import load_scene

SCENES = Path(__file__).resolve().parent.parent / "reference" / "scenes"
SUITES = tomllib.loads((SCENES / "suite.toml").read_text())


def test_every_scene_file_is_in_a_suite_and_every_suite_entry_exists():
    files = set(library.names())
    named = {name for names in SUITES.values() for name in names}
    assert files - named == set(), "scene files that no suite runs (and so no gate checks)"
    assert named - files == set(), "suite entries without a scene file"
    assert set(SUITES["default"]) <= set(SUITES["full"]) == files
    assert any(name.startswith("hard/") for name in files)


def test_every_suite_scene_loads_under_its_file_name():
    for name in SUITES["full"]:
        assert load_scene(library.scene_file(name)).name == library.scene_name(name)


@pytest.mark.parametrize("name", sorted(SUITES["hard"]))
def test_hard_cases_ask_for_their_spectra(name):
    assert name.startswith("hard/")
    assert "laplacian/morris" in load_scene(library.scene_file(name)).stability


def test_a_folder_name_resolves_and_a_bad_one_is_refused():
    assert library.scene_file("hard/thin-channel") == SCENES / "hard" / "thin-channel.toml"
    with pytest.raises(library.LibraryError, match="unknown scene 'hard/nope'.*hard/thin-chan"):
        library.scene_file("hard/nope")
    with pytest.raises(library.LibraryError, match="unknown scene"):
        library.scene_file("hard/../hard/thin-channel")


def test_no_file_of_the_project_points_outside_the_repository():
    """The repository explains itself: its code, docs, scenes and expectations cite papers and
    its own docs/, never the notes or design files it was started from."""
    import re

    root = SCENES.parent.parent
    outside = re.compile(r"DESIGN\.md|\.\./shared|shared/notes|notes/literature|notes section|"
                         r"notes §")
    files = [p for d in ("sphverify", "reference", "docs", "tests") for p in (root / d).rglob("*")
             if p.suffix in (".py", ".md", ".toml") and p.name != "test_suites.py"]
    files.append(root / "README.md")
    hits = [f"{p.relative_to(root)}:{i}" for p in files
            for i, line in enumerate(p.read_text().splitlines(), 1) if outside.search(line)]
    assert not hits, hits


def test_the_default_suite_holds_the_catalogue_on_a_flat_a_curved_and_a_cornered_wall():
    """`python -m sphverify` measures every treatment of the package on a flat wall, a curved one
    and a re-entrant corner, at the discrete and at the continuous level. The one row left out:
    morris1997 on the annulus's continuous level, whose cap acts there only on ghosts 1.25 h
    from the target, pre-asymptotic down to h ~ 0.01 (docs/theory.md §4.22 item 7); the
    discrete annulus measures it."""
    from sphverify import boundary

    catalogue = set(boundary.TREATMENTS) - {"none"}   # "none": free space, periodic domains
    walls = {"interval": "flat", "rectangle": "flat", "box": "flat", "annulus": "curved",
             "disc": "curved", "lshape": "cornered"}
    held: dict[tuple[str, str], set[str]] = {}
    for name in SUITES["default"]:
        scene = load_scene(library.scene_file(name))
        kind = walls.get(scene.domain["kind"])
        ops = {o for o, _ in scene.operators}
        if kind is None or not {"interpolation", "gradient", "laplacian"} <= ops:
            continue
        for level in scene.formulations:
            held.setdefault((kind, level), set()).update(scene.treatments)
    allowed = {("curved", "continuous"): {"morris1997"}}
    for kind in ("flat", "curved", "cornered"):
        for level in ("discrete", "continuous"):
            missing = catalogue - held.get((kind, level), set())
            assert missing <= allowed.get((kind, level), set()), (kind, level, missing)
