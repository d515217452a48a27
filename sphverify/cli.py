"""Command line: ``python -m sphverify [run|gate|list|bench] ...`` — nothing numerical here.

Every bad input ends in one line on stderr and exit code 2, before anything is written; a gate
that falls short, a run with a failed case or a run that cannot finish exits 1 (one line); Ctrl-C
exits 130 and SIGTERM 143 (128 + the signal number), each with one line, after the worker
processes and temporary folders are gone.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import re
import shutil
import signal
import sys
import threading
from pathlib import Path

from . import cachedir, executors, library, plugins, progress
from .executors import ExecutorError
from .library import LibraryError
from .paths import (
    PathError,
    check_file,
    check_output,
    one_line,
    replace_files,
    temp_dir,
    write_text,
)
from .plugins import PluginError

# The numerical modules are imported by the commands that need them (``list`` needs no pandas,
# ``gate`` no numba); their exceptions are caught where those modules are loaded (_loaded).
BAD_INPUT = {"sphverify.scene": "SceneError", "sphverify.gate": "GateError",
             "sphverify.references.fem": "FEMError", "sphverify.dumps": "DumpError",
             "sphverify.domains": "GeometryError"}
FAILED = {"sphverify.study": "RunError", "sphverify.fields": "NonFiniteError"}


class UsageError(Exception):
    """Bad input: printed as one line, exit 2."""


class Terminated(BaseException):
    """SIGTERM, raised in the main thread so that every ``finally`` runs (exit 143)."""


def _terminate(signum, frame):
    raise Terminated()


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise UsageError(message)


def _loaded(names: dict[str, str]) -> tuple[type, ...]:
    """The exception classes ``names`` (module -> class) of the modules that are loaded: a
    module that is not loaded has raised nothing."""
    return tuple(getattr(sys.modules[m], c) for m, c in names.items() if m in sys.modules)


def _count(text: str) -> int:
    """'4e7' or '40000000' -> 40000000 (argparse type of --max-dofs)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of unknowns, got '{text}'") from None
    if not (math.isfinite(value) and value >= 1 and value == int(value)):
        raise argparse.ArgumentTypeError(f"expected a positive whole number, got '{text}'")
    return int(value)


def _memory(text: str) -> int:
    from .budget import parse_size

    try:
        return parse_size(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _scene_path(name: str) -> Path:
    """A scene file as given, or a scene of the library by name (from any folder)."""
    p = Path(name)
    if p.suffix == ".toml" or p.exists():
        return p
    return library.scene_file(name)


def _run(scene_names: list[str], out: str, args) -> int:
    """Validate everything (scenes, expectations, the output folder, the resources, the
    executor), then run and write; the VTU files are staged in a temporary folder beside
    ``out``. Prints the compact summary (``--tables``: the headline tables too)."""
    from . import report, summary
    from .gate import load_expected, predicted
    from .scene import check_distinct, load_scene
    from .study import preflight, run

    files = [_scene_path(s) for s in scene_names]
    scenes = [load_scene(f) for f in files]
    check_distinct(scenes, [str(f) for f in files])
    preflight(scenes, args.executor, args.max_memory)
    expected = library.expected()
    exps = load_expected(expected) if expected.exists() else None
    check_output(out, folders=("figures", "vtu"), files=("results.csv", "orders.csv", "report.md"))
    check_output(cachedir.root(), label="the cache folder")   # the references go there always
    staging = temp_dir(out, "vtu") if args.vtu else None
    try:
        with executors.connect(args.executor, args.scheduler) as executor, \
                progress.bar(args.quiet) as update:
            study = run(scenes, executor=executor,
                        vtu=None if staging is None else str(staging),
                        max_memory=args.max_memory, cache=not args.no_cache, progress=update)
        # the figures are drawn in other processes while the tables are computed here
        with report.Drawing(study.results, out) if not args.no_figures \
                else contextlib.nullcontext(False) as drawing:
            if exps is not None:
                study.orders = predicted(study.orders, exps)
            text = summary.lines(study, out, exps)
            report.write_report(study, out, figures=drawing)
        if staging is not None:
            replace_files(staging, Path(out) / "vtu", "*.vtu")
    finally:
        if staging is not None:
            shutil.rmtree(staging, ignore_errors=True)
    if args.tables:
        for (scene, kernel, path, level), table in report.headline(study.orders).items():
            print(f"\n{scene} — {kernel}, {path}, {level}\n{table.to_markdown()}\n")
    print("\n".join(text))
    failed = study.results[study.results.status != "ok"]
    if len(failed):
        r = failed.iloc[0]
        print(f"sphverify: {len(failed)} of {len(study.results)} rows failed; first: {r.scene} "
              f"{r.kernel} {r.operator}/{r.variant} {r.treatment} h = {r.h:g}: "
              f"{one_line(r.status)}", file=sys.stderr)
        return 1
    return 0


def _check(args) -> int:
    """Score dumps of another code against a scene: errors per region of every dump, orders and
    verdicts over the dumps; exit 1 when expectations are given and one falls short."""
    from . import check, dumps, report, summary
    from .gate import check as shortfalls
    from .gate import load_expected, predicted
    from .kernels import get_kernel
    from .scene import load_scene

    scene = load_scene(_scene_path(args.scene))
    kernel = args.kernel or scene.kernels[0]
    try:
        get_kernel(kernel)
    except KeyError as e:
        raise UsageError(str(e.args[0])) from None
    exps = load_expected(args.expected) if args.expected else None
    check_output(args.out, files=("results.csv", "orders.csv", "report.md"))
    found = [dumps.read_dump(d, scene.dim) for d in args.dumps]
    study = check.score(scene, found, kernel, args.code, args.h)
    if exps is not None:
        study.orders = predicted(study.orders, exps)
    report.write_report(study, args.out, figures=False)
    for r in study.results.sort_values(["variant", "h"], ascending=[True, False]).itertuples():
        print(one_line(f"h={r.h:<8.4g} {r.variant:12s} L∞ band {r.err_linf_band:.3e}  "
                       f"interior {r.err_linf_interior:.3e}  all {r.err_linf_all:.3e}  "
                       f"({r.n_particles} particles, {r.n_band} in the band)", 100))
    print("\n".join(summary.lines(study, args.out, exps)))
    short = [s for s in shortfalls(study.orders, exps) if not s.startswith("missing result")] \
        if exps is not None else []
    for s in short:
        print(f"FAIL {s}")
    return 1 if short else 0


def _gate(results: str, expected: str, scene_names: list[str], strict: bool,
          show_coverage: bool, junit_file: str | None = None) -> int:
    """Exit 0 when the results of the scenes meet every expectation (and, with ``strict``,
    every headline row is covered by one), 1 on a shortfall, 2 on unusable input; with
    ``junit_file``, the same as JUnit XML (one test case per expectation)."""
    from .gate import (
        applies,
        check,
        completeness,
        coverage,
        follows,
        junit,
        load_expected,
        provenance,
        read_orders,
        read_results,
    )
    from .provenance import code_hash
    from .scene import load_scene

    if junit_file is not None:
        check_file(junit_file)
    exps = load_expected(expected)
    path = Path(results) / "orders.csv"
    if not path.exists():
        raise UsageError(f"{path}: no orders.csv (run the suite first)")
    orders = read_orders(path)
    scenes = [load_scene(_scene_path(s)) for s in scene_names]
    # an expectation of a library scene that is not gated here is not this gate's business; one
    # that can match no scene at all (a misspelt name) stays, and falls short as a missing result
    gated = [sc.name for sc in scenes]
    known = [library.scene_name(n) for n in library.names()]
    exps = [e for e in exps if applies(e, gated) or not applies(e, gated + known)]
    provenance(orders, scenes, code_hash())
    results_table = read_results(Path(results) / "results.csv")
    provenance(results_table, scenes, code_hash())
    follows(orders, results_table, str(path))
    missing = completeness(orders, scenes)
    shortfalls = missing + check(orders, exps)
    uncovered = coverage(orders, exps)
    not_covered = ([f"not covered by any expectation: {_row(r)}"
                    for r in uncovered.itertuples()] if strict else [])
    shortfalls += not_covered
    if junit_file is not None:
        checks = {"completeness: every case of the scenes has results": missing}
        if strict:
            checks["coverage: every headline row has an expectation"] = not_covered
        write_text(junit_file, junit(orders, exps, checks))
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
    """The cache folder's FEM references (one line each) and finished tasks (counted)."""
    from . import taskcache
    from .references.refcache import cache_clear, cache_list, default_dir

    if cachedir.root().exists() and not cachedir.root().is_dir():
        raise PathError(f"the cache folder {cachedir.root()}: is a file, not a folder")
    tasks = cachedir.tasks()
    if clear:
        print(f"removed {taskcache.clear(tasks)} cached task(s) from {tasks}")
        print(f"removed {cache_clear()} cached reference(s) from {default_dir()}")
        return 0
    n, size = taskcache.entries(tasks)
    print(f"{n} cached task(s), {size / 1e6:.1f} MB, in {tasks}")
    entries = cache_list()
    for e in entries:
        print(f"{e['key'][:12]}  {e['state']:10s} {e['kind']:8s} {e['domain'].get('kind', '?'):8s} "
              f"{e['element']} n_dofs={e['n_dofs']} est_err={e['est_err']} "
              f"{e['bytes'] / 1e6:.1f} MB  {e['created']}")
    print(f"{len(entries)} cached reference(s) in {default_dir()}")
    return 0


def _list() -> int:
    from . import boundary, domains, kernels, operators

    print("domains (kind, dimension):")
    for d in domains.DOMAINS.values():
        print(f"  {d.name:14s} {d.dim or 'any':>3}  {d.description}")
    print("kernels:")
    for k in sorted(kernels.KERNELS.values(), key=lambda k: k.name):
        print(f"  {k.name:14s} support {k.radius_scale:g}h, C{k.smoothness}: {k.formula}")
    print("operators (operator/variant, acts on):")
    for (op, var), f in sorted(operators.OPERATORS.items()):
        print(f"  {op + '/' + var:26s} {f.acts_on}{'; ' + f.note if f.note else ''}")
    print("treatments:")
    for t in sorted(boundary.TREATMENTS.values(), key=lambda t: t.name):
        print(f"  {t.name:20s} {t.description}")
    print(f"scenes ({library.scenes_dir()}):")
    default = set(library.suite("default"))
    for name in library.names():
        print(f"  {name:24s}{' (default suite)' if name in default else ''}")
    return 0


BENCH_SMALLEST = 100   # particles of the smallest benchmark size


def _bench(json_path: str | None, sizes: str, out: str) -> int:
    from . import bench
    from .scene import MAX_PARTICLES

    try:
        values = [int(float(s)) for s in sizes.split(",")]
    except (ValueError, OverflowError):
        raise UsageError(f"--sizes: expected numbers like 1e4,1e5, got '{sizes}'") from None
    for i, n in enumerate(values):   # fewer than 10 x 10 particles time the calls, not the
        # loops; below 2 x 2 no pair is left (a traceback until this check)
        if not BENCH_SMALLEST <= n <= MAX_PARTICLES:
            raise UsageError(f"--sizes: {n} particles is outside {BENCH_SMALLEST} ... "
                             f"{MAX_PARTICLES:.0e} (the largest level a scene may have)")
        if n in values[:i]:          # it was timed twice, and its scaling point counted twice
            raise UsageError(f"--sizes: {n} is given twice")
    check_output(Path(out).parent, files=(Path(out).name,))   # before minutes of timing
    if json_path:
        check_file(json_path)
    result = bench.run(values, keep_freed_memory=True)   # this process ends with it
    text = bench.markdown(result)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    Path(out).write_text(text)
    if json_path:
        Path(json_path).write_text(json.dumps(result, indent=2, default=float))
    print(text)
    return 0


@contextlib.contextmanager
def _cache_folder(folder: str | None):
    """``--cache DIR`` for this command: set in the environment, where the worker processes
    find it too, and put back afterwards."""
    if folder is None:
        yield
        return
    previous = os.environ.get(cachedir.ENV)
    os.environ[cachedir.ENV] = str(Path(folder).expanduser().resolve())
    try:
        yield
    finally:
        if previous is None:
            os.environ.pop(cachedir.ENV, None)
        else:
            os.environ[cachedir.ENV] = previous


def _command(args) -> int:
    plugins.load(getattr(args, "plugin", []) + getattr(args, "plugin_after", []))
    if getattr(args, "max_dofs", None):      # read by the FEM guard, here and in the workers
        os.environ["SPHVERIFY_MAX_DOFS"] = str(args.max_dofs)
    if args.command is None:
        return _run(library.suite(args.suite), args.out or "reports", args)
    if args.command == "run":
        return _run(args.scenes, args.out or "out", args)
    if args.command == "cache":
        return _cache(args.clear)
    if args.command == "gate":
        return _gate(args.results, args.expected or library.expected(),
                     args.scenes or library.suite(args.suite), args.strict, args.coverage,
                     args.junit)
    if args.command == "list":
        return _list()
    if args.command == "check":
        return _check(args)
    return _bench(args.json, args.sizes, args.out)


def _parser() -> _Parser:
    """The command line's grammar."""
    parser = _Parser(prog="python -m sphverify", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command")
    p_run = sub.add_parser("run", help="run scene files and write a report")
    p_run.add_argument("scenes", nargs="+")
    p_run.add_argument("--out", default=argparse.SUPPRESS,
                       help="the report's folder (default: out)")
    parser.add_argument("--out", help="the report's folder (default: reports; after run: out)")
    p_run.add_argument("--vtu", action="store_true",
                       help="also write DIR/vtu/*.vtu: particles with operator values and errors")
    parser.add_argument("--suite", default="default",
                        help="the suite of the scene library to run: default, hard, full")
    parser.set_defaults(vtu=False)
    for p in (parser, p_run):
        # the run options are accepted before and after "run"; the subcommand's copies set
        # nothing unless given, so they do not undo the same option given before it
        unset = {"default": argparse.SUPPRESS} if p is p_run else {}
        p.add_argument("--executor", choices=executors.KINDS,
                       **(unset or {"default": "processes"}),
                       help="processes (default): one worker per core; serial: in this "
                            "process; dask: the workers of a Dask cluster (--scheduler)")
        p.add_argument("--scheduler", metavar="ADDRESS", **unset,
                       help="the Dask scheduler's address (tcp://host:8786), with --executor dask")
        p.add_argument("--no-cache", action="store_true", **unset,
                       help="compute every task, keep nothing (default: finished tasks are kept "
                            "in the cache folder and reused, so a killed sweep resumes)")
        p.add_argument("--quiet", action="store_true", **unset, help="no progress bar")
        p.add_argument("--tables", action="store_true", **unset,
                       help="print the headline tables as well as the summary")
        p.add_argument("--no-figures", action="store_true", **unset)
        p.add_argument("--max-memory", type=_memory, metavar="SIZE", **unset,
                       help="most memory the run may hold, all workers together (e.g. 16G; "
                            "default 8G, or 3/4 of a smaller machine's): a task that needs more "
                            "is refused before anything runs")
        p.add_argument("--max-dofs", type=_count, metavar="N", **unset,
                       help="raise the ceiling on a reference's unknowns (max_dofs above 2e7 "
                            "is refused without it); it reaches the workers")
    p_gate = sub.add_parser("gate", help="check orders against expectations")
    p_gate.add_argument("--results", default="reports")
    p_gate.add_argument("--expected",
                        help="the expectations (default: the library's expected.toml)")
    p_gate.add_argument("--suite", default="default",
                        help="the suite of the scene library whose results these are")
    p_gate.add_argument("--scenes", nargs="+",
                        help="the scene files (or library names) whose results these are, "
                             "instead of a suite")
    p_gate.add_argument("--strict", action="store_true",
                        help="also fail on every headline row that no expectation covers")
    p_gate.add_argument("--coverage", action="store_true",
                        help="list the headline rows that no expectation covers")
    p_gate.add_argument("--junit", metavar="FILE",
                        help="also write the gate as JUnit XML, one test case per expectation")
    p_list = sub.add_parser("list", help="kernels, operators, treatments, scenes")
    p_check = sub.add_parser("check", help="score another code's particle dumps against a scene")
    p_check.add_argument("dumps", nargs="+", metavar="DUMP",
                         help="VTU/VTK/... (meshio), CSV or HDF5 files, one per resolution")
    p_check.add_argument("--scene", required=True,
                         help="the scene (a file or a library name): domain and exact field")
    p_check.add_argument("--kernel", help="the kernel whose support sets the band (default: the "
                                          "scene's first)")
    p_check.add_argument("--h", type=float, nargs="+",
                         help="the smoothing length of each dump, where the files carry none")
    p_check.add_argument("--code", default="dump", help="the name of the code, in the report")
    p_check.add_argument("--expected", help="expectations the dumps' orders must meet (exit 1)")
    p_check.add_argument("--out", default="check", help="the report's folder")
    p_cache = sub.add_parser("cache", help="the FEM references and finished tasks in the cache "
                                           "folder")
    group = p_cache.add_mutually_exclusive_group()
    group.add_argument("--list", action="store_true", help="list them (the default)")
    group.add_argument("--clear", action="store_true", help="remove them")
    p_bench = sub.add_parser("bench", help="performance benchmarks")
    p_bench.add_argument("--json")
    p_bench.add_argument("--sizes", default="1e4,1e5,1e6")
    p_bench.add_argument("--out", default="reports/bench.md")
    for p in (parser, p_run, p_gate, p_cache, p_check):
        p.add_argument("--cache", metavar="DIR", default=argparse.SUPPRESS,
                       help=f"the cache folder (FEM references, task results; default "
                            f"${cachedir.ENV}, else the user's cache folder)")
    for p in (parser, p_run, p_gate, p_list, p_check):
        # after the subcommand into a list of its own: one list would lose those given before
        p.add_argument("--plugin", metavar="MODULE", action="append", default=argparse.SUPPRESS,
                       dest="plugin" if p is parser else "plugin_after",
                       help="import this module first: it registers kernels, operators or "
                            "treatments (the workers import it too); may be repeated")
    return parser


def _valued(parser: argparse.ArgumentParser) -> set[str]:
    """The long options of ``parser`` and its subcommands that take a value."""
    out: set[str] = set()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                out |= _valued(sub)
        elif action.nargs != 0:
            out |= {o for o in action.option_strings if o.startswith("--")}
    return out


def _joined(argv: list[str], valued: set[str]) -> list[str]:
    """``--option -5G`` as ``--option=-5G`` for an option that takes a value: argparse takes a
    value that starts with a minus sign and is not a plain number for an option of its own, and
    would say "expected one argument" instead of what is wrong with the value."""
    out: list[str] = []
    for tok in argv:
        if out and out[-1] in valued and re.match(r"-[\d.]", tok):
            out[-1] = f"{out[-1]}={tok}"
        else:
            out.append(tok)
    return out


def main(argv: list[str] | None = None) -> int:
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _terminate) if main_thread else None
    try:
        parser = _parser()
        args = parser.parse_args(_joined(sys.argv[1:] if argv is None else list(argv),
                                         _valued(parser)))
        with _cache_folder(getattr(args, "cache", None)):
            return _command(args)
    except MemoryError:
        print("sphverify: failed: out of memory (lower --max-memory, or coarsen the scene)",
              file=sys.stderr)
        return 1
    except Exception as e:
        bad = (UsageError, PathError, LibraryError, PluginError, ExecutorError)
        if isinstance(e, bad + _loaded(BAD_INPUT)):
            print(f"sphverify: error: {one_line(e, 1000)}", file=sys.stderr)
            return 2
        if isinstance(e, _loaded(FAILED)):  # a worker died; a reference that is not finite
            print(f"sphverify: failed: {one_line(e, 1000)}", file=sys.stderr)
            return 1
        raise
    except KeyboardInterrupt:
        print("sphverify: interrupted (Ctrl-C)", file=sys.stderr)
        return 130
    except Terminated:
        print("sphverify: terminated (SIGTERM)", file=sys.stderr)
        return 143
    finally:
        if main_thread:       # None: a handler set outside Python, which cannot be put back
            signal.signal(signal.SIGTERM, signal.SIG_DFL if previous is None else previous)
