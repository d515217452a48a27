"""The compiled engine: the fused search + pair block against the numpy path, and the same bits on
1 and 2 threads and in the serial compilation; nothing compiled at import."""

from __future__ import annotations

import os
import subprocess
import sys

import numba
import numpy as np
import pytest

from sphverify import jit, neighbors, operators, study
from sphverify.kernels import KERNELS, Kernel, compiled_shape, get_kernel
from sphverify.operators.pairs import Product, dense
from sphverify.scene import scene_from_dict


def _numpy_kernel(kernel: Kernel) -> Kernel:
    """The same kernel given as plain Python functions of arrays: the unfused (numpy) path."""
    def wrap(fn):
        return None if fn is None else (lambda q: fn(q))
    return Kernel("numpy-" + kernel.name, kernel.radius_scale, wrap(kernel.w), wrap(kernel.dwdq),
                  kernel.norm, kernel.smoothness, "", wrap(kernel.w_1d), wrap(kernel.dwdq_1d))


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    scale = np.max(np.abs(b)) if b.size else 1.0
    return float(np.max(np.abs(a - b)) / scale) if b.size else 0.0


def _assert_same_block(fused: operators.Block, ref: operators.Block) -> None:
    np.testing.assert_array_equal(fused.pairs.indptr, ref.pairs.indptr)
    np.testing.assert_array_equal(fused.pairs.indices, ref.pairs.indices)
    assert fused.pairs.n_sources == ref.pairs.n_sources
    assert fused.dx.shape == ref.dx.shape and fused.w.shape == ref.w.shape
    for name in ("dx", "w", "f"):
        assert _rel(getattr(fused, name), getattr(ref, name)) <= 1e-14, name


SCENES = {
    "1d-walls": dict(dim=1, study={"treatments": ["truncation", "ghost-antisymmetric"]}),
    "1d-periodic-jittered": dict(
        dim=1, domain={"periodic": True}, field={"u": "sin(2*pi*x)"},
        discretization={"kernels": ["cubic"], "lattice": "jittered", "jitter": 0.3, "seed": 4},
        study={"treatments": ["none"]}),
    "2d-channel": dict(
        dim=2, domain={"periodic": [True, False]}, field={"u": "sin(2*pi*x) + exp(y)"},
        discretization={"kernels": ["wendland-c4"], "h_over_eps": 3.0},
        study={"treatments": ["ghost-symmetric"]}),
    "2d-jittered-ghosts": dict(
        dim=2, discretization={"kernels": ["quintic"], "lattice": "jittered", "jitter": 0.4,
                               "seed": 2},
        study={"treatments": ["ghost-antisymmetric"]}),
    "3d-box-ghosts": dict(dim=3, discretization={"h": [0.25, 0.2], "h_over_eps": 1.7},
                          study={"treatments": ["ghost-constant"]}),
}


@pytest.mark.parametrize("name", sorted(SCENES))
def test_fused_blocks_match_the_numpy_path(name, make_scene_dict):
    """The study's blocks (fluid and images, made by the fused search) equal the search + numpy
    make_block of the same kernel given as plain functions: the same pairs, and dx, w, f within
    1e-14 relative (1-, 2-, 3-D; lattices and jittered sets; walls, ghosts, periodic images)."""
    scene = scene_from_dict(make_scene_dict(**SCENES[name]))
    kname = scene.kernels[0]
    plain = _numpy_kernel(get_kernel(kname))
    assert compiled_shape(get_kernel(kname), scene.dim) is not None
    assert compiled_shape(plain, scene.dim) is None
    for lv in scene.levels:
        s = study.prepare(scene, kname, lv.h, lv.eps)
        assert s.images is not None and s.images.n > 0
        _assert_same_block(s.fluid, operators.block(s.x, s.y, s.volume, plain, lv.h))
        _assert_same_block(s.image_block,
                           operators.block(s.x, s.images.y, s.images.volume, plain, lv.h))
        # the compiled pass over stored pairs, too
        _assert_same_block(operators.make_block(s.x, s.y, s.volume, s.fluid.pairs,
                                                get_kernel(kname), lv.h), s.fluid)
        assert s.fluid.pairs.n_pairs > 3 * len(s.x)


@pytest.mark.parametrize("dim", [1, 2, 3])
@pytest.mark.parametrize("kname", sorted(KERNELS))
def test_every_kernel_fused_matches_numpy(kname, dim):
    """Every built-in shape through the compiled dispatch, on distinct random sets (queries and
    sources differ, volumes vary)."""
    rng = np.random.default_rng([dim, len(kname)])
    x = rng.uniform(size=({1: 300, 2: 800, 3: 1500}[dim], dim))
    y = rng.uniform(-0.1, 1.1, size=(len(x) + 77, dim))
    vol = rng.uniform(0.5, 1.5, len(y))
    h = {1: 0.01, 2: 0.03, 3: 0.06}[dim]
    kernel = get_kernel(kname)
    fused = operators.block(x, y, vol, kernel, h)
    assert fused.pairs.n_pairs > 2 * len(x)
    _assert_same_block(fused, operators.block(x, y, vol, _numpy_kernel(kernel), h))


def test_scaled_block_is_the_product_formula():
    """Block.scaled: w and f times row_factor_i * source_mask_j, bit for bit."""
    rng = np.random.default_rng(5)
    x = rng.uniform(size=(400, 2))
    b = operators.block(x, x, np.full(400, 1 / 400), get_kernel("cubic"), 0.06)
    gamma = 1.0 / b.rowsum(b.w)
    mask = (rng.uniform(size=400) > 0.3).astype(float)
    s = b.scaled(row_factor=gamma, source_mask=mask)
    expect = gamma[b.pairs.rows] * mask[b.pairs.indices]
    np.testing.assert_array_equal(s.w, b.w * expect)
    np.testing.assert_array_equal(s.f, b.f * expect)
    assert s.dx is b.dx and s.pairs is b.pairs
    np.testing.assert_array_equal(b.scaled(source_mask=mask).w, b.w * mask[b.pairs.indices])


def _engine_arrays(x, vol, h):
    b = operators.block(x, x, vol, get_kernel("wendland-c2"), h)
    p = neighbors.pairs(x, x[::-1].copy(), 2 * h)
    s = b.scaled(row_factor=1.0 / b.rowsum(b.w))
    return [b.pairs.indptr, b.pairs.indices, b.dx, b.w, b.f, p.indptr, p.indices, s.w,
            b.matvec(b.f, x[:, 0].copy()), b.rowsum(b.f)]


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs 2 numba threads")
def test_threads_give_the_same_bits(monkeypatch):
    """The threaded compilation on 2 threads and the serial one (taken on 1 thread, or for any
    work below PARALLEL_WORK) give bitwise identical pairs, blocks, mat-vecs and row sums (every
    row is computed by one thread, in one order), on a set large enough to take the threaded
    path."""
    rng = np.random.default_rng(11)
    x = rng.permutation(np.stack(np.meshgrid(*[np.linspace(0, 1, 160)] * 2), -1).reshape(-1, 2))
    x += rng.uniform(-1e-3, 1e-3, x.shape)
    vol, h = np.full(len(x), 1 / len(x)), 1.4 / 160
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(2)
        two = _engine_arrays(x, vol, h)
        assert two[4].size >= jit.PARALLEL_WORK          # the threaded compilation ran
        numba.set_num_threads(1)
        one = _engine_arrays(x, vol, h)
    finally:
        numba.set_num_threads(before)
    monkeypatch.setattr(jit, "PARALLEL_WORK", float("inf"))
    serial = _engine_arrays(x, vol, h)
    for a, b, c in zip(two, one, serial):
        assert a.dtype == b.dtype == c.dtype
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, c)


def test_import_compiles_nothing():
    """Importing sphverify's modules leaves every numba function of the package uncompiled (they
    compile, or load from the cache, on their first call). ``import sphverify`` alone loads
    none of them (its public names are lazy), so the modules are imported by name."""
    code = (
        "import sys, numba, numpy as np, sphverify\n"
        "import sphverify.study, sphverify.cli, sphverify.check, sphverify.references.fem\n"
        "from numba.core.registry import CPUDispatcher\n"
        "from numba.np.ufunc.dufunc import DUFunc\n"
        "found = []\n"
        "for name, mod in list(sys.modules.items()):\n"
        "    if not name.startswith('sphverify'):\n"
        "        continue\n"
        "    for v in vars(mod).values():\n"
        "        for d in (v if isinstance(v, tuple) else (v,)):\n"
        "            if isinstance(d, CPUDispatcher):\n"
        "                found.append(len(d.signatures))\n"
        "            if isinstance(d, (DUFunc, np.ufunc)):   # built (compiled) at import\n"
        "                found.append(1)\n"
        "print(len(found), sum(found))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    n_functions, n_compiled = map(int, out.stdout.split())
    assert n_functions >= 10 and n_compiled == 0


def test_compiled_shape_array_api():
    k = get_kernel("wendland-c2")
    q = np.linspace(0.0, 2.5, 12).reshape(3, 4)
    assert k.w(q).shape == (3, 4) and k.w(q)[-1, -1] == 0.0
    assert isinstance(k.w(0.5), np.floating)
    assert k.w(0.5) == k.w(np.array([0.5]))[0] == (1 - 0.25) ** 4 * 2.0
    assert k.shape(1)[0](0.0) == 1.0 and k.shape(2)[0](0.0) == 1.0


@pytest.mark.parametrize("count", [1, 2, 3, 5])
def test_matvecs_are_matvec_bit_for_bit(count):
    """Block.matvecs (up to three products per pass over the pairs, as Assembled.apply uses it)
    gives exactly Block.matvec of each array, threaded or not."""
    rng = np.random.default_rng(count)
    x = rng.uniform(size=(30_000, 2))
    b = operators.block(x, x, np.full(len(x), 1 / len(x)), get_kernel("wendland-c2"), 0.006)
    assert count * b.pairs.n_pairs >= jit.PARALLEL_WORK
    data = [rng.normal(size=b.pairs.n_pairs) for _ in range(count)]
    v = rng.normal(size=len(x))
    got = b.matvecs(data, v)
    assert len(got) == count
    for d, g in zip(data, got):
        np.testing.assert_array_equal(g, b.matvec(d, v))


def test_threaded_and_serial_compilations_are_cached_apart(tmp_path):
    """numba's disk cache keys a function by name and line: the serial copy of a loop has its
    own name, so it is compiled serially instead of loading the threaded machine code (which a
    shared name would give it whenever the threaded one was cached first)."""
    code = ("import numpy as np\n"
            "from sphverify.operators import pairs as op\n"
            "ip, d = np.array([0, 1]), np.ones(1)\n"
            "op._csr_rowsum[0](ip, d, d)\n"
            "op._csr_rowsum[1](ip, d, d)\n"
            "print(sum(op._csr_rowsum[1].stats.cache_hits.values()))\n")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         check=True)
    assert out.stdout.split() == ["0"]
    names = sorted(p.name.split("-")[0] for p in tmp_path.rglob("*_csr_rowsum*.nbi"))
    assert names == ["pairs._csr_rowsum_py", "pairs._csr_rowsum_py_serial"]


def test_a_product_coefficient_is_numpys_product_in_every_pass():
    """A coefficient kept as its two factors (pairs.Product: the gradient's f x_ij,k, the Morris
    Laplacian's -2 f) stores to numpy's products bit for bit, for an array and for a number,
    on the threaded path; and every pass over the pairs gives, on the factors, the very numbers
    it gives on the stored product; numpy arithmetic on it (a form's, a plugin's) gives arrays."""
    rng = np.random.default_rng(3)
    x = rng.uniform(size=(20_000, 2))
    b = operators.block(x, x, np.full(len(x), 1 / len(x)), get_kernel("cubic"), 0.008)
    assert b.pairs.n_pairs >= jit.PARALLEL_WORK
    strided = rng.normal(size=(b.pairs.n_pairs, 2))[:, 0]
    cases = [(Product.of(b.f, b.dx[:, 1]), b.f * b.dx[:, 1]),
             (Product.of(b.f, -2.0), -2.0 * b.f), (Product.of(b.w, strided), b.w * strided)]
    v, weights = rng.normal(size=len(x)), rng.normal(size=(len(x), 3))
    for lazy, stored in cases:
        np.testing.assert_array_equal(dense(lazy), stored)
        np.testing.assert_array_equal(np.asarray(lazy), stored)
        for got, want in ((-lazy, -stored), (lazy * v[0], stored * v[0]),
                          (1.0 - lazy, 1.0 - stored), (np.abs(lazy), np.abs(stored))):
            assert isinstance(got, np.ndarray)      # arithmetic stores: a form may compute
            np.testing.assert_array_equal(got, want)
        for twin in (lazy, stored):
            assert isinstance(b.rowsum(twin), np.ndarray)
        pairs_of = [lambda c: b.rowsum(c), lambda c: b.matvec(c, v),
                    lambda c: b.absmatvec(c, v), lambda c: b.moments(c, 1),
                    lambda c: b.moments(c, 2), lambda c: b.rowcombine(weights, [c, b.w, c]),
                    lambda c: b.matrix(c) @ v]
        for run in pairs_of:
            np.testing.assert_array_equal(run(lazy), run(stored))
        for got, want in zip(b.matvecs([lazy, b.w, lazy, lazy], v),
                             b.matvecs([stored, b.w, stored, stored], v)):
            np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_the_direction_tensor_is_numpys_formula(dim):
    """Block.direction_tensor (the Cleary Laplacian's weights, one compiled pass) gives numpy's
    (c f / r^2) dx_a dx_b bit for bit, the self pair divided by 1, on the threaded path."""
    rng = np.random.default_rng(dim)
    x = rng.uniform(size=({1: 20_000, 2: 20_000, 3: 6_000}[dim], dim))
    h = {1: 0.0006, 2: 0.008, 3: 0.06}[dim]
    b = operators.block(x, x, np.full(len(x), 1 / len(x)), get_kernel("cubic"), h)
    assert b.pairs.n_pairs >= jit.PARALLEL_WORK
    r2 = sum(b.dx[:, a] * b.dx[:, a] for a in range(dim))
    g = -8.0 * b.f / np.where(r2 > 0, r2, 1.0)
    want = np.stack([np.stack([g * b.dx[:, a] * b.dx[:, c] for c in range(dim)])
                     for a in range(dim)])
    np.testing.assert_array_equal(b.direction_tensor(-8.0), want)


def test_a_one_thread_process_warms_up_the_serial_loops_alone():
    """A process-pool worker (numba on one thread) never runs a threaded loop (``jit.pick``),
    so warming up loads or compiles none: they take ~2.5x as long to compile."""
    import subprocess
    import sys

    code = ("import numba; numba.set_num_threads(1)\n"
            "from sphverify import neighbors, study\n"
            "from sphverify.operators import pairs\n"
            "study.warm_up(reverse=True)\n"
            "loops = [neighbors._walk, pairs._csr_matvec, pairs._csr_moments, pairs._product]\n"
            "print([len(t.signatures) for t, _ in loops], [len(s.signatures) for _, s in loops])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    threaded, serial = out.stdout.strip().split("] [")
    assert set(threaded.strip("[").split(", ")) == {"0"}
    assert "0" not in serial.strip("]").split(", ")


def test_a_memo_of_the_round_off_bound_gives_its_numbers_and_no_others():
    """Assembled.bound with a memo (kept across the treatments that share an operator) reuses a
    block's sums only for the same error values: the same bits as without it, and new sums, not
    the remembered ones, when a block's values change."""
    from sphverify.operators import Assembled, Entry

    rng = np.random.default_rng(7)
    x = rng.uniform(size=(2000, 2))
    kernel = get_kernel("wendland-c2")
    blocks = [operators.block(x, y, np.full(len(y), 1 / len(y)), kernel, 0.05)
              for y in (x, x + [1.0, 0.0])]
    entry = Entry([Product.of(b.f, -2.0) for b in blocks], rng.normal(size=len(x)))
    op = Assembled([[entry]], blocks)
    own = rng.uniform(size=len(x))
    memo: dict = {}
    first = [rng.uniform(size=len(x)) for _ in blocks]
    np.testing.assert_array_equal(op.bound(first, own, memo), op.bound(first, own))
    changed = [first[0], 2.0 * first[1]]
    np.testing.assert_array_equal(op.bound(changed, own, memo), op.bound(changed, own))
    assert not np.array_equal(op.bound(changed, own), op.bound(first, own))


def test_the_band_pairs_are_the_pairs_of_the_band_targets_in_order():
    from sphverify.boundary.smoothness import _band_pairs

    rng = np.random.default_rng(3)
    x = rng.uniform(size=(500, 2))
    b = operators.block(x, x, np.full(len(x), 1 / len(x)), get_kernel("cubic"), 0.05)
    band = rng.uniform(size=len(x)) < 0.3
    pos, targets = _band_pairs(b.pairs.indptr, band)
    np.testing.assert_array_equal(pos, np.flatnonzero(band[b.pairs.rows]))
    np.testing.assert_array_equal(targets, b.pairs.rows[pos])


@pytest.mark.skipif(__import__("platform").libc_ver()[0] != "glibc", reason="glibc's allocator")
def test_a_serial_run_keeps_freed_memory_for_its_next_array():
    """The per-pair tables of a case are tens to hundreds of MB: glibc gave each a fresh mmap
    and took it back on free, so every allocation page-faulted its memory in again. A serial
    run's process keeps it (as the workers do, by their environment)."""
    code = """
import resource, numpy as np
from sphverify.allocator import keep_freed_memory
def faults():
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
def again():
    a = np.ones(25_000_000); del a              # 200 MB
    f = faults()
    for _ in range(5):
        a = np.ones(25_000_000); del a
    return (faults() - f) / 5
before = again()
keep_freed_memory()
again()
print(before, again())
"""
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    env.pop("GLIBC_TUNABLES", None)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         check=True).stdout.split()
    before, after = map(float, out)
    assert before > 100 and after < 10, (before, after)
