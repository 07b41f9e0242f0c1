"""`harnesswam._io`: atomic files and dataset directories with normal permissions, never replacing by accident."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from harnesswam._io import atomic_output, atomic_write, atomic_write_bytes, make_temp_dir, normal_mode, publish_dir
from harnesswam.errors import OutputExistsError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_a_written_file_has_the_umask_permissions_and_no_temporary_file_is_left(tmp_path: Path) -> None:
    path = atomic_write_bytes(tmp_path / "a.bin", b"payload")
    assert path.read_bytes() == b"payload"
    assert path.stat().st_mode & 0o777 == 0o666 & ~_umask() == normal_mode()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.bin"]


def test_an_existing_file_is_replaced_only_with_force(tmp_path: Path) -> None:
    path = tmp_path / "a.txt"
    path.write_text("old")
    with pytest.raises(OutputExistsError, match=r"a\.txt already exists; pass --force"):
        atomic_write_bytes(path, b"new")
    assert path.read_text() == "old"
    atomic_write_bytes(path, b"new", force=True)
    assert path.read_text() == "new" and sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def test_a_file_that_appears_while_writing_is_not_clobbered(tmp_path: Path) -> None:
    path = tmp_path / "race.txt"

    def write(tmp: Path) -> None:
        tmp.write_text("ours")
        path.write_text("someone else's")  # another process creates the output meanwhile

    with pytest.raises(OutputExistsError):
        atomic_write(path, write)
    assert path.read_text() == "someone else's"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["race.txt"], "temporary file removed"


def test_an_exception_or_interrupt_while_writing_leaves_nothing(tmp_path: Path) -> None:
    for exc in (ValueError("bad"), KeyboardInterrupt()):
        with pytest.raises(type(exc)), atomic_output(tmp_path / "x.mp4") as tmp:
            assert tmp.parent == tmp_path and tmp.name.startswith(".x.mp4.") and tmp.suffix == ".mp4"
            tmp.write_bytes(b"half")
            raise exc
    assert list(tmp_path.iterdir()) == []


def test_temp_dirs_get_a_normal_directory_mode_and_publish_dir_replaces_only_with_force(tmp_path: Path) -> None:
    def build(text: str) -> Path:
        tmp = make_temp_dir(tmp_path, prefix=".ds.", suffix=".partial")
        assert tmp.stat().st_mode & 0o777 == 0o777 & ~_umask(), "not mkdtemp's 0700"
        (tmp / "f.txt").write_text(text)
        return tmp

    root = tmp_path / "ds"
    root.mkdir()  # an empty directory is taken over
    publish_dir(build("one"), root)
    assert (root / "f.txt").read_text() == "one" and root.stat().st_mode & 0o777 == 0o777 & ~_umask()
    second = build("two")
    with pytest.raises(OutputExistsError, match="already exists and is not empty"):
        publish_dir(second, root)
    assert (root / "f.txt").read_text() == "one"
    publish_dir(second, root, force=True)
    assert (root / "f.txt").read_text() == "two"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"], "the old copy is deleted"


def test_the_module_is_stdlib_only() -> None:
    import subprocess

    code = "import sys, harnesswam._io; print(sorted(m for m in ('numpy', 'torch', 'mujoco') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
