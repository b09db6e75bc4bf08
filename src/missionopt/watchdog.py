"""A hard wall-clock cap on every solver run: its budget plus a grace, whatever the solver does.

A solver given a limited budget (:class:`missionopt.budget.Budget`) that is still running
:func:`cap` of what its budget had left when it started is stopped. In the main thread of a process
the watchdog raises :class:`SolverOverrun` into the solver (through ``SIGALRM``, which also cuts a
``time.sleep`` short); a solver stuck in native code that does not return to Python within
:data:`KILL_AFTER` seconds more ends the process, with the same one line, when :func:`hard_exit`
asked for it (the CLI's ``solve`` and ``simulate``). The bench runs every solver it cannot trust to
keep its budget in a worker process, which it kills past the cap (:mod:`missionopt.bench.watched`).
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

from .budget import Budget

GRACE = 10.0  # s a solver may run past its budget before the watchdog stops it ...
GRACE_SHARE = 0.5  # ... plus this share of the budget (a loaded machine slows everyone)
KILL_AFTER = 2.0  # s after the cap a solver stuck in native code gets before the kill
_EXIT_INTERNAL = 1  # the CLI's exit status for a solver's fault


def cap(budget: float) -> float:
    """The most a run with ``budget`` seconds may take: ``budget * 1.5 + 10`` seconds."""
    return budget + GRACE + GRACE_SHARE * budget


class SolverOverrun(BaseException):
    """A solver ran past its cap. A BaseException, so that a solver's own
    ``except Exception`` does not swallow it."""

    def __init__(self, solver: str, module: str, budget: float, elapsed: float) -> None:
        self.solver, self.module, self.budget, self.elapsed = solver, module, budget, elapsed
        super().__init__(f"{solver} (module {module}) ran past its time limit: stopped after "
                         f"{elapsed:.1f} s, budget {budget:g} s + grace "
                         f"{cap(budget) - budget:.1f} s")


_active: list[SolverOverrun] = []  # the watch in force in the main thread (at most one)
_hard_exit = [False]
_on_start: list[Callable[[float], None]] = []  # told each watched run's cap (bench workers)


def hard_exit(enabled: bool) -> None:
    """End the process (exit status 1, one line) when a solver ignores the watchdog."""
    _hard_exit[0] = enabled


def on_start(callback: Callable[[float], None] | None) -> None:
    """Call ``callback(cap seconds)`` whenever a watched run starts (None: nobody)."""
    _on_start[:] = [] if callback is None else [callback]


def _alarm(signum: int, frame: Any) -> None:
    if _active:
        raise _active[0]


@contextlib.contextmanager
def watched(solver: str, module: str, budget: Budget) -> Iterator[None]:
    """Run the block under the cap of the seconds ``budget`` has left (no deadline: no cap).
    Nested watches leave the outermost one in charge."""
    seconds = budget.remaining()
    if seconds is None or _active:
        yield
        return
    limit = cap(seconds)
    for callback in _on_start:
        callback(limit)
    if threading.current_thread() is not threading.main_thread():
        yield  # only a process's main thread can be interrupted; its parent watches
        return
    started = time.monotonic()
    overrun = SolverOverrun(solver, module, seconds, limit)
    done = threading.Event()

    def watch() -> None:
        if done.wait(limit):
            return
        overrun.elapsed = time.monotonic() - started
        signal.pthread_kill(threading.main_thread().ident or 0, signal.SIGALRM)
        if done.wait(KILL_AFTER) or not _hard_exit[0]:
            return
        with contextlib.suppress(OSError):
            os.write(2, f"missionopt: solver fault: {overrun}\n".encode())
        os._exit(_EXIT_INTERNAL)

    previous = signal.signal(signal.SIGALRM, _alarm)
    _active.append(overrun)
    thread = threading.Thread(target=watch, daemon=True, name="missionopt-watchdog")
    thread.start()
    try:
        yield
    finally:
        done.set()
        _active.clear()
        signal.signal(signal.SIGALRM, previous)
