"""The live terminal display of one episode (a `runtime.trace.Monitor`), for `harnesswam run`.

On a terminal it is a `rich` panel redrawn a few times a second: the task, the current node with its prompt and
attempt, bars for progress and completion, the control steps against the budget, and the last events, decisions
(with their reasons) and Task Manager calls. Anywhere else (a pipe, a CI log, the tests) it prints plain lines
instead, one per node start, event, decision, recovery, revision, error and the episode's end; nothing is redrawn.
It writes to stderr, like the progress bars of the other commands, so stdout keeps only the command's result.
"""

from __future__ import annotations

import sys
import time
from collections import deque
from typing import IO, TYPE_CHECKING, Any

if TYPE_CHECKING:
    from harnesswam.progress.base import ProgressEstimate
    from harnesswam.types import Observation

REFRESH_S = 0.25  # seconds between redraws of the terminal panel
RECENT = 6  # events, decisions and calls shown


def live_display(stream: IO[str] | None = None, label: str = "") -> LiveDisplay | PlainDisplay:
    """The rich panel if `stream` (default stderr) is a terminal, else plain lines. `label` names the method."""
    stream = sys.stderr if stream is None else stream
    isatty = getattr(stream, "isatty", None)
    return LiveDisplay(stream, label) if callable(isatty) and isatty() else PlainDisplay(stream, label)


def _line(record: dict[str, Any]) -> str | None:
    """The plain line of a record, or None for the records a line would only repeat (progress, keyframes)."""
    kind, step = record.get("kind"), record.get("step")
    match kind:
        case "episode_start":
            return f"{record.get('task')}: {record.get('instruction')} (budget {record.get('budget')} steps)"
        case "node_start":
            attempt = record.get("attempt") or 1
            what = record.get("prompt") or record.get("op")
            return f"step {step}: start {record.get('node')} ({what})" + (f", attempt {attempt}" if attempt > 1 else "")
        case "event":
            p, c = record.get("progress"), record.get("completion")
            pc = f" p={p:.2f} c={c:.2f}" if isinstance(p, float) and isinstance(c, float) else ""
            return f"step {step}: event {record.get('event')} at {record.get('node')}{pc}"
        case "decision":
            return (
                f"step {step}: {record.get('node')} -> {record.get('decision')} ({record.get('outcome')}): "
                f"{record.get('reason')}"
            )
        case "acquire":
            d = record.get("decision") or {}
            return f"step {step}: {record.get('node')} acquire -> {d.get('decision')}: {d.get('reason')}"
        case "recovery":
            return f"step {step}: recovered {record.get('node')} to (q0, u0) in {record.get('steps')} steps"
        case "revision":
            r = record.get("revision") or {}
            return f"step {step}: revision {r.get('index')} ({r.get('reason')}): +{len(r.get('added') or [])} nodes"
        case "error":
            return f"step {step}: error {record.get('error')}: {record.get('message')}"
        case "episode_end":
            return f"step {step}: {record.get('status')}: {record.get('reason')} ({record.get('calls')} calls)"
    return None


class PlainDisplay:
    """One line per notable record (module docstring)."""

    def __init__(self, stream: IO[str], label: str = "") -> None:
        self.stream, self.label = stream, label

    def record(self, record: dict[str, Any]) -> None:
        line = _line(record)
        if line is not None:
            print(f"run: {line}", file=self.stream, flush=True)

    def frame(self, obs: Observation, estimate: ProgressEstimate | None, node: str | None) -> None:
        pass

    def close(self) -> None:
        pass


class LiveDisplay:
    """The rich panel (module docstring); redrawn from the loop's own thread, at most every `REFRESH_S`."""

    def __init__(self, stream: IO[str], label: str = "") -> None:
        from rich.console import Console
        from rich.live import Live

        self.label = label
        self.console = Console(file=stream, highlight=False)
        self.task = self.instruction = self.node = self.prompt = ""
        self.budget = self.step = self.calls = self.node_budget = self.node_start = 0
        self.attempt = 1
        self.p: float | None = None
        self.c: float | None = None
        self.status = "running"
        self.recent: deque[str] = deque(maxlen=RECENT)
        self.tm: deque[str] = deque(maxlen=3)
        self._last = 0.0
        self._live = Live(console=self.console, auto_refresh=False, transient=False)
        self._live.start()

    def record(self, record: dict[str, Any]) -> None:
        kind = record.get("kind")
        if kind == "episode_start":
            self.task, self.instruction = str(record.get("task")), str(record.get("instruction"))
            self.budget = int(record.get("budget") or 0)
        elif kind == "node_start":
            self.node, self.prompt = str(record.get("node")), str(record.get("prompt") or record.get("op") or "")
            self.attempt, self.node_budget = int(record.get("attempt") or 1), int(record.get("budget") or 0)
            self.node_start, self.p, self.c = int(record.get("step") or 0), None, None
        elif kind == "call":
            call = record.get("call") or {}
            self.calls += 1
            latency = call.get("latency_s")
            took = f" {latency:.2f} s" if isinstance(latency, float) else ""
            self.tm.append(f"#{call.get('index')} {call.get('kind')} at step {record.get('step')}{took}")
        elif kind == "episode_end":
            self.status = f"{record.get('status')}: {record.get('reason')}"
        line = _line(record) if kind in ("event", "decision", "acquire", "recovery", "revision", "error") else None
        if line is not None:
            self.recent.append(line)
        if kind in ("node_start", "decision", "acquire", "episode_end", "error"):
            self._draw(force=True)

    def frame(self, obs: Observation, estimate: ProgressEstimate | None, node: str | None) -> None:
        self.step = obs.step
        if estimate is not None:
            self.p, self.c = estimate.progress, estimate.completion
        self._draw()

    def close(self) -> None:
        self._draw(force=True)
        self._live.stop()

    def _draw(self, force: bool = False) -> None:
        now = time.monotonic()
        if force or now - self._last >= REFRESH_S:
            self._last = now
            self._live.update(self._panel(), refresh=True)

    def _panel(self) -> Any:
        from rich.markup import escape
        from rich.panel import Panel
        from rich.table import Table

        grid = Table.grid(padding=(0, 1))
        grid.add_column(style="bold", no_wrap=True)
        grid.add_column()
        grid.add_row("task", escape(f"{self.task}  {self.label}".strip()))
        grid.add_row("", escape(self.instruction))
        grid.add_row("node", escape(f"{self.node or '-'}  (attempt {self.attempt})  {self.prompt}"))
        for name, value, style in (("progress", self.p, "blue"), ("completion", self.c, "dark_orange")):
            filled = round(40 * min(1.0, max(0.0, value or 0.0)))
            shown = f"{value:.2f}" if value is not None else "-"
            grid.add_row(name, f"[{style}]{'█' * filled}[/][grey39]{'░' * (40 - filled)}[/] {shown}")
        node_steps = max(0, self.step - self.node_start) if self.node else 0
        grid.add_row("steps", f"{self.step} / {self.budget}   (node {node_steps} / {self.node_budget or '-'})")
        grid.add_row("calls", f"{self.calls} Task Manager calls" + (f"; last {escape(self.tm[-1])}" if self.tm else ""))
        for i, line in enumerate(self.recent):
            grid.add_row("recent" if i == 0 else "", escape(line))
        grid.add_row("status", escape(self.status))
        return Panel(grid, title="harnesswam run", border_style="cyan")
