"""Throughput of the engine against plain scipy in the same process and a plain loop of its own.

For each size N a cartesian lattice of ~N particles fills the unit square (h/eps = 1.3, the
Wendland C2 kernel, support 2h, truncated at the walls: the fluid block only, composed with the
identity). The stages, each against a straightforward scipy equivalent built from
``cKDTree.sparse_distance_matrix`` (results checked against it):

- search: ``neighbors.pairs``, the CSR pairs;
- block: ``operators.make_block`` on the stored pairs (dx, w = V_j W_ij, f = V_j W'/r);
- fused: ``operators.block``, search and pair block in one pass (what the study runs);
- operators: assembly and application of every form on the stored block;
- end to end: the fused block, then gradient/standard and laplacian/morris assembled and applied,
  from bare particle positions — one case of the study;
- roofline: a minimal numba loop over the same cell-sorted particles that only searches and sums
  the kernel (a density summation: no CSR, nothing stored per pair).

Times are the best of ``repeats`` calls, each on fresh arrays (allocation and first touch
included, as in the study), compilation excluded (``warmup_s``). The main stages are timed on
numba's default threads and on one: pairs/s per core are one-thread rates, the speed-up their
ratio. Rates are pairs per second; a ratio to the baseline is ours / baseline in rate (> 1: ours
is faster); a ratio to the roofline is our time / its time. The cost's slope is the least-squares
slope of ln(time) against ln(N) over the sizes in [1e4, 1e6]. Peak memory is the peak RSS of a
child process that runs the end-to-end case alone, in 2-D and 3-D at the largest size.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Callable

import numba
import numpy as np
import scipy
import scipy.sparse as sp
from scipy.spatial import cKDTree

from . import allocator, jit, neighbors, operators, study
from .geometry import Box
from .kernels import compiled_shape, get_kernel, shape_pair
from .particles import fill

__all__ = ["OPERATORS", "END_TO_END", "TARGETS", "run", "markdown"]

OPERATORS = ["interpolation/plain", "gradient/standard", "gradient/difference",
             "gradient/corrected", "divergence/difference", "laplacian/morris", "laplacian/cleary"]
END_TO_END = ["gradient/standard", "laplacian/morris"]
H_OVER_EPS = 1.3
KERNEL = "wendland-c2"
TARGETS = {"operator_pairs_per_s_per_core": 1.5e8, "search_pairs_per_s_per_core": 4e7,
           "block_ratio": 1.0, "speedup": 1.8, "slope": (0.9, 1.1), "end_to_end_1e6_s": 1.0}


def _box(dim: int) -> Box:
    return Box((0.0,) * dim, (1.0,) * dim, (False,) * dim)


def _best(fn: Callable, repeats: int, cpu: bool = False):
    """Shortest wall time of ``repeats`` calls of ``fn`` (the previous result released before
    each call), and the last call's result; with ``cpu``, also the shortest CPU time (user +
    system, all threads of the process)."""
    best, best_cpu, out = np.inf, np.inf, None
    for _ in range(repeats):
        out = None
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        best, best_cpu = min(best, time.perf_counter() - t0), min(best_cpu,
                                                                  time.process_time() - c0)
    return (best, best_cpu, out) if cpu else (best, out)


@contextmanager
def _one_thread():
    before = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        yield
    finally:
        numba.set_num_threads(before)


def _timed(fn: Callable, repeats: int, pairs: int) -> tuple[dict, object]:
    """Default threads and one thread: wall seconds, the speed-up (wall), and the rate per core
    (pairs over the one-thread run's CPU seconds, which other processes on the machine do not
    inflate as they do its wall time). One untimed call first, so that neither thread count
    carries a first call's set-up (see :func:`_steady_allocator` for the pages)."""
    fn()
    t, out = _best(fn, repeats)
    with _one_thread():
        t1, c1, _ = _best(fn, repeats, cpu=True)
    return {"ours_s": t, "one_thread_s": t1, "one_thread_cpu_s": c1, "speedup": t1 / t,
            "ours_pairs_per_s": pairs / t, "pairs_per_s_per_core": pairs / c1}, out


def _baseline(op: str, i, j, dx, w, f, n: int) -> list[list[sp.csr_matrix]]:
    """The scipy matrices of ``op``: one row per output component, one column per input one."""
    def csr(data):
        return sp.csr_matrix((data, (i, j)), shape=(n, n))

    def diff(m):  # sum_j m_ij (u_j - u_i)
        return m - sp.diags(np.asarray(m.sum(axis=1)).ravel())

    if op == "interpolation/plain":
        return [[csr(w)]]
    if op == "gradient/standard":
        return [[csr(f * dx[:, 0])], [csr(f * dx[:, 1])]]
    if op == "laplacian/morris":
        return [[-diff(csr(2.0 * f))]]
    if op == "laplacian/cleary":
        r2 = np.einsum("ij,ij->i", dx, dx)
        c = -8.0 * f / np.where(r2 > 0, r2, 1.0)  # -2 (d + 2) V_j K_ij / r^2 with d = 2
        return [[diff(csr(c * dx[:, a] * dx[:, b])) for b in range(2)] for a in range(2)]
    g = [diff(csr(f * dx[:, k])) for k in range(2)]
    if op == "gradient/difference":
        return [[g[0]], [g[1]]]
    if op == "divergence/difference":
        return [g]
    moment = np.stack([np.stack([np.bincount(i, -f * dx[:, k] * dx[:, m], n) for m in range(2)],
                                axis=1) for k in range(2)], axis=1)
    L = np.linalg.inv(moment)  # Bonet-Lok: [sum V_j grad_i W_ij (x) (x_j - x_i)]^-1
    return [[sp.diags(L[:, a, 0]) @ g[0] + sp.diags(L[:, a, 1]) @ g[1]] for a in range(2)]


def _apply(B: list[list[sp.csr_matrix]], u: np.ndarray) -> np.ndarray:
    """B u, with ``u`` and the result stacked component-major."""
    parts = [zip(row, np.split(u, len(row)), strict=True) for row in B]
    return np.concatenate([sum(m @ uc for m, uc in p) for p in parts])


def _baseline_search(x: np.ndarray, radius: float):
    tree = cKDTree(x)
    return tree.sparse_distance_matrix(tree, radius, output_type="coo_matrix")


def _baseline_block(coo, x, vol, kernel, h):
    i, j, r = coo.row, coo.col, coo.data
    with np.errstate(divide="ignore", invalid="ignore"):
        f = np.where(r > 0, vol[j] * kernel.derivative(r, h, x.shape[1]) / r, 0.0)
    return i, j, x[i] - x[j], vol[j] * kernel.value(r, h, x.shape[1]), f


def _identity_maps(n: int, ncomp: int):
    return [(sp.identity(n, format="csr"), np.zeros((n, ncomp)))]


def end_to_end(x: np.ndarray, volume: np.ndarray, kernel, h: float, u: np.ndarray
               ) -> list[np.ndarray]:
    """One case as the study runs it: the fused search + pair block, then every operator of
    END_TO_END assembled and applied to the scalar field ``u`` (n,): their values, component-
    major."""
    b = operators.block(x, x, volume, kernel, h)
    maps = _identity_maps(len(x), 1)
    out = []
    for op in END_TO_END:
        a = operators.assemble(operators.get_operator(*op.split("/")), [b], x)
        out.append(study.evaluate(a, maps, u[:, None]).T.ravel())
    return out


def _baseline_end_to_end(x, volume, kernel, h, u) -> list[np.ndarray]:
    base = _baseline_block(_baseline_search(x, kernel.support(h)), x, volume, kernel, h)
    return [_apply(_baseline(op, *base, len(x)), u) for op in END_TO_END]


def _roofline_py(xs, ys, start, lo, inv, ncell, span, r2, sid, c, h):
    """sum_j V W_ij per query, searching as it goes: the least a pass over the pairs can do."""
    n, d = xs.shape
    out = np.empty(n)
    for t in numba.prange(n):
        a, b, cc = neighbors._coords(xs, t, lo, inv, ncell)
        s_sum = 0.0
        for aa in range(max(a - span, 0), min(a + span + 1, ncell[0])):
            for bb in range(max(b - span, 0), min(b + span + 1, ncell[1])):
                base = (aa * ncell[1] + bb) * ncell[2]
                for s in range(start[base + max(cc - span, 0)],
                               start[base + min(cc + span + 1, ncell[2])]):
                    acc = 0.0
                    for k in range(d):
                        e = xs[t, k] - ys[s, k]
                        acc += e * e
                    if acc < r2:
                        s_sum += shape_pair(sid, np.sqrt(acc) / h)[0]
        out[t] = c * s_sum
    return out


_roofline = jit.both(_roofline_py)


def roofline(x: np.ndarray, kernel, h: float) -> np.ndarray:
    """The plain loop: cell-sort, then per particle sum_j C h^-d w(r_ij / h) over its neighbours
    (equal volumes), in one pass with nothing stored per pair."""
    radius, dim = kernel.support(h), x.shape[1]
    g = neighbors._grid(x, x, radius)
    order, start = neighbors._cell_sort(x, g.lo, g.inv, g.ncell)
    xs = x[order]
    r2 = (radius * (1.0 - neighbors.CUT_MARGIN)) ** 2
    work = len(x) * (2 * neighbors.SUBCELLS + 1) ** dim * len(x) / (len(start) - 1)
    dens = jit.pick(_roofline, work)(xs, xs, start, g.lo, g.inv, g.ncell, neighbors.SUBCELLS,
                                     r2, compiled_shape(kernel, dim), kernel.norm[dim] / h**dim, h)
    out = np.empty_like(dens)
    out[order] = dens
    return out


def _size(n_target: int) -> dict:
    """Every stage on ~``n_target`` particles."""
    kernel = get_kernel(KERNEL)
    parts = fill(_box(2), 1.0 / np.sqrt(n_target))
    x, vol, n = parts.x, parts.volume, parts.n
    h = H_OVER_EPS * parts.eps
    radius = kernel.support(h)
    repeats = 3 if n < 1_000_000 else 2

    t_base, coo = _best(lambda: _baseline_search(x, radius), 1 if n >= 1_000_000 else repeats)
    npairs = coo.nnz
    search, pairs = _timed(lambda: neighbors.pairs(x, x, radius), repeats, npairs)
    if pairs.n_pairs != npairs:
        raise RuntimeError(f"pair counts differ: ours {pairs.n_pairs}, cKDTree {npairs}")
    out = {"n": n, "n_pairs": npairs, "repeats": repeats,
           "search": search | {"baseline_s": t_base, "baseline_pairs_per_s": npairs / t_base,
                               "ratio": t_base / search["ours_s"]}}

    t_base, base = _best(lambda: _baseline_block(coo, x, vol, kernel, h), 1)
    coo = None                 # release the baseline pairs
    blk, block = _timed(lambda: operators.make_block(x, x, vol, pairs, kernel, h), repeats,
                        npairs)
    out["block"] = blk | {"baseline_s": t_base, "baseline_pairs_per_s": npairs / t_base,
                          "ratio": t_base / blk["ours_s"]}
    fused, _ = _timed(lambda: operators.block(x, x, vol, kernel, h), repeats, npairs)
    out["fused"] = fused | {"baseline_s": out["search"]["baseline_s"] + t_base,
                            "ratio": (out["search"]["baseline_s"] + t_base) / fused["ours_s"]}

    scalar = np.sin(3 * x[:, 0]) * np.cos(2 * x[:, 1])
    vector = np.concatenate([scalar, np.cos(x[:, 0]) * np.sin(2 * x[:, 1])])
    out["operators"] = {}
    for op in OPERATORS:
        form = operators.get_operator(*op.split("/"))
        u = scalar if form.acts_on == "scalar" else vector
        maps = _identity_maps(n, len(u) // n)
        field = u.reshape(-1, n).T

        def assemble(form=form):
            return operators.assemble(form, [block], x)

        t_asm, op_ = _best(assemble, repeats)
        t_app, ours = _best(lambda op_=op_, maps=maps, field=field:
                            study.evaluate(op_, maps, field), repeats)
        ours = ours.T.ravel()
        t_mat, (M, _) = _best(lambda op_=op_, maps=maps: study.affine(op_, maps), 1)
        t_basm, B = _best(lambda op=op: _baseline(op, *base, n), 1)
        t_bapp, ref = _best(lambda B=B, u=u: _apply(B, u), repeats)
        diff = float(max(np.max(np.abs(ours - ref)), np.max(np.abs(M @ u - ref)))
                     / np.max(np.abs(ref)))
        if not diff < 1e-10:
            raise RuntimeError(f"{op}: ours and the scipy baseline differ by {diff:.1e} (relative)")
        row = {"assemble_s": t_asm, "apply_s": t_app, "assemble_pairs_per_s": npairs / t_asm,
               "apply_pairs_per_s": npairs / t_app, "matrix_s": t_mat,
               "baseline_assemble_s": t_basm, "baseline_apply_s": t_bapp,
               "baseline_pairs_per_s": npairs / (t_basm + t_bapp),
               "ratio": (t_basm + t_bapp) / (t_asm + t_app), "max_rel_diff": diff}
        if op in END_TO_END:
            with _one_thread():
                a1, ac1, _ = _best(assemble, repeats, cpu=True)
                e1, ec1, _ = _best(lambda op_=op_, maps=maps, field=field:
                                   study.evaluate(op_, maps, field), repeats, cpu=True)
            row |= {"one_thread_s": a1 + e1, "one_thread_cpu_s": ac1 + ec1,
                    "pairs_per_s_per_core": npairs / (ac1 + ec1),
                    "speedup": (a1 + e1) / (t_asm + t_app)}
        out["operators"][op] = row
        op_ = M = B = None
    base = block = pairs = None

    e2e, ours = _timed(lambda: end_to_end(x, vol, kernel, h, scalar), repeats, npairs)
    t_base, ref = _best(lambda: _baseline_end_to_end(x, vol, kernel, h, scalar), 1)
    diff = max(float(np.max(np.abs(a - b)) / np.max(np.abs(b))) for a, b in zip(ours, ref))
    if not diff < 1e-10:
        raise RuntimeError(f"end to end: ours and the baseline differ by {diff:.1e} (relative)")
    out["end_to_end_s"] = e2e["ours_s"]
    out["end_to_end"] = e2e | {"baseline_s": t_base, "ratio": t_base / e2e["ours_s"],
                               "max_rel_diff": diff}
    t_roof, dens = _best(lambda: roofline(x, kernel, h), repeats)
    with _one_thread():
        t_roof1, c_roof1, _ = _best(lambda: roofline(x, kernel, h), repeats, cpu=True)
    ref = np.bincount(*_density_pairs(x, vol, kernel, h), n)
    check = float(np.max(np.abs(dens - ref)) / np.max(np.abs(ref)))
    out["roofline"] = {"ours_s": t_roof, "one_thread_s": t_roof1, "one_thread_cpu_s": c_roof1,
                       "max_rel_diff": check,
                       "fused_over_roofline": out["fused"]["ours_s"] / t_roof,
                       "end_to_end_over_roofline": e2e["ours_s"] / t_roof}
    return out


def _density_pairs(x, vol, kernel, h):
    """(rows, V_j W_ij) of the fused block, for checking the roofline's sums (equal volumes)."""
    b = operators.block(x, x, vol, kernel, h)
    return b.pairs.rows, b.w / vol[b.pairs.indices]


def _slope(sizes: list[dict], key: Callable[[dict], float]) -> float | None:
    """Least-squares slope of ln(time) against ln(N) over the sizes in [1e4, 1e6]."""
    pts = [(s["n"], key(s)) for s in sizes if 9_000 <= s["n"] <= 1_100_000]
    if len(pts) < 2:
        return None
    n, t = np.log(np.array(pts, float)).T
    return float(np.polyfit(n, t, 1)[0])


def memory(dim: int, n_target: int) -> dict:
    """Peak RSS of this process around one end-to-end case on ~``n_target`` particles in
    ``dim``-D (run it in a fresh process: the peak is process-wide). The peak is the kernel's
    VmHWM, which starts afresh at exec (getrusage's ru_maxrss would carry over the peak of the
    parent that forked the process)."""
    kernel = get_kernel(KERNEL)
    parts = fill(_box(dim), n_target ** (-1.0 / dim))
    h = H_OVER_EPS * parts.eps
    x, vol = parts.x, parts.volume
    u = np.sin(3 * x[:, 0])

    def peak() -> float:
        status = Path("/proc/self/status").read_text().splitlines()
        return float(next(v for v in status if v.startswith("VmHWM:")).split()[1]) * 1024

    def rss() -> float:
        return int(Path("/proc/self/statm").read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE")

    end_to_end(x[:100], vol[:100], kernel, h, u[:100])       # compile / load the cache
    before = rss()
    t0 = time.perf_counter()
    b = operators.block(x, x, vol, kernel, h)
    t_block = time.perf_counter() - t0
    npairs, peak_block = b.pairs.n_pairs, peak()
    del b
    t0 = time.perf_counter()
    end_to_end(x, vol, kernel, h, u)
    return {"dim": dim, "n": parts.n, "n_pairs": npairs, "rss_before_mb": before / 2**20,
            "peak_block_mb": peak_block / 2**20, "peak_mb": peak() / 2**20,
            "block_bytes_per_pair": (peak_block - before) / npairs,
            "end_to_end_bytes_per_pair": (peak() - before) / npairs,
            "peak_bytes_per_pair": peak() / npairs, "block_s": t_block,
            "end_to_end_s": time.perf_counter() - t0}


def _memory_child(dim: int, n: int) -> dict:
    """``memory`` in a fresh interpreter (the same package), or why it was not run."""
    pairs_est = n * {1: 2.6 * 2, 2: np.pi * 2.6**2, 3: 4 / 3 * np.pi * 2.6**3}[dim]
    need = pairs_est * 120 + 1e9
    avail = _available_memory()
    if avail is not None and avail < need:
        return {"dim": dim, "n": n, "skipped": f"needs ~{need / 2**30:.1f} GiB, "
                                               f"{avail / 2**30:.1f} GiB available"}
    root = str(Path(__file__).resolve().parent.parent)
    code = (f"import json, sys; sys.path.insert(0, {root!r}); from sphverify import bench; "
            f"print(json.dumps(bench.memory({dim}, {n})))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    if done.returncode != 0:
        return {"dim": dim, "n": n, "skipped": done.stderr.strip().splitlines()[-1]}
    return json.loads(done.stdout.strip().splitlines()[-1])


def _available_memory() -> float | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return float(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def _warm_up() -> float:
    """Both compilations (threaded and serial) of every loop the benchmark times, run once on
    100 particles: the seconds it took (compilation, or loading numba's cache)."""
    t0 = time.perf_counter()
    kernel, x = get_kernel(KERNEL), fill(_box(2), 0.1).x
    vol = np.full(len(x), 0.01)
    before = jit.PARALLEL_WORK
    try:
        for jit.PARALLEL_WORK in (0, float("inf")):
            end_to_end(x, vol, kernel, 0.13, x[:, 0].copy())
            operators.make_block(x, x, vol, neighbors.pairs(x, x, 0.26), kernel, 0.13)
            roofline(x, kernel, 0.13)
    finally:
        jit.PARALLEL_WORK = before
    study.warm_up()
    return time.perf_counter() - t0


def run(sizes=(1e4, 1e5, 1e6), memory_sizes: bool = True,
        keep_freed_memory: bool = False) -> dict:
    """Benchmark every size in ``sizes`` (particle counts, rounded to a square lattice).

    ``keep_freed_memory``: :func:`allocator.keep_freed_memory` first, as a long-running code's
    steady state keeps memory (the threaded fused block at 1e5 took 0.075-0.126 s for its 2nd to
    7th calls as glibc starts, 0.024 s from the 2nd call with freed pages kept: the ratios would
    depend on which stage came first). It changes the allocator for the rest of the process, so
    only a process that ends with the bench asks for it (the ``bench`` command does; a test or a
    notebook calling this keeps its allocator); the memory section runs in a child process with
    the defaults.

    Returns
    -------
    dict
        ``machine`` (cpu_count, numba_threads, versions, platform, load average), ``settings``,
        ``warmup_s`` (compile / cache load of every compiled loop, on 100 particles), ``sizes``
        (one dict per N: ``n, n_pairs, repeats``; ``search``, ``block``, ``fused`` and
        ``end_to_end`` with ``ours_s, one_thread_s, one_thread_cpu_s, speedup,
        ours_pairs_per_s, pairs_per_s_per_core, baseline_s, ratio``; ``end_to_end_s``;
        ``operators`` keyed by "operator/variant"; ``roofline``), ``slopes`` (of the search,
        fused block and end-to-end times against N), ``memory`` (per dimension, at
        max(sizes), from a child process; skipped with ``memory_sizes=False``), ``pysph``
        (None: not importable) and ``point_evaluation`` (``pointeval.bench`` on max(sizes)
        points, or None).
    """
    sizes = [int(s) for s in sizes]
    steady = allocator.keep_freed_memory() if keep_freed_memory else False
    warmup = _warm_up()
    result = {
        "machine": {"cpu_count": os.cpu_count(), "numba_threads": numba.get_num_threads(),
                    "threading_layer": _threading_layer(), "numpy": np.__version__,
                    "scipy": scipy.__version__, "numba": numba.__version__,
                    "platform": platform.platform(), "load_average": list(os.getloadavg())},
        "settings": {"domain": "unit square", "lattice": "cartesian", "h_over_eps": H_OVER_EPS,
                     "kernel": KERNEL, "support": "2h", "boundary": "truncation",
                     "repeats": "best of 3 below 1e6 particles, of 2 at 1e6",
                     "parallel_work": jit.PARALLEL_WORK, "freed_memory_kept": steady},
        "warmup_s": warmup,
        "sizes": [_size(n) for n in sizes],
    }
    result["slopes"] = {
        stage: _slope(result["sizes"], lambda s, stage=stage: s[stage]["ours_s"])
        for stage in ("search", "fused", "end_to_end")}
    result["memory"] = ([_memory_child(d, max(sizes)) for d in (2, 3)] if memory_sizes else [])
    result["pysph"] = _pysph_version()
    result["load_average_after"] = list(os.getloadavg())
    try:
        from .references import pointeval
        result["point_evaluation"] = (pointeval.bench(max(sizes))
                                      if hasattr(pointeval, "bench") else None)
    except ImportError:
        result["point_evaluation"] = None
    return result


def _threading_layer() -> str:
    try:
        return numba.threading_layer()
    except ValueError:            # no threaded loop has run
        return "none"


def _pysph_version() -> str | None:
    try:
        import pysph
    except ImportError:
        return None
    return getattr(pysph, "__version__", "unknown")


def _table(header: list[str], rows: list[list]) -> list[str]:
    cells = [[f"{c:.3g}" if isinstance(c, float) else str(c) for c in r] for r in rows]
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + [
        "| " + " | ".join(r) + " |" for r in cells]


def targets(result: dict) -> list[list]:
    """(target, measured, met) for each target of the engine, at the largest size."""
    big = result["sizes"][-1]
    ops = [big["operators"][op]["pairs_per_s_per_core"] for op in END_TO_END]
    worst_block = min(s["block"]["ratio"] for s in result["sizes"])
    speedup = big["end_to_end"]["speedup"]
    slope = result["slopes"]["end_to_end"]
    lo, hi = TARGETS["slope"]
    rows = [
        ["operator evaluation on stored pairs >= 1.5e8 pairs/s/core (assemble + apply, "
         + " / ".join(END_TO_END) + ")", " / ".join(f"{r:.3g}" for r in ops),
         min(ops) >= TARGETS["operator_pairs_per_s_per_core"]],
        ["search + CSR >= 4e7 pairs/s/core", f"{big['search']['pairs_per_s_per_core']:.3g}",
         big["search"]["pairs_per_s_per_core"] >= TARGETS["search_pairs_per_s_per_core"]],
        ["pair block never slower than the scipy baseline (worst ratio over N)",
         f"{worst_block:.3g}", worst_block >= TARGETS["block_ratio"]],
        [f"{result['machine']['numba_threads']} threads >= 1.8x one (end to end)",
         f"{speedup:.3g}x", speedup >= TARGETS["speedup"]],
        ["cost linear in N, slope 1.0 +- 0.1 (end to end)",
         "n/a" if slope is None else f"{slope:.3g}", slope is not None and lo <= slope <= hi],
        [f"search + gradient + Laplacian < 1 s at N = {big['n']}", f"{big['end_to_end_s']:.3g} s",
         big["end_to_end_s"] < TARGETS["end_to_end_1e6_s"] and big["n"] >= 1_000_000],
    ]
    return [[t, m, "yes" if ok else "no"] for t, m, ok in rows]


def markdown(result: dict) -> str:
    """The benchmark as markdown: targets, stages, threads, scaling, memory, operators."""
    m = result["machine"]
    lines = ["# Benchmark", "",
             f"Machine: {m['cpu_count']} CPUs, {m['numba_threads']} numba threads "
             f"({m['threading_layer']}), numpy {m['numpy']}, scipy {m['scipy']}, numba "
             f"{m['numba']}, {m['platform']}; load average "
             f"{', '.join(f'{v:.2f}' for v in m['load_average'])} at the start, "
             f"{', '.join(f'{v:.2f}' for v in result['load_average_after'])} at the end.",
             f"Settings: {', '.join(f'{k} {v}' for k, v in result['settings'].items())}; "
             f"numba warm-up {result['warmup_s']:.3g} s (not in the timings).", "",
             "Ratios to the baseline are ours / baseline in pairs per second: > 1 means ours is "
             "faster. Compare ratios, not seconds, across machines. Per-core rates are pairs over "
             "the CPU seconds of a one-thread run (page faults included; on a machine shared "
             "with other work they are not inflated as wall times are); the speed-up is "
             "one-thread wall time / default-threads wall time. "
             "'Fused' is the search and the pair block in one pass (the study's path); 'end to "
             "end' is the fused block, then " + " and ".join(END_TO_END) + " assembled and "
             "applied, from bare positions; the roofline is a plain numba loop that searches and "
             "sums the kernel, storing nothing per pair.", "", "## Targets", ""]
    lines += _table(["target", "measured", "met"], targets(result))
    lines += ["", "## Stages", ""]
    rows = []
    for s in result["sizes"]:
        for stage in ("search", "block", "fused", "end_to_end"):
            t = s[stage]
            rows.append([s["n"], s["n_pairs"], stage, t["ours_s"], t["ours_pairs_per_s"],
                         t["pairs_per_s_per_core"], t["speedup"], t["baseline_s"], t["ratio"]])
        r = s["roofline"]
        rows.append([s["n"], s["n_pairs"], "roofline", r["ours_s"], s["n_pairs"] / r["ours_s"],
                     s["n_pairs"] / r["one_thread_cpu_s"], r["one_thread_s"] / r["ours_s"], "",
                     ""])
    lines += _table(["N", "pairs", "stage", "time [s]", "pairs/s", "pairs/s/core", "speed-up",
                     "baseline [s]", "ratio"], rows)
    lines += ["", "Our time over the roofline's: "
              + "; ".join(f"N = {s['n']}: fused {s['roofline']['fused_over_roofline']:.3g}x, "
                          f"end to end {s['roofline']['end_to_end_over_roofline']:.3g}x"
                          for s in result["sizes"]) + ".", ""]
    sl = result["slopes"]
    lines += ["Slope of ln(time) against ln(N) over N in [1e4, 1e6]: "
              + ", ".join(f"{k} {'n/a' if v is None else f'{v:.3g}'}" for k, v in sl.items())
              + ".", "", "## Memory", ""]
    mem = result["memory"]
    if not mem:
        lines.append("Not measured (memory_sizes=False).")
    for r in mem:
        if "skipped" in r:
            lines.append(f"- {r['dim']}-D, N = {r['n']}: not measured ({r['skipped']}).")
            continue
        lines.append(
            f"- {r['dim']}-D, N = {r['n']}, {r['n_pairs']} pairs: peak RSS {r['peak_mb']:.0f} MB "
            f"({r['peak_bytes_per_pair']:.3g} bytes per pair, the process's baseline "
            f"{r['rss_before_mb']:.0f} MB included); above that baseline the pair block takes "
            f"{r['block_bytes_per_pair']:.3g} bytes per pair and the whole case "
            f"{r['end_to_end_bytes_per_pair']:.3g} (block {r['block_s']:.3g} s, case "
            f"{r['end_to_end_s']:.3g} s, first call in a fresh process).")
    lines += ["", "PySPH: " + (f"{result['pysph']} is importable, but no comparison is made "
                               "(none implemented)." if result["pysph"] else
                               "not importable here (never a dependency): no comparison."), ""]
    for s in result["sizes"]:
        b = s["block"]
        lines += [f"## Operators, N = {s['n']} ({s['n_pairs']} pairs, best of {s['repeats']})",
                  "", f"Pair block (make_block on stored pairs): {b['ours_s']:.3g} s, "
                  f"{b['ours_pairs_per_s']:.3g} pairs/s; baseline {b['baseline_pairs_per_s']:.3g}"
                  f" pairs/s, ratio {b['ratio']:.3g}. Baseline pairs/s and the ratio count "
                  "assembly + application.", ""]
        lines += _table(["operator", "assemble pairs/s", "apply pairs/s", "as matrix [s]",
                         "baseline pairs/s", "ratio", "max rel diff"],
                        [[op, o["assemble_pairs_per_s"], o["apply_pairs_per_s"], o["matrix_s"],
                          o["baseline_pairs_per_s"], o["ratio"], f"{o['max_rel_diff']:.1e}"]
                         for op, o in s["operators"].items()])
        lines.append("")
    pe = result["point_evaluation"]
    lines += ["## Point evaluation", ""]
    lines += (_table(["quantity", "value"], [[k, v] for k, v in pe.items()]) if pe is not None
              else ["sphverify.references.pointeval is not available: no point-evaluation "
                    "benchmark."])
    return "\n".join(lines) + "\n"
