"""What a run measures: the tasks of a scene (one per kernel, resolution and level), and the
companion measurements that flat cases need (``docs/verdicts.md``) in a second round.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..analysis import DEFECT_ALONE, NO_COMPANION
from ..kernels import get_kernel
from ..scene import Scene


def tasks(scene: Scene, vtu: str | None = None) -> list[dict]:
    """One serialisable task per kernel, resolution and level (discrete sums, or the continuous
    formulation by quadrature); ``vtu``: a folder for particle files."""
    return [{"scene": scene.to_dict(), "kernel": k, "resolution": i, "level": lv, "vtu": vtu}
            for lv in scene.formulations for k in scene.kernels
            for i in range(len(scene.levels))]


COMPANION_PAIRS = 1.2e7  # the largest companion measurement the study makes on its own


def companion_tasks(scenes: list[Scene], results: pd.DataFrame,
                    orders: pd.DataFrame, max_memory: float | None = None) -> list[dict]:
    """The companion measurements that flat cases need (``docs/verdicts.md``): per scene and
    kernel with a flat discrete case that has no continuous level to compare with, or a floor
    told apart by its lattice defect alone (whether the defect is the particle sum's or the
    continuous operator's shows only at twice h/eps), one task at the finest level whose repeat
    at twice h/eps stays within :data:`COMPANION_PAIRS` pairs and whose memory estimate
    (``budget.estimate``) within ``max_memory`` (default: the run's default limit), for just
    those cases (``cases``: the (treatment, operator/variant) pairs; not every treatment with
    every operator of them, which on the default suite measured 431 companion cases for the
    193 that a verdict reads). None is affordable: no companion, and the
    cases stay "no companion measurement". (Checked by the pairs alone, the companion of the
    whole catalogue at a corner of a box walled on every face, h = 0.09, was estimated at
    21.5 GiB and ran, alone, past an 8 GiB limit: the wall quadrature's pairs are not the
    particles'.)"""
    from .. import budget

    limit = budget.limit(max_memory)
    evidence = orders.evidence.fillna("")
    alone = evidence.str.contains(DEFECT_ALONE, regex=False)
    need = orders[(((orders.verdict == "flat")
                    & evidence.str.contains(NO_COMPANION, regex=False)) | alone)
                  & (orders.level == "discrete") & (orders.path != "fixed-h")]
    by_name = {sc.name: sc for sc in scenes}
    out = []
    for (name, kernel), cases in need.groupby(["scene", "kernel"], sort=True):
        sc = by_name[name]
        radius = get_kernel(kernel).support
        ball = {1: 2.0, 2: np.pi, 3: 4.0 * np.pi / 3.0}[sc.dim]
        counts = results[(results.scene == name) & (results.kernel == kernel)
                         & (results.role == "main")].groupby("h").n_particles.max()
        pairs = sorted({(t, f"{o}/{v}") for t, o, v in zip(cases.treatment, cases.operator,
                                                            cases.variant)})
        subset = {"treatments": sorted({t for t, _ in pairs}),
                  "operators": sorted({o for _, o in pairs}),
                  "cases": [list(p) for p in pairs]}
        for i in range(len(sc.levels) - 1, -1, -1):     # the finest affordable level
            lv = sc.levels[i]
            n = counts.get(lv.h, 0) * 2**sc.dim
            task = {"scene": sc.to_dict(), "kernel": kernel, "resolution": i,
                    "level": "discrete", "vtu": None, "eps_factor": 0.5, "role": "companion",
                    **subset}
            if (n * ball * (2.0 * radius(lv.h) / lv.eps) ** sc.dim <= COMPANION_PAIRS
                    and budget.estimate(sc, task).bytes <= limit):
                out.append(task)
                break
    return out
