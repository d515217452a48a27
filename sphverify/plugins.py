"""Plugins: user modules that register kernels, operator forms or treatments, loaded in every
process that validates a scene or runs a task.

A spawned worker process starts from a fresh interpreter: a registration made in the parent is
unknown to it. So every plugin module is *named*, and each process imports the named modules:

* ``load(["mypackage.mytreatment"])`` imports them here and names them for the processes started
  from now on (the environment variable ``SPHVERIFY_PLUGINS``, a comma-separated list of module
  names, which child processes inherit);
* a registration (``register_treatment``, ``register_operator``, ``register_kernel``) made from
  an importable module outside the package names that module the same way (``note``), so a
  script that imports its module and runs with ``executor="processes"`` needs nothing more;
* ``scene_from_dict`` loads the named modules first (``load_environment``), so scene validation
  in the parent (``SPHVERIFY_PLUGINS=mymod python -m sphverify run scene.toml``) and in every
  worker knows them; a task may also carry ``"plugins": [...]`` (``study.run_task`` loads them),
  for executors on other machines, which do not inherit the environment.

A registration made in ``__main__`` (a script run directly, or a notebook) cannot be imported by
name: move it into a module. A module that cannot be imported is refused in one line
(``PluginError``).
"""

from __future__ import annotations

import importlib
import os

__all__ = ["ENV", "PluginError", "load", "load_environment", "modules", "note"]

ENV = "SPHVERIFY_PLUGINS"
_MODULES: list[str] = []


class PluginError(ValueError):
    """A plugin module that cannot be imported; one line."""


def modules() -> list[str]:
    """The plugin modules named so far in this process, in the order they were named."""
    return list(_MODULES)


def note(module: str | None) -> None:
    """Name ``module`` as a plugin (a registration's caller): recorded here and exported to
    the environment of the processes started from now on. Modules of the package itself and
    ``__main__`` (which cannot be imported by name) are left out."""
    if not module or module == "__main__" or module.split(".")[0] == "sphverify":
        return
    if module not in _MODULES:
        _MODULES.append(module)
        os.environ[ENV] = ",".join(_MODULES)


def load(names) -> list[str]:
    """Import the modules ``names`` (each registers what it defines) and name them as plugins;
    returns the modules loaded. PluginError (one line) for a module that cannot be imported."""
    done = []
    for name in names:
        name = name.strip()
        if not name:
            continue
        try:
            importlib.import_module(name)
        except Exception as e:      # any failure of a user's module is one line
            raise PluginError(f"plugin '{name}' cannot be imported: "
                              f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
                              ) from None
        note(name)
        done.append(name)
    return done


def load_environment() -> list[str]:
    """Load the modules named in ``SPHVERIFY_PLUGINS`` (inherited from the process that started
    this one), once each."""
    return load(n for n in os.environ.get(ENV, "").split(",") if n and n not in _MODULES)
