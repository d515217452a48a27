"""Command line: ``python -m sphverify [run|gate|list|bench] ...`` — nothing numerical here.

Every bad input ends in one line on stderr and exit code 2, before anything is written; a gate
that falls short, a run with a failed case or a run that cannot finish exits 1 (one line); Ctrl-C
exits 130 and SIGTERM 143 (128 + the signal number), each with one line, after the worker
processes and temporary folders are gone.
"""

from __future__ import annotations

import argparse
import json
import shutil
import signal
import sys
import threading
from pathlib import Path

import tomllib

from . import boundary, kernels, operators, report
from .budget import parse_size
from .fem import FEMError
from .fields import NonFiniteError
from .gate import GateError, check, load_expected, predicted, read_orders
from .paths import PathError, check_output, is_name, one_line, replace_files, temp_dir
from .scene import SceneError, check_distinct, load_scene
from .study import RunError, preflight, run

REFERENCE = Path(__file__).resolve().parent.parent / "reference"
SCENES = REFERENCE / "scenes"
EXPECTED = REFERENCE / "expected.toml"


class UsageError(Exception):
    """Bad input: printed as one line, exit 2."""


class Terminated(BaseException):
    """SIGTERM, raised in the main thread so that every ``finally`` runs (exit 143)."""


def _terminate(signum, frame):
    raise Terminated()


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise UsageError(message)


def _memory(text: str) -> int:
    try:
        return parse_size(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _scene_path(name: str) -> Path:
    p = Path(name)
    if p.suffix == ".toml" or p.exists():
        return p
    lib = SCENES / f"{name}.toml"          # a library name, or folder/name (hard/...)
    if all(is_name(part) for part in name.split("/")) and lib.exists():
        return lib
    known = library()
    raise UsageError(f"unknown scene '{name}' (a .toml file, or one of: {', '.join(known)})")


def library() -> list[str]:
    """The scene names of ``reference/scenes``: ``name`` or ``folder/name``."""
    return sorted(s.relative_to(SCENES).with_suffix("").as_posix()
                  for s in SCENES.rglob("*.toml") if s.stem != "suite")


def suite(name: str = "default") -> list[str]:
    """The scene names of a suite of ``reference/scenes/suite.toml``."""
    suites = tomllib.loads((SCENES / "suite.toml").read_text())
    if name not in suites:
        raise UsageError(f"unknown suite '{name}' (valid: {', '.join(sorted(suites))})")
    return suites[name]


def _run(scene_names: list[str], out: str, executor: str, figures: bool, expected: Path | None,
         vtu: bool = False, max_memory: int | None = None):
    """Validate everything (scenes, expectations, the output folder, the resources), then run
    and write; the VTU files are staged in a temporary folder beside ``out``."""
    files = [_scene_path(s) for s in scene_names]
    scenes = [load_scene(f) for f in files]
    check_distinct(scenes, [str(f) for f in files])
    preflight(scenes, executor, max_memory)
    exps = load_expected(expected) if expected is not None and expected.exists() else None
    check_output(out, folders=("figures", "vtu"), files=("results.csv", "orders.csv", "report.md"))
    staging = temp_dir(out, "vtu") if vtu else None
    try:
        study = run(scenes, executor=executor, vtu=None if staging is None else str(staging),
                    max_memory=max_memory)
        if exps is not None:
            study.orders = predicted(study.orders, exps)
        report.write_report(study, out, figures=figures)
        if staging is not None:
            replace_files(staging, Path(out) / "vtu", "*.vtu")
    finally:
        if staging is not None:
            shutil.rmtree(staging, ignore_errors=True)
    for (scene, kernel, path, level), table in report.headline(study.orders).items():
        print(f"\n{scene} — {kernel}, {path}, {level}\n{table.to_markdown()}")
    failed = study.results[study.results.status != "ok"]
    print(f"\nwrote {out}/report.md ({len(study.results)} rows, {len(failed)} not ok)")
    if len(failed):
        r = failed.iloc[0]
        print(f"sphverify: {len(failed)} of {len(study.results)} rows failed; first: {r.scene} "
              f"{r.kernel} {r.operator}/{r.variant} {r.treatment} h = {r.h:g}: "
              f"{one_line(r.status)}", file=sys.stderr)
        return 1
    return 0


def _gate(results: str, expected: str, scene_names: list[str], strict: bool,
          show_coverage: bool) -> int:
    """Exit 0 when the results of the scenes meet every expectation (and, with ``strict``,
    every headline row is covered by one), 1 on a shortfall, 2 on unusable input."""
    from .gate import completeness, coverage, provenance
    from .provenance import code_hash

    exps = load_expected(expected)
    path = Path(results) / "orders.csv"
    if not path.exists():
        raise UsageError(f"{path}: no orders.csv (run the suite first)")
    orders = read_orders(path)
    scenes = [load_scene(_scene_path(s)) for s in scene_names]
    provenance(orders, scenes, code_hash())
    shortfalls = completeness(orders, scenes) + check(orders, exps)
    uncovered = coverage(orders, exps)
    if strict:
        shortfalls += [f"not covered by any expectation: {_row(r)}"
                       for r in uncovered.itertuples()]
    for s in shortfalls:
        print(f"FAIL {s}")
    if show_coverage and not strict:
        for r in uncovered.itertuples():
            print(f"UNCOVERED {_row(r)}")
    print(f"gate: {len(exps)} expectations, {len(orders)} rows, {len(uncovered)} headline rows "
          f"not covered, {len(shortfalls)} shortfalls")
    return 1 if shortfalls else 0


def _row(r) -> str:
    return (f"{r.scene} {r.kernel} {r.level} {r.operator}/{r.variant} {r.treatment} "
            f"{r.region} {r.norm}: {r.verdict}")


def _cache(clear: bool) -> int:
    from .refcache import DEFAULT_DIR, cache_clear, cache_list

    if clear:
        print(f"removed {cache_clear()} cached reference(s) from {DEFAULT_DIR}")
        return 0
    entries = cache_list()
    for e in entries:
        print(f"{e['key'][:12]}  {e['state']:10s} {e['kind']:8s} {e['domain'].get('kind', '?'):8s} "
              f"{e['element']} n_dofs={e['n_dofs']} est_err={e['est_err']} "
              f"{e['bytes'] / 1e6:.1f} MB  {e['created']}")
    print(f"{len(entries)} cached reference(s) in {DEFAULT_DIR}")
    return 0


def _list() -> int:
    print("kernels:")
    for k in sorted(kernels.KERNELS.values(), key=lambda k: k.name):
        print(f"  {k.name:14s} support {k.radius_scale:g}h, C{k.smoothness}: {k.formula}")
    print("operators (operator/variant, acts on):")
    for (op, var), f in sorted(operators.OPERATORS.items()):
        print(f"  {op + '/' + var:26s} {f.acts_on}{'; ' + f.note if f.note else ''}")
    print("treatments:")
    for t in sorted(boundary.TREATMENTS.values(), key=lambda t: t.name):
        print(f"  {t.name:20s} {t.description}")
    print("scenes:")
    default = set(suite("default"))
    for s in library():
        print(f"  {s:24s}{' (default suite)' if s in default else ''}")
    return 0


def _bench(json_path: str | None, sizes: str, out: str) -> int:
    from . import bench

    try:
        values = [int(float(s)) for s in sizes.split(",")]
    except ValueError:
        raise UsageError(f"--sizes: expected numbers like 1e4,1e5, got '{sizes}'") from None
    result = bench.run(values)
    text = bench.markdown(result)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    Path(out).write_text(text)
    if json_path:
        Path(json_path).write_text(json.dumps(result, indent=2, default=float))
    print(text)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = _Parser(prog="python -m sphverify", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command")
    p_run = sub.add_parser("run", help="run scene files and write a report")
    p_run.add_argument("scenes", nargs="+")
    p_run.add_argument("--out", default="out")
    p_run.add_argument("--vtu", action="store_true",
                       help="also write DIR/vtu/*.vtu: particles with operator values and errors")
    parser.add_argument("--suite", default="default",
                        help="the suite to run (reference/scenes/suite.toml): default, full")
    for p in (p_run, parser):
        p.add_argument("--executor", default="processes", choices=["serial", "processes"],
                       help="processes (default): one worker per core; serial: in this process")
        p.add_argument("--no-figures", action="store_true")
        p.add_argument("--max-memory", type=_memory, metavar="SIZE",
                       help="most memory the run may hold, all workers together (e.g. 16G; "
                            "default 8G, or 3/4 of a smaller machine's): a task that needs more "
                            "is refused before anything runs")
    p_gate = sub.add_parser("gate", help="check orders against expectations")
    p_gate.add_argument("--results", default="reports")
    p_gate.add_argument("--expected", default=str(EXPECTED))
    p_gate.add_argument("--suite", default="default",
                        help="the suite whose results these are (reference/scenes/suite.toml)")
    p_gate.add_argument("--scenes", nargs="+",
                        help="the scene files (or library names) whose results these are, "
                             "instead of a suite")
    p_gate.add_argument("--strict", action="store_true",
                        help="also fail on every headline row that no expectation covers")
    p_gate.add_argument("--coverage", action="store_true",
                        help="list the headline rows that no expectation covers")
    sub.add_parser("list", help="kernels, operators, treatments, scenes")
    p_cache = sub.add_parser("cache", help="the solved FEM references in reference/cache")
    group = p_cache.add_mutually_exclusive_group()
    group.add_argument("--list", action="store_true", help="list them (the default)")
    group.add_argument("--clear", action="store_true", help="remove them")
    p_bench = sub.add_parser("bench", help="performance benchmarks")
    p_bench.add_argument("--json")
    p_bench.add_argument("--sizes", default="1e4,1e5,1e6")
    p_bench.add_argument("--out", default="reports/bench.md")
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _terminate) if main_thread else None
    try:
        args = parser.parse_args(argv)
        if args.command is None:
            return _run(suite(args.suite), "reports", args.executor, not args.no_figures,
                        EXPECTED, max_memory=args.max_memory)
        if args.command == "run":
            return _run(args.scenes, args.out, args.executor, not args.no_figures, EXPECTED,
                        args.vtu, args.max_memory)
        if args.command == "cache":
            return _cache(args.clear)
        if args.command == "gate":
            return _gate(args.results, args.expected, args.scenes or suite(args.suite),
                         args.strict, args.coverage)
        if args.command == "list":
            return _list()
        return _bench(args.json, args.sizes, args.out)
    except (UsageError, SceneError, GateError, FEMError, PathError) as e:
        print(f"sphverify: error: {one_line(e, 1000)}", file=sys.stderr)
        return 2
    except (RunError, NonFiniteError) as e:     # a worker died; a reference that is not finite
        print(f"sphverify: failed: {one_line(e, 1000)}", file=sys.stderr)
        return 1
    except MemoryError:
        print("sphverify: failed: out of memory (lower --max-memory, or coarsen the scene)",
              file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("sphverify: interrupted (Ctrl-C)", file=sys.stderr)
        return 130
    except Terminated:
        print("sphverify: terminated (SIGTERM)", file=sys.stderr)
        return 143
    finally:
        if main_thread:       # None: a handler set outside Python, which cannot be put back
            signal.signal(signal.SIGTERM, signal.SIG_DFL if previous is None else previous)
