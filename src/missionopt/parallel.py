"""Process pools shared by the leg tables and the benchmark runner.

Workers never outlive their parent: each ignores SIGINT (Ctrl-C reaches the whole process
group, and the parent alone decides what stops), watches its parent's pid and exits within
:data:`PARENT_POLL` seconds of the parent's death (SIGKILL included); a pool left by an
exception (Ctrl-C, SIGTERM turned into an exception, an error) terminates its workers at once
instead of waiting for the runs in flight.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from typing import Any

# Spawned workers inherit these: BLAS and OpenMP on one thread per worker, and no warning
# from multiprocessing's resource tracker when a killed parent leaves its semaphores to it.
_CHILD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
              "PYTHONWARNINGS": "ignore::UserWarning:multiprocessing.resource_tracker"}
PARENT_POLL = 0.2  # s between a worker's checks that its parent is alive
_in_worker: list[bool] = []  # set in a pool worker: the pool's processes share the cores
_STOP_GRACE = 1.0  # s a terminated worker gets before it is killed


@contextlib.contextmanager
def child_environment() -> Iterator[None]:
    """Set :data:`_CHILD_ENV` (where the user has not) while workers are spawned."""
    saved = {name: os.environ.get(name) for name in _CHILD_ENV}
    for name, value in _CHILD_ENV.items():
        os.environ.setdefault(name, value)
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def _watch_parent(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(PARENT_POLL)
    os._exit(1)  # orphaned: nobody will read this worker's answer


def _start_worker(parent: int, initializer: Callable[..., Any] | None,
                  initargs: tuple[Any, ...]) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    _in_worker.append(True)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True,
                     name="missionopt-parent-watch").start()
    if initializer is not None:
        initializer(*initargs)


def usable_threads() -> int:
    """Threads a solver may start: one in a pool worker (the bench's and the leg tables'
    workers run one to a core), else the cores this process may use."""
    return 1 if _in_worker else len(os.sched_getaffinity(0))


@contextlib.contextmanager
def signals_deferred() -> Iterator[None]:
    """Hold SIGINT and SIGTERM back until the block ends, then act on them as usual.

    A worker being spawned is not yet known to the pool, so an interrupt then would leave it
    behind. SIGINT is also blocked in the signal mask, which spawn's exec passes on: a Ctrl-C
    while the worker is still importing cannot print a traceback there, and
    :func:`_start_worker` then ignores SIGINT for good.
    """
    if threading.current_thread() is not threading.main_thread():
        yield  # signal handlers run in the main thread only
        return
    caught: list[int] = []
    watched = (signal.SIGINT, signal.SIGTERM)
    previous = {s: signal.signal(s, lambda signum, _: caught.append(signum)) for s in watched}
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        for signum in dict.fromkeys(caught):
            handler = previous[signum]
            if callable(handler):
                handler(signum, None)
            elif handler == signal.SIG_DFL:
                signal.raise_signal(signum)


class _Pool(ProcessPoolExecutor):
    """Spawns its workers (lazily, in ``submit``) with interrupts deferred."""

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Any:
        with signals_deferred():
            return super().submit(fn, *args, **kwargs)


def stop_workers(pool: ProcessPoolExecutor) -> None:
    """Cancel what has not started and end the workers now (terminate, then kill)."""
    workers = list((getattr(pool, "_processes", None) or {}).values())
    for worker in workers:
        worker.terminate()
    pool.shutdown(wait=False, cancel_futures=True)
    deadline = time.monotonic() + _STOP_GRACE
    for worker in workers:
        worker.join(max(0.0, deadline - time.monotonic()))
        if worker.is_alive():
            worker.kill()
            worker.join()


@contextlib.contextmanager
def main_module_hidden() -> Iterator[None]:
    """Spawned workers do not re-import the parent's main module (multiprocessing finds it by
    ``__main__.__spec__`` or ``__main__.__file__``). A user's script that starts a pool at
    import time, without an ``if __name__ == "__main__"`` guard, would otherwise be run again
    in every worker and fail there; the workers need nothing from it."""
    main = sys.modules.get("__main__")
    if main is None:
        yield
        return
    saved = {k: main.__dict__[k] for k in ("__spec__", "__file__") if k in main.__dict__}
    main.__dict__.pop("__file__", None)
    main.__spec__ = None
    try:
        yield
    finally:
        main.__dict__.pop("__spec__", None)
        main.__dict__.update(saved)


@contextlib.contextmanager
def spawn_pool(jobs: int, initializer: Any = None,
               initargs: tuple[Any, ...] = ()) -> Iterator[ProcessPoolExecutor]:
    """A pool of ``jobs`` freshly spawned, single-threaded workers (spawn, not fork: the
    parent may hold CasADi/BLAS threads, and spawn behaves the same on every platform)."""
    context = multiprocessing.get_context("spawn")
    with child_environment(), main_module_hidden():
        pool = _Pool(max_workers=jobs, mp_context=context,
                                   initializer=_start_worker,
                                   initargs=(os.getpid(), initializer, initargs))
        try:
            yield pool
        except BaseException:
            stop_workers(pool)
            raise
        pool.shutdown(wait=True)
