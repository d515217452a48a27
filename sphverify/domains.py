"""Domain kinds: the one registry a scene's ``[domain] kind`` is looked up in.

A :class:`DomainKind` says everything the package needs of one kind of domain:

* ``name`` (the scene's ``kind``), ``dim`` (None: any, as a mesh file's), ``description``;
* ``keys``: the table's other keys, each a :class:`DomainKey` of one of :data:`TYPES`, required
  unless it has a default; ``finish(table)``: what the keys do not say alone (a cross-check, or
  the form the geometry takes, as a box's ``bounds`` -> ``lo``/``hi``); a failure is
  :func:`tables.fail`;
* ``build(table)`` -> the geometry object (below) of the validated table;
* ``walls(table)`` -> the wall names a per-wall condition table may use (default ``["wall"]``);
* ``mesh(table)`` -> the domain as ``fem.ReferenceProblem`` takes it (one of ``fem.DOMAINS``:
  ``{"kind": "mesh", "file": ...}`` for a mesh file of the same domain, say), or None: the kind
  has no mesh, and a FEM field or a heat reference on it is refused at validation;
* ``widths(table, lo, hi)`` -> the ``(key, width)`` the particles must cross at least
  ``scene.MIN_ACROSS`` times (default: the axes of the bounding box);
* ``known_walls``: the package's mirror images, dummy layers, boundary quadrature and exact
  Shepard factor know the walls (the built-in kinds but ``mesh``); otherwise the treatments
  that build sources outside the walls or integrate over them are refused at validation.

:func:`register_domain` adds a kind (the built-in ones are registered below, through the same
call); a registration from a user's module names it as a plugin (``sphverify.plugins``), so
process workers, which validate the scene again, load it too.

**The geometry object** ``build`` returns must provide what the study asks of a domain:

* ``dim``; ``lo``, ``hi``: its bounding box (tuples) -- ``particles.fill`` puts the cartesian
  cells of spacing eps over it and keeps the cells whose centre is inside; the particle budget
  and the finite-field probe use it too;
* ``periodic``: one boolean per axis (``(False,) * dim`` for anything but a box);
* ``contains(x)`` -> (n,) bool: the closed inside test of points ``x`` (n, dim);
* ``wall_distance(x)`` -> (n,) float: distance to the boundary, positive inside; the boundary
  band is ``wall_distance < kernel support``.

That is all truncation, the Shepard treatments (``shepard``, the discrete gamma) and analytic
fields need. ``closest_point(x)`` -> (foot, outward unit normal) and ``mirrors()``/``owner(y)``
(``geometry`` module docstring) are what the ghost, wall-integral and exact-gamma treatments use;
they run on the ``known_walls`` kinds only.

A geometry of a class from outside the package is used through :class:`Guarded`: what its
methods raise wherever the study calls them is one :class:`GeometryError` line (exit 2).
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import plugins
from .geometry import LSHAPE, Annulus, Ball, Box, MeshDomain
from .paths import one_line
from .tables import check_keys, fail, floats, get, positive

__all__ = ["DomainKey", "DomainKind", "TYPES", "BOX_KINDS", "DOMAINS", "INTERFACE",
           "GeometryError", "Guarded", "guarded", "register_domain", "get_domain", "validate",
           "checked_build"]

TYPES = ("number", "positive", "integer", "boolean", "string", "point", "numbers", "bounds",
         "booleans", "file")
BOX_KINDS = ("interval", "rectangle", "box")    # the axis-aligned boxes: lattices, quadrature
INTERFACE = ("dim", "lo", "hi", "periodic", "contains", "wall_distance")   # of every geometry


@dataclass(frozen=True)
class DomainKey:
    """One key of a ``[domain]`` table: its type, one of :data:`TYPES` -- a finite ``number``, a
    ``positive`` one, an ``integer``, a ``boolean``, a ``string``, a ``point`` (dim numbers), a
    list of ``numbers``, ``bounds`` (dim [lo, hi] pairs, lo < hi; one pair in 1-D),
    ``booleans`` (one boolean, or dim of them: a list), a ``file`` (a path relative to the scene
    file, which must exist; the table gets the absolute path) -- and its default (none given:
    required)."""

    type: str
    default: Any = ...

    def __post_init__(self):
        if self.type not in TYPES:
            raise ValueError(f"unknown key type '{self.type}' (valid: {', '.join(TYPES)})")


def _one_wall(table: dict) -> list[str]:
    return ["wall"]


def _no_mesh(table: dict) -> None:
    return None


def _bounding_box(table: dict, lo, hi) -> list[tuple[str, float]]:
    return [(f"domain (axis {k} of its bounding box)", b - a)
            for k, (a, b) in enumerate(zip(lo, hi))]


def _as_is(table: dict) -> dict:
    return table


@dataclass(frozen=True)
class DomainKind:
    """One kind of domain (module docstring)."""

    name: str
    dim: int | None
    build: Callable[[dict], Any]
    keys: Mapping[str, DomainKey] = field(default_factory=dict)
    finish: Callable[[dict], dict] = _as_is
    walls: Callable[[dict], list[str]] = _one_wall
    mesh: Callable[[dict], dict | None] = _no_mesh
    widths: Callable[[dict, Any, Any], list[tuple[str, float]]] = _bounding_box
    known_walls: bool = False
    description: str = ""


DOMAINS: dict[str, DomainKind] = {}


def register_domain(kind: DomainKind) -> DomainKind:
    """Add ``kind`` to the registry (replacing a user's entry of the same name: the package's
    own cannot be replaced); a registration from a user's module names that module as a plugin
    (``sphverify.plugins``), so process workers load it."""
    if not isinstance(kind, DomainKind):
        raise TypeError(f"register_domain takes a DomainKind, got {type(kind).__name__}")
    plugins.note(sys._getframe(1).f_globals.get("__name__"), "domain kind", kind.name)
    DOMAINS[kind.name] = kind
    return kind


class GeometryError(ValueError):
    """A plugin's geometry failed where the study asked it something: one line."""


class Guarded:
    """A plugin's geometry with every method called through a guard: what a method raises, or
    a ``contains`` / ``wall_distance`` that does not give one value per point, is one
    GeometryError line naming the kind and the method -- not a traceback from deep inside a
    run (``checked_build`` tries the two on three points when the scene loads; a geometry may
    still fail on others, as the particles are made). Other attributes pass through."""

    def __init__(self, geo, name: str):
        self._geo, self._name = geo, name

    def __getattr__(self, attr: str):
        if attr.startswith("_"):            # (copy and pickle ask before __init__ has run)
            raise AttributeError(attr)
        value = getattr(self._geo, attr)
        if not callable(value):
            return value

        def call(*args, **kwargs):
            try:
                got = value(*args, **kwargs)
            except Exception as e:  # noqa: BLE001 -- a plugin's function may fail any way
                raise GeometryError(f"the '{self._name}' geometry's {attr} raised "
                                    f"{type(e).__name__}: {one_line(e, 200)}") from None
            if attr in ("contains", "wall_distance"):
                got, n = np.asarray(got), len(args[0])
                if got.shape != (n,):
                    raise GeometryError(f"the '{self._name}' geometry's {attr} gives shape "
                                        f"{got.shape} for {n} points, not ({n},)")
            return got
        return call


def guarded(geo, name: str):
    """``geo``, or a :class:`Guarded` ``geo`` when its class is not the package's own."""
    return geo if type(geo).__module__.startswith("sphverify.") else Guarded(geo, name)


def get_domain(name: str) -> DomainKind:
    try:
        return DOMAINS[name]
    except KeyError:
        raise KeyError(f"unknown domain kind '{name}' (valid: {', '.join(DOMAINS)})") from None


def _value(t: dict, name: str, key: DomainKey, dim: int, base: Path, kind: str):
    """The validated value of ``t[name]`` (``key.default`` when absent and optional)."""
    path = f"domain.{name}"
    if name not in t:
        if key.default is ...:
            fail(path, "missing")
        return [key.default] * dim if key.type == "booleans" else key.default
    if key.type == "positive":
        return positive(t, name, "domain")
    if key.type in ("number", "integer", "boolean", "string"):
        py = {"number": (int, float), "integer": int, "boolean": bool, "string": str}[key.type]
        value = get(t, name, py, "domain")
        return floats(value, path)[0] if key.type == "number" else value
    if key.type in ("point", "numbers"):
        values = floats(get(t, name, list, "domain"), path)
        if key.type == "point" and len(values) != dim:
            fail(path, f"expected {dim} coordinates, got {values!r}")
        return values
    if key.type == "bounds":
        return _bounds(get(t, name, list, "domain"), dim, path)
    if key.type == "booleans":
        flags = get(t, name, (bool, list), "domain")
        flags = [flags] * dim if isinstance(flags, bool) else flags
        if len(flags) != dim or not all(isinstance(p, bool) for p in flags):
            fail(path, f"expected a boolean or {dim} booleans, got {flags!r}")
        return list(flags)
    file = Path(get(t, name, str, "domain"))
    file = file if file.is_absolute() else (base / file)
    if not file.exists():
        fail(path, f"no such {kind} file '{file}'")
    return str(file.resolve())


def _bounds(bounds: list, dim: int, path: str) -> list[list[float]]:
    rows = [bounds] if dim == 1 and bounds and not isinstance(bounds[0], list) else bounds
    if len(rows) != dim:
        fail(path, f"expected {dim} [lo, hi] pair(s), got {bounds!r}")
    out = []
    for k, row in enumerate(rows):
        pair = floats(row, f"{path}[{k}]") if isinstance(row, list) else None
        if pair is None or len(pair) != 2 or not pair[0] < pair[1]:
            fail(f"{path}[{k}]", f"expected [lo, hi] with lo < hi, got {row!r}")
        out.append(pair)
    return out


def validate(t: dict, dim: int, base: Path) -> dict:
    """The validated ``[domain]`` table of a scene in ``dim`` dimensions whose files are relative
    to ``base``: its kind looked up, its keys checked by type, then the kind's ``finish``."""
    name = get(t, "kind", str, "domain")
    try:
        kind = get_domain(name)
    except KeyError as e:
        fail("domain.kind", e.args[0])
    if kind.dim is not None and kind.dim != dim:
        fail("domain.kind", f"'{name}' is {kind.dim}-D but dim = {dim}")
    check_keys(t, {"kind", *kind.keys}, "domain")
    values = {k: _value(t, k, key, dim, base, name) for k, key in kind.keys.items()}
    return kind.finish({"kind": name, **values})


def checked_build(t: dict, dim: int):
    """The geometry of a validated table, built as the study builds it; a ``build`` that fails,
    or gives an object without the :data:`INTERFACE` or of another dimension, is one line."""
    name = t["kind"]
    try:
        geo = get_domain(name).build(t)
    except Exception as e:  # noqa: BLE001 -- a plugin's build may fail any way: one line
        fail("domain", f"the '{name}' domain cannot be built ({type(e).__name__}: "
                       f"{one_line(e, 200)})")
    missing = [a for a in INTERFACE if not hasattr(geo, a)]
    if missing:
        fail("domain.kind", f"the '{name}' geometry has no {', '.join(missing)} (the geometry "
                            "interface: sphverify.domains)")
    if geo.dim != dim or len(geo.lo) != dim or len(geo.hi) != dim or len(geo.periodic) != dim:
        fail("domain.kind", f"the '{name}' geometry is not {dim}-D (dim {geo.dim!r}, bounding "
                            f"box {tuple(geo.lo)!r} - {tuple(geo.hi)!r})")
    probe = np.array([np.add(geo.lo, geo.hi) / 2.0, geo.lo, geo.hi], dtype=float)
    for attr in ("contains", "wall_distance"):   # a plugin's geometry, tried once here
        try:
            with np.errstate(all="ignore"):   # the extent is checked later, in its own words
                got = np.asarray(getattr(geo, attr)(probe))
        except Exception as e:  # noqa: BLE001 -- a plugin's function may fail any way
            fail("domain.kind", f"the '{name}' geometry's {attr} raised {type(e).__name__}: "
                                f"{one_line(e, 200)}")
        if got.shape != (len(probe),):
            fail("domain.kind", f"the '{name}' geometry's {attr} gives shape {got.shape} for "
                                f"{len(probe)} points, not ({len(probe)},)")
    return guarded(geo, name)


# --- the built-in kinds ---------------------------------------------------------------------

def _box_finish(t: dict) -> dict:
    lo, hi = (list(side) for side in zip(*t["bounds"]))
    return {"kind": t["kind"], "lo": lo, "hi": hi, "periodic": t["periodic"]}


def _box_walls(t: dict) -> list[str]:
    """The faces 'x-', 'x+', 'y-', ... of the walled axes (geometry.Face.name)."""
    return ["xyz"[k] + s for k in range(len(t["lo"])) for s in "-+" if not t["periodic"][k]]


def _box_mesh(t: dict) -> dict:
    bounds = [[a, b] for a, b in zip(t["lo"], t["hi"])]
    return {"kind": t["kind"], "bounds": bounds[0] if len(bounds) == 1 else bounds}


def _annulus_finish(t: dict) -> dict:
    if len(t["center"]) != 2 or not t["inner"] < t["outer"]:
        fail("domain", "an annulus needs a 2-D center and inner < outer")
    return t


def _mesh_domain(t: dict):
    from .references.fem import build_mesh

    return MeshDomain(build_mesh(t))


for _name, _dim in zip(BOX_KINDS, (1, 2, 3)):
    register_domain(DomainKind(
        _name, _dim, lambda t: Box(tuple(t["lo"]), tuple(t["hi"]), tuple(t["periodic"])),
        keys={"bounds": DomainKey("bounds"), "periodic": DomainKey("booleans", False)},
        finish=_box_finish, walls=_box_walls, mesh=_box_mesh,
        widths=lambda t, lo, hi: [(f"domain.bounds[{k}]", b - a)
                                  for k, (a, b) in enumerate(zip(lo, hi))],
        known_walls=True, description=f"the {_dim}-D box of bounds, walled or periodic per axis"))
for _name, _dim in (("disc", 2), ("ball", 3)):
    register_domain(DomainKind(
        _name, _dim, lambda t: Ball(tuple(t["center"]), t["radius"]),
        keys={"center": DomainKey("point"), "radius": DomainKey("positive")}, mesh=dict,
        widths=lambda t, lo, hi: [("domain.radius", 2.0 * t["radius"])],
        known_walls=True, description=f"|x - center| <= radius in {_dim}-D: one curved wall"))
register_domain(DomainKind(
    "annulus", 2, lambda t: Annulus(tuple(t["center"]), t["inner"], t["outer"]),
    keys={"center": DomainKey("numbers"), "inner": DomainKey("positive"),
          "outer": DomainKey("positive")},
    finish=_annulus_finish, walls=lambda t: ["inner", "outer"], mesh=dict,
    widths=lambda t, lo, hi: [("domain.outer - domain.inner", t["outer"] - t["inner"])],
    known_walls=True, description="inner <= |x - center| <= outer: walls 'inner', 'outer'"))
register_domain(DomainKind(
    "lshape", 2, lambda t: LSHAPE, walls=lambda t: [f"e{k}" for k in range(6)], mesh=dict,
    widths=lambda t, lo, hi: [("domain (the L-shape's arms)", 1.0)],   # unit-wide arms
    known_walls=True, description="the L-shape [-1, 1]^2 less [0, 1] x [-1, 0]: edges e0..e5"))
register_domain(DomainKind(
    "mesh", None, _mesh_domain, keys={"file": DomainKey("file")}, mesh=dict,
    widths=lambda t, lo, hi: [(f"domain.file (axis {k} of its bounding box)", b - a)
                              for k, (a, b) in enumerate(zip(lo, hi))],
    description="a simplex mesh file (meshio), relative to the scene file"))
