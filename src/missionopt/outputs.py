"""Output paths: checked before any work, written atomically, and never onto a special file.

Every file missionopt writes goes through :func:`write_atomic` (or :func:`atomic_path` for a
writer that needs a file name): the data go to a temporary file in the destination's folder,
which is renamed over the destination only when that is missing or a regular file. A
destination that exists as anything else (a device such as ``/dev/null``, a FIFO, a socket, a
folder) is refused with :class:`OutputPathError`, as is a symbolic link to one; a link to a
regular file is written through (the link stays, its target is replaced). Missing parent
folders are created.

The CLI calls :func:`check_file` and :func:`check_folder` on every output flag while parsing,
so that a path that could not be written is refused before any work: one that exists and is
not a regular file (a folder, for folder outputs), and one whose nearest existing ancestor is
not a folder in which a file can be created (``/proc/x.gif``, a read-only mount).
"""

from __future__ import annotations

import contextlib
import os
import secrets
import stat
from collections.abc import Iterable, Iterator
from pathlib import Path


class OutputPathError(ValueError):
    """An output path that cannot or must not be written (one line naming the path)."""


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"),
                       (stat.S_ISDIR, "a folder")):
        if test(mode):
            return name
    return "not a regular file"


def _status(path: Path) -> os.stat_result | None:
    """``stat`` of ``path`` (links followed); None when nothing is there. A dangling link
    counts as missing: writing creates its target."""
    try:
        return path.stat()
    except FileNotFoundError:
        return None
    except NotADirectoryError:  # a parent is a file: _check_creatable says so
        return None
    except OSError as exc:
        raise OutputPathError(f"{path}: cannot be checked ({exc.strerror or exc})") from None


def _destination(path: str | os.PathLike[str]) -> Path:
    """Where the bytes go: a symbolic link's target, else ``path`` itself."""
    path = Path(path)
    return Path(os.path.realpath(path)) if path.is_symlink() else path


def _check_creatable(folder: Path, path: Path, what: str) -> None:
    """The nearest existing ancestor of ``folder`` is a folder a file can be created in
    (probed, since ``os.access`` says yes to root on ``/proc`` and read-only mounts)."""
    existing = folder.absolute()
    while True:
        try:
            found = existing.stat()
            break
        except (FileNotFoundError, NotADirectoryError):
            existing = existing.parent
        except OSError as exc:
            raise OutputPathError(f"{path}: {what}: cannot check {existing} "
                                  f"({exc.strerror or exc})") from None
    if not stat.S_ISDIR(found.st_mode):
        raise OutputPathError(f"{path}: {what}: {existing} is not a folder")
    probe = existing / f".missionopt-probe-{secrets.token_hex(6)}"
    try:
        os.close(os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
    except OSError as exc:
        raise OutputPathError(f"{path}: {what}: cannot write in {existing} "
                              f"({exc.strerror or exc})") from None
    with contextlib.suppress(OSError):
        probe.unlink()


def check_file(path: str | os.PathLike[str]) -> Path:
    """Refuse (:class:`OutputPathError`) a file output that exists and is not a regular file,
    or whose folder cannot be made or written in; the path the bytes will go to."""
    target = _destination(path)
    found = _status(target)
    if found is not None and not stat.S_ISREG(found.st_mode):
        shown = f"{path} (a link to {target})" if target != Path(path) else f"{path}"
        raise OutputPathError(f"{shown}: exists and is {_kind(found.st_mode)}; missionopt "
                              "writes only regular files")
    _check_creatable(target.parent, Path(path), "cannot create the file")
    return target


def check_folder(path: str | os.PathLike[str], files: Iterable[str] = ()) -> Path:
    """Refuse a folder output that exists and is not a folder, or cannot be made or written
    in, and any of ``files`` (names inside it) that exists and is not a regular file."""
    folder = Path(path)
    found = _status(folder)
    if found is not None and not stat.S_ISDIR(found.st_mode):
        raise OutputPathError(f"{folder}: exists and is {_kind(found.st_mode)}, not a folder")
    _check_creatable(folder, folder, "cannot create the output folder")
    for name in files:
        check_file(folder / name)
    return folder


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], suffix: str = "") -> Iterator[Path]:
    """A temporary path beside ``path`` (ending in ``suffix``, for writers that read the
    format off the name) for a writer to fill; renamed over ``path`` when the block ends
    normally, removed otherwise. Refuses, before and after the writing, a destination that
    is not a regular file."""
    target = check_file(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.{secrets.token_hex(6)}.tmp{suffix}")
    try:
        yield tmp
        check_file(path)  # replaced by a special file while it was being written
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)


def write_atomic(path: str | os.PathLike[str], data: str | bytes) -> None:
    """Write ``data`` (text as UTF-8) to ``path`` through a temporary file and a rename."""
    payload = data.encode("utf-8") if isinstance(data, str) else data
    with atomic_path(path) as tmp:
        # Mode 0o666 leaves the permissions to the umask, as open() would.
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        with os.fdopen(fd, "wb") as handle:
            handle.write(payload)
