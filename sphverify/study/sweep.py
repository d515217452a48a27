"""A run: the rounds of tasks on an executor (serial, a process pool, a Dask client), each task's
rows taken from the task cache or computed and kept as soon as they finish, then orders and
verdicts; the process pool stopped on every way out.
"""

from __future__ import annotations

import contextlib
import json
import math
import multiprocessing
import os
import signal
import threading
import time
from concurrent.futures import FIRST_COMPLETED, Executor, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from dataclasses import field as default
from pathlib import Path

import numpy as np
import pandas as pd
from threadpoolctl import threadpool_limits

from .. import allocator, analysis, budget, cachedir, plugins, taskcache, twoscale
from ..geometry import make_domain
from ..kernels import get_kernel
from ..paths import sweep
from ..provenance import code_hash, scene_hash
from ..scene import Scene, check_distinct
from .admission import Admission
from .measure import _one_thread, run_task, warm_up
from .rounds import companion_tasks, tasks


class RunError(RuntimeError):
    """A run that could not finish (a worker process died); one line."""


@dataclass
class Study:
    """What a run gives: one row per case and level, and one per case, region and norm; for
    scenes that ask (``[study] stability``), one per operator spectrum and per heat run."""

    scene_names: list[str]
    results: pd.DataFrame
    orders: pd.DataFrame
    n_tasks: int = 0       # the tasks of the run, all rounds
    reused: int = 0        # of which taken from the task cache
    stability: pd.DataFrame = default(default_factory=pd.DataFrame)
    heat: pd.DataFrame = default(default_factory=pd.DataFrame)


def _watch_parent(parent: int, vtu: str | None) -> None:
    """A worker's watch: exit as soon as the process that started it is gone (killed with -9,
    it can shut nothing down), instead of computing on for nobody; first remove the temporary
    folders of dead runs beside the VTU folder (paths.sweep: the parent's staging folder)."""
    while os.getppid() == parent:
        time.sleep(0.5)
    if vtu is not None:
        sweep(Path(vtu).resolve().parent)
    os._exit(1)


def _worker_start(parent: int, vtu: str | None, started) -> None:
    """A worker's start: the code it runs named (``code_hash``, of the files as they are now,
    not when its first task comes), Ctrl-C left to the parent, the parent watched, numba on one
    thread and warmed up -- the odd-numbered workers (``started``, a shared count) in reverse
    order, so that on an empty cache two workers compile the loops once between them, not
    twice."""
    code_hash()
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # started with it blocked: _sigint_blocked
    threading.Thread(target=_watch_parent, args=(parent, vtu), daemon=True).start()
    with started.get_lock():
        index = started.value
        started.value += 1
    _one_thread(reverse=index % 2 == 1)


@contextlib.contextmanager
def _sigint_blocked():
    """Ctrl-C blocked in the parent's main thread while it starts workers: they inherit the
    mask, so Ctrl-C (which reaches every process of the terminal's group) never reaches a
    worker before ``_worker_start`` ignores it, and only the parent handles it. A Ctrl-C that
    arrives meanwhile is not lost: another thread takes it, or it stays pending until the mask
    is restored, and Python raises KeyboardInterrupt in the main thread either way. (Ignoring
    it here instead, for the workers to inherit that, dropped such a Ctrl-C: the pool's other
    threads took it and ignored it, and the run went on to the end.)"""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)


def _stop(pool: ProcessPoolExecutor) -> None:
    """Cancel the cases not started and end the workers now (a running case is abandoned).
    ProcessPoolExecutor has no public handle on its workers before Python 3.14
    (``terminate_workers``); its process table is the one there is."""
    workers = list((pool._processes or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in workers:
        p.terminate()
    for p in workers:
        p.join()


def preflight(scenes: list[Scene], executor: str | Executor = "serial",
              max_memory: int | None = None) -> tuple[int, int]:
    """What a run checks before anything runs — distinct scene names, every task within
    ``max_memory`` bytes (default: budget.default_max_memory()) — each refusal one SceneError
    line; returns (workers, the memory limit): a process pool has a worker per core, and runs
    as many tasks at once as fit in the limit together (``admission``)."""
    check_distinct(scenes)
    limit = budget.limit(max_memory)
    budget.check(scenes, limit)
    return ((os.cpu_count() or 1) if executor == "processes" else 1), limit


class _Deferred:
    """A serial run's future: the task runs here when its result is first asked for (in task
    order: ``work`` is not used)."""

    def __init__(self, task: dict, work: float = math.inf):
        self._task, self._result = task, None

    def result(self):
        if self._task is not None:
            self._result, self._task = _run_one(self._task), None
        return self._result


def _gathered(futures: list, done) -> list:
    """The results of ``futures`` in their order; ``done(i, result)`` as each one finishes (so
    that a finished task is kept at once); a serial run's (:class:`_Deferred`) one by one."""
    out: list = [None] * len(futures)
    if all(isinstance(f, _Deferred) for f in futures):
        for i, f in enumerate(futures):
            out[i] = f.result()
            done(i, out[i])
        return out
    index = {f: i for i, f in enumerate(futures)}
    pending = set(futures)
    while pending:
        finished, pending = wait(pending, return_when=FIRST_COMPLETED)
        for f in sorted(finished, key=index.__getitem__):
            out[index[f]] = f.result()
            done(index[f], out[index[f]])
    return out


def _work(scene: Scene, task: dict, volume: float) -> float:
    """A measurement task's cost, relative: its neighbour pairs -- the targets at its spacing in
    the bounding box's ``volume``, the sources at the particles' or the Gauss nodes' density
    within a support -- times its cases. A round lasts at least as long as its longest task, so
    the longest start first."""
    d = scene.dim
    level = scene.levels[task["resolution"]]
    eps = level.eps * task.get("eps_factor", 1.0)
    per_h = task.get("quadrature") or scene.quadrature
    density = eps**-d if task["level"] == "discrete" else (5**d + 3**d) * (per_h / level.h)**d
    cases = (len(task.get("treatments") or scene.treatments)
             * len(task.get("operators") or scene.operators))
    return volume / eps**d * get_kernel(task["kernel"]).support(level.h)**d * density * cases


def _problems(scenes: list[Scene]) -> list[dict]:
    """The FEM problems of the scenes, each once: their reference fields and heat problems."""
    found = {}
    for sc in scenes:
        for problem in (sc.field.get("problem"), sc.heat):
            if problem is not None:
                found.setdefault(json.dumps(problem, sort_keys=True, default=str), problem)
    return list(found.values())


class _Spectra:
    """The operator spectra and heat runs of the scenes that ask (``[study] stability``): one
    task per kernel and level, submitted before the measurement rounds (they need none of them,
    and one of them can be the longest task of a run), taken at the end. A finished task's rows
    are kept in the task cache like a measurement's, tagged by their table."""

    def __init__(self, scenes: list[Scene], cache: Path | None, version):
        from .. import stability  # it imports this package

        names = plugins.given()
        self.scenes = {sc.name: sc for sc in scenes}
        self.todo = [t | {"kind": "stability", "plugins": names}
                     for sc in scenes for t in stability.tasks(sc)]
        self.cache = cache
        self.keys = [None if cache is None else
                     taskcache.key(self.scenes[t["scene"]["name"]], t, version) for t in self.todo]
        self.rows = [None if k is None else taskcache.load(cache, k) for k in self.keys]
        self.missing = [i for i, r in enumerate(self.rows) if r is None]
        self.futures = {}

    def start(self, submit) -> None:
        """Give the tasks not in the cache to the executor, the largest first."""
        order = sorted(self.missing, key=self._size, reverse=True)
        self.futures = {i: submit(self.todo[i]) for i in order}

    def _scene(self, i: int) -> Scene:
        return self.scenes[self.todo[i]["scene"]["name"]]

    def _size(self, i: int) -> float:
        """The particles of a task's level, relative: the largest spectrum first."""
        sc = self._scene(i)
        return sc.levels[self.todo[i]["resolution"]].eps ** -sc.dim

    def tables(self) -> tuple[pd.DataFrame, pd.DataFrame]:
        """The (stability, heat) tables, in task order."""
        from .. import stability

        def kept(j: int, got) -> None:
            i = self.missing[j]
            if self.keys[i] is not None:
                taskcache.store(self.cache, self.keys[i],
                                [r | {"table": "spectrum"} for r in got[0]]
                                + [r | {"table": "heat"} for r in got[1]])

        done = _gathered([self.futures[i] for i in self.missing], kept)
        out = []
        for i, rows in enumerate(self.rows):
            if rows is None:
                out.append(done[self.missing.index(i)])
                continue
            name = {"scene": self._scene(i).name}      # reused for a renamed scene
            out.append(tuple([{k: v for k, v in r.items() if k != "table"} | name
                              for r in rows if r["table"] == table]
                             for table in ("spectrum", "heat")))
        return stability.tables(out)


def _run_one(task: dict):
    """What a worker runs: a stability task (``"kind": "stability"``: sphverify.stability's
    spectra and heat runs of one level), a FEM reference to solve into the cache (``"kind":
    "reference"``, its ``problem``) or a measurement task (:func:`run_task`).

    BLAS and LAPACK run on one thread, in every executor. Same scene, same numbers: a threaded
    dot product sums in an order that depends on the thread count, and the FEM references'
    conjugate gradients then stop at a different iterate (measured: poisson-disc's errors moved
    by 1e-7 of themselves, its reference-error estimate by 4e-5, between one and two threads).
    And speed: with two BLAS threads in each of two workers, a stability task (dense
    eigenvalues, LU factors) took 98.6 s beside another busy process against 51.6 s on one
    thread (hard-curved-wall, finest level).

    A task names the code of the run that made it (``"code"``, the parent's ``code_hash``); a
    worker whose own differs refuses it: its rows would carry its hash, or be kept in the task
    cache under the run's, for numbers another code made."""
    if task.get("code", code_hash()) != code_hash():
        raise RunError(f"a worker runs other code ({code_hash()}) than the run "
                       f"({task['code']}): the package's files changed while it ran, or the "
                       "worker has another copy of them; run again")
    with threadpool_limits(1):
        if task.get("kind") == "reference":
            from ..references.fem import ReferenceProblem, solve_reference

            solve_reference(ReferenceProblem.from_dict(task["problem"]))
            return None
        if task.get("kind") == "stability":
            from .. import stability  # it imports this package

            plugins.load(task.get("plugins", ()))
            return stability.run_task(task)
        return run_task(task)


def _executor_of(executor):
    """A ``distributed.Client`` stands for its executor (``Client.get_executor()``), once the
    plugin modules given to this process are on its workers."""
    if not isinstance(executor, (str, Executor)) and hasattr(executor, "get_executor"):
        from ..executors import share_plugins

        share_plugins(executor)
        return executor.get_executor()
    return executor


@contextlib.contextmanager
def _worker_environment():
    """:data:`allocator.WORKER_ENVIRONMENT` in os.environ while the block runs (spawned workers
    start from it), the previous values back afterwards."""
    added = {k: v for k, v in allocator.WORKER_ENVIRONMENT.items() if k not in os.environ}
    os.environ.update(added)
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


@contextlib.contextmanager
def _mapper(executor: str | Executor, workers: int, vtu: str | None, size=None,
            limit: float = math.inf):
    """A function ``submit(task, work)`` -> the task's future on ``executor`` (:func:`_gathered`
    takes the results; a serial run's tasks run there, one by one). A process pool runs as many
    tasks at once as their ``size(task)`` bytes fit in ``limit`` together, the waiting one of
    most ``work`` first (``admission``); other executors take them as they come. It lives for the
    block (the study maps its rounds on it) and never outlives the run: on every way out -- an
    error, Ctrl-C, SIGTERM made an exception by the command line -- it is stopped before the
    exception goes on, and each worker exits by itself when its parent is gone. A worker that
    dies (killed, out of memory) is a RunError."""
    if executor == "serial":
        warm_up()
        allocator.keep_freed_memory()     # the workers' settings, in this process
        with allocator.no_huge_pages():
            yield _Deferred
        return
    code = {"code": code_hash()}       # each task names the code it is meant for (_run_one)
    if executor != "processes":
        yield lambda task, work=math.inf: executor.submit(_run_one, task | code)
        return
    # spawn, not fork: a forked child of a process that ran numba's OpenMP code aborts
    with _worker_environment():
        spawn = multiprocessing.get_context("spawn")
        pool = ProcessPoolExecutor(workers, mp_context=spawn, initializer=_worker_start,
                                   initargs=(os.getpid(), vtu, spawn.Value("i", 0)))

        def submit(task: dict, work: float = math.inf):
            with _sigint_blocked():
                return pool.submit(_run_one, task | code)

        try:
            yield submit if size is None else Admission(submit, size, limit, workers)
        except BrokenProcessPool:
            _stop(pool)
            raise RunError("a worker process died (killed, or out of memory): no results") \
                from None
        except BaseException:
            _stop(pool)
            raise
        pool.shutdown()


@dataclass
class _Batch:
    """Tasks given to a sweep at once: per task its cache key and rows (from the task cache, or
    once it is finished), and the futures of the tasks computed, by index."""

    todo: list[dict]
    keys: list
    rows: list
    futures: dict
    serial: int = 0

    def frame(self, scene: str | None = None) -> pd.DataFrame:
        """The rows in task order; of the tasks of ``scene`` alone when it is given."""
        return pd.DataFrame([r for t, rows in zip(self.todo, self.rows)
                             if scene is None or t["scene"]["name"] == scene for r in rows])


class _Sweep:
    """The tasks of one run: each task's rows taken from the task cache when they are there,
    computed otherwise (the longest first) and kept as soon as they are finished; progress
    reported as tasks end."""

    def __init__(self, scenes: list[Scene], submit, cache: Path | None, progress):
        self.scenes = {sc.name: sc for sc in scenes}
        self.submit, self.cache, self.progress = submit, cache, progress
        self.volumes = {sc.name: float(np.prod(np.subtract(geo.hi, geo.lo)))
                        for sc in scenes for geo in [make_domain(sc.domain)]}
        self.version = (taskcache.code_version(code_hash(), plugins.hashes())
                        if cache is not None else None)
        self.total = self.done = self.reused = 0
        self.left: dict[tuple[int, int], str] = {}    # the unfinished tasks' labels, in order
        self.batches = 0

    def label(self, task: dict) -> str:
        """A task as a progress line names it: scene, kernel, level, h (and role if not main)."""
        sc = self.scenes[task["scene"]["name"]]
        role = task.get("role", "main")
        return (f"{sc.name} {task['kernel']} {task['level']} h={sc.levels[task['resolution']].h:g}"
                + ("" if role == "main" else f" ({role})"))

    def cached(self, task: dict) -> bool:
        """Whether the rows of ``task`` are in the task cache."""
        k = self._key(task)
        return k is not None and taskcache.has(self.cache, k)

    def _key(self, task: dict) -> str | None:
        if self.cache is None or task.get("vtu"):
            return None
        return taskcache.key(self.scenes[task["scene"]["name"]], task, self.version)

    def _relabel(self, rows: list[dict], task: dict) -> list[dict]:
        """Rows reused for a scene whose name or description changed carry its current ones."""
        sc = self.scenes[task["scene"]["name"]]
        current = {"scene": sc.name, "scene_hash": scene_hash(task["scene"])}
        return [r | current for r in rows]

    def start(self, todo: list[dict]) -> _Batch:
        """Give ``todo`` to the executor: the rows of the tasks in the task cache taken from it,
        the others submitted, the longest first (:meth:`finish` takes their rows)."""
        names = plugins.given()
        todo = [t | {"plugins": names} for t in todo] if names else todo
        keys = [self._key(t) for t in todo]
        rows: list[list[dict] | None] = [None] * len(todo)
        for i, k in enumerate(keys):
            hit = taskcache.load(self.cache, k) if k is not None else None
            if hit is not None:
                rows[i] = self._relabel(hit, todo[i])
        missing = [i for i, r in enumerate(rows) if r is None]
        self.reused += len(todo) - len(missing)
        self.total += len(todo)
        self.done += len(todo) - len(missing)
        self.batches += 1
        batch = _Batch(todo, keys, rows, {}, self.batches)
        self.left.update({(batch.serial, i): self.label(todo[i]) for i in missing})
        self._report()
        work = {i: _work(self.scenes[todo[i]["scene"]["name"]], todo[i],
                         self.volumes[todo[i]["scene"]["name"]]) for i in missing}
        batch.futures = {i: self.submit(todo[i], work[i])
                         for i in sorted(missing, key=work.get, reverse=True)}
        return batch

    def finish(self, batch: _Batch, i: int, got: list[dict]) -> None:
        """Task ``i`` of ``batch`` has finished with the rows ``got``: keep them."""
        if batch.keys[i] is not None:
            taskcache.store(self.cache, batch.keys[i], got)
        batch.rows[i] = got
        self.done += 1
        self.left.pop((batch.serial, i))
        self._report()

    def _report(self) -> None:
        if self.progress is not None:
            self.progress(self.done, self.total, next(iter(self.left.values()), ""))


class _Rounds:
    """Each scene's rounds: its cases; then, as soon as they are in *for that scene*, the
    companion measurements its flat cases need (``rounds.companion_tasks``) together with its
    two-scale map (``twoscale.map_tasks``, whose cases no companion can change). A barrier
    per round across the run had left a worker idle behind the longest task of every round
    while other scenes' next rounds were ready. The rows come out as the barriers gave them:
    every case, then the companions by scene name (and kernel), then the maps in scene order."""

    def __init__(self, scenes: list[Scene], sweep_: _Sweep, limit: float | None = None):
        self.scenes, self.sweep, self.limit = scenes, sweep_, limit
        self.by_name = {sc.name: sc for sc in scenes}
        self.pending: dict = {}          # future -> (batch, index, scene name), submitted order
        self.left = {sc.name: 0 for sc in scenes}     # a scene's unfinished cases
        self.later: dict[str, tuple[_Batch, _Batch]] = {}

    def run(self, todo: list[dict]) -> tuple[pd.DataFrame, pd.DataFrame]:
        """All rounds of ``todo`` (the cases): (results, the orders of the cases and
        companions)."""
        self.main = self.sweep.start(todo)
        names = [t["scene"]["name"] for t in self.main.todo]
        for i, f in self.main.futures.items():
            self.pending[f] = (self.main, i, names[i])
            self.left[names[i]] += 1
        for sc in self.scenes:
            if self.left[sc.name] == 0:
                self._next(sc)
        while self.pending:
            for f in self._finished():
                batch, i, name = self.pending.pop(f)
                self.sweep.finish(batch, i, f.result())
                if batch is self.main:
                    self.left[name] -= 1
                    if self.left[name] == 0:
                        self._next(self.by_name[name])
        companions = [self.later[name][0] for name in sorted(self.later)]
        results = pd.concat([self.main.frame()] + [b.frame() for b in companions if b.todo],
                            ignore_index=True)
        orders = analysis.orders_table(results)
        maps = [self.later[sc.name][1] for sc in self.scenes]
        return pd.concat([results] + [b.frame() for b in maps if b.todo],
                         ignore_index=True), orders

    def _finished(self) -> list:
        """The pending futures that have finished, in the order they were submitted; of a
        serial run's (:class:`_Deferred`), the first in task order, run now."""
        futures = list(self.pending)
        if isinstance(futures[0], _Deferred):
            return [min(futures, key=lambda f: (self.pending[f][0].serial, self.pending[f][1]))]
        done, _ = wait(futures, return_when=FIRST_COMPLETED)
        return [f for f in futures if f in done]

    def _next(self, sc: Scene) -> None:
        """``sc``'s cases are in: start its companions and its map."""
        cases = self.main.frame(sc.name)
        orders = analysis.orders_table(cases)
        cells = (twoscale.map_tasks(sc, cases, orders, get_kernel(sc.kernels[0]).support,
                                    self.limit) if sc.two_scale else [])
        self.later[sc.name] = tuple(self.sweep.start(todo) for todo in
                                    (companion_tasks([sc], cases, orders, self.limit),
                                     cells))
        for batch in self.later[sc.name]:
            for i, f in batch.futures.items():
                self.pending[f] = (batch, i, sc.name)


def run(scene: Scene | list[Scene], executor: str | Executor = "serial",
        vtu: str | None = None, max_memory: int | None = None,
        cache: str | Path | bool | None = None, progress=None) -> Study:
    """Run one or more scenes: ``executor`` is "serial", "processes", any Executor or a
    ``distributed.Client`` (its ``get_executor()``); ``vtu``, a folder, also writes the
    particles with their operator values and errors (ParaView).

    ``cache``: True (the user's cache folder, :func:`sphverify.cachedir.tasks`) or a folder
    keeps each finished task's rows there and reuses them (:mod:`sphverify.taskcache`), so a
    killed sweep resumes where it stopped; None (the default) computes everything. Kernels,
    operators and treatments registered in Python rather than by a plugin module are not part
    of the cache key: use no cache while changing them. ``progress(done, total, at_hand)`` is
    called as tasks finish (``at_hand``: the first task not finished).

    Nothing runs unless ``preflight`` passes; the process pool runs no more tasks at once than
    fit in ``max_memory`` together, each charged its own estimate. The FEM references are solved
    first, each once; the cases of every scene are measured next, the longest task first; the
    flat ones that need a companion measurement to be told apart (a discretisation floor from
    an inconsistency) get it, beside the scene's two-scale map, as soon as that scene's cases
    are in (:class:`_Rounds`), and the verdicts are given on everything. The operator spectra
    (and heat runs) of the scenes that ask for them (sphverify.stability) depend on none of
    this: they are given to the workers right behind the references, and taken at the end."""
    code_hash()       # the code of this run: the files as they are when it starts
    scenes = scene if isinstance(scene, list) else [scene]
    executor = _executor_of(executor)
    workers, limit = preflight(scenes, executor, max_memory)
    folder = cachedir.tasks() if cache is True else Path(cache) if cache else None
    todo = [t for sc in scenes for t in tasks(sc, vtu)]
    by_name = {sc.name: sc for sc in scenes}

    def size(task: dict) -> float:
        """A measurement task's estimated peak; the references and spectra are not charged."""
        if task.get("kind") is not None:
            return 0.0
        return budget.estimate(by_name[task["scene"]["name"]], task).bytes

    with _mapper(executor, min(workers, len(todo)), vtu, size, limit) as submit:
        sweep_ = _Sweep(scenes, submit, folder, progress)
        spectra = _Spectra(scenes, folder, sweep_.version)
        # each FEM reference that a task to compute reads is solved once, on the workers, before
        # the tasks; the spectra go in behind them and fill the workers meanwhile
        busy = {t["scene"]["name"] for t in todo if not sweep_.cached(t)} | {
            spectra.todo[i]["scene"]["name"] for i in spectra.missing}
        solving = [submit({"kind": "reference", "problem": p})
                   for p in _problems([sc for sc in scenes if sc.name in busy])]
        spectra.start(submit)
        _gathered(solving, lambda i, result: None)
        results, orders = _Rounds(scenes, sweep_, limit).run(todo)
        spectra, heat = spectra.tables()
    provenance = results.groupby("scene")[["scene_hash", "code"]].first()
    orders = orders.join(provenance, on="scene")
    return Study([sc.name for sc in scenes], results, orders, sweep_.total, sweep_.reused,
                 spectra, heat)
