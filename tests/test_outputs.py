"""No output replaces anything but a regular file; every output path is checked before any work.

Special files are made in the test's temporary folder (a FIFO, and a null character device
where the test may ``mknod``), never pointed at the real ``/dev``.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from missionopt.cli import EXIT_INPUT, main
from missionopt.outputs import OutputPathError, atomic_path, check_file, write_atomic

MODEL = str(Path(__file__).resolve().parents[1] / "models" / "paper_5_1.toml")
DYNAMIC = str(Path(__file__).resolve().parents[1] / "models" / "paper_5_1_dynamic.toml")


def _fifo(path: Path) -> Path:
    os.mkfifo(path)
    return path


def _char_device(path: Path) -> Path:
    try:  # a null device node inside the temporary folder (needs root)
        os.mknod(path, stat.S_IFCHR | 0o600, os.makedev(1, 3))
    except (PermissionError, OSError):
        pytest.skip("cannot mknod here")
    return path


SPECIALS = {"fifo": _fifo, "char device": _char_device}


def _commands(special: Path, tmp_path: Path) -> list[tuple[str, list[str]]]:
    """(flag, argv) of every command writing one file to ``special``."""
    s = str(special)
    result = tmp_path / "result.json"
    result.write_text("{}")
    return [("--json", ["solve", MODEL, "--json", s]),
            ("--plot", ["solve", MODEL, "--plot", s + ".png"]),
            ("--json", ["simulate", DYNAMIC, "--json", s]),
            ("--animate", ["simulate", DYNAMIC, "--animate", s + ".gif"]),
            ("--out", ["export", MODEL, "--format", "mps", "--out", s]),
            ("--out", ["show", MODEL, "--out", s + ".png"]),
            ("--out", ["plot", str(result), "--out", s + ".png"]),
            ("--json", ["follow", str(result), "--json", s]),
            ("--json", ["check", MODEL, str(result), "--json", s])]


@pytest.mark.parametrize("kind", sorted(SPECIALS))
def test_every_file_output_onto_a_special_file_is_refused_before_any_work(
        tmp_path: Path, kind: str, capsys: pytest.CaptureFixture[str]) -> None:
    special = SPECIALS[kind](tmp_path / "out")
    for suffix in (".png", ".gif"):
        SPECIALS[kind](tmp_path / f"out{suffix}")
    for flag, argv in _commands(special, tmp_path):
        with pytest.raises(SystemExit) as exit_info:
            main(argv)
        err = capsys.readouterr().err
        assert exit_info.value.code == EXIT_INPUT, argv
        assert err.count("\n") == 1 and f"argument {flag}" in err and str(special) in err, err
        assert kind.split()[-1] in err or "FIFO" in err
    for path in tmp_path.glob("out*"):
        mode = path.lstat().st_mode
        assert stat.S_ISFIFO(mode) or stat.S_ISCHR(mode), path  # none was replaced


def test_a_link_to_a_special_file_is_refused_and_a_link_to_a_file_is_written_through(
        tmp_path: Path) -> None:
    fifo = _fifo(tmp_path / "fifo")
    (tmp_path / "to-fifo.json").symlink_to(fifo)
    with pytest.raises(OutputPathError, match=r"a link to .*FIFO"):
        write_atomic(tmp_path / "to-fifo.json", "{}")
    assert stat.S_ISFIFO(fifo.lstat().st_mode)
    (tmp_path / "real.json").write_text("old")
    (tmp_path / "link.json").symlink_to(tmp_path / "real.json")
    write_atomic(tmp_path / "link.json", "new")
    assert (tmp_path / "link.json").is_symlink() and (tmp_path / "real.json").read_text() == "new"


def test_a_special_file_appearing_while_writing_is_not_replaced(tmp_path: Path) -> None:
    target = tmp_path / "model.lp"
    with pytest.raises(OutputPathError, match="FIFO"), atomic_path(target) as tmp:
        tmp.write_text("model")
        _fifo(target)
    assert stat.S_ISFIFO(target.lstat().st_mode)
    assert [p.name for p in tmp_path.iterdir()] == ["model.lp"]  # no temporary left


def test_missing_parent_folders_are_created_by_every_writer(tmp_path: Path) -> None:
    target = tmp_path / "a" / "b" / "x.gif"
    check_file(target)
    assert not (tmp_path / "a").exists()  # the check makes nothing
    with atomic_path(target, suffix=".gif") as tmp:
        assert tmp.name.endswith(".gif") and tmp.parent == target.parent
        tmp.write_bytes(b"GIF89a")
    assert target.read_bytes() == b"GIF89a"


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs /proc")
@pytest.mark.parametrize("flag", ["--animate", "--json"])
def test_an_unwritable_folder_such_as_proc_is_refused_up_front(
        flag: str, capsys: pytest.CaptureFixture[str]) -> None:
    path = "/proc/missionopt-x.gif" if flag == "--animate" else "/proc/missionopt-x.json"
    with pytest.raises(SystemExit) as exit_info:
        main(["simulate", DYNAMIC, flag, path])
    err = capsys.readouterr().err
    assert exit_info.value.code == EXIT_INPUT and err.count("\n") == 1
    assert f"argument {flag}" in err and "cannot write in /proc" in err


def test_generate_refuses_a_folder_holding_a_special_file_where_it_would_write(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "suite"
    out.mkdir()
    _fifo(out / "mc-2x3-s0-001.toml")
    code = main(["generate", "--uavs", "2", "--targets", "3", "--count", "2", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == EXIT_INPUT and err.count("\n") == 1 and "mc-2x3-s0-001.toml" in err
    assert sorted(p.name for p in out.iterdir()) == ["mc-2x3-s0-001.toml"]  # not even file 000


@pytest.mark.parametrize("name", ["results.jsonl", "report.html", "figures"])
def test_bench_refuses_an_out_folder_holding_a_special_file_it_writes(
        tmp_path: Path, name: str, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "bench"
    out.mkdir()
    _fifo(out / name)
    code = main(["bench", "--instances", MODEL, "--solvers", "negotiation", "--out", str(out),
                 "--no-progress"])
    err = capsys.readouterr().err
    assert code == EXIT_INPUT and err.count("\n") == 1 and name in err and "--out" in err
    assert [p.name for p in out.iterdir()] == [name]


def test_an_output_folder_that_is_a_fifo_is_refused(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    fifo = _fifo(tmp_path / "out")
    with pytest.raises(SystemExit) as exit_info:
        main(["generate", "--uavs", "2", "--targets", "3", "--out", str(fifo)])
    assert exit_info.value.code == EXIT_INPUT
    assert "argument --out" in capsys.readouterr().err
