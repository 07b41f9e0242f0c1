"""Atomic output, the one way HarnessWAM writes a file or a dataset directory (stdlib only: `state/` uses it).

A file is written to a temporary name in its target directory, flushed to disk (fsync), given a normal file's
permissions (0666 less the umask; `tempfile` would leave 0600) and renamed into place. An existing target is
replaced only with ``force``; without it the rename itself refuses (a hard link fails on an existing name), so
a file that appears while the output is written is not clobbered either. On any exception or interrupt the
temporary file is removed and nothing else has changed.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

from harnesswam.errors import OutputExistsError


def umask() -> int:
    """The process umask (from /proc where it can be read without setting it, else set and restored at once)."""
    with contextlib.suppress(OSError, ValueError):
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def normal_mode(*, directory: bool = False) -> int:
    """The permissions `open()`/`mkdir()` give a new file or directory under the current umask."""
    return (0o777 if directory else 0o666) & ~umask()


@contextlib.contextmanager
def atomic_output(path: str | Path, *, force: bool = False, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` to write; when the block ends, publish it at ``path``.

    ``suffix`` (default: the target's) ends the temporary name, for writers that pick the format from it (ffmpeg).
    Raises `OutputExistsError` before the block runs, and again at the rename, if ``path`` exists and not
    ``force``."""
    target = Path(path)
    if not force and (target.exists() or target.is_symlink()):
        raise OutputExistsError(target)
    fd, name = tempfile.mkstemp(
        prefix=f".{target.name}.", suffix=target.suffix if suffix is None else suffix, dir=target.parent
    )
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        _fsync(tmp)
        os.chmod(tmp, normal_mode())
        _publish(tmp, target, force)
        _fsync(target.parent)
    finally:
        tmp.unlink(missing_ok=True)


def atomic_write(path: str | Path, write: Callable[[Path], object], *, force: bool = False) -> Path:
    """Call ``write(tmp)`` to fill a temporary file and publish it at ``path`` as `atomic_output` does."""
    with atomic_output(path, force=force) as tmp:
        write(tmp)
    return Path(path)


def atomic_write_bytes(path: str | Path, data: bytes, *, force: bool = False) -> Path:
    """Publish ``data`` at ``path`` atomically."""
    return atomic_write(path, lambda tmp: tmp.write_bytes(data), force=force)


def make_temp_dir(parent: Path, prefix: str, suffix: str = "") -> Path:
    """A new empty directory in ``parent`` with a normal directory's permissions (`mkdtemp` makes it 0700)."""
    tmp = Path(tempfile.mkdtemp(prefix=prefix, suffix=suffix, dir=parent))
    os.chmod(tmp, normal_mode(directory=True))
    return tmp


def publish_dir(tmp: Path, root: Path, *, force: bool = False) -> None:
    """Rename the finished directory ``tmp`` to ``root``. An empty directory at ``root`` is replaced; a
    non-empty one only with ``force`` (moved aside first and deleted once ``tmp`` is in place)."""
    for path in _files(tmp):
        _fsync(path)
    if root.is_dir() and not any(root.iterdir()):
        root.rmdir()
    if not root.exists():
        tmp.rename(root)
        _fsync(root.parent)
        return
    if not force:
        raise OutputExistsError(root)
    old = Path(tempfile.mkdtemp(prefix=f".{root.name}.", suffix=".old", dir=root.parent))
    old.rmdir()
    root.rename(old)
    try:
        tmp.rename(root)
    except BaseException:
        old.rename(root)
        raise
    _fsync(root.parent)
    shutil.rmtree(old, ignore_errors=True)


def _files(root: Path) -> Iterator[Path]:
    for base, _, names in os.walk(root):
        for name in names:
            yield Path(base) / name


def _publish(tmp: Path, target: Path, force: bool) -> None:
    if force:
        os.replace(tmp, target)
        return
    try:
        os.link(tmp, target)  # fails if the target exists, unlike rename
    except FileExistsError:
        raise OutputExistsError(target) from None
    except OSError:  # a filesystem without hard links
        if target.exists():
            raise OutputExistsError(target) from None
        os.replace(tmp, target)


def _fsync(path: Path) -> None:
    """Flush a file's (or a directory's entries') data to disk; directories that cannot be opened are skipped."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
