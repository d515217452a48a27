"""The verification gate: observed verdicts and orders against ``expected.toml``.

Each ``[[expect]]`` entry names a case by its keys (shell-style wildcards allowed; omitted keys
match anything, ``level`` defaults to "discrete") and states the expected ``verdict`` and, for a
measurable order, ``order`` with a two-sided ``tol`` — or ``min_order``, a one-sided bound for a
case known to be pre-asymptotic (superconvergence is not a bug); ``source`` gives the derivation
or citation.
Every entry must match at least one row of the orders table: a missing result is a failure, never
a pass.
"""

from __future__ import annotations

import fnmatch
import math
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
import tomllib

__all__ = ["Expectation", "GateError", "load_expected", "check", "gate", "predicted"]

KEYS = ("scene", "kernel", "operator", "variant", "treatment", "level", "path", "region", "norm")
VERDICTS = ("exact", "consistent", "inconsistent", "divergent", "saturated", "not-asymptotic",
            "reference-limited", "no-data")


class GateError(ValueError):
    """The expectations file cannot be used; one line."""


@dataclass(frozen=True)
class Expectation:
    match: dict[str, str]
    verdict: str
    order: float | None
    tol: float
    source: str
    min_order: float | None = None

    def selects(self, orders: pd.DataFrame) -> pd.Series:
        mask = pd.Series(True, index=orders.index)
        for key, pattern in self.match.items():
            mask &= orders[key].astype(str).map(lambda v, p=pattern: fnmatch.fnmatchcase(v, p))
        return mask

    def describe(self) -> str:
        return ", ".join(f"{k}={v}" for k, v in self.match.items())


def load_expected(path: str | Path) -> list[Expectation]:
    """Read and validate the expectations; every problem is one GateError line."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise GateError(f"{path}: no such expectations file") from None
    except tomllib.TOMLDecodeError as e:
        raise GateError(f"{path}: not valid TOML ({e})") from None
    out = []
    for i, entry in enumerate(data.get("expect", [])):
        where = f"{path}: expect[{i}]"
        unknown = set(entry) - set(KEYS) - {"verdict", "order", "tol", "min_order", "source"}
        if unknown:
            raise GateError(f"{where}: unknown key '{sorted(unknown)[0]}'")
        if entry.get("verdict") not in VERDICTS:
            raise GateError(f"{where}: verdict must be one of {', '.join(VERDICTS)}")
        if not entry.get("source"):
            raise GateError(f"{where}: every expectation needs a source (derivation or citation)")
        order, low = entry.get("order"), entry.get("min_order")
        for name, v in (("order", order), ("min_order", low)):
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))):
                raise GateError(f"{where}: {name} must be a number")
        if order is not None and low is not None:
            raise GateError(f"{where}: give order (with tol) or min_order, not both")
        match = {k: str(entry[k]) for k in KEYS if k in entry}
        match.setdefault("level", "discrete")
        out.append(Expectation(match, entry["verdict"], None if order is None else float(order),
                               float(entry.get("tol", 0.15)), entry["source"],
                               None if low is None else float(low)))
    if set(data) - {"expect"}:
        raise GateError(f"{path}: unknown top-level key '{sorted(set(data) - {'expect'})[0]}'")
    if not out:
        raise GateError(f"{path}: no [[expect]] entries")
    return out


def check(orders: pd.DataFrame, expected: str | Path | list[Expectation]) -> list[str]:
    """Shortfalls of ``orders`` against the expectations: an empty list means the gate holds."""
    exps = load_expected(expected) if not isinstance(expected, list) else expected
    short = []
    for e in exps:
        rows = orders[e.selects(orders)]
        if rows.empty:
            short.append(f"missing result: no case matches {e.describe()}")
        for r in rows.itertuples():
            case = ", ".join(f"{k}={getattr(r, k)}" for k in KEYS)
            if r.verdict != e.verdict:
                short.append(f"{case}: verdict {r.verdict}, expected {e.verdict} "
                             f"(order {r.order:+.2f}; {e.source})")
            elif e.order is not None and not abs(r.order - e.order) <= e.tol:
                short.append(f"{case}: order {r.order:+.2f}, expected {e.order:+.2f} ± {e.tol:g} "
                             f"({e.source})")
            elif e.min_order is not None and not r.order >= e.min_order:
                short.append(f"{case}: order {r.order:+.2f}, expected at least {e.min_order:+.2f} "
                             f"({e.source})")
    return short


gate = check   # the public name: sphverify.gate(orders, expected)


def predicted(orders: pd.DataFrame, expected: str | Path | list[Expectation]) -> pd.DataFrame:
    """``orders`` with the ``predicted`` column filled from the expectations that match."""
    exps = load_expected(expected) if not isinstance(expected, list) else expected
    out = orders.copy()
    for e in exps:
        value = {"inconsistent": 0.0}.get(e.verdict, e.order if e.order is not None
                                          else e.min_order)
        if value is not None:
            out.loc[e.selects(out), "predicted"] = value
    out["predicted"] = out["predicted"].astype(float).where(out["predicted"].notna(), math.nan)
    return out
