"""sphverify: consistency orders of SPH/MPS operators near boundaries.

    import sphverify as sv
    scene = sv.load_scene("flat-wall-1d.toml")     # a scene file; the library: sv.library
    study = sv.run(scene)                 # executor = "serial" | "processes" | an Executor
    study.results, study.orders           # pandas DataFrames
    sv.write_report(study, "out/")
    sv.gate(study.orders, sv.library.expected())

The public names are loaded when first used (PEP 562), so that ``import sphverify`` is cheap:
numba, scipy, pandas, sympy and matplotlib are imported by the modules that need them.
"""

import importlib

__version__ = "0.1.0"

_PUBLIC = {"Kernel": "kernels", "register_kernel": "kernels",
           "Treatment": "boundary", "register_treatment": "boundary",
           "OperatorForm": "operators", "register_operator": "operators",
           "DomainKind": "domains", "DomainKey": "domains", "register_domain": "domains",
           "Scene": "scene", "SceneError": "scene", "load_scene": "scene",
           "scene_from_dict": "scene", "Study": "study", "run": "study",
           "write_report": "report", "gate": "gate"}

__all__ = ["__version__", *_PUBLIC]


def __getattr__(name: str):
    if name in _PUBLIC:
        module = importlib.import_module(f".{_PUBLIC[name]}", __name__)
        value = module if name == "gate" else getattr(module, name)   # gate: a callable module
        globals()[name] = value
        return value
    try:
        return importlib.import_module(f".{name}", __name__)
    except ModuleNotFoundError as e:
        if e.name != f"{__name__}.{name}":
            raise
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_PUBLIC))
