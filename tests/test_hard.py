"""The scene library: every scene file of reference/scenes (its subfolders too) is in a suite,
every suite names library scenes, and a folder/name resolves from the command line."""

from __future__ import annotations

import pytest
import tomllib

from sphverify import cli
from sphverify.scene import load_scene

SUITES = tomllib.loads((cli.SCENES / "suite.toml").read_text())


def test_every_scene_file_is_in_a_suite_and_every_suite_entry_is_a_scene():
    named = {s for names in SUITES.values() for s in names}
    assert set(cli.library()) <= named
    assert named <= set(cli.library())
    assert any(s.startswith("hard/") for s in cli.library())


@pytest.mark.parametrize("name", sorted(SUITES["hard"]))
def test_hard_cases_load_and_ask_for_their_spectra(name):
    scene = load_scene(cli._scene_path(name))
    assert scene.name == "hard-" + name.split("/")[1]
    assert "laplacian/morris" in scene.stability


def test_a_folder_name_resolves_and_a_bad_one_is_refused():
    assert cli._scene_path("hard/thin-channel") == cli.SCENES / "hard" / "thin-channel.toml"
    with pytest.raises(cli.UsageError, match="unknown scene 'hard/nope'.*hard/thin-channel"):
        cli._scene_path("hard/nope")
    with pytest.raises(cli.UsageError, match="unknown scene"):
        cli._scene_path("hard/../hard/thin-channel")
