"""Commands that make a folder (sweep run --out, tls init, study run --out, --cache) say
in a sentence that a file is in the way, naming the path and what to do, instead of a
bare ``[Errno 17] File exists`` or ``[Errno 20] Not a directory``; and make nothing."""

from __future__ import annotations

from pathlib import Path

import pytest

from lfdlog.cli import main
from lfdlog.demo_cache import DemoCache
from lfdlog.errors import InvalidInputError
from lfdlog.output import check_folder_path, make_folder

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "sweeps" / "small.toml"
PLAN = ROOT / "studies" / "sim24.toml"


@pytest.fixture(autouse=True)
def no_host_key(monkeypatch, tmp_path) -> None:
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.delenv("LFDLOG_KEY", raising=False)


@pytest.fixture
def a_file(tmp_path) -> Path:
    f = tmp_path / "F"
    f.write_text("not a folder\n")
    return f


def _error(capsys, argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Errno" not in err, err
    return err


@pytest.mark.parametrize("inside", [False, True], ids=["the-file", "a-folder-under-it"])
@pytest.mark.parametrize("command", ["sweep", "tls", "study", "sweep-cache"])
def test_a_file_in_the_way_of_a_folder_is_said_in_a_sentence(command, inside, a_file, tmp_path, capsys) -> None:
    target = a_file / "sub" if inside else a_file
    argv = {
        "sweep": ["sweep", "run", str(SPEC), "--out", str(target), "--quiet"],
        "sweep-cache": ["sweep", "run", str(SPEC), "--out", str(tmp_path / "out"), "--cache", str(target), "--quiet"],
        "tls": ["tls", "init", str(target)],
        "study": ["study", "run", str(PLAN), "--out", str(target), "--simulated", "--go", "auto"],
    }[command]
    err = _error(capsys, argv)
    assert str(target) in err and "is a file, not a folder" in err and "choose another path" in err, err
    if inside:
        assert f"{a_file} is a file" in err, err
    assert a_file.read_text() == "not a folder\n"
    assert sorted(p.name for p in tmp_path.iterdir() if p.name != "home") == ["F"]  # nothing made


def test_the_helpers(a_file, tmp_path) -> None:
    assert make_folder(tmp_path / "a" / "b", "x") == tmp_path / "a" / "b" and (tmp_path / "a" / "b").is_dir()
    assert make_folder(tmp_path / "a" / "b", "x").is_dir()  # an existing folder is kept
    assert check_folder_path(tmp_path / "new" / "deep", "x") == tmp_path / "new" / "deep"
    assert not (tmp_path / "new").exists()  # checking makes nothing
    with pytest.raises(InvalidInputError, match="the thing .* is a file, not a folder"):
        make_folder(a_file, "the thing")
    with pytest.raises(InvalidInputError, match=f"cannot be made: {a_file} is a file"):
        make_folder(a_file / "x" / "y", "the thing")
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    with pytest.raises(InvalidInputError, match="dangling is a broken link, not a folder"):
        make_folder(tmp_path / "dangling" / "x", "the thing")
    with pytest.raises(InvalidInputError, match="the demo cache folder"):
        DemoCache(a_file)  # refused at once, before any library is built


def test_an_empty_sweep_folder_is_refused(capsys) -> None:
    err = _error(capsys, ["sweep", "run", str(SPEC), "--out", ""])
    assert "--out is empty" in err, err


def test_a_folder_that_cannot_be_written_is_said(tmp_path) -> None:
    import os

    if os.geteuid() == 0:
        pytest.skip("root writes anywhere")
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    try:
        with pytest.raises(InvalidInputError, match="permission denied; choose a folder you can write"):
            make_folder(locked / "x", "the thing")
    finally:
        locked.chmod(0o700)


@pytest.mark.parametrize("command", ["sweep", "tls", "study"])
def test_an_empty_folder_path_is_refused_not_the_current_folder(command, tmp_path, capsys, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    argv = {
        "sweep": ["sweep", "run", str(SPEC), "--out", "", "--quiet"],
        "tls": ["tls", "init", ""],
        "study": ["study", "run", str(PLAN), "--out", " ", "--simulated", "--go", "auto"],
    }[command]
    err = _error(capsys, argv)
    assert "empty" in err, err
    assert sorted(p.name for p in tmp_path.iterdir() if p.name != "home") == []  # nothing made here


def test_a_folder_that_cannot_be_made_is_a_sentence(tmp_path) -> None:
    with pytest.raises(InvalidInputError, match="File name too long; choose another path"):
        make_folder(tmp_path / ("n" * 300), "x")
