"""Output paths of commands that write files: checked before any work starts, written atomically."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

from harnesswam.errors import UserError


def check_output_path(path: str | Path, option: str = "--out") -> Path:
    """Raise UserError unless `path` can be created: every existing ancestor is a directory and the nearest one
    accepts new files. Creates nothing (a probe file is made and removed at once); returns the absolute path."""
    target = Path(os.path.abspath(Path(path).expanduser()))
    ancestor = target.parent
    while not ancestor.exists():
        if ancestor.is_symlink():
            raise UserError(f"{option} {path}: {ancestor} is a broken symbolic link")
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise UserError(f"{option} {path}: {ancestor} is not a directory")
    try:
        fd, probe = tempfile.mkstemp(prefix=".harnesswam-probe.", dir=ancestor)
    except OSError as exc:
        raise UserError(f"{option} {path}: cannot create files in {ancestor} ({exc.strerror or exc})") from None
    os.close(fd)
    os.unlink(probe)
    return target


def make_parent_dirs(path: Path, option: str = "--out") -> list[Path]:
    """Create the missing parent directories of `path`; returns those created (outermost first)."""
    missing = [p for p in reversed(path.parents) if not p.exists()]
    for p in missing:
        try:
            p.mkdir()
        except FileExistsError:
            if not p.is_dir():
                raise UserError(f"{option} {path}: {p} is not a directory") from None
        except OSError as exc:
            remove_empty_dirs(missing)
            raise UserError(f"{option} {path}: cannot create {p} ({exc.strerror or exc})") from None
    return missing


def remove_empty_dirs(dirs: list[Path]) -> None:
    """Remove the directories `make_parent_dirs` created, innermost first, where they are still empty."""
    for p in reversed(dirs):
        with contextlib.suppress(OSError):
            p.rmdir()
