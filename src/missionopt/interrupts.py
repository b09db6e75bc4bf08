"""Ctrl-C and SIGTERM stop a command whatever code holds its main thread.

The first SIGINT or SIGTERM raises ``KeyboardInterrupt`` or :class:`Terminated` in the main
thread, which unwinds as usual (workers stopped, files closed, the bench lock released). Two
things can defeat that, and are handled here:

- native code that calls back into Python (HiGHS's callbacks, numba's compiler through
  ctypes) catches the exception and carries on; the signal is remembered, and :func:`check`
  raises it again where such a call returns (after each HiGHS solve, before a bench row is
  written, at every look at a solver's budget, :meth:`missionopt.budget.Budget.expired`);
- native code that never returns to Python in time (a long HiGHS presolve, a numba kernel)
  delays the handler itself; a watcher thread, woken by the signal through
  ``signal.set_wakeup_fd``, ends the process after :data:`STUCK_AFTER` seconds with the usual
  one line and exit status (workers exit with their parent, finished bench rows are already
  on disk, the runs in flight are dropped).

A second signal ends the process at once, by the signal itself.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from typing import Any

STUCK_AFTER = 1.0  # s the main thread gets to start unwinding after a signal
_SIGNALS = (signal.SIGINT, signal.SIGTERM)
_received: list[int] = []  # signals the main thread's handler has seen, first first
_arrived: list[int] = []  # signals the watcher thread has seen
_stderr = [2]  # a duplicate of the stderr the command started with
_session = [0]  # counts the blocks of handled() entered and left: a watcher's is over once moved


class Terminated(BaseException):
    """SIGTERM, raised in the main thread so that it unwinds like Ctrl-C."""


def _exception(signum: int) -> BaseException:
    return KeyboardInterrupt() if signum == signal.SIGINT else Terminated()


def _handler(signum: int, frame: Any) -> None:
    if _received:  # a second signal: end now, as the signal's default would
        signal.signal(signum, signal.SIG_DFL)
        os.kill(os.getpid(), signum)
        return
    _received.append(signum)
    raise _exception(signum)


def _word(signum: int) -> str:
    return "interrupted" if signum == signal.SIGINT else "terminated"


def _watch(read_fd: int, session: int) -> None:
    """Read the signal numbers the C-level handler writes, however busy the main thread."""
    with open(read_fd, "rb", buffering=0) as pipe:
        while data := pipe.read(64):
            for signum in data:
                if signum not in _SIGNALS or _session[0] != session:
                    continue  # read late, after its command was over
                if _arrived:
                    os._exit(128 + signum)  # a second signal while the first is handled
                _arrived.append(signum)
                threading.Thread(target=_end_if_stuck, args=(signum, session),
                                 daemon=True, name="missionopt-stuck-watch").start()


def _end_if_stuck(signum: int, session: int) -> None:
    deadline = time.monotonic() + STUCK_AFTER
    while time.monotonic() < deadline:
        if _received or _session[0] != session:
            return  # the main thread has it, or the command is over
        time.sleep(0.02)
    if _received or _session[0] != session:
        return
    with contextlib.suppress(OSError):
        # To the stderr of the start: a solver may be capturing file descriptor 2 right now.
        os.write(_stderr[0], f"missionopt: {_word(signum)}\n".encode())
    os._exit(128 + signum)


@contextlib.contextmanager
def handled() -> Iterator[None]:
    """Within the block (entered in the main thread; elsewhere it does nothing), SIGINT and
    SIGTERM behave as the module says."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _received.clear()
    _arrived.clear()
    _session[0] += 1
    _stderr[0] = os.dup(2)
    read_fd, write_fd = os.pipe()
    os.set_blocking(write_fd, False)
    # A job started in the background of a non-interactive shell has SIGINT ignored: kept so.
    watched = [s for s in _SIGNALS if signal.getsignal(s) != signal.SIG_IGN]
    previous = {s: signal.signal(s, _handler) for s in watched}
    previous_fd = signal.set_wakeup_fd(write_fd, warn_on_full_buffer=False)
    previous_hook = sys.unraisablehook

    def unraisable(info: Any) -> None:
        # The interrupt raised inside a ctypes callback (numba compiling) is printed as
        # "Exception ignored" there; check() raises it again, once, cleanly.
        if not isinstance(info.exc_value, KeyboardInterrupt | Terminated):
            previous_hook(info)

    sys.unraisablehook = unraisable
    threading.Thread(target=_watch, args=(read_fd, _session[0]), daemon=True,
                     name="missionopt-signal-watch").start()
    try:
        yield
    finally:
        _session[0] += 1
        _received.clear()  # the command is over: nothing is left to raise again
        sys.unraisablehook = previous_hook
        signal.set_wakeup_fd(previous_fd)
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        os.close(write_fd)  # the watcher reads EOF and ends
        os.close(_stderr[0])
        _stderr[0] = 2


def check() -> None:
    """Raise again the interrupt that native code caught and swallowed, if any."""
    if _received:
        raise _exception(_received[0])
