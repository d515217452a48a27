"""The run's admission: no more tasks at once than fit in the memory limit together, each
charged its own size; a task alone always runs."""

import threading
from concurrent.futures import ThreadPoolExecutor

import pytest

from sphverify.study.admission import Admission


class _Tasks:
    """Tasks that record the bytes running at once; a task with ``meet`` waits (at most 10 s)
    for another task with ``meet`` to run beside it."""

    def __init__(self):
        self.lock, self.held, self.most = threading.Lock(), 0, 0
        self.met = threading.Barrier(2, timeout=10)

    def __call__(self, task):
        with self.lock:
            self.held += task["bytes"]
            self.most = max(self.most, self.held)
        try:
            if task.get("meet"):
                self.met.wait()
            if task.get("fail"):
                raise ValueError("task failed")
            return task["id"]
        finally:
            with self.lock:
                self.held -= task["bytes"]


def _run(tasks, limit, slots=2):
    record = _Tasks()
    with ThreadPoolExecutor(slots) as pool:
        admit = Admission(lambda t: pool.submit(record, t), lambda t: t["bytes"], limit, slots)
        futures = [admit(t) for t in tasks]
        results = [f.result(timeout=30) for f in futures]
    return results, record.most


def test_tasks_that_fit_together_run_together():
    tasks = [{"id": i, "bytes": 3, "meet": True} for i in range(2)]
    assert _run(tasks, limit=6) == ([0, 1], 6)


def test_no_more_runs_at_once_than_fits():
    tasks = [{"id": i, "bytes": b} for i, b in enumerate([5, 4, 3, 2, 1, 5, 1])]
    results, most = _run(tasks, limit=6)
    assert results == list(range(7)) and most <= 6


def test_a_task_larger_than_the_limit_runs_alone():
    tasks = [{"id": 0, "bytes": 9}, {"id": 1, "bytes": 1}, {"id": 2, "bytes": 1}]
    results, most = _run(tasks, limit=6)
    assert results == [0, 1, 2] and most == 9


def test_a_task_that_fails_fails_its_future_and_the_rest_run():
    record = _Tasks()
    with ThreadPoolExecutor(2) as pool:
        admit = Admission(lambda t: pool.submit(record, t), lambda t: t["bytes"], 4, 2)
        bad, good = admit({"id": 0, "bytes": 3, "fail": True}), admit({"id": 1, "bytes": 3})
        with pytest.raises(ValueError, match="task failed"):
            bad.result(timeout=30)
        assert good.result(timeout=30) == 1


def test_the_waiting_task_of_most_work_starts_first():
    """One slot, busy: the tasks waiting behind it start by their work, the largest first, a
    task admitted without work before them all, and equals in the order they came."""
    started, release = [], threading.Event()

    def run(task):
        started.append(task["id"])
        if task["id"] == "busy":
            release.wait(10)
        return task["id"]

    with ThreadPoolExecutor(1) as pool:
        admit = Admission(lambda t: pool.submit(run, t), lambda t: 1, 10, 1)
        futures = [admit({"id": "busy"}, 5.0)]
        futures += [admit({"id": i}, w) for i, w in [(1, 1.0), (2, 3.0), (3, 2.0), (4, 3.0)]]
        futures.append(admit({"id": "now"}))
        release.set()
        [f.result(timeout=30) for f in futures]
    assert started == ["busy", "now", 2, 4, 3, 1]
