"""The verification gate: observed verdicts, orders and floors against ``expected.toml``.

Each ``[[expect]]`` entry names cases by their keys (a value or a list of values, any of which
may match; ``*`` and shell-style patterns allowed, except for ``kernel``, which takes kernel names
or ``*``, so that no pattern can leave a kernel out unseen; omitted keys match anything;
``level`` defaults to "discrete") and states:

* ``verdict`` -- always;
* ``order`` with a two-sided ``tol`` (default 0.15, below 0.5) -- required for ``consistent`` and
  ``divergent``, the verdicts that carry an order;
* ``floor`` (absolute, in the field's units) or ``floor_rel`` (relative to the case's scale)
  with ``floor_tol`` (relative, default 0.25, below 1) -- required for ``saturated``, optional for
  ``inconsistent`` and ``flat``;
* ``source`` -- the derivation (a section of ``docs/theory.md``) or the paper.

The gate holds when every case of the suite is in the results (a missing one is a shortfall),
every expectation matches at least one row and every row it matches meets it; ``coverage``
lists the headline rows (L-infinity, band and interior) that no expectation covers, and
``--strict`` counts each of them as a shortfall. Results carry the hash of the code and of each
scene that made them; the gate refuses results that the current code or scenes did not make, and
an orders table that does not follow from the results beside it: every verdict, order and floor
is computed again from results.csv (``follows``), so a hand-edited verdict is refused.
"""

from __future__ import annotations

import csv
import fnmatch
import io
import math
import sys
import types
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import tomllib

from .analysis import GROUP_KEYS, NORMS, REGIONS, VERDICTS, orders_table
from .paths import PathError, one_line, read_bounded

__all__ = ["Expectation", "GateError", "load_expected", "read_orders", "check", "gate",
           "predicted", "coverage", "completeness", "provenance", "expected_cases", "applies",
           "junit", "follows", "read_results", "KEYS", "HEADLINE"]

MAX_EXPECTED_BYTES = 10_000_000
MAX_ORDERS_BYTES = 500_000_000
MAX_RESULTS_BYTES = 2_000_000_000
NUMERIC = ("order", "order_stderr", "predicted", "predicted_ext", "ext_m", "ext_m_t", "floor",
           "finest_err", "finest_rel", "finest_ref", "n_levels")

KEYS = ("scene", "kernel", "operator", "variant", "treatment", "level", "path", "region", "norm")
CASE_KEYS = ("scene", "kernel", "operator", "variant", "treatment", "level", "region", "norm")
HEADLINE = {"norm": ("linf",), "region": ("band", "interior")}
WITH_ORDER = ("consistent", "divergent")
MAX_TOL = 0.5         # an accepted order lies nearer the expected p than p - 1 or p + 1
MAX_FLOOR_TOL = 1.0   # |floor / expected - 1| <= 1 would accept a floor of zero
WITH_FLOOR = ("saturated",)
FLOOR_ALLOWED = ("saturated", "inconsistent", "flat")
_FIELDS = {"verdict", "order", "tol", "floor", "floor_rel", "floor_tol", "source"}


class GateError(ValueError):
    """The expectations or the results cannot be used; one line."""


@dataclass(frozen=True)
class Expectation:
    match: dict[str, tuple[str, ...]]   # key -> patterns, any of which may match
    verdict: str
    source: str
    order: float | None = None
    tol: float = 0.15
    floor: float | None = None
    floor_rel: float | None = None
    floor_tol: float = 0.25

    def selects(self, orders: pd.DataFrame, columns: dict | None = None) -> pd.Series:
        """The rows of ``orders`` whose every key matches one of its patterns. Each pattern is
        matched against the distinct values of a column (a few dozen), not its every row;
        ``columns``: a dict kept by a caller that asks many expectations about the same
        ``orders``, which then factorizes each column once (:func:`selections`)."""
        columns = {} if columns is None else columns
        mask = np.ones(len(orders), bool)
        for key, patterns in self.match.items():
            if "*" in patterns:
                continue
            if key not in columns:
                columns[key] = pd.factorize(orders[key].astype(str))
            codes, values = columns[key]
            hits = [i for i, v in enumerate(values)
                    if any(fnmatch.fnmatchcase(v, p) for p in patterns)]
            mask &= np.isin(codes, hits)
        return pd.Series(mask, index=orders.index)

    def describe(self) -> str:
        return ", ".join(f"{k}={'|'.join(v)}" for k, v in self.match.items())

    def shortfall(self, row) -> str | None:
        """Why ``row`` (an orders row) does not meet this expectation, or None."""
        if row.verdict != self.verdict:
            got = "" if math.isnan(row.order) else f", order {row.order:+.2f}"
            return f"verdict {row.verdict}{got}, expected {self.verdict}"
        if self.order is not None and not abs(row.order - self.order) <= self.tol:
            return f"order {row.order:+.2f}, expected {self.order:+.2f} ± {self.tol:g}"
        want, got = self.floor, row.floor
        if self.floor_rel is not None:
            want, got = self.floor_rel, row.floor * row.finest_rel / row.finest_err
        if want is not None and not abs(got / want - 1.0) <= self.floor_tol:
            return f"floor {got:.3g}, expected {want:.3g} ± {self.floor_tol:.0%}"
        return None


def _number(entry: dict, key: str, where: str, positive: bool = False) -> float | None:
    if key not in entry:
        return None
    v = entry[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise GateError(f"{where}: {key} must be a finite number, got {v!r}")
    if positive and not v > 0:
        raise GateError(f"{where}: {key} must be positive, got {v!r}")
    return float(v)


def _entry(entry, where: str) -> Expectation:
    if not isinstance(entry, dict):
        raise GateError(f"{where}: expected a table, got {type(entry).__name__}")
    unknown = set(entry) - set(KEYS) - _FIELDS
    if unknown:
        raise GateError(f"{where}: unknown key '{sorted(unknown)[0]}'")
    verdict = entry.get("verdict")
    if verdict not in VERDICTS:
        raise GateError(f"{where}: verdict must be one of {', '.join(VERDICTS)}, got {verdict!r}")
    source = entry.get("source")
    if not isinstance(source, str) or not source.strip():
        raise GateError(f"{where}: every expectation needs a source (derivation or citation)")
    match = {}
    for k in KEYS:
        if k not in entry:
            continue
        v = entry[k]
        patterns = [v] if isinstance(v, str) else v
        if (not isinstance(patterns, list) or not patterns
                or not all(isinstance(p, str) and p for p in patterns)):
            raise GateError(f"{where}: {k} must be a string or a list of strings, got {v!r}")
        match[k] = tuple(patterns)
    for kernel in match.get("kernel", ()):
        if kernel != "*" and any(c in kernel for c in "*?[]"):
            raise GateError(f"{where}: kernel must be kernel names or '*', not the pattern "
                            f"'{kernel}' (a pattern could leave a kernel out unseen)")
    order = _number(entry, "order", where)
    floor, floor_rel, tol, floor_tol = (_number(entry, k, where, positive=True)
                                        for k in ("floor", "floor_rel", "tol", "floor_tol"))
    if tol is not None and tol >= MAX_TOL:
        raise GateError(f"{where}: tol = {tol:g} is too wide: an order it accepts must lie "
                        f"nearer the expected one than an order one higher or lower "
                        f"(tol < {MAX_TOL:g})")
    if floor_tol is not None and floor_tol >= MAX_FLOOR_TOL:
        raise GateError(f"{where}: floor_tol = {floor_tol:g} is too wide: a relative tolerance "
                        f"of {MAX_FLOOR_TOL:g} or more accepts a floor of zero")
    a = "an" if verdict[0] in "aeiou" else "a"
    if verdict in WITH_ORDER and order is None:
        raise GateError(f"{where}: {a} '{verdict}' expectation needs an order (with tol)")
    if verdict not in WITH_ORDER and (order is not None or tol is not None):
        raise GateError(f"{where}: {a} '{verdict}' case has no order; drop order/tol")
    if floor is not None and floor_rel is not None:
        raise GateError(f"{where}: give floor or floor_rel, not both")
    has_floor = floor is not None or floor_rel is not None
    if verdict in WITH_FLOOR and not has_floor:
        raise GateError(f"{where}: {a} '{verdict}' expectation needs its floor (floor or "
                        f"floor_rel, with floor_tol)")
    if (has_floor or floor_tol is not None) and verdict not in FLOOR_ALLOWED:
        raise GateError(f"{where}: {a} '{verdict}' case has no floor; drop floor/floor_tol")
    match.setdefault("level", ("discrete",))
    return Expectation(match, verdict, source.strip(), order, 0.15 if tol is None else tol,
                       floor, floor_rel, 0.25 if floor_tol is None else floor_tol)


def _text(path: Path, max_bytes: int, what: str) -> str:
    """The text of a bounded regular file (UTF-8, a leading byte-order mark dropped); every
    problem one GateError line."""
    try:
        data = read_bounded(path, max_bytes, what)
    except PathError as e:
        raise GateError(str(e)) from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise GateError(f"{path}: the {what} is not UTF-8 text") from None
    if "\0" in text:
        raise GateError(f"{path}: the {what} is binary (it holds NUL bytes)")
    return text


def load_expected(path: str | Path) -> list[Expectation]:
    """Read and validate the expectations; every problem is one GateError line."""
    path = Path(path)
    if path.is_dir():
        raise GateError(f"{path}: is a folder, not an expectations file")
    try:
        data = tomllib.loads(_text(path, MAX_EXPECTED_BYTES, "expectations file"))
    except tomllib.TOMLDecodeError as e:
        raise GateError(f"{path}: not valid TOML ({e})") from None
    except RecursionError:
        raise GateError(f"{path}: not valid TOML (nested too deeply)") from None
    if set(data) - {"expect"}:
        raise GateError(f"{path}: unknown top-level key '{sorted(set(data) - {'expect'})[0]}'")
    entries = data.get("expect", [])
    if not isinstance(entries, list):
        raise GateError(f"{path}: expect must be an array of tables ([[expect]] entries), "
                        f"got {type(entries).__name__}")
    if not entries:
        raise GateError(f"{path}: no [[expect]] entries")
    return [_entry(e, f"{path}: expect[{i}]") for i, e in enumerate(entries)]


def applies(e: Expectation, scenes: list[str]) -> bool:
    """Whether ``e`` can match a row of one of ``scenes`` (by its scene patterns)."""
    patterns = e.match.get("scene", ("*",))
    return any(fnmatch.fnmatchcase(name, p) for name in scenes for p in patterns)


def _exps(expected) -> list[Expectation]:
    return expected if isinstance(expected, list) else load_expected(expected)


def _case(row) -> str:
    return ", ".join(f"{k}={row[k] if isinstance(row, pd.Series) else getattr(row, k)}"
                     for k in KEYS)


def read_orders(path: str | Path) -> pd.DataFrame:
    """Read an orders.csv for the gate; unreadable, empty, binary, malformed or incomplete
    (a missing column, a row cut short, a case given twice, an unknown verdict, an order that is
    not a number):
    one GateError line naming the file and, for a row, its line."""
    path = Path(path)
    text = _text(path, MAX_ORDERS_BYTES, "orders file")
    if not text.strip():
        raise GateError(f"{path}: the orders file is empty")
    reader = csv.reader(io.StringIO(text), strict=True)
    try:
        header = next(reader)
        rows, lines = [], []
        for row in reader:
            if row:
                rows.append(row)
                lines.append(reader.line_num)
    except csv.Error as e:
        raise GateError(f"{path}: not a readable CSV table ({e})") from None
    if len(set(header)) != len(header):
        raise GateError(f"{path}: a column name is given twice in the header")
    for row, line in zip(rows, lines):
        if len(row) != len(header):
            raise GateError(f"{path}: line {line} has {len(row)} fields, the header "
                            f"{len(header)} (a truncated or damaged file?)")
    if not rows:
        raise GateError(f"{path}: the orders file holds no rows (a header alone)")
    orders = pd.DataFrame(rows, columns=header, dtype=str)
    need = (*KEYS, "verdict", "order", "floor", "finest_err", "finest_rel")
    missing = [c for c in need if c not in orders.columns]
    if missing:
        raise GateError(f"{path}: no column {', '.join(missing)} (an orders.csv of a run has "
                        f"{', '.join(need)})")
    empty = orders[list(KEYS) + ["verdict"]] == ""
    if empty.any(axis=None):
        row = int(empty.any(axis=1).to_numpy().argmax())
        raise GateError(f"{path}: line {lines[row]} has no "
                        f"{empty.columns[empty.iloc[row].to_numpy()][0]}")
    twice = orders.duplicated(list(KEYS))
    if twice.any():
        row = int(twice.to_numpy().argmax())
        first = int((orders[list(KEYS)] == orders[list(KEYS)].iloc[row]).all(axis=1)
                    .to_numpy().argmax())
        raise GateError(f"{path}: line {lines[row]} repeats the case of line {lines[first]} "
                        "(a run writes one row per case)")
    unknown = ~orders["verdict"].isin(VERDICTS)
    if unknown.any():
        row = int(unknown.to_numpy().argmax())
        raise GateError(f"{path}: line {lines[row]}: unknown verdict "
                        f"'{orders['verdict'].iloc[row]}' (valid: {', '.join(VERDICTS)})")
    for c in (c for c in NUMERIC if c in orders.columns):
        values = pd.to_numeric(orders[c].replace("", "nan"), errors="coerce")
        bad = values.isna() & ~orders[c].isin(["", "nan", "NaN"])
        if bad.any():
            row = int(bad.to_numpy().argmax())
            raise GateError(f"{path}: line {lines[row]}: {c} '{orders[c].iloc[row]}' is not a "
                            "number")
        orders[c] = values
    return orders


def read_results(path: str | Path) -> pd.DataFrame:
    """Read the results.csv beside an orders table; unreadable, empty, binary, malformed or
    without a column the verdicts are computed from: one GateError line naming the file."""
    path = Path(path)
    if not path.exists():
        raise GateError(f"{path}: no results.csv beside orders.csv (the gate computes every "
                        "verdict again from the results: keep the run's folder whole)")
    text = _text(path, MAX_RESULTS_BYTES, "results file")
    try:
        results = pd.read_csv(io.StringIO(text), low_memory=False)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, ValueError) as e:
        raise GateError(f"{path}: not a readable CSV table ({one_line(str(e))})") from None
    need = (*GROUP_KEYS, "status", "abscissa", *(f"{q}_{norm}_{region}" for q in ("err", "rel")
                                                 for norm in NORMS for region in REGIONS))
    missing = [c for c in need if c not in results.columns]
    if missing:
        raise GateError(f"{path}: no column {', '.join(missing[:3])}"
                        f"{' ...' if len(missing) > 3 else ''} (not the results.csv of a run)")
    return results


def follows(orders: pd.DataFrame, results: pd.DataFrame, where: str = "orders.csv") -> None:
    """Refuse (GateError) an orders table that is not the one its results give: the orders are
    computed again from ``results`` (``analysis.orders_table``, the run's own analysis) and
    must hold the same cases with the same verdict, order and floor (to 1e-9 relative: the
    numbers round-trip through the CSV files exactly). A verdict edited by hand, a case added
    or dropped, or the orders of another run beside these results are refused."""
    try:
        again = orders_table(results)
    except (KeyError, TypeError, ValueError) as e:
        raise GateError(f"{where}: its results cannot be analysed "
                        f"({type(e).__name__}: {one_line(str(e))})") from None
    keys = list(KEYS)
    mine = orders[keys + ["verdict", "order", "floor"]].astype({k: str for k in keys})
    theirs = again[keys + ["verdict", "order", "floor"]].astype({k: str for k in keys})
    both = mine.merge(theirs, on=keys, how="outer", suffixes=("", "_again"), indicator=True)
    for side, what in (("left_only", "a case the results do not give"),
                       ("right_only", "no row for a case the results give")):
        extra = both[both["_merge"] == side]
        if len(extra):
            raise GateError(f"{where}: {what} ({_case(extra.iloc[0])}{_more(len(extra))}): "
                            "the orders do not follow from results.csv; run the suite again")
    both = both[both["_merge"] == "both"]
    differ = both["verdict"] != both["verdict_again"]
    for col in ("order", "floor"):
        a, b = (pd.to_numeric(both[c], errors="coerce").to_numpy(float)
                for c in (col, f"{col}_again"))
        with np.errstate(invalid="ignore"):
            same = (np.isnan(a) & np.isnan(b)) | (np.abs(a - b) <= 1e-9 * np.abs(b))
        differ |= ~same
    if differ.any():
        r = both[differ.to_numpy()].iloc[0]
        said, again = (_claim(r[f"verdict{s}"], r[f"order{s}"], r[f"floor{s}"])
                       for s in ("", "_again"))
        raise GateError(f"{where}: {_case(r)} says {said}; its results give {again}"
                        f"{_more(int(differ.sum()))}: the orders do not follow from "
                        "results.csv (edited, or from another run); run the suite again")


def _claim(verdict: str, order, floor) -> str:
    """'consistent, order 1.98' / 'saturated, floor 3.1e-07': a verdict with its numbers."""
    out = str(verdict)
    for name, v in (("order", order), ("floor", floor)):
        v = pd.to_numeric(v, errors="coerce")
        if not pd.isna(v):
            out += f", {name} {float(v):.6g}"
    return out


def _more(n: int) -> str:
    return f", and {n - 1} more" if n > 1 else ""


def selections(orders: pd.DataFrame, expected: str | Path | list[Expectation]
               ) -> list[tuple[Expectation, pd.Series]]:
    """Every expectation with the rows of ``orders`` it selects, each column of ``orders``
    factorized once for all of them."""
    columns: dict = {}
    return [(e, e.selects(orders, columns)) for e in _exps(expected)]


def selected_rows(orders: pd.DataFrame, expected: str | Path | list[Expectation]
                  ) -> list[tuple[Expectation, list]]:
    """Every expectation with the rows of ``orders`` it selects, as ``itertuples`` records in
    the frame's order (one pass of ``itertuples`` for all of them: a pass per expectation took
    most of the summary's time)."""
    records = list(orders.itertuples())
    return [(e, [records[i] for i in np.flatnonzero(mask.to_numpy())])
            for e, mask in selections(orders, expected)]


def check(orders: pd.DataFrame, expected: str | Path | list[Expectation]) -> list[str]:
    """Shortfalls of ``orders`` against the expectations: an empty list means they hold (every
    expectation matches a row, and each row it matches meets it)."""
    short = []
    for e, rows in selected_rows(orders, expected):
        if not rows:
            short.append(f"missing result: no case matches {e.describe()}")
        for r in rows:
            why = e.shortfall(r)
            if why:
                short.append(f"{_case(r)}: {why} ({e.source})")
    return short


gate = check   # the public name: sphverify.gate(orders, expected)


def headline(orders: pd.DataFrame) -> pd.DataFrame:
    """The rows every report leads with and the gate must cover: L-infinity, band and interior."""
    mask = pd.Series(True, index=orders.index)
    for key, values in HEADLINE.items():
        mask &= orders[key].isin(values)
    return orders[mask]


def coverage(orders: pd.DataFrame, expected: str | Path | list[Expectation]) -> pd.DataFrame:
    """The headline rows that no expectation covers."""
    rows = headline(orders)
    covered = pd.Series(False, index=rows.index)
    for _, mask in selections(rows, expected):
        covered |= mask
    return rows[~covered]


def expected_cases(scenes) -> pd.DataFrame:
    """Every case the scenes define: scene x kernel x level x operator x treatment x region x
    norm (no band on a domain without walls, no interior where no level has a particle one
    support radius from every wall: study.has_interior, the band alone where the scene
    evaluates at the band's particles: ``targets = "band"``), as a frame of :data:`CASE_KEYS`."""
    from .geometry import make_domain
    from .study import has_interior

    rows = []
    for sc in scenes:
        walls = not all(getattr(make_domain(sc.domain), "periodic", (False,)))
        for k in sc.kernels:
            regions = ("band", "interior", "all") if walls else ("interior", "all")
            if walls and not has_interior(sc, k):
                regions = ("band", "all")
            if walls and sc.targets == "band":
                regions = ("band",)
            for lv in sc.formulations:
                for op, var in sc.operators:
                    for t in sc.treatments:
                        for region in regions:
                            for norm in ("linf", "l2"):
                                rows.append((sc.name, k, op, var, t, lv, region, norm))
    return pd.DataFrame(rows, columns=list(CASE_KEYS))


def completeness(orders: pd.DataFrame, scenes) -> list[str]:
    """A shortfall for every case of the scenes that the orders table does not hold, and for
    every results row of a scene that is not among them."""
    want = expected_cases(scenes)
    have = orders[list(CASE_KEYS)].astype(str).drop_duplicates()
    merged = want.merge(have, how="left", indicator=True)
    missing = merged[merged["_merge"] == "left_only"]
    short = [f"missing case: {', '.join(f'{k}={getattr(r, k)}' for k in CASE_KEYS)}"
             for r in missing.itertuples()]
    names = {sc.name for sc in scenes}
    extra = sorted(set(orders["scene"].astype(str)) - names)
    short += [f"results hold scene '{n}', which is not in the suite" for n in extra]
    return short


def provenance(orders: pd.DataFrame, scenes, code: str) -> None:
    """Refuse results that the current code and scene files did not make (GateError)."""
    for col in ("code", "scene_hash"):
        if col not in orders:
            raise GateError(f"results carry no '{col}' column: they were not made by this "
                            f"version of sphverify; run the suite again")
    made = set(orders["code"].astype(str))
    if made != {code}:
        raise GateError(f"results were made by code {', '.join(sorted(made))}, the current "
                        f"code is {code}: run the suite again")
    from .provenance import scene_hash

    current = {sc.name: scene_hash(sc.to_dict()) for sc in scenes}
    for name, got in orders.groupby("scene")["scene_hash"].first().items():
        if name in current and str(got) != current[name]:
            raise GateError(f"results for scene '{name}' were made from another version of "
                            f"its scene file: run the suite again")


def predicted(orders: pd.DataFrame, expected: str | Path | list[Expectation]) -> pd.DataFrame:
    """``orders`` with the ``predicted`` column filled from the expectations that match: the
    expected order, 0 for an inconsistent case (an O(1) error), nan for the verdicts without
    an order (their expected verdict is what is predicted)."""
    out = orders.copy()
    for e, mask in selections(out, expected):
        value = 0.0 if e.verdict == "inconsistent" else e.order
        if value is not None:
            out.loc[mask, "predicted"] = value
    out["predicted"] = out["predicted"].astype(float).where(out["predicted"].notna(), math.nan)
    return out


def junit(orders: pd.DataFrame, expected: str | Path | list[Expectation],
          checks: dict[str, list[str]] | None = None) -> str:
    """The gate as JUnit XML, for CI systems: one test case per expectation (failed when no
    case matches it or a case it matches falls short; each shortfall one line of the failure),
    and one per further check in ``checks`` (name -> its shortfalls, e.g. completeness and,
    under ``--strict``, coverage)."""
    from xml.etree import ElementTree as ET

    cases = []
    for i, (e, rows) in enumerate(selected_rows(orders, expected)):
        short = [f"{_case(r)}: {why}" for r in rows if (why := e.shortfall(r))]
        if not rows:
            short = [f"missing result: no case matches {e.describe()}"]
        cases.append((f"expect[{i}] {e.verdict}: {e.describe()}", e.source, short, len(rows)))
    clean = lambda text: one_line(text, 100_000)  # noqa: E731 -- control characters escaped
    for name, short in (checks or {}).items():
        cases.append((name, "", short, None))
    suite = ET.Element("testsuite", name="sphverify gate", tests=str(len(cases)),
                       failures=str(sum(bool(c[2]) for c in cases)), errors="0", skipped="0")
    for name, source, short, n_rows in cases:
        case = ET.SubElement(suite, "testcase", classname="sphverify.gate", name=clean(name))
        if n_rows is not None:
            ET.SubElement(case, "system-out").text = clean(f"{n_rows} rows; source: {source}")
        if short:
            failure = ET.SubElement(case, "failure", message=one_line(short[0], 500),
                                    type=f"{len(short)} shortfall(s)")
            failure.text = "\n".join(clean(s) for s in short)
    root = ET.Element("testsuites")
    root.append(suite)
    ET.indent(root)
    return ET.tostring(root, encoding="unicode", xml_declaration=True) + "\n"


class _GateModule(types.ModuleType):
    """``sphverify.gate`` is this module and, called, the gate itself: ``sv.gate(orders,
    expected)`` is :func:`check`, whether the package attribute was set by importing the
    module or by the package's lazy public names."""

    def __call__(self, orders: pd.DataFrame, expected) -> list[str]:
        return check(orders, expected)


sys.modules[__name__].__class__ = _GateModule
