"""A run on an executor (sphverify.study.sweep): each scene's rounds (cases, companions, map) start
as soon as that scene's cases are in, not when every scene's are; each task names the code of the
run, and a worker with other code refuses it."""

from __future__ import annotations

import queue
import threading
from concurrent.futures import Executor, Future

import pandas as pd
import pytest
import tomllib
from cli_scenes import TINY

import sphverify as sv
from sphverify.study import TIMINGS


def _scene(name: str) -> sv.Scene:
    return sv.scene_from_dict(tomllib.loads(TINY) | {"name": name})


class _HoldingBack(Executor):
    """One worker thread that runs the tasks in the order they come, except scene "b"'s cases:
    those wait until a companion measurement has been submitted -- or, if none comes, until the
    queue has been empty for ``patience`` seconds (as it is behind a barrier between rounds).
    ``first_b_after_companion`` says which happened."""

    def __init__(self, patience: float = 5.0):
        self.tasks: queue.Queue = queue.Queue()
        self.held: list = []
        self.companion_submitted = threading.Event()
        self.first_b_after_companion = None
        self.patience = patience
        self.stopped = threading.Event()
        threading.Thread(target=self._loop, daemon=True).start()

    def shutdown(self, wait=True, *, cancel_futures=False):
        self.stopped.set()

    def submit(self, fn, *args, **kwargs):
        task = args[0]
        if task.get("role") == "companion":
            self.companion_submitted.set()
        future = Future()
        self.tasks.put((future, fn, args))
        return future

    def _loop(self) -> None:
        while not self.stopped.is_set():
            if self.held and self.companion_submitted.is_set():
                item = self.held.pop(0)
            else:
                try:
                    item = self.tasks.get(timeout=self.patience)
                except queue.Empty:
                    if not self.held:
                        continue
                    item = self.held.pop(0)
                else:
                    task = item[2][0]
                    if (task["scene"]["name"] == "b" and task.get("role", "main") == "main"
                            and not self.companion_submitted.is_set() and item not in self.held):
                        self.held.append(item)
                        continue
            future, fn, args = item
            if args[0]["scene"]["name"] == "b" and self.first_b_after_companion is None:
                self.first_b_after_companion = self.companion_submitted.is_set()
            try:
                future.set_result(fn(*args))
            except BaseException as e:
                future.set_exception(e)


def test_a_scene_s_companions_start_while_another_scene_s_cases_wait():
    """Scene a's flat case (truncated interpolation) needs a companion; scene b's cases are held
    back until one is submitted. With a barrier after the cases of every scene none would be,
    and b would run only after the executor had sat idle."""
    scenes = [_scene("a"), _scene("b")]
    holding = _HoldingBack()
    study = sv.run(scenes, executor=holding)
    holding.shutdown()
    assert holding.first_b_after_companion is True
    serial = sv.run(scenes)
    strip = [c for c in TIMINGS if c in study.results]
    pd.testing.assert_frame_equal(study.results.drop(columns=strip),
                                  serial.results.drop(columns=strip))
    pd.testing.assert_frame_equal(study.orders, serial.orders)


def test_the_rows_come_out_cases_first_then_companions_by_scene_name():
    """The row order a barrier per round gave: every scene's cases in task order, then the
    companions by scene name (b's before c's, though c is listed first)."""
    study = sv.run([_scene("c"), _scene("b")])
    roles = list(study.results.role)
    n_main = roles.count("main")
    assert roles[:n_main] == ["main"] * n_main and set(roles[n_main:]) == {"companion"}
    assert list(study.results.scene[:n_main].drop_duplicates()) == ["c", "b"]
    assert list(study.results.scene[n_main:].drop_duplicates()) == ["b", "c"]


def test_a_scene_s_map_is_chosen_without_its_companions():
    """The map's cases are the band cases that are not consistent (on a fixed-ratio path): a
    companion turns a flat case into saturated or inconsistent, never into consistent, so the
    map starts beside the companions. TINY's companion changes a band verdict (truncated
    interpolation, flat -> inconsistent) and the map's tasks stay the same."""
    from sphverify import analysis, twoscale
    from sphverify.kernels import get_kernel

    d = tomllib.loads(TINY)
    d["study"]["two_scale"] = True
    scene = sv.scene_from_dict(d)
    results = sv.run(scene).results
    cases, measured = results[results.role == "main"], results[results.role != "map"]
    before, after = analysis.orders_table(cases), analysis.orders_table(measured)
    assert (before.verdict != after.verdict).any()
    support = get_kernel(scene.kernels[0]).support
    tasks = twoscale.map_tasks(scene, cases, before, support)
    assert tasks and tasks == twoscale.map_tasks(scene, measured, after, support)
    assert (results.role == "map").sum() > 0
    # a cell whose memory estimate exceeds the run's limit is not measured, the others are
    from sphverify import budget

    sizes = sorted(budget.estimate(scene, t).bytes for t in tasks)
    within = twoscale.map_tasks(scene, cases, before, support, max_memory=sizes[-1] * 0.999)
    assert 0 < len(within) < len(tasks) and all(t in tasks for t in within)
    assert all(budget.estimate(scene, t).bytes <= sizes[-1] * 0.999 for t in within)


class _Recording(Executor):
    """Runs each task here at once and keeps what it was given."""

    def __init__(self):
        self.tasks: list[dict] = []

    def submit(self, fn, *args, **kwargs):
        self.tasks.append(args[0])
        future = Future()
        future.set_result(fn(*args))
        return future


def test_every_task_names_the_code_of_the_run():
    from sphverify.provenance import code_hash

    recording = _Recording()
    study = sv.run(_scene("a"), executor=recording)
    assert recording.tasks and {t["code"] for t in recording.tasks} == {code_hash()}
    assert set(study.results.code) == {code_hash()}


def test_a_worker_with_other_code_refuses_the_task():
    """A worker whose package files differ from the run's (edited during the run, or another
    copy on a cluster) would label another code's numbers with its hash, or keep them in the
    task cache under the run's."""
    from sphverify.study.sweep import RunError, _run_one

    task = {"kind": "reference", "problem": {}, "code": "0.0.0+000000000000"}
    with pytest.raises(RunError, match="other code"):
        _run_one(task)
