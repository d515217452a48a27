"""Plugins: modules that register kernels, operators, treatments or domain kinds when they are
imported (``sv.register_kernel``, ``sv.register_operator``, ``sv.register_treatment``,
``sv.register_domain`` at module level).

Three ways to name one, and every process that validates a scene or runs a task loads them:

* an entry point of the group ``sphverify.plugins`` in an installed package's metadata, e.g. in
  its pyproject.toml ``[project.entry-points."sphverify.plugins"] walls = "my_walls"``: loaded
  by :func:`load_entry_points`, which scene validation and every task call (once per process);
* a module name given to the run (``--plugin MODULE`` on the command line, ``plugins=`` of
  :func:`load`): each task carries the names it was given (``task["plugins"]``) and the worker
  imports them before it runs the task, so a process pool, a Dask cluster or any executor
  knows the same names as the process that made the tasks;
* a registration made from an importable module outside the package names that module the same
  way (:func:`note`), so a script that imports its own module needs nothing more. One made in
  ``__main__`` (a script run directly, a notebook) cannot be imported by name: move it into a
  module.

The task cache keys every result by the sha256 of each loaded plugin's source (:func:`hashes`),
so editing a plugin reruns what it may change.
"""

from __future__ import annotations

import hashlib
import importlib
import sys
from importlib.metadata import entry_points
from pathlib import Path

__all__ = ["GROUP", "PluginError", "load", "load_entry_points", "note", "given", "hashes",
           "builtin"]

GROUP = "sphverify.plugins"

_given: list[str] = []            # module names given to this process, in order
_hashes: dict[str, str] = {}      # every plugin module loaded -> sha256 of its source
_entry_points_loaded = False
_builtin: set[tuple[str, str]] = set()   # (registry, name) of the package's own entries


class PluginError(ImportError):
    """A plugin that cannot be loaded; one line."""


def _source_hash(module) -> str:
    """sha256 of the module's source: its file, or every .py file of its package."""
    path = Path(getattr(module, "__file__", "") or "")
    files = sorted(path.parent.rglob("*.py")) if path.name == "__init__.py" else [path]
    digest = hashlib.sha256()
    for f in files:
        if f.is_file():
            digest.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    return digest.hexdigest()


def _import(name: str, what: str) -> None:
    if name in _hashes:
        return
    try:
        module = importlib.import_module(name)
    except Exception as e:  # noqa: BLE001 -- any failure of a plugin's import is one line
        raise PluginError(f"cannot load the plugin {what} ({type(e).__name__}: {e})") from None
    _hashes[name] = _source_hash(module)


def load(names) -> None:
    """Import the plugin modules ``names`` (each once per process) and remember them, so that
    :func:`given` hands them on to the tasks; PluginError (one line) if one cannot be loaded."""
    for name in names:
        if not isinstance(name, str) or not name.strip() or name.startswith("."):
            raise PluginError(f"a plugin is a module name (my_plugins.walls), got {name!r}")
        _import(name, f"'{name}'")
        if name not in _given:
            _given.append(name)


def note(module: str | None, registry: str | None = None, key: str | None = None) -> None:
    """Name the module a registration (``register_treatment``, ``register_operator``,
    ``register_kernel``, ``register_domain``) was made from as a plugin of this process, as
    :func:`load` would: a script that imports its own module and runs with
    ``executor="processes"`` needs nothing more. The package's own modules and ``__main__``
    (not importable by name: move the registration into a module) are left out.

    With ``registry`` and ``key`` (the entry's name), an entry of the package's own may not be
    replaced from outside it (ValueError; a plugin's import turns it into a PluginError): rows
    under a built-in name carry the package's code hash, which the gate trusts, so another
    code's numbers must carry a name of their own."""
    own = bool(module) and module.split(".")[0] == "sphverify"
    if registry is not None:
        if own:
            _builtin.add((registry, key))
        elif (registry, key) in _builtin:
            raise ValueError(f"the {registry} '{key}' is the package's own: a plugin cannot "
                             "replace it (register yours under a name of its own)")
    if not module or module == "__main__" or own:
        return
    if module not in _given:
        _given.append(module)
    loaded = sys.modules.get(module)
    if module not in _hashes and loaded is not None:
        _hashes[module] = _source_hash(loaded)


def builtin(registry: str, key: str) -> bool:
    """Whether ``key`` of ``registry`` ("treatment", "operator", "kernel", "domain kind") is an
    entry of the package's own."""
    return (registry, key) in _builtin


def load_entry_points() -> None:
    """Import the modules of every ``sphverify.plugins`` entry point installed (once)."""
    global _entry_points_loaded
    if _entry_points_loaded:
        return
    _entry_points_loaded = True
    for ep in sorted(entry_points(group=GROUP), key=lambda e: e.name):
        _import(ep.module, f"'{ep.name}' = '{ep.value}' (entry point of {GROUP})")


def given() -> list[str]:
    """The module names given to this process (:func:`load`), for the tasks it makes."""
    return list(_given)


def hashes() -> dict[str, str]:
    """Every plugin module loaded in this process -> the sha256 of its source."""
    return dict(_hashes)

