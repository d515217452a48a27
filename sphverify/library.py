"""The scene library, its suites and the expectations that ship with sphverify.

In a wheel they are package data, ``sphverify/library/`` (``scenes/*.toml``, ``scenes/suite.toml``,
``expected.toml``), found with :mod:`importlib.resources`; pyproject.toml maps the repository's
``reference/`` folder onto it. In a source checkout (run from the tree, or installed editable)
there is no such folder inside the package and the library is ``reference/`` beside it. One
folder, two ways to reach it: the files are never copied by hand.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

import tomllib

from .paths import is_name

__all__ = ["LibraryError", "root", "scenes_dir", "expected", "scene_file", "names", "scene_name",
           "suites", "suite"]


class LibraryError(LookupError):
    """A library name or suite that does not exist; one line."""


def root() -> Path:
    """The library folder: the package data of an installed wheel, else ``reference/`` of the
    source tree the package was imported from."""
    packaged = Path(str(files("sphverify") / "library"))
    if (packaged / "scenes").is_dir():
        return packaged
    return Path(__file__).resolve().parent.parent / "reference"


def scenes_dir() -> Path:
    return root() / "scenes"


def expected() -> Path:
    """The expectations of the library's scenes (``expected.toml``)."""
    return root() / "expected.toml"


def names() -> list[str]:
    """The library's scene files as names, sorted: ``name`` for ``scenes/name.toml`` and
    ``folder/name`` for ``scenes/folder/name.toml`` (``suite.toml`` aside). The scene in such a
    file is called :func:`scene_name` of it."""
    return sorted(p.relative_to(scenes_dir()).with_suffix("").as_posix()
                  for p in scenes_dir().rglob("*.toml") if p.name != "suite.toml")


def scene_name(name: str) -> str:
    """The ``name`` a library file declares: ``folder/name`` declares ``folder-name`` (a scene
    name is one path component, paths.is_name)."""
    return name.replace("/", "-")


def scene_file(name: str) -> Path:
    """The file of the library scene ``name``; LibraryError (naming the scenes there are) if the
    library has none of that name."""
    path = scenes_dir() / f"{name}.toml"
    if all(is_name(part) for part in name.split("/")) and name != "suite" and path.is_file():
        return path
    raise LibraryError(f"unknown scene '{name}' (a .toml file, or one of: {', '.join(names())})")


def suites() -> dict[str, list[str]]:
    """Every suite of ``scenes/suite.toml``: name -> scene names."""
    return tomllib.loads((scenes_dir() / "suite.toml").read_text())


def suite(name: str = "default") -> list[str]:
    """The scene names of one suite."""
    known = suites()
    if name not in known:
        raise LibraryError(f"unknown suite '{name}' (valid: {', '.join(sorted(known))})")
    return known[name]
