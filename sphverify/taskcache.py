"""Finished tasks on disk: a sweep that is killed resumes, a re-run reuses what still holds.

A task's rows are stored under a content hash of what they depend on (:func:`identity`): the
scene's sections that the task reads -- dimension, domain (a mesh file by the sha256 of its
bytes), field, lattice, the task's one level (h, eps), its path, its operators and treatments,
its quadrature -- the kernel, the level (discrete / continuous), the task's own options (a
companion's spacing factor and subsets, a map's quadrature; a stability task's kind, with the
scene's stability targets and heat problem) and the code version: the package's
code hash (:func:`sphverify.provenance.code_hash`), the versions of the numerical libraries, and
the hashes of the plugin modules loaded (:mod:`sphverify.plugins`). So a new level, kernel or
scene runs only its own tasks, an edited description or name reruns nothing (the reused rows
are relabelled with the scene's current name and hash), and a change of the field, the domain,
an operator list or the code reruns every task it touches.

One JSON file per task, ``tasks/KEY[:2]/KEY.json``: the key, the rows and the sha256 of the
rows' canonical JSON. It is written to a temporary name and moved into place (``os.replace``),
so a killed run leaves either the whole entry or none; an entry that does not verify is
reported in one line, removed, and its task runs again. Rows of a task that failed (status not
``ok``) are not kept: the next run measures them again.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import tempfile
from importlib import metadata
from pathlib import Path

import numpy as np

__all__ = ["SCHEMA", "LIBRARIES", "identity", "key", "code_version", "has", "load", "store",
           "entries", "clear"]

SCHEMA = 1
LIBRARIES = ("numpy", "scipy", "numba", "scikit-fem")
_OWN = ("scene", "kernel", "resolution", "level", "vtu",   # read through the scene, or
        "plugins")                                          # in the version (their hashes)


def _canonical(obj) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=_plain)


def _plain(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, (tuple, set)):
        return list(obj)
    raise TypeError(f"not JSON-serialisable: {type(obj).__name__}")


def _by_content(obj):
    """``obj`` with every mesh file (``{"kind": "mesh", "file": path}``) named by the sha256 of
    its bytes instead of its path."""
    if isinstance(obj, dict):
        out = {k: _by_content(v) for k, v in obj.items()}
        if out.get("kind") == "mesh" and isinstance(out.get("file"), str):
            out["file"] = hashlib.sha256(Path(out["file"]).read_bytes()).hexdigest()
        return out
    if isinstance(obj, (list, tuple)):
        return [_by_content(v) for v in obj]
    return obj


def identity(scene, task: dict) -> dict:
    """What the rows of ``task`` (a task of the validated ``scene``) depend on, code aside; a
    stability task (``"kind": "stability"``, no level) also on the scene's stability targets and
    heat problem."""
    level = scene.levels[task["resolution"]]
    spectra = ({"stability": scene.stability, "heat": scene.heat}
               if task.get("kind") == "stability" else {})
    return _by_content({
        "dim": scene.dim, "domain": scene.domain, "field": scene.field,
        "lattice": scene.lattice, "jitter": scene.jitter, "seed": scene.seed,
        "h": level.h, "eps": level.eps, "path": scene.path,
        "operators": scene.operators, "treatments": scene.treatments,
        "quadrature": scene.quadrature, "kernel": task["kernel"], "level": task.get("level"),
        "options": {k: v for k, v in task.items() if k not in _OWN}} | spectra)


def code_version(code: str, plugins: dict[str, str] | None = None) -> dict:
    """The code part of a key: the package's code hash, the numerical libraries' versions and
    the plugin modules' hashes (name -> sha256)."""
    return {"code": code, "libraries": {n: metadata.version(n) for n in LIBRARIES},
            "plugins": dict(sorted((plugins or {}).items())), "schema": SCHEMA}


def key(scene, task: dict, version: dict) -> str:
    """The sha256 of the task's identity and the code version."""
    doc = {"task": identity(scene, task), "version": version}
    return hashlib.sha256(_canonical(doc).encode()).hexdigest()


def _path(folder: Path, k: str) -> Path:
    return Path(folder) / k[:2] / f"{k}.json"


def _digest(rows: list[dict]) -> str:
    return hashlib.sha256(_canonical(rows).encode()).hexdigest()


def has(folder: str | Path, k: str) -> bool:
    """Whether an entry is stored under key ``k`` (not verified: :func:`load` does that)."""
    return _path(folder, k).is_file()


def load(folder: str | Path, k: str) -> list[dict] | None:
    """The rows stored under key ``k``, or None (nothing stored; or an entry that does not
    verify, which is reported in one line on stderr and removed)."""
    path = _path(folder, k)
    try:
        text = path.read_text()
    except FileNotFoundError:
        return None
    except OSError as e:
        return _discard(path, f"unreadable ({e.strerror})")
    try:
        doc = json.loads(text)
        rows = doc["rows"]
        good = doc["key"] == k and doc["schema"] == SCHEMA and doc["sha256"] == _digest(rows)
    except (ValueError, KeyError, TypeError):
        return _discard(path, "not a task entry")
    return rows if good else _discard(path, "checksum or key mismatch")


def _discard(path: Path, why: str) -> None:
    print(f"sphverify: task cache entry {path.stem[:12]} is damaged ({why}); discarded, the "
          "task runs again", file=sys.stderr)
    path.unlink(missing_ok=True)
    return None


def store(folder: str | Path, k: str, rows: list[dict]) -> bool:
    """Keep the rows of a finished task under key ``k`` (atomically); rows of a task with a
    failed case are not kept. True when stored."""
    if not rows or any(r.get("status") != "ok" for r in rows):
        return False
    path = _path(folder, k)
    path.parent.mkdir(parents=True, exist_ok=True)
    rows = json.loads(json.dumps(rows, default=_plain))    # as they will be read, in order
    text = json.dumps({"key": k, "schema": SCHEMA, "sha256": _digest(rows), "rows": rows})
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{k[:12]}.", suffix=".json")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return True


def entries(folder: str | Path) -> tuple[int, int]:
    """(number of entries, their bytes) in the cache folder."""
    files = list(Path(folder).glob("??/" + "[0-9a-f]" * 64 + ".json"))
    return len(files), sum(p.stat().st_size for p in files)


def clear(folder: str | Path) -> int:
    """Remove every entry and temporary file; returns the number of entries removed."""
    n = 0
    for sub in Path(folder).glob("??"):
        for p in sub.iterdir():
            if p.suffix == ".json" and p.is_file():
                n += not p.name.startswith(".")
                p.unlink(missing_ok=True)
        if not any(sub.iterdir()):
            sub.rmdir()
    return n
