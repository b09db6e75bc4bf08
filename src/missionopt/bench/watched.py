"""Bench runs in worker processes that are killed when a run passes its watchdog cap.

Each worker is a spawned process serving one run at a time over a pipe. When a run's solver
starts, the worker reports its cap (:func:`missionopt.watchdog.cap` of the solver's budget)
and itself stops the solver at that cap. From then on the run as a whole (the paths planned
after allocation too) may take the cap of its whole budget, the larger of the two; a worker
still busy :data:`~missionopt.watchdog.KILL_AFTER` seconds past it (a solver stuck in native
code) is killed, its run recorded by ``overrun(spec, seconds)``, and a fresh worker takes the
next run. A worker that dies is replaced and its run retried, at most ``retries`` times,
then recorded by ``lost(spec, n)``. Leaving early (Ctrl-C, SIGTERM, the consumer stopping)
kills every worker at once: the runs in flight are dropped, never written.
"""

from __future__ import annotations

import multiprocessing
import os
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from multiprocessing.connection import Connection, wait
from typing import Any

from ..parallel import _start_worker, child_environment, main_module_hidden, signals_deferred
from ..watchdog import KILL_AFTER, cap, on_start

PREPARE = 120.0  # s a run may take before its solver starts (imports, the leg table)
_STOP_GRACE = 1.0  # s a terminated worker gets before it is killed


def _serve(conn: Connection, parent: int, execute: Callable[[Any], Any]) -> None:
    _start_worker(parent, None, ())
    on_start(lambda limit: conn.send(("start", limit)))
    while True:
        try:
            spec = conn.recv()
        except (EOFError, OSError):
            return
        conn.send(("row", execute(spec)))


class _Worker:
    def __init__(self, execute: Callable[[Any], Any]) -> None:
        context = multiprocessing.get_context("spawn")
        self.conn, child = context.Pipe()
        with child_environment(), main_module_hidden(), signals_deferred():
            self.process = context.Process(target=_serve, args=(child, os.getpid(), execute),
                                           daemon=True, name="missionopt-bench-worker")
            self.process.start()
        child.close()
        self.spec: Any = None
        self.started = self.deadline = 0.0

    def assign(self, spec: Any) -> None:
        self.spec = spec
        self.started = time.monotonic()
        self.deadline = self.started + PREPARE + cap(spec.time_limit) + KILL_AFTER
        self.conn.send(spec)

    def stop(self) -> None:
        self.conn.close()
        if self.process.is_alive():
            self.process.terminate()
            self.process.join(_STOP_GRACE)
            if self.process.is_alive():
                self.process.kill()
        self.process.join()


def run_watched(specs: Sequence[Any], jobs: int, execute: Callable[[Any], Any],
                overrun: Callable[[Any, float], Any], lost: Callable[[Any, int], Any],
                retries: int) -> Iterator[Any]:
    """The rows of ``specs`` (objects with ``key`` and ``time_limit``) in completion order,
    run by ``execute`` on ``jobs`` watched workers."""
    pending = deque(specs)
    attempts: dict[Any, int] = {}
    workers: list[_Worker] = []
    try:
        while pending or any(w.spec is not None for w in workers):
            for worker in workers:
                if worker.spec is None and pending:
                    worker.assign(pending.popleft())
            while pending and len(workers) < jobs:
                workers.append(_Worker(execute))
                workers[-1].assign(pending.popleft())
            busy = [w for w in workers if w.spec is not None]
            timeout = max(0.0, min(w.deadline for w in busy) - time.monotonic())
            ready = wait([w.conn for w in busy], timeout)
            for worker in busy:
                spec = worker.spec
                if worker.conn in ready:
                    try:
                        kind, value = worker.conn.recv()
                    except (EOFError, OSError):  # the worker died
                        worker.stop()
                        workers.remove(worker)
                        attempts[spec.key] = attempts.get(spec.key, 0) + 1
                        if attempts[spec.key] > retries:
                            yield lost(spec, attempts[spec.key])
                        else:
                            pending.appendleft(spec)
                        continue
                    if kind == "start":  # the rest of the run, not the solver alone
                        worker.deadline = (time.monotonic() + max(value, cap(spec.time_limit))
                                           + KILL_AFTER)
                    else:
                        worker.spec = None
                        yield value
                elif time.monotonic() >= worker.deadline:
                    worker.stop()
                    workers.remove(worker)
                    yield overrun(spec, time.monotonic() - worker.started)
    finally:
        for worker in workers:
            worker.stop()
