"""The results log of an evaluation: one `EpisodeResult` per line, appended durably, read back for `--resume`.

`ResultsLog.append` writes a whole line, flushes it and fsyncs the file before it returns, so a result that was
reported as written survives a crash. A process killed mid-write can leave a last line without its newline;
opening the log for appending cuts that torn tail (it never held a reported result), and reading ignores it, so a
resumed run neither loses a finished episode nor records one twice. Any other malformed line is an error naming the
file and line: a log is never silently repaired beyond its torn tail.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import IO

from harnesswam._io import normal_mode
from harnesswam.errors import UserError
from harnesswam.types import EpisodeResult

Key = tuple[str, int, str, str]  # (task, seed, method, ablation): one episode of an evaluation


def key_of(result: EpisodeResult) -> Key:
    return (result.task, result.seed, result.method, result.ablation)


class ResultsLog:
    """An append-only JSONL file of episode results (module docstring)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._file: IO[bytes] | None = None
        self._keys: set[Key] = set()

    def read(self) -> list[EpisodeResult]:
        """Every complete result in the log, in order ([] when it does not exist)."""
        return list(self._results())

    def done(self) -> set[Key]:
        """The keys of the episodes the log holds."""
        return {key_of(r) for r in self._results()}

    def append(self, result: EpisodeResult) -> None:
        """Write `result` as one line and make it durable before returning; a key already in the log is refused."""
        if self._file is None:
            self._open()
        if key_of(result) in self._keys:
            raise UserError(f"{self.path}: already holds {key_of(result)}; an episode is recorded once")
        line = json.dumps(result.to_json(), allow_nan=False, separators=(",", ":")).encode() + b"\n"
        assert self._file is not None
        self._file.write(line)
        self._file.flush()
        os.fsync(self._file.fileno())
        self._keys.add(key_of(result))

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> ResultsLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _open(self) -> None:
        """Open for appending, cutting a torn last line left by a killed writer."""
        if self.path.exists():
            data = self.path.read_bytes()
            end = data.rfind(b"\n") + 1
            if end < len(data):
                with self.path.open("r+b") as f:
                    f.truncate(end)
                    f.flush()
                    os.fsync(f.fileno())
        self._keys = self.done()
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, normal_mode())
        self._file = os.fdopen(fd, "ab")

    def _results(self) -> Iterator[EpisodeResult]:
        try:
            data = self.path.read_bytes()
        except FileNotFoundError:
            return
        except OSError as exc:
            raise UserError(f"{self.path}: cannot read the results log: {exc.strerror or exc}") from None
        lines = data.split(b"\n")
        for i, line in enumerate(lines[:-1], 1):  # the last piece is "" or a torn line: never a reported result
            try:
                yield EpisodeResult.from_json(json.loads(line))
            except (json.JSONDecodeError, UnicodeDecodeError) as exc:
                raise UserError(f"{self.path}:{i}: not a JSON object: {exc}") from None
            except UserError as exc:
                raise UserError(f"{self.path}:{i}: {exc}") from None
