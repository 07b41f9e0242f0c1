"""One episode in progress (`Run`): the env, the WAM, the last observation, the task state, the counters the loop's
bounds are checked against, and the bookkeeping every part of the loop shares: asking the Task Manager (timed,
counted, bounded, traced) and ending a node's attempt (graph status, memory, trace)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

from harnesswam.envs.base import Env
from harnesswam.runtime.config import HarnessConfig
from harnesswam.runtime.trace import Trace
from harnesswam.state.memory import AttemptOutcome
from harnesswam.state.nodes import Node, NodeStatus
from harnesswam.state.task import TaskState
from harnesswam.types import BudgetExhausted, Event, ExitStatus, Observation
from harnesswam.wam.base import WAM

T = TypeVar("T")


@dataclass(frozen=True)
class LoopOutcome:
    """How the loop ended, and what it did."""

    status: ExitStatus
    reason: str
    steps: int
    manager_calls: int
    recoveries: int
    replans: int
    state: TaskState | None  # the final task state (None if initialization itself failed)


@dataclass
class Run:
    """One episode in progress (module docstring)."""

    env: Env
    wam: WAM
    obs: Observation
    trace: Trace
    config: HarnessConfig
    state: TaskState = field(default=None)  # type: ignore[assignment]
    calls: int = 0  # Task Manager calls
    decisions: int = 0  # Task Manager decisions (events and cognitive nodes)
    recoveries: int = 0
    revisions: int = 0
    retry: str | None = None  # the failed node the Task Manager chose to retry after a recovery
    unprojected: str = ""  # why the graph last failed to project onto the scene (a fixed plan keeps it unrendered)
    _look: Observation | None = field(default=None, repr=False)  # the view of the step `look` last rendered

    @property
    def left(self) -> int:
        """Control steps left of the task budget Omega."""
        return max(0, self.env.step_budget - self.obs.step)

    def outcome(self, status: ExitStatus, reason: str) -> LoopOutcome:
        return LoopOutcome(status, reason, self.obs.step, self.calls, self.recoveries, self.revisions, self.state)

    def look(self) -> Observation:
        """What the Task Manager sees now: the env's view (`Env.view`, at the view resolution, which may be finer
        than every step's observation), rendered once per step and only when a call needs it."""
        if self._look is None or self._look.step != self.obs.step:
            with self.trace.timer.part("sim"):
                self._look = self.env.view()
        return self._look

    def ask(self, call: Callable[[], T], decision: bool = False, state: TaskState | None = None) -> T:
        """One Task Manager call, timed, counted and bounded. A keyframe of the views goes to the trace first, and
        the reasoner calls and binding events the call recorded in `state`'s memory (the episode's task state by
        default; the returned state for initialize) after it."""
        if decision:
            self.decisions += 1
            if self.decisions > self.config.max_decisions:
                raise BudgetExhausted(f"more than {self.config.max_decisions} Task Manager decisions (max_decisions)")
        self.calls += 1  # only a call that is made
        state = state or self.state
        calls, bindings = (len(state.memory.calls()), len(state.memory.bindings())) if state is not None else (0, 0)
        before = _facts(self.state)
        self.trace.keyframe(self.look())
        with self.trace.timer.part("manager"):
            result = call()
        state = result if isinstance(result, TaskState) else state
        if state is not None:
            for record in state.memory.calls()[calls:]:
                self.trace.write("call", self.obs.step, call=record.to_json())
            for record in state.memory.bindings()[bindings:]:
                self.trace.write("binding", self.obs.step, binding=record.to_json())
        after = _facts(result if isinstance(result, TaskState) else self.state)
        changed = [fact for key, fact in after.items() if before.get(key) != fact]
        removed = [list(key) for key in before if key not in after]
        if changed or removed:
            self.trace.write("belief_delta", self.obs.step, facts=changed, removed=removed)
        return result

    def finish(
        self, node: Node, outcome: AttemptOutcome, start_step: int, reason: str, failure: str | None = None
    ) -> None:
        """End the current attempt of `node`: its status, its memory record and a ``node_end`` trace record."""
        graph, step = self.state.graph, self.obs.step
        if graph.status(node.id) is NodeStatus.RUNNING:
            (graph.mark_done if outcome is AttemptOutcome.DONE else graph.mark_failed)(node.id)
        self.state.memory.record_attempt(node.id, outcome, start_step, step, failure, reason[:500])
        self.trace.write("node_end", step, node=node.id, outcome=outcome.value, failure=failure, reason=reason)

    def keep_bindings(self, view: TaskState, reason: str) -> None:
        """A view that kept nothing (w/o task state) still binds variables: execution needs the bindings."""
        if view is self.state:
            return
        for var, entity in view.graph.bindings.items():
            if self.state.graph.bindings.get(var) != entity:
                self.state.bind(var, entity, self.obs.step, "current view", reason=reason)


def _facts(state: TaskState | None) -> dict[tuple[str, str, str | None], dict[str, Any]]:
    """The belief's facts by key (subject, predicate, object), as JSON."""
    if state is None:
        return {}
    return {(f.subject, f.predicate, f.object): f.to_json() for f in state.belief.facts()}


def event_record(event: Event) -> dict[str, Any]:
    """The trace fields of an event."""
    return {
        "event": event.kind.value,
        "node": event.node_id,
        "node_step": event.step,
        "progress": event.progress,
        "completion": event.completion,
        "detail": event.detail,
    }
