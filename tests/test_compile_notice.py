"""The one-line notice when numba compiles missionopt's kernels (a machine's first run)."""

from __future__ import annotations

import io

from numba.core import event

from missionopt import compile_notice


def _compile_event(dispatcher) -> None:
    data = {"dispatcher": dispatcher, "args": (), "return_type": None}
    event.broadcast(event.Event("numba:compile", event.EventStatus.START, data=data))
    event.broadcast(event.Event("numba:compile", event.EventStatus.END, data=data))


def test_a_kernel_compile_is_announced_once_and_other_compiles_not(monkeypatch):
    from numba import njit

    from missionopt.geometry import _kernels

    @njit
    def foreign(x):
        return x

    monkeypatch.setattr(compile_notice, "_registered", [])
    stream = io.StringIO()
    compile_notice.announce_compiling(stream)
    compile_notice.announce_compiling(stream)  # idempotent: one listener
    try:
        _compile_event(foreign)
        assert stream.getvalue() == ""
        _compile_event(_kernels._cabs)
        _compile_event(_kernels._csqrt)
    finally:
        for listener in compile_notice._registered:
            event.unregister("numba:compile", listener)
    assert stream.getvalue().count("\n") == 1
    assert "compiling the numerical kernels for this machine, once" in stream.getvalue()


def test_no_notice_when_stderr_is_not_a_terminal(monkeypatch, capsys):
    monkeypatch.setattr(compile_notice, "_registered", [])
    compile_notice.announce_compiling()  # pytest's capture is no terminal
    assert compile_notice._registered == []


def test_importing_the_kernels_compiles_nothing():
    """Kernels compile on first call, for the signatures a run uses: importing them (or the
    package) compiles and loads nothing."""
    import subprocess
    import sys

    script = (
        "import missionopt.geometry, missionopt.paths, missionopt.allocation.routes as r\n"
        "from missionopt.geometry import _kernels as k\n"
        "from missionopt.paths import _swarm_kernels as s\n"
        "from numba.core.registry import CPUDispatcher\n"
        "found = {m.__name__ + '.' + n: len(d.signatures) for m in (k, s, r)\n"
        "         for n, d in vars(m).items() if isinstance(d, CPUDispatcher)}\n"
        "assert len(found) > 30, found\n"
        "print(sum(found.values()))\n")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "0"
