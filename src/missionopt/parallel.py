"""Process pools shared by the leg tables and the benchmark runner."""

from __future__ import annotations

import contextlib
import multiprocessing
import os
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from typing import Any

_SINGLE_THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def single_threaded_children() -> Iterator[None]:
    """Spawned workers inherit these, so BLAS and OpenMP stay on one thread per worker."""
    saved = {name: os.environ.get(name) for name in _SINGLE_THREAD_ENV}
    for name in _SINGLE_THREAD_ENV:
        os.environ.setdefault(name, "1")
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


@contextlib.contextmanager
def spawn_pool(jobs: int, initializer: Any = None,
               initargs: tuple[Any, ...] = ()) -> Iterator[ProcessPoolExecutor]:
    """A pool of ``jobs`` freshly spawned, single-threaded workers (spawn, not fork: the
    parent may hold CasADi/BLAS threads, and spawn behaves the same on every platform)."""
    context = multiprocessing.get_context("spawn")
    with single_threaded_children(), ProcessPoolExecutor(
            max_workers=jobs, mp_context=context, initializer=initializer,
            initargs=initargs) as pool:
        yield pool
