"""Tasks admitted to a process pool while their memory fits: no more tasks run at once than fit
in ``--max-memory`` together, each charged its own estimate (``budget.estimate``).

Charging every worker the run's largest task instead ran the whole default suite on one of the
two workers: one task (catalogue-annulus, wendland-c6, h = 0.05) is estimated at 5.3 GiB, and two
of it do not fit in 8 GiB, though it fits beside any other task of the suite but one.
"""

from __future__ import annotations

import bisect
import math
import threading
from concurrent.futures import Future

__all__ = ["Admission"]


class Admission:
    """``admit(task, work) -> Future``: the task is given to ``submit`` (an executor's submit)
    as soon as it fits -- at most ``slots`` tasks running, and their ``size(task)`` bytes within
    ``limit`` together; a task alone always fits, so one larger than the limit runs by itself.
    Of the waiting tasks the one of most ``work`` that fits starts first, in the order they
    were admitted among equals; a task admitted without ``work`` goes before every task with
    one. Longest first over everything waiting: a scene's companion measurements, admitted
    while other scenes' shorter cases still wait, start before those (the run's length is
    that of its longest chain of tasks). The future admit returns ends as the task's does."""

    def __init__(self, submit, size, limit: float, slots: int):
        self._submit, self._size, self._limit, self._slots = submit, size, limit, slots
        self._lock = threading.Lock()
        self._held, self._running = 0.0, 0
        self._waiting: list[tuple[tuple[float, int], dict, float, Future]] = []
        self._admitted = 0

    def __call__(self, task: dict, work: float = math.inf) -> Future:
        outer: Future = Future()
        with self._lock:
            self._admitted += 1
            bisect.insort(self._waiting, ((-work, self._admitted), task,
                                          float(self._size(task)), outer),
                          key=lambda item: item[0])
        self._start()
        return outer

    def _fits(self, size: float) -> bool:
        return self._running == 0 or (self._running < self._slots
                                      and self._held + size <= self._limit)

    def _start(self) -> None:
        """Start every waiting task that fits, in order (called as tasks are admitted and end,
        the latter on the executor's thread)."""
        with self._lock:
            chosen, waiting = [], []
            for item in self._waiting:
                fits = self._fits(item[2])
                (chosen if fits else waiting).append(item)
                if fits:
                    self._held += item[2]
                    self._running += 1
            self._waiting = waiting
        for _, task, size, outer in chosen:
            try:
                inner = self._submit(task)
            except BaseException as e:      # a broken or stopped pool: the run's error
                self._release(size)
                outer.set_exception(e)
                continue
            inner.add_done_callback(lambda done, size=size, outer=outer:
                                    self._finished(done, size, outer))

    def _release(self, size: float) -> None:
        with self._lock:
            self._held -= size
            self._running -= 1

    def _finished(self, inner: Future, size: float, outer: Future) -> None:
        self._release(size)
        if inner.cancelled():
            outer.cancel()
        elif inner.exception() is not None:
            outer.set_exception(inner.exception())
        else:
            outer.set_result(inner.result())
        self._start()
