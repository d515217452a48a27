"""Particle dumps of another code: positions, volumes and the operator values it computed.

Read from anything meshio reads (VTU, VTK, XDMF, ...: the points and their point data), from
CSV (one column per coordinate and component) or from HDF5 (one dataset per array; h5py).

* positions: the mesh points (meshio); columns ``x``, ``y``, ``z`` (CSV); a dataset ``x`` of
  shape (n, dim), or ``x``, ``y``, ``z`` of shape (n,) (HDF5); the first ``dim`` coordinates;
* volumes: an array ``volume``, or ``mass`` and ``density`` (V = m / rho);
* values: arrays named ``OPERATOR_FIELD`` with OPERATOR one of ``interp``, ``grad``, ``div``,
  ``lap`` (or ``interpolation``, ``gradient``, ``divergence``, ``laplacian``) and any field
  name, e.g. ``grad_p``, ``lap_u``, ``div_v``; a vector is one (n, k) array (meshio, HDF5) or
  the CSV columns ``NAME_x``, ``NAME_y``, ``NAME_z`` (or ``NAME_0``, ``NAME_1``, ...);
* the smoothing length ``h``: a per-particle array ``h`` (one value for all: check takes one
  resolution per dump), meshio field data ``h`` (VTK FieldData), an HDF5 attribute ``h`` of the
  file, a CSV comment line ``# h = 0.02`` -- or given by the caller.

Every problem is one :class:`DumpError` line naming the file.
"""

from __future__ import annotations

import csv
import io
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .paths import PathError, meshio_quietly, read_bounded

__all__ = ["DumpError", "Dump", "OPERATORS", "read_dump", "operator_of"]

MAX_DUMP_BYTES = 4_000_000_000
OPERATORS = {"interp": "interpolation", "interpolation": "interpolation",
             "grad": "gradient", "gradient": "gradient",
             "div": "divergence", "divergence": "divergence",
             "lap": "laplacian", "laplacian": "laplacian"}
_VALUE = re.compile(r"^([a-z]+)_(\w+)$")
_COMPONENT = re.compile(r"^(.+?)(?:_([xyz])|_(\d)|\[(\d)\])$")
_H = re.compile(r"^#\s*h\s*[=:]\s*(\S+)\s*$")
_AXES = "xyz"


class DumpError(ValueError):
    """A dump that cannot be checked; one line."""


@dataclass(frozen=True)
class Dump:
    """One dump: particles x (n, dim), volumes (n,), value arrays name -> (n, k), h if given."""

    path: str
    x: np.ndarray
    volume: np.ndarray
    values: dict[str, np.ndarray]
    h: float | None


def operator_of(name: str) -> str | None:
    """The operator a value array's name says (``grad_p`` -> gradient), or None."""
    m = _VALUE.match(name)
    return OPERATORS.get(m.group(1)) if m else None


def _columns(names: list[str], data: np.ndarray) -> dict[str, np.ndarray]:
    """CSV columns grouped into arrays: ``grad_u_x``, ``grad_u_y`` -> ``grad_u`` (n, 2)."""
    out: dict[str, list[tuple[int, np.ndarray]]] = {}
    for j, name in enumerate(names):
        m = _COMPONENT.match(name)
        if m and operator_of(m.group(1)):
            axis, digit, bracket = m.group(2), m.group(3), m.group(4)
            index = _AXES.index(axis) if axis else int(digit or bracket)
            out.setdefault(m.group(1), []).append((index, data[:, j]))
        else:
            out.setdefault(name, []).append((0, data[:, j]))
    arrays = {}
    for name, parts in out.items():
        parts.sort(key=lambda p: p[0])
        if [i for i, _ in parts] != list(range(len(parts))):
            raise DumpError(f"columns of '{name}' are not its components 0..{len(parts) - 1}")
        arrays[name] = np.column_stack([c for _, c in parts])
    return arrays


def _same_h(h: float | None, new: float, where: str) -> float:
    """``new``, unless the dump gave another h already (a dump is one resolution)."""
    if h is not None and abs(new - h) > 1e-12 * max(abs(h), abs(new)):
        raise DumpError(f"{where} give two smoothing lengths, h = {h:g} and {new:g}")
    return new


def _read_csv(path: Path) -> tuple[dict[str, np.ndarray], float | None]:
    try:
        text = read_bounded(path, MAX_DUMP_BYTES, "dump").decode("utf-8")
    except UnicodeDecodeError:
        raise DumpError("not UTF-8 text") from None
    h = None
    body = []
    for line in text.splitlines():
        if line.lstrip().startswith("#"):
            m = _H.match(line.strip())
            if m:
                h = _same_h(h, _float(m.group(1), "h"), "two '# h' lines")
        elif line.strip():
            body.append(line)
    rows = list(csv.reader(io.StringIO("\n".join(body))))
    if len(rows) < 2:
        raise DumpError("no header and rows (a CSV dump has a header line of array names)")
    names = [n.strip() for n in rows[0]]
    if len(set(names)) != len(names):
        raise DumpError("a column name is given twice")
    try:
        data = np.array([[float(v) for v in r] for r in rows[1:]], dtype=float)
    except ValueError:
        raise DumpError("a value is not a number") from None
    if data.ndim != 2 or data.shape[1] != len(names):
        raise DumpError("a row has not as many values as the header has names")
    return _columns(names, data), h


def _read_hdf5(path: Path) -> tuple[dict[str, np.ndarray], float | None]:
    try:
        import h5py
    except ImportError:
        raise DumpError("reading HDF5 needs h5py: pip install h5py") from None
    try:
        with h5py.File(path, "r") as f:
            arrays = {name: np.asarray(f[name], dtype=float) for name in f
                      if isinstance(f[name], h5py.Dataset)}
            h = f.attrs.get("h")
    except OSError as e:
        raise DumpError(f"not a readable HDF5 file ({e})") from None
    return arrays, None if h is None else _float(np.ravel(h)[0], "h")


def _read_meshio(path: Path, dim: int) -> tuple[dict[str, np.ndarray], float | None]:
    import meshio

    try:
        with meshio_quietly():
            mesh = meshio.read(path)
    except PathError as e:
        raise DumpError(f"meshio cannot read it ({e})") from None
    arrays = {name: np.asarray(v, dtype=float) for name, v in mesh.point_data.items()}
    arrays["x"] = np.asarray(mesh.points, dtype=float)[:, :dim]
    h = mesh.field_data.get("h")
    return arrays, None if h is None else _float(np.ravel(h)[0], "h")


def _float(value, what: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise DumpError(f"{what} = {value!r} is not a number") from None
    if not np.isfinite(v) or v <= 0:
        raise DumpError(f"{what} = {value!r} must be a positive number")
    return v


def _positions(arrays: dict[str, np.ndarray], dim: int) -> np.ndarray:
    if "x" in arrays and arrays["x"].ndim == 2 and arrays["x"].shape[1] >= dim:
        return arrays["x"][:, :dim]
    axes = [arrays.get(a) for a in _AXES[:dim]]
    if any(a is None for a in axes):
        raise DumpError(f"no particle positions (x{', y' if dim > 1 else ''}"
                        f"{', z' if dim > 2 else ''})")
    return np.column_stack([np.ravel(a) for a in axes])


def _volumes(arrays: dict[str, np.ndarray], n: int) -> np.ndarray:
    if "volume" in arrays:
        v = np.ravel(arrays["volume"])
    elif "mass" in arrays and "density" in arrays:
        v = np.ravel(arrays["mass"]) / np.ravel(arrays["density"])
    else:
        raise DumpError("no particle volumes (an array 'volume', or 'mass' and 'density')")
    if v.shape != (n,) or not (np.isfinite(v).all() and (v > 0).all()):
        raise DumpError("the volumes are not one positive number per particle")
    return v


def read_dump(path: str | Path, dim: int) -> Dump:
    """Read one dump (format by suffix: .csv, .h5/.hdf5, anything else through meshio)."""
    path = Path(path)
    try:
        if not path.is_file():
            read_bounded(path, 0, "dump")          # raises the PathError that says why
        if path.suffix.lower() == ".csv":
            arrays, h = _read_csv(path)
        elif path.suffix.lower() in (".h5", ".hdf5"):
            arrays, h = _read_hdf5(path)
        else:
            arrays, h = _read_meshio(path, dim)
        x = _positions(arrays, dim)
        n = len(x)
        if n == 0 or not np.isfinite(x).all():
            raise DumpError("the particle positions are empty or not finite")
        volume = _volumes(arrays, n)
        if "h" in arrays:
            each = np.ravel(arrays["h"])
            if each.shape != (n,) or np.ptp(each) > 1e-12 * np.abs(each).max():
                raise DumpError("the array 'h' is not one value for every particle (check "
                                "takes one resolution per dump)")
            h = _same_h(h, _float(each[0], "h"), "the array 'h' and the file's own h")
        values = {}
        for name, a in arrays.items():
            if operator_of(name) is None:
                continue
            a = a.reshape(n, -1) if a.size % n == 0 and len(a) == n else None
            if a is None:
                raise DumpError(f"'{name}' does not hold one value per particle")
            values[name] = a
        if not values:
            raise DumpError("no operator values (arrays named like grad_p, lap_u, div_v, "
                            "interp_u)")
    except (DumpError, PathError) as e:
        raise DumpError(f"{path}: {e}") from None
    return Dump(str(path), x, volume, values, h)
