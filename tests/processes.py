"""Helpers for tests that signal a real CLI subprocess and look for processes it leaves."""

from __future__ import annotations

import os
import signal
import subprocess
from collections.abc import Callable
from pathlib import Path


def default_sigint() -> None:
    """``preexec_fn`` of such a subprocess: a job started from a non-interactive shell (or a
    suite run in the background) inherits SIGINT ignored, and an ignored signal survives
    exec; a terminal's job has the default disposition, which Ctrl-C needs."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def alive_where(wanted: Callable[[int], bool]) -> list[int]:
    """Live (not zombie) processes whose pid ``wanted`` accepts (it may raise OSError: the
    process is gone, or not ours to read)."""
    alive = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            if not wanted(int(entry)):
                continue
            state = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except (OSError, IndexError):
            continue
        if state != "Z":
            alive.append(int(entry))
    return alive


def alive_in_session(session: int) -> list[int]:
    """Live (not zombie) processes of ``session``: the CLI and anything it started."""
    return alive_where(lambda pid: os.getsid(pid) == session)


def finish(process: subprocess.Popen, timeout: float, hung: str) -> tuple[int, str]:
    """The subprocess's exit status and stderr; killed with its session and an
    AssertionError saying ``hung`` when it is still running after ``timeout`` s."""
    try:
        _, err = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        process.communicate()
        raise AssertionError(hung) from None
    return process.returncode, err
