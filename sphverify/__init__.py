"""sphverify: consistency orders of SPH/MPS operators near boundaries.

    import sphverify as sv
    scene = sv.load_scene("reference/scenes/flat-wall-1d.toml")
    study = sv.run(scene)                 # executor = "serial" | "processes" | an Executor
    study.results, study.orders           # pandas DataFrames
    sv.write_report(study, "out/")
    sv.gate(study.orders, "reference/expected.toml")
"""

__version__ = "0.1.0"

from .boundary import Treatment, register_treatment  # noqa: E402
from .gate import gate  # noqa: E402
from .kernels import Kernel, register_kernel  # noqa: E402
from .operators import OperatorForm, register_operator  # noqa: E402
from .report import write_report  # noqa: E402
from .scene import Scene, SceneError, load_scene, scene_from_dict  # noqa: E402
from .study import Study, run  # noqa: E402

__all__ = ["__version__", "Kernel", "register_kernel", "Treatment", "register_treatment",
           "OperatorForm", "register_operator", "Scene", "SceneError", "load_scene",
           "scene_from_dict", "Study", "run", "write_report", "gate"]
