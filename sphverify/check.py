"""Score another code's operator values: the errors of a dump (:mod:`sphverify.dumps`) per
region against the scene's analytic or FEM reference, and over several dumps at several h the
orders and verdicts, as for a scene's own operators.

Each value array of a dump is one case: ``operator`` from its name (``grad_p`` -> gradient),
``variant`` its name, ``treatment`` the code's label, ``kernel`` the kernel whose support
radius R(h) sets the band (the particles closer to a wall than R; the interior is the rest).
A scene's window and ``targets = "band"`` choose the dump's particles as they choose the
study's own targets: those inside the window at each h, and the band's alone (the interior
and "all" norms are then nan).
The exact values are the operator's on the scene's field (``OperatorForm.exact``); the error
per particle is the Euclidean norm of the difference; L-infinity and L2 = sqrt(sum V e^2) per
region, relative errors by ``OperatorForm.scale``. A FEM reference's own error estimate is the
``ref_err`` of each row (the dump's values carry no coefficients through which the reference's
value error could be propagated). Dumps of one h are the main level (the coarsest spacing)
and its companion measurements (finer spacings at the same h, e.g. twice h/eps): with one, a
flat error is told apart as by the study (a discretisation floor falls, an inconsistency does
not, ``docs/verdicts.md``); without, it stays ``flat``.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from . import __version__, analysis, operators
from .dumps import Dump, DumpError, operator_of
from .geometry import make_domain
from .kernels import get_kernel
from .provenance import code_hash, scene_hash
from .study import Study, fields, targets

__all__ = ["form_for", "score"]


def form_for(name: str, values: np.ndarray, dim: int, available: set[str]
             ) -> operators.OperatorForm:
    """The operator form whose exact value a dump array is compared with: the operator from the
    name, the field it acts on from the array's width (a gradient: the scalar's; a divergence:
    the vector's; an interpolation or Laplacian: the scalar's if one value per particle, the
    vector's if ``dim``)."""
    op = operator_of(name)
    width = values.shape[1]
    acts_on = {"gradient": "scalar", "divergence": "vector"}.get(
        op, "scalar" if width == 1 else "vector")
    if acts_on not in available:
        raise DumpError(f"'{name}': the scene has no {acts_on} field for it")
    forms = [f for (o, _), f in sorted(operators.OPERATORS.items())
             if o == op and f.acts_on == acts_on]
    if not forms:
        raise DumpError(f"'{name}': no {op} acts on a {acts_on} field")
    want = {"gradient": dim, "divergence": 1}.get(op, 1 if acts_on == "scalar" else dim)
    if width != want:
        raise DumpError(f"'{name}' has {width} value(s) per particle, a {op} of the "
                        f"{acts_on} field has {want}")
    return forms[0]


def _norms(err, volume, mask) -> tuple[float, float]:
    if not mask.any():
        return float("nan"), float("nan")
    return float(err[mask].max()), float(np.sqrt(np.sum(volume[mask] * err[mask] ** 2)))


def _check_particles(domain, dump: Dump, h: float, dim: int, size: float) -> None:
    """Refuse, in one DumpError line, a dump that does not discretise the scene's domain at its
    h: particles outside the domain (beyond round-off of its size), two particles at one place,
    or an h below the particle spacing (h/eps < 1, as a scene's levels are refused); ``size``:
    the domain's largest extent."""
    x = dump.x
    inside = domain.contains(x)
    if not inside.all():   # a particle on the wall, moved off it by round-off, is in
        nudged = domain.contains(x + 1e-9 * size * np.sign(np.mean(x, axis=0) - x))
        out = np.flatnonzero(~(inside | nudged))
        if out.size:
            raise DumpError(f"{dump.path}: {out.size} of {len(x)} particles lie outside the "
                            f"scene's domain (the first at {np.round(x[out[0]], 6).tolist()})")
    unique = len(np.unique(x, axis=0))
    if unique < len(x):
        raise DumpError(f"{dump.path}: {len(x) - unique} particle(s) at the position of "
                        "another: a dump is a set of distinct particles")
    eps = _spacing(dump, dim)
    if h < eps:
        raise DumpError(f"{dump.path}: h = {h:g} is smaller than the particle spacing "
                        f"eps = {eps:g} (V^(1/{dim}), V the mean volume) allows "
                        f"(h/eps = {h / eps:.3g} < 1)")


def _rows(scene, dump: Dump, h: float, kernel: str, code: str, flds: dict) -> list[dict]:
    domain = make_domain(scene.domain)
    length = float(np.max(np.asarray(domain.hi) - np.asarray(domain.lo)))
    _check_particles(domain, dump, h, scene.dim, length)
    band = domain.wall_distance(dump.x) < get_kernel(kernel).support(h)
    chosen = _targets(scene, domain, dump, h, band)
    band_only = scene.targets == "band"
    regions = {"band": band & chosen, "interior": ~band & chosen & (not band_only),
               "all": chosen & (not band_only)}
    eps = _spacing(dump, scene.dim)
    rows = []
    for name, got in sorted(dump.values.items()):
        form = form_for(name, got, scene.dim, set(flds))
        field = flds[form.acts_on]
        exact = form.exact(field, dump.x).reshape(len(dump.x), -1)
        err = np.linalg.norm(got - exact, axis=1)
        if not np.isfinite(err).all():
            raise DumpError(f"{dump.path}: '{name}' holds values that are not finite")
        scale = form.scale(field, dump.x, exact, length)
        row = {"scene": scene.name, "dim": scene.dim, "kernel": kernel,
               "operator": form.operator, "variant": name, "treatment": code,
               "level": "discrete", "path": "dumps", "h": h, "eps": eps,
               "n_particles": int(chosen.sum()), "n_band": int((band & chosen).sum())}
        own = field.ref_err(dump.x, form.quantity) if hasattr(field, "ref_err") else None
        for region, mask in regions.items():
            linf, l2 = _norms(err, dump.volume, mask)
            row |= {f"err_linf_{region}": linf, f"err_l2_{region}": l2,
                    f"rel_linf_{region}": linf / scale, f"rel_l2_{region}": l2 / scale,
                    f"ref_err_{region}": float(own[mask].max()) if own is not None
                    and mask.any() else 0.0}
        rows.append(row | {"ref_err": row["ref_err_all"], "status": "ok", "abscissa": h,
                           "time_s": float("nan"),            # the other code's, not known
                           "dump": dump.path, "version": __version__,
                           "code": code_hash(), "scene_hash": scene_hash(scene.to_dict())})
    return rows


def _targets(scene, domain, dump: Dump, h: float, band: np.ndarray) -> np.ndarray:
    """The dump's particles the scene measures at, as the study chooses its own targets
    (``study.targets``: inside its window at this h, the band's alone with ``targets =
    "band"``); none is one DumpError line."""
    chosen = targets(scene, domain, dump.x, h, band if scene.targets == "band" else None)
    if not chosen.any():
        raise DumpError(f"{dump.path}: no particle of it is where the scene measures "
                        f"(its window at h = {h:g}"
                        + (", band particles alone)" if scene.targets == "band" else ")"))
    return chosen


def _spacing(dump: Dump, dim: int) -> float:
    """The particle spacing: the mean volume's dim-th root."""
    return float(np.mean(dump.volume) ** (1.0 / dim))


def _roles(dumps: list[Dump], levels: list[float], dim: int) -> list[str]:
    """At each h the dump of the coarsest spacing is the level ("main"); finer ones at the same
    h are its companions; two of one h and one spacing are refused."""
    spacing = [_spacing(d, dim) for d in dumps]
    roles = []
    for i, h in enumerate(levels):
        same = [spacing[j] for j in range(len(dumps)) if levels[j] == h and j != i]
        if any(abs(s / spacing[i] - 1.0) < 1e-3 for s in same):
            raise DumpError(f"two dumps have h = {h:g} and the same particle spacing: each "
                            "dump is one resolution")
        roles.append("companion" if any(s > spacing[i] for s in same) else "main")
    return roles


def score(scene, dumps: list[Dump], kernel: str, code: str = "dump",
          h: list[float] | None = None) -> Study:
    """The errors of every value array of every dump, and their orders over the dumps' h
    (each dump's own ``h``, or ``h[i]`` given for dump i)."""
    if h is not None and len(h) != len(dumps):
        raise DumpError(f"--h gives {len(h)} value(s) for {len(dumps)} dump(s)")
    levels = []
    for i, d in enumerate(dumps):
        hi = h[i] if h is not None else d.h
        if d.h is not None and abs(hi - d.h) > 1e-12 * d.h:
            raise DumpError(f"{d.path}: --h gives h = {hi:g}, the file carries h = {d.h:g} "
                            "(--h is for dumps that carry none)")
        if hi is None:
            raise DumpError(f"{d.path}: no smoothing length h in the file: give --h")
        levels.append(hi)
    roles = _roles(dumps, levels, scene.dim)
    flds = fields(scene)
    rows = [r | {"role": role} for d, hi, role in zip(dumps, levels, roles)
            for r in _rows(scene, d, hi, kernel, code, flds)]
    results = pd.DataFrame(rows)
    orders = analysis.orders_table(results)
    orders = orders.join(results.groupby("scene")[["scene_hash", "code"]].first(), on="scene")
    return Study([scene.name], results, orders, n_tasks=len(dumps))
