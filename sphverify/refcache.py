"""On-disk cache of solved finite-element references.

One entry per reference problem, named by its key (see :func:`cache_key`):

* ``KEY.npz`` -- the exact arrays (mesh nodes, connectivity, boundary facets, dof vectors);
  this is what is loaded, so an entry round-trips bit for bit;
* ``KEY.vtu`` -- the reported solution on its mesh (vertex values), for ParaView only;
* ``KEY.json`` -- the sidecar: problem, info, array layout, versions, creation time. It is
  written last, so an entry without it is incomplete and ignored.

Every file is written to a temporary name in the cache directory and moved into place with
``os.replace`` (atomic on POSIX), so a concurrent reader sees a whole entry or none.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import time
from pathlib import Path

import meshio
import numpy as np
import skfem

__all__ = ["SCHEMA", "DEFAULT_DIR", "cache_key", "store", "load", "cache_list", "cache_clear"]

SCHEMA = 3  # bump when the stored layout or the meaning of a solve changes
DEFAULT_DIR = Path(__file__).resolve().parent.parent / "reference" / "cache"
_SUFFIXES = (".json", ".npz", ".vtu")


def cache_key(problem: dict, extra: dict | None = None) -> str:
    """sha256 of the canonical JSON (sorted keys, no spaces) of the problem dict, ``extra``
    (e.g. the sha256 of a mesh file's bytes), the scikit-fem version and :data:`SCHEMA`.

    The problem dict holds the requested degree / mesh size (None = automatic) and the target
    error and time budget that decide the automatic choice; the choice made is in the sidecar.
    """
    doc = {"problem": problem, "extra": extra or {}, "skfem": skfem.__version__,
           "schema": SCHEMA}
    text = json.dumps(doc, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def _atomic_write(path: Path, write) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix)
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def store(cache_dir: Path, key: str, meta: dict, arrays: dict[str, np.ndarray],
          view: meshio.Mesh | None = None) -> Path:
    """Write one entry; returns the sidecar path."""
    cache_dir = Path(cache_dir)
    cache_dir.mkdir(parents=True, exist_ok=True)

    def write_npz(tmp):
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)

    _atomic_write(cache_dir / f"{key}.npz", write_npz)
    if view is not None:
        _atomic_write(cache_dir / f"{key}.vtu", lambda tmp: meshio.write(tmp, view, "vtu"))
    sidecar = dict(meta, key=key, schema=SCHEMA, skfem=skfem.__version__,
                   created=time.strftime("%Y-%m-%dT%H:%M:%S"))
    text = json.dumps(sidecar, indent=1, sort_keys=True, default=_json_default)
    _atomic_write(cache_dir / f"{key}.json", lambda tmp: Path(tmp).write_text(text))
    return cache_dir / f"{key}.json"


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"not JSON-serialisable: {type(obj).__name__}")


def load(cache_dir: Path, key: str) -> tuple[dict, dict[str, np.ndarray]] | None:
    """(sidecar, arrays) of a complete entry, or None (missing, incomplete, other schema)."""
    sidecar, npz = Path(cache_dir) / f"{key}.json", Path(cache_dir) / f"{key}.npz"
    try:
        meta = json.loads(sidecar.read_text())
        if meta.get("schema") != SCHEMA:
            return None
        with np.load(npz) as data:
            return meta, {name: data[name] for name in data.files}
    except (OSError, ValueError):
        return None


def cache_list(cache_dir: Path | None = None) -> list[dict]:
    """One dict per complete entry: key, kind, domain, element, degree, n_dofs, est_err,
    reference_limited, created and bytes (all files of the entry), sorted by creation time."""
    cache_dir = Path(cache_dir) if cache_dir is not None else DEFAULT_DIR
    out = []
    for sidecar in sorted(cache_dir.glob("*.json")):
        try:
            meta = json.loads(sidecar.read_text())
        except (OSError, ValueError):
            continue
        info = meta.get("info", {})
        out.append({"key": sidecar.stem, "kind": meta.get("problem", {}).get("kind"),
                    "domain": meta.get("problem", {}).get("domain"),
                    **{k: info.get(k) for k in ("element", "degree", "n_dofs", "est_err",
                                                "reference_limited")},
                    "created": meta.get("created"),
                    "bytes": sum(p.stat().st_size for p in _files(cache_dir, sidecar.stem))})
    return sorted(out, key=lambda e: e["created"] or "")


def _files(cache_dir: Path, key: str) -> list[Path]:
    return [p for p in (cache_dir / f"{key}{s}" for s in _SUFFIXES) if p.exists()]


def cache_clear(cache_dir: Path | None = None) -> int:
    """Delete every entry (and stale temporary files); returns the number of entries removed."""
    cache_dir = Path(cache_dir) if cache_dir is not None else DEFAULT_DIR
    if not cache_dir.is_dir():
        return 0
    keys = {p.stem for p in cache_dir.iterdir() if p.suffix in _SUFFIXES and
            not p.name.startswith(".")}
    for key in keys:
        for path in _files(cache_dir, key):
            path.unlink(missing_ok=True)
    for tmp in cache_dir.glob(".*"):
        if tmp.is_file() and tmp.suffix in _SUFFIXES:
            tmp.unlink(missing_ok=True)
    return len(keys)
