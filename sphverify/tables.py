"""Validation of a scene's TOML tables key by key: every problem is one ``SceneError`` line that
names the key path (``domain.center[1]: expected a finite number, got 'a'``)."""

from __future__ import annotations

import math
from typing import Any

__all__ = ["SceneError", "fail", "check_keys", "get", "floats", "positive"]


class SceneError(ValueError):
    """A scene that cannot be run; the message is one line naming the key."""


def fail(path: str, msg: str):
    raise SceneError(f"{path}: {msg}")


def check_keys(table: dict, allowed: set[str], path: str) -> None:
    """Refuse a key of ``table`` not in ``allowed``, naming the valid ones."""
    for k in table:
        if k not in allowed:
            fail(f"{path}.{k}" if path else k,
                 f"unknown key (valid: {', '.join(sorted(allowed))})")


def get(table: dict, key: str, kind, path: str, default: Any = ..., choices=None):
    """``table[key]`` of the type(s) ``kind`` (a boolean is not a number), one of ``choices`` if
    given; ``default`` when absent (none: the key is required)."""
    full = f"{path}.{key}" if path else key
    if key not in table:
        if default is ...:
            fail(full, "missing")
        return default
    value = table[key]
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if isinstance(value, bool) and bool not in kinds:
        fail(full, f"expected {kinds[0].__name__}, got a boolean")
    if not isinstance(value, kinds):
        fail(full, f"expected {' or '.join(k.__name__ for k in kinds)}, "
                   f"got {type(value).__name__} {value!r}")
    if choices is not None and value not in choices:
        fail(full, f"unknown value '{value}' (valid: {', '.join(map(str, choices))})")
    return value


def floats(value, path: str) -> list[float]:
    """A number or a list of them, each finite, as floats."""
    items = value if isinstance(value, list) else [value]
    out = []
    for i, v in enumerate(items):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            fail(f"{path}[{i}]", f"expected a finite number, got {v!r}")
        out.append(float(v))
    return out


def positive(table: dict, key: str, path: str) -> float:
    """A required positive finite number."""
    v = floats(get(table, key, (int, float), path), f"{path}.{key}")[0]
    if v <= 0:
        fail(f"{path}.{key}", f"must be positive, got {v:g}")
    return v
