"""A one-line notice on stderr when numba compiles missionopt's kernels in this process.

The compiled kernels are cached on disk (``cache=True``), so this happens on a machine's
first run and after the kernels' source changed, where the PH kernels are not served by their
numpy twin (``MISSIONOPT_COLD_START=compile``): a ``solve models/paper_5_1.toml`` then spends
about 12 CPU-s compiling (docs/paths.md), and the allocators' route kernels compile this way
in every mode. Loading a cached kernel fires no compile event, so a warm run prints nothing.
"""

from __future__ import annotations

import sys
from typing import Any, TextIO

_registered: list[Any] = []


def announce_compiling(stream: TextIO | None = None) -> None:
    """Print one line on ``stream`` the first time this process compiles one of missionopt's
    numba kernels; idempotent. Without ``stream``: on stderr when it is a terminal (the
    person waiting; a pipe or a test's capture gets nothing)."""
    if _registered:
        return
    if stream is None:
        if not (hasattr(sys.stderr, "isatty") and sys.stderr.isatty()):
            return
        stream = sys.stderr
    from numba.core import event

    class _Notice(event.Listener):
        said = False

        def on_start(self, ev: Any) -> None:
            dispatcher = (ev.data or {}).get("dispatcher")
            module = getattr(getattr(dispatcher, "py_func", None), "__module__", "") or ""
            if self.said or not module.startswith("missionopt."):
                return
            self.said = True
            print("missionopt: compiling the numerical kernels for this machine, once (about "
                  "15 s on 2 cores; later runs load them from numba's cache)",
                  file=stream, flush=True)

        def on_end(self, ev: Any) -> None:
            pass

    notice = _Notice()
    event.register("numba:compile", notice)
    _registered.append(notice)
