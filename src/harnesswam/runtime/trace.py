"""The episode trace: one JSON object per line for everything the loop does, and where its time went.

Record kinds (each line has ``kind``, ``step`` (control steps since reset) and ``t`` (seconds since the episode
started)): ``episode_start``, ``plan`` (a raw plan), ``projection`` (the compiled
plan or its violations), ``node_start`` / ``node_end``, ``event``, ``decision`` (with its reason and deltas),
``call`` (a Task Manager call with latency, tokens and attempts), ``binding``, ``belief_delta`` (the facts a Task
Manager call added or changed, and the keys it removed), ``recovery``, ``revision``, ``acquire`` (a
cognitive node or an observe decision), ``progress`` (the estimates of one executed chunk), ``keyframe`` (both
views, JPEG data URLs, at each step the Task Manager was asked about), ``goal`` (the final verification) and
``episode_end`` (the outcome and the time per part of the loop). Lines are flushed as they are written, so a
trace is complete up to the moment a process died; `read_trace` reads one back and names the line of anything
malformed.

A `Monitor` (a live display, a video writer) sees every record as it is written and every observation the loop
steps through (`Trace.frame`); frames are never written to the file.

`Timer` accounts wall time to the parts of the loop: ``sim`` (env stepping and rendering), ``wam`` (inference),
``progress`` (the progress model), ``manager`` (Task Manager calls), ``recovery`` (driving back); what is left is
the harness's own overhead.
"""

from __future__ import annotations

import contextlib
import json
import math
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, Protocol

from harnesswam.errors import UserError

if TYPE_CHECKING:
    from harnesswam.progress.base import ProgressEstimate
    from harnesswam.types import Observation

TRACE_FORMAT = "harnesswam.trace/v1"
PARTS = ("sim", "wam", "progress", "manager", "recovery")


class TraceError(UserError):
    """A trace file that cannot be read; the message names the file and line."""


class Timer:
    """Wall time per part of the loop (see the module docstring)."""

    def __init__(self) -> None:
        self.start = time.perf_counter()
        self.spent = dict.fromkeys(PARTS, 0.0)

    @contextlib.contextmanager
    def part(self, name: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.spent[name] += time.perf_counter() - t0

    def elapsed(self) -> float:
        return time.perf_counter() - self.start

    def summary(self) -> dict[str, float]:
        """Seconds per part, the harness's own share (``harness``) and the ``total``."""
        total = self.elapsed()
        own = max(0.0, total - sum(self.spent.values()))
        return {**{k: round(v, 6) for k, v in self.spent.items()}, "harness": round(own, 6), "total": round(total, 6)}


class Monitor(Protocol):
    """Something that watches an episode as it runs (see the module docstring)."""

    def record(self, record: dict[str, Any]) -> None:
        """A trace record, as written."""
        ...

    def frame(self, obs: Observation, estimate: ProgressEstimate | None, node: str | None) -> None:
        """An observation the loop stepped to, the progress estimate made on it and the active node."""
        ...


class Trace:
    """Writes trace records to a JSONL file (or keeps them in memory when `path` is None).

    `keyframe_size` is the side in pixels of the keyframe images (0: no keyframe records); `monitors` watch the
    records and frames as they come."""

    def __init__(
        self,
        path: str | Path | None = None,
        timer: Timer | None = None,
        keyframe_size: int = 128,
        monitors: tuple[Monitor, ...] = (),
    ) -> None:
        self.path = None if path is None else Path(path)
        self.timer = timer or Timer()
        self.keyframe_size = keyframe_size
        self.monitors = tuple(monitors)
        self.records: list[dict[str, Any]] = []
        self._keyframes: set[int] = set()
        self._file: IO[str] | None = None
        if self.path is not None:
            self._file = self.path.open("x", encoding="utf-8")  # never overwrite a trace

    def write(self, kind: str, step: int, **fields: Any) -> None:
        record = {"kind": kind, "step": int(step), "t": round(self.timer.elapsed(), 6), **fields}
        line = json.dumps(_finite(record), allow_nan=False, default=_json_default, separators=(",", ":"))
        record = json.loads(line)
        self.records.append(record)
        if self._file is not None:
            self._file.write(line + "\n")
            self._file.flush()
        for monitor in self.monitors:
            monitor.record(record)

    def error(self, step: int, exc: BaseException) -> None:
        """An ``error`` record of `exc` (call inside its ``except``: the traceback is the current one)."""
        import traceback

        self.write("error", step, error=type(exc).__name__, message=str(exc)[:2000],
                   traceback=traceback.format_exc(limit=20)[-8000:])  # fmt: skip

    def end(self, step: int, status: str, reason: str, calls: int, recoveries: int, revisions: int) -> None:
        """The ``episode_end`` record, with the time per part of the loop."""
        self.write("episode_end", step, status=status, reason=reason, calls=calls, recoveries=recoveries,
                   revisions=revisions, time=self.timer.summary())  # fmt: skip

    def start(self, env: Any, obs: Observation, ablation: str, planner: str) -> None:
        """The ``episode_start`` record of an episode of `env` (an `Env`), and its first frame to the monitors."""
        self.write("episode_start", obs.step, format=TRACE_FORMAT, task=env.task_id, budget=env.step_budget,
                   instruction=env.instruction, ablation=ablation, planner=planner)  # fmt: skip
        self.frame(obs, None, None)

    def frame(self, obs: Observation, estimate: ProgressEstimate | None, node: str | None) -> None:
        """Show `obs` to the monitors (nothing is written)."""
        for monitor in self.monitors:
            monitor.frame(obs, estimate, node)

    def keyframe(self, obs: Observation) -> None:
        """A ``keyframe`` record of both views of `obs` (once per control step; none when keyframe_size is 0)."""
        if not self.keyframe_size or obs.step in self._keyframes:
            return
        self._keyframes.add(obs.step)
        views = {name: jpeg_data_url(image, self.keyframe_size) for name, image in
                 (("agent", obs.agent_rgb), ("wrist", obs.wrist_rgb))}  # fmt: skip
        self.write("keyframe", obs.step, keyframe=f"kf{obs.step}", views=views)

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def jpeg_data_url(image: Any, size: int, quality: int = 85) -> str:
    """An HxWx3 uint8 image resized to `size` x `size` as a ``data:image/jpeg;base64`` URL."""
    import base64
    import io

    from PIL import Image

    picture = Image.fromarray(image)
    if picture.size != (size, size):
        picture = picture.resize((size, size), Image.BILINEAR)
    buffer = io.BytesIO()
    picture.save(buffer, format="JPEG", quality=quality)
    return "data:image/jpeg;base64," + base64.b64encode(buffer.getvalue()).decode("ascii")


def _finite(value: Any) -> Any:
    """`value` with every non-finite float replaced by None (strict JSON has no NaN)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def _json_default(value: Any) -> Any:
    if hasattr(value, "to_json"):
        return value.to_json()
    if hasattr(value, "tolist"):  # numpy scalars and arrays
        return value.tolist()
    if isinstance(value, (set, frozenset)):
        return sorted(value, key=str)
    return str(value)


def read_trace(path: str | Path) -> list[dict[str, Any]]:
    """The records of a trace file, in order; a malformed line raises `TraceError` naming it."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise TraceError(f"{path}: cannot read the trace: {exc.strerror or exc}") from None
    records = []
    for i, line in enumerate(lines, 1):
        try:
            record = json.loads(line)
        except json.JSONDecodeError as exc:
            raise TraceError(f"{path}:{i}: not a JSON object: {exc.msg}") from None
        if not isinstance(record, dict) or not {"kind", "step", "t"} <= set(record):
            raise TraceError(f"{path}:{i}: a trace record needs kind, step and t")
        records.append(record)
    if not records or records[0]["kind"] != "episode_start" or records[0].get("format") != TRACE_FORMAT:
        raise TraceError(f"{path}: not a {TRACE_FORMAT} trace (no episode_start record first)")
    return records
