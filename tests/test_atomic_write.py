"""Files are written whole or not at all: a temporary file beside the target, then a rename."""

from __future__ import annotations

from pathlib import Path

import pytest

from cli.common import atomic_path, atomic_write_text


def test_atomic_write_text_replaces_the_file_and_leaves_no_temporary(tmp_path: Path) -> None:
    path = tmp_path / "motor.toml"
    path.write_text("old")
    atomic_write_text(path, "new ü")
    assert path.read_text(encoding="utf-8") == "new ü"
    assert [p.name for p in tmp_path.iterdir()] == ["motor.toml"]


def test_a_failing_writer_leaves_the_old_file_and_no_temporary(tmp_path: Path) -> None:
    path = tmp_path / "trace.csv"
    path.write_text("old")
    with pytest.raises(RuntimeError), atomic_path(path) as tmp:
        tmp.write_text("half")
        raise RuntimeError("the writer failed")
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["trace.csv"]


def test_the_temporary_keeps_the_suffixes_that_choose_a_format(tmp_path: Path) -> None:
    with atomic_path(tmp_path / "frames.log.gz") as tmp:
        assert tmp.suffixes[-2:] == [".log", ".gz"] and tmp.parent == tmp_path
        tmp.write_bytes(b"")


def test_a_missing_directory_raises_oserror(tmp_path: Path) -> None:
    with pytest.raises(OSError):
        atomic_write_text(tmp_path / "nope" / "x.toml", "x")


@pytest.mark.parametrize("where", [".", "/", "{tmp}"])
def test_a_directory_is_not_a_file_to_write(tmp_path: Path, where: str) -> None:
    with pytest.raises(IsADirectoryError):
        atomic_write_text(Path(where.format(tmp=tmp_path)), "x")
