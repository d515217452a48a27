"""Expand a scene into tasks and run them: the errors of every treatment x operator per level.

A task is one (scene, kernel, resolution, level): a plain dict, so it can go to any
``concurrent.futures.Executor`` (a process pool, or a Dask ``Client.get_executor()``). Within a
task the particles, the images and the neighbour search are made once and shared by every
treatment and operator; nothing a scene does not ask for is built (no ghosts without a ghost
treatment, no operator that is not listed).

The pipeline, one module per step: ``level`` (a level's particles and source sets), ``closure``
(a treatment's operator on it), ``measure`` (one task's error columns), ``rounds`` (the tasks of a
run: the cases, then the companions of the flat ones) and ``sweep`` (the rounds on an executor,
with the task cache).
"""

from .. import analysis
from .closure import affine, assemble, evaluate
from .level import (
    Setup,
    fields,
    has_interior,
    prepare,
    quadrature_cells,
    reference,
    targets,
    task_fields,
    task_scene,
)
from .measure import TIMINGS, median_seconds, run_task, warm_up
from .rounds import COMPANION_PAIRS, companion_tasks, tasks
from .sweep import RunError, Study, preflight, run

REGIONS = analysis.REGIONS
NORMS = analysis.NORMS

__all__ = ["Study", "RunError", "tasks", "run_task", "preflight", "run", "REGIONS", "NORMS",
           "Setup", "prepare", "has_interior", "quadrature_cells", "reference", "fields",
           "task_scene", "task_fields", "targets",
           "assemble", "evaluate", "affine",
           "TIMINGS", "median_seconds", "warm_up", "COMPANION_PAIRS", "companion_tasks"]
