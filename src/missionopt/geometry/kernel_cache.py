"""The PH kernels from numba's disk cache, or from their numpy twin while that cache is cold.

A machine's first run finds the compiled kernels (``_kernels``, ``paths._swarm_kernels``) not
yet in numba's cache, and compiling them takes several times as long as the run itself. With
``MISSIONOPT_COLD_START=twin``, which the commands set unless the user did, such a run computes
them with the numpy twin (``_twin``: the same numbers to the bit), and when it ends (not
interrupted) starts one background process, at low priority, that compiles them into the
cache for the runs that follow. With ``compile`` (the Python API's default) the first call compiles
in the calling process, as numba does.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import pickle
import sys
from types import ModuleType
from typing import Any, TextIO

import numpy as np

COLD_START_ENV = "MISSIONOPT_COLD_START"
MODES = ("compile", "twin")
# The batch kernels, each with a serial body over rows and (but curves) a parallel variant.
_BATCH = ("_branches", "_least_energy", "_energy", "_length", "_curvature", "_sample",
          "_fitness", "_curves")
_LOCK_NAME = "missionopt-fill.lock"
_LOG_NAME = "missionopt-fill.log"
_FILL_NICENESS = 10

_chosen: dict[str, ModuleType] = {}


def mode() -> str:
    """The cold-start mode: $MISSIONOPT_COLD_START, else ``compile``."""
    value = os.environ.get(COLD_START_ENV, "compile")
    if value not in MODES:
        raise ValueError(f"{COLD_START_ENV}={value!r}: must be one of {', '.join(MODES)}")
    return value


def kernels() -> ModuleType:
    """The module that runs the PH kernels on the numba backend: the compiled kernels, or in
    ``twin`` mode while numba's cache lacks them, the numpy twin (where it gives this machine's
    compiled numbers, :func:`._twin_ops.faithful_here`). Decided once per process and mode."""
    current = mode()
    if current not in _chosen:
        from . import _kernels

        module: ModuleType = _kernels
        if current == "twin" and not cached():
            from ._twin_ops import faithful_here

            if faithful_here():
                from . import _twin

                module = _twin
                _announce()
        _chosen[current] = module
    return _chosen[current]


def fill_after_command() -> int | None:
    """At the end of a command that ran on the twin: start the background compile for the runs
    after it (:func:`start_fill`), unless the cache was filled meanwhile. Its pid, or None."""
    if not any(m.__name__.endswith("._twin") for m in _chosen.values()) or cached():
        return None
    return start_fill()


def compiled() -> bool:
    """Whether the compiled kernels serve this process (else the twin, or numpy)."""
    return kernels().__name__.endswith("._kernels")


def _entry_points() -> list[Any]:
    """The dispatchers Python calls (their helpers are compiled into them)."""
    from ..paths import _swarm_kernels
    from . import _kernels

    found = []
    for name in _BATCH:
        found.append(getattr(_kernels, name + "_rows"))
        if hasattr(_kernels, name + "_par"):
            found.append(getattr(_kernels, name + "_par"))
    return [*found, _swarm_kernels.swarm_step, _swarm_kernels.swarm_tell]


def _has_entry(dispatcher: Any) -> bool:
    """Whether numba's cache index holds this function, as it is now, for this machine."""
    from numba.core.caching import NullCache

    if isinstance(dispatcher._cache, NullCache):  # no writable cache folder: never cached
        return False
    index = dispatcher._cache._cache_file._load_index()  # {} when missing or stale
    machine = dispatcher.targetctx.codegen().magic_tuple()
    code = hashlib.sha256(dispatcher.py_func.__code__.co_code).hexdigest()
    return any(key[1] == machine and key[2][0] == code for key in index)


def cached() -> bool:
    """Whether every kernel entry point is in numba's disk cache for this machine. numba's
    cache layout is not public: where it cannot be read, the answer is yes (and numba compiles
    what it misses, as without this module)."""
    try:
        return all(_has_entry(d) for d in _entry_points())
    except (AttributeError, TypeError, IndexError, OSError, EOFError, pickle.UnpicklingError):
        return True


def _cache_folder() -> str | None:
    try:
        from . import _kernels

        return str(_kernels._fitness_rows._cache._cache_path)
    except AttributeError:  # numba could not set up a cache: nothing to fill
        return None


def start_fill() -> int | None:
    """Start ``python -m missionopt.geometry.kernel_cache`` in the background and return its
    pid: in a session of its own (the terminal's Ctrl-C is not for it), reading /dev/null and
    writing to ``missionopt-fill.log`` in the cache folder (so it holds no pipe of this
    process open, and a failed compile can be read). None where the cache cannot be written
    or no process can be started."""
    folder = _cache_folder()
    if folder is None or not hasattr(os, "posix_spawn"):
        return None
    log = os.path.join(folder, _LOG_NAME)
    streams = [(os.POSIX_SPAWN_OPEN, 0, os.devnull, os.O_RDONLY, 0),
               (os.POSIX_SPAWN_OPEN, 1, log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644),
               (os.POSIX_SPAWN_DUP2, 1, 2)]
    try:
        os.makedirs(folder, exist_ok=True)
        return os.posix_spawn(sys.executable, [sys.executable, "-m", __name__],
                              {**os.environ, COLD_START_ENV: "compile"}, file_actions=streams,
                              setsid=True)
    except OSError:
        return None


def _announce(stream: TextIO | None = None) -> None:
    """One line for the person waiting (stderr when it is a terminal)."""
    stream = stream or sys.stderr
    if not (hasattr(stream, "isatty") and stream.isatty()):
        return
    print("missionopt: the numerical kernels are not compiled for this machine yet: this run "
          "computes them with numpy (the same numbers); they compile in the background after "
          "it, once", file=stream, flush=True)


def fill() -> None:
    """Compile every kernel entry point, for the argument types missionopt passes, into numba's
    cache: by running each once on a small problem through the public functions (serial
    bodies, swarm loops), then the parallel variants for their serial bodies' types."""
    os.environ[COLD_START_ENV] = "compile"
    _run_small_problems()
    from . import _kernels

    for name in _BATCH:
        parallel = getattr(_kernels, name + "_par", None)
        if parallel is None:
            continue
        for signature in getattr(_kernels, name + "_rows").signatures:
            parallel.compile(signature[:-2])  # without the row range (lo, hi)


def _run_small_problems() -> None:
    """Each serial entry point and the swarm loops called once, through the functions a solve
    calls them by, so that they compile for the argument types a solve passes."""
    from ..paths.base import LegQuery
    from ..paths.pso import PSOOptions, minimize
    from ..paths.shape import LegGroup, leg_spec
    from ..scenario.model import Obstacle
    from . import ph
    from .world import World

    world = World([Obstacle(center=(1500.0, 1500.0), radius=300.0),
                   Obstacle(vertices=((2200.0, 600.0), (2800.0, 600.0), (2500.0, 1100.0)))],
                  region=(0.0, 0.0, 4000.0, 4000.0))
    queries = [LegQuery((300.0, 200.0), 0.3, (3000.0, 3000.0), 80.0),
               LegQuery((350.0, 150.0), 2.5, (3050.0, 3050.0), 60.0)]
    group = LegGroup([leg_spec(q, world) for q in queries], world)
    lo, hi = group.bounds()
    x = lo[:, None] + np.random.default_rng(0).random((2, 5, group.dim)) * (hi - lo)[:, None]
    with ph.use_backend("numba"):
        for exact in (False, True):
            group.evaluate(x, exact=exact)
        curves, starts, _ = group._curves(x, np.arange(2))
        w, z0 = curves.reshape(-1, 3), starts.reshape(-1)
        ph.sample_segments(w, z0, 16, ph.KeepOuts.from_world(world), world.region, True)
        ph._max_abs_curvature(w)
        ph._lengths(w)
        ph._bending_energy(w)
        ph.hermite_all([0.0, 0.0], 0.0, 100.0, [100.0, 50.0], 1.0, 120.0)
        ph.hermite_batch(np.zeros((3, 2)), np.zeros(3), np.full(3, 50.0),
                         np.full((3, 2), 100.0), np.ones(3), np.full(3, 50.0))
        ph.least_energy_hermite(z0, z0 + 100.0, np.zeros(z0.size), np.full(z0.size, 50.0),
                                np.ones(z0.size), np.full(z0.size, 50.0))
        minimize(lambda p, index: np.sum(p * p, axis=-1), -np.ones((2, 3)), np.ones((2, 3)),
                 np.random.default_rng(0), PSOOptions(population=4, iterations=2))


def _fill_under_lock() -> int:
    """``fill()`` unless another process holds the fill lock of this cache (then 0 at once)."""
    folder = _cache_folder()
    if folder is None:
        return 0
    import fcntl

    with contextlib.suppress(OSError):
        os.nice(_FILL_NICENESS)
    os.makedirs(folder, exist_ok=True)
    with open(os.path.join(folder, _LOCK_NAME), "a") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return 0
        if not cached():
            fill()
    return 0


if __name__ == "__main__":
    sys.exit(_fill_under_lock())
