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
