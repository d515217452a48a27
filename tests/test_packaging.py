"""The package outside its checkout: every subpackage and library file is in the wheel, the
library is found by name from anywhere, the caches go to the user's cache folder; and (slow) a
wheel installed in a fresh venv runs the default suite and the gate from an unrelated folder."""

from __future__ import annotations

import fnmatch
import os
import shutil
import subprocess
import sys
import venv
from pathlib import Path

import pytest
import tomllib

from sphverify import cachedir, library
from sphverify.cli import main
from sphverify.references import refcache

ROOT = Path(__file__).resolve().parent.parent
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]


def test_every_package_of_the_source_tree_is_in_the_wheel():
    found = {".".join(p.parent.relative_to(ROOT).parts)
             for p in (ROOT / "sphverify").rglob("__init__.py")}
    listed = set(PYPROJECT["packages"])
    assert found - listed == set(), "add these packages to pyproject.toml [tool.setuptools]"
    assert PYPROJECT["package-dir"]["sphverify.library"] == "reference"


def test_every_library_file_matches_the_package_data():
    """Each folder of reference/ is a data-only package of its own (setuptools would otherwise
    warn that it ignores a folder it sees as a package); its patterns name its files."""
    patterns = [f"{package.removeprefix('sphverify.library').lstrip('.').replace('.', '/')}/"
                f"{pattern}".lstrip("/")
                for package, pats in PYPROJECT["package-data"].items()
                if package.startswith("sphverify.library") for pattern in pats]
    assert {"*.toml", "scenes/*.toml", "scenes/hard/*.msh"} <= set(patterns)
    folders = {p.parent.relative_to(ROOT / "reference").as_posix()
               for p in (ROOT / "reference").rglob("*.toml")} - {"."}
    assert {f"sphverify.library.{f.replace('/', '.')}" for f in folders} <= set(
        PYPROJECT["packages"])
    files = [p.relative_to(ROOT / "reference").as_posix()
             for p in (ROOT / "reference").rglob("*")
             if p.is_file() and "cache" not in p.relative_to(ROOT / "reference").parts]
    left_out = [f for f in files if not any(fnmatch.fnmatch(f, pat) for pat in patterns)]
    assert files and left_out == []


def test_the_library_of_a_checkout_is_its_reference_folder():
    assert library.root() == ROOT / "reference"
    assert library.expected() == ROOT / "reference/expected.toml"
    names = library.names()
    assert "flat-wall-1d" in names and "suite" not in names
    assert set(library.suite("default")) <= set(names)
    with pytest.raises(library.LibraryError, match="unknown suite 'nope'"):
        library.suite("nope")
    with pytest.raises(library.LibraryError, match="unknown scene '../expected'"):
        library.scene_file("../expected")


def test_cache_root_from_the_environment_then_xdg(monkeypatch, tmp_path):
    monkeypatch.delenv(cachedir.ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cachedir.root() == tmp_path / "xdg" / "sphverify"
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/ignored")     # the spec: absolute only
    assert cachedir.root() == Path.home() / ".cache" / "sphverify"
    monkeypatch.setenv(cachedir.ENV, str(tmp_path / "mine"))
    assert refcache.default_dir() == tmp_path / "mine" / "references"
    assert cachedir.tasks() == tmp_path / "mine" / "tasks"


def test_cache_option_names_the_folder_for_the_command_only(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv(cachedir.ENV, str(tmp_path / "env"))
    assert main(["cache", "--list", "--cache", str(tmp_path / "given")]) == 0
    assert f"in {tmp_path / 'given' / 'references'}" in capsys.readouterr().out
    assert os.environ[cachedir.ENV] == str(tmp_path / "env")


def test_a_library_scene_runs_by_name_from_another_folder(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["run", "periodic-1d", "--out", "o", "--executor", "serial",
                 "--no-figures"]) == 0
    assert (tmp_path / "o" / "orders.csv").exists()
    assert main(["run", "no-such-scene"]) == 2
    assert "one of: catalogue-1d," in capsys.readouterr().err


def _venv(where: Path) -> Path:
    venv.EnvBuilder(with_pip=True, clear=True).create(where)
    return where / "bin" / "python"


@pytest.mark.slow
def test_the_wheel_in_a_fresh_venv_runs_the_suite_and_the_gate(tmp_path):
    """No checkout on the path: the wheel, its dependencies from the package index, a fresh
    folder; the default suite, then the strict gate, with the library shipped in the wheel."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", cachedir.ENV)}
    env["XDG_CACHE_HOME"] = str(tmp_path / "xdg")
    source, dist = tmp_path / "source", tmp_path / "dist"      # built from a copy: the checkout
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns(   # gets no build files
        ".git", "build", "*.egg-info", "__pycache__", "cache", "reports", ".*cache"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(dist),
                    str(source)], check=True, cwd=tmp_path, env=env)
    python = _venv(tmp_path / "venv")
    wheel = next(dist.glob("sphverify-*.whl"))
    subprocess.run([python, "-m", "pip", "install", "-q", str(wheel)], check=True, cwd=tmp_path,
                   env=env)
    work = tmp_path / "elsewhere"
    work.mkdir()

    def sv(*args, check=True):
        proc = subprocess.run([python, "-m", "sphverify", *args], cwd=work, env=env,
                              capture_output=True, text=True)
        assert not check or proc.returncode == 0, proc.stderr
        return proc

    where = subprocess.run([python, "-c", "import sphverify.library as l; print(l.root())"],
                           cwd=work, env=env, capture_output=True, text=True, check=True)
    assert Path(where.stdout.strip()).is_relative_to(tmp_path / "venv")
    listing = sv("list").stdout
    assert "flat-wall-1d" in listing and str(tmp_path / "venv") in listing
    sv("run", "flat-wall-1d", "--out", "one", "--no-figures")
    assert (work / "one" / "report.md").exists()
    sv("--no-figures")
    gate = sv("gate", "--strict")
    assert "0 shortfalls" in gate.stdout and "0 headline rows not covered" in gate.stdout
    assert not (work / "reference").exists()


def _modules_after(code: str) -> set[str]:
    """The top-level modules a fresh interpreter has loaded after ``code``."""
    probe = f"{code}\nimport sys; print(' '.join(sorted({{m.split('.')[0] for m in sys.modules}})))"
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(ROOT)}, check=True)
    return set(proc.stdout.split())


HEAVY = {"matplotlib", "pandas", "sympy", "numba", "scipy", "skfem", "meshio", "rich"}


def test_import_loads_no_numerical_library_until_a_name_is_used():
    assert _modules_after("import sphverify") & HEAVY == set()
    used = _modules_after("import sphverify as sv; sv.register_kernel")
    assert "numba" in used and used & {"matplotlib", "pandas", "sympy"} == set()


def test_list_loads_neither_pandas_nor_sympy_nor_matplotlib():
    loaded = _modules_after("from sphverify.cli import main; main(['list'])")
    assert loaded & {"matplotlib", "pandas", "sympy", "skfem"} == set()


def test_gate_is_the_function_and_the_module():
    import sphverify as sv
    import sphverify.gate as gate_module

    assert sv.gate is gate_module and callable(sv.gate) and sv.gate.check is gate_module.check
