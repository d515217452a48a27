"""Throughput of the neighbour search and the operators against plain scipy, in one process.

For each size N a cartesian lattice of ~N particles fills the unit square (h/eps = 1.3, the
Wendland C2 kernel, support 2h, truncated at the walls: the fluid block only, composed with the
identity). Each stage is timed with ``time.perf_counter`` against a straightforward scipy
equivalent built from ``cKDTree.sparse_distance_matrix`` (best of 3 repeats for N <= 1e5, one
above), and every operator's result is checked against the baseline's. Rates are pairs per
second; a ratio is ours / baseline in rate, so > 1 means ours is faster.
"""

from __future__ import annotations

import os
import platform
import time
from typing import Callable

import numba
import numpy as np
import scipy
import scipy.sparse as sp
from scipy.spatial import cKDTree

from . import neighbors, operators, study
from .geometry import Box
from .kernels import get_kernel
from .particles import fill

__all__ = ["OPERATORS", "run", "markdown"]

OPERATORS = ["interpolation/plain", "gradient/standard", "gradient/difference",
             "gradient/corrected", "divergence/difference", "laplacian/morris", "laplacian/cleary"]
H_OVER_EPS = 1.3
KERNEL = "wendland-c2"
SQUARE = Box((0.0, 0.0), (1.0, 1.0), (False, False))


def _best(fn: Callable, repeats: int) -> tuple[float, object]:
    """Shortest wall time of ``repeats`` calls of ``fn``, and the last call's result."""
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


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


def _rates(pairs: int, ours_s: float, baseline_s: float) -> dict:
    return {"ours_s": ours_s, "baseline_s": baseline_s, "ours_pairs_per_s": pairs / ours_s,
            "baseline_pairs_per_s": pairs / baseline_s, "ratio": baseline_s / ours_s}


def _size(n_target: int) -> dict:
    """Search, pair block and every operator of ``OPERATORS`` on ~``n_target`` particles."""
    kernel = get_kernel(KERNEL)
    parts = fill(SQUARE, 1.0 / np.sqrt(n_target))
    x, vol, n = parts.x, parts.volume, parts.n
    h = H_OVER_EPS * parts.eps
    radius = kernel.support(h)
    repeats = 3 if n <= 100_000 else 1

    def baseline_search():
        tree = cKDTree(x)
        return tree.sparse_distance_matrix(tree, radius, output_type="coo_matrix")

    t_ours, pairs = _best(lambda: neighbors.pairs(x, x, radius), repeats)
    t_base, coo = _best(baseline_search, repeats)
    npairs = pairs.n_pairs
    if coo.nnz != npairs:
        raise RuntimeError(f"pair counts differ: ours {npairs}, cKDTree {coo.nnz}")
    out = {"n": n, "n_pairs": npairs, "repeats": repeats,
           "search": _rates(npairs, t_ours, t_base)}

    def baseline_block():
        i, j, r = coo.row, coo.col, coo.data
        with np.errstate(divide="ignore", invalid="ignore"):
            f = np.where(r > 0, vol[j] * kernel.derivative(r, h, 2) / r, 0.0)
        return i, j, x[i] - x[j], vol[j] * kernel.value(r, h, 2), f

    t_ours, block = _best(lambda: operators.make_block(x, x, vol, pairs, kernel, h), repeats)
    t_base, base = _best(baseline_block, repeats)
    out["block"] = _rates(npairs, t_ours, t_base)

    scalar = np.sin(3 * x[:, 0]) * np.cos(2 * x[:, 1])
    vector = np.concatenate([scalar, np.cos(x[:, 0]) * np.sin(2 * x[:, 1])])
    out["operators"] = {}
    for op in OPERATORS:
        form = operators.get_operator(*op.split("/"))
        u = scalar if form.acts_on == "scalar" else vector
        maps = [(sp.identity(n, format="csr"), np.zeros((n, len(u) // n)))]  # u_b = I u + 0
        field = u.reshape(-1, n).T
        t_asm, op_ = _best(lambda form=form: operators.assemble(form, [block], x), repeats)
        t_app, ours = _best(
            lambda op_=op_, maps=maps, field=field: study.evaluate(op_, maps, field), repeats)
        ours = ours.T.ravel()
        t_mat, (M, _) = _best(lambda op_=op_, maps=maps: study.affine(op_, maps), repeats)
        t_basm, B = _best(lambda op=op: _baseline(op, *base, n), repeats)
        t_bapp, ref = _best(lambda B=B, u=u: _apply(B, u), repeats)
        diff = float(max(np.max(np.abs(ours - ref)), np.max(np.abs(M @ u - ref)))
                     / np.max(np.abs(ref)))
        if not diff < 1e-10:
            raise RuntimeError(f"{op}: ours and the scipy baseline differ by {diff:.1e} (relative)")
        out["operators"][op] = {
            "assemble_s": t_asm, "apply_s": t_app, "assemble_pairs_per_s": npairs / t_asm,
            "apply_pairs_per_s": npairs / t_app, "matrix_s": t_mat,
            "baseline_assemble_s": t_basm, "baseline_apply_s": t_bapp,
            "baseline_pairs_per_s": npairs / (t_basm + t_bapp),
            "ratio": (t_basm + t_bapp) / (t_asm + t_app), "max_rel_diff": diff}
    return out


def run(sizes=(1e4, 1e5, 1e6)) -> dict:
    """Benchmark every size in ``sizes`` (particle counts, rounded to a square lattice).

    Returns
    -------
    dict
        ``machine`` (cpu_count, numba_threads, versions, platform), ``settings``, ``warmup_s``
        (numba compile / cache load of the search and the kernels, on 100 particles),
        ``sizes`` (one dict per N: ``n, n_pairs, repeats``, ``search`` and ``block`` with
        ``ours_s, baseline_s, ours_pairs_per_s, baseline_pairs_per_s, ratio``, and ``operators``
        keyed by "operator/variant") and ``point_evaluation`` (``pointeval.bench`` on max(sizes)
        points, or None when that module or its dependencies are missing).
    """
    sizes = [int(s) for s in sizes]
    t0 = time.perf_counter()
    x, kernel = fill(SQUARE, 0.1).x, get_kernel(KERNEL)
    operators.make_block(x, x, x[:, 0], neighbors.pairs(x, x, 0.26), kernel, 0.13)
    warmup = time.perf_counter() - t0
    result = {
        "machine": {"cpu_count": os.cpu_count(), "numba_threads": numba.get_num_threads(),
                    "numpy": np.__version__, "scipy": scipy.__version__,
                    "numba": numba.__version__, "platform": platform.platform()},
        "settings": {"domain": "unit square", "lattice": "cartesian", "h_over_eps": H_OVER_EPS,
                     "kernel": KERNEL, "support": "2h", "boundary": "truncation",
                     "repeats": "best of 3 for N <= 1e5, 1 repeat above"},
        "warmup_s": warmup,
        "sizes": [_size(n) for n in sizes],
    }
    try:
        from . import pointeval
        result["point_evaluation"] = (pointeval.bench(max(sizes))
                                      if hasattr(pointeval, "bench") else None)
    except ImportError:
        result["point_evaluation"] = None
    return result


def _table(header: list[str], rows: list[list]) -> list[str]:
    cells = [[f"{c:.3g}" if isinstance(c, float) else str(c) for c in r] for r in rows]
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + [
        "| " + " | ".join(r) + " |" for r in cells]


def markdown(result: dict) -> str:
    """The benchmark as markdown: search table, one operator table per N, machine line."""
    m = result["machine"]
    lines = ["# Benchmark", "",
             f"Machine: {m['cpu_count']} CPUs, {m['numba_threads']} numba threads, numpy "
             f"{m['numpy']}, scipy {m['scipy']}, numba {m['numba']}, {m['platform']}.",
             f"Settings: {', '.join(f'{k} {v}' for k, v in result['settings'].items())}; "
             f"numba warm-up {result['warmup_s']:.3g} s (not in the timings).", "",
             "Ratios are ours / baseline in pairs per second: > 1 means ours is faster. Compare "
             "ratios, not seconds, across machines. 'Ours' is the path the study takes: assemble "
             "the per-pair coefficients, then compiled mat-vecs; 'as matrix' is the time to turn "
             "the same coefficients into the sparse matrix (what the stability analysis uses).",
             "", "## Neighbour search", ""]
    lines += _table(["N", "pairs", "ours pairs/s", "cKDTree pairs/s", "ratio"],
                    [[s["n"], s["n_pairs"], s["search"]["ours_pairs_per_s"],
                      s["search"]["baseline_pairs_per_s"], s["search"]["ratio"]]
                     for s in result["sizes"]])
    for s in result["sizes"]:
        b = s["block"]
        lines += ["", f"## Operators, N = {s['n']} ({s['n_pairs']} pairs, "
                  f"{'best of 3' if s['repeats'] > 1 else '1 repeat'})", "",
                  f"Pair block (make_block): {b['ours_s']:.3g} s, {b['ours_pairs_per_s']:.3g} "
                  f"pairs/s; baseline {b['baseline_pairs_per_s']:.3g} pairs/s, ratio "
                  f"{b['ratio']:.3g}. Baseline pairs/s and the ratio count assembly + application.",
                  ""]
        lines += _table(["operator", "assemble pairs/s", "apply pairs/s", "as matrix [s]",
                         "baseline pairs/s", "ratio", "max rel diff"],
                        [[op, o["assemble_pairs_per_s"], o["apply_pairs_per_s"], o["matrix_s"],
                          o["baseline_pairs_per_s"], o["ratio"], f"{o['max_rel_diff']:.1e}"]
                         for op, o in s["operators"].items()])
    pe = result["point_evaluation"]
    lines += ["", "## Point evaluation", ""]
    lines += (_table(["quantity", "value"], [[k, v] for k, v in pe.items()]) if pe is not None
              else ["sphverify.pointeval is not available: no point-evaluation benchmark."])
    return "\n".join(lines) + "\n"
