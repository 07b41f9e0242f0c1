"""The event-driven dual-timescale loop: the paper's Algorithm 1, line for line.

`Harness(manager, progress, profile, config).run(env, wam, obs)` runs one episode from its first observation and
returns a `LoopOutcome`. The fast loop infers action chunks, steps the env and feeds the progress model; the slow
loop (the Task Manager) is asked only at events. Every part the ablations change is a component
(`runtime/components.py`); the loop holds no special case for a task or an ablation. The episode's score (the
judge's stage predicates) is not the loop's business: `runtime/episode.py` adds it.

Termination: every motor attempt takes at least one control step of the task budget Omega; cognitive nodes,
observe decisions and revisions take none, but decisions (`max_decisions`), revisions (`max_revisions`) and
attempts per node (`max_attempts`) are bounded, and a graph grows only by revisions. So every episode ends.
"""

from __future__ import annotations

import traceback
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, TypeVar

from harnesswam.envs.base import Env
from harnesswam.manager.context import DecisionContext, ExecutionState, ProgressSummary
from harnesswam.manager.manager import TaskManager
from harnesswam.progress.base import ProgressEstimate, ProgressModel
from harnesswam.runtime.components import components_for
from harnesswam.runtime.config import HarnessConfig
from harnesswam.runtime.trace import TRACE_FORMAT, Trace
from harnesswam.skills.capabilities import CapabilityProfile
from harnesswam.skills.results import Infeasible, Violation
from harnesswam.state.memory import AttemptOutcome
from harnesswam.state.nodes import Node, NodeKind, NodeStatus
from harnesswam.state.task import TaskState
from harnesswam.types import (
    BudgetExhausted,
    Decision,
    DecisionKind,
    EpisodeEnd,
    Event,
    ExitStatus,
    Observation,
    Terminated,
)
from harnesswam.wam.base import WAM

T = TypeVar("T")
D = DecisionKind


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
class _Episode:
    env: Env
    wam: WAM
    obs: Observation
    state: TaskState = field(default=None)  # type: ignore[assignment]
    calls: int = 0
    decisions: int = 0
    recoveries: int = 0
    revisions: int = 0
    retry: str | None = None  # the failed node the Task Manager chose to retry after a recovery

    @property
    def left(self) -> int:
        """Control steps left of the task budget Omega."""
        return max(0, self.env.step_budget - self.obs.step)


class Harness:
    """Algorithm 1 over a Task Manager, a progress model and a WAM's capability profile (module docstring)."""

    def __init__(
        self,
        manager: TaskManager,
        progress: ProgressModel,
        profile: CapabilityProfile,
        config: HarnessConfig | None = None,
        trace: Trace | None = None,
    ) -> None:
        self.manager, self.progress, self.profile = manager, progress, profile
        self.config = config or HarnessConfig()
        self.parts = components_for(self.config, profile)
        self.trace = trace or Trace()

    def run(self, env: Env, wam: WAM, obs: Observation) -> LoopOutcome:
        """One episode from its first observation `obs`. Whatever a component raises ends the episode with status
        error (the trace records the exception and its traceback); only interrupts propagate."""
        ep = _Episode(env, wam, obs)
        self.trace.write(
            "episode_start",
            obs.step,
            format=TRACE_FORMAT,
            task=env.task_id,
            budget=env.step_budget,
            instruction=env.instruction,
            ablation=self.config.ablation,
        )
        status, reason = ExitStatus.ERROR, "interrupted"
        try:
            status, reason = self._episode(ep)
        except EpisodeEnd as end:
            status, reason = end.status, end.reason
        except Exception as exc:  # a component failed: the episode ends in error, with a complete trace
            status, reason = ExitStatus.ERROR, f"{type(exc).__name__}: {exc}"
            self.trace.write(
                "error",
                ep.obs.step,
                error=type(exc).__name__,
                message=str(exc)[:2000],
                traceback=traceback.format_exc(limit=20)[-8000:],
            )
        finally:
            self.trace.write(
                "episode_end",
                ep.obs.step,
                status=status.value,
                reason=reason,
                calls=ep.calls,
                recoveries=ep.recoveries,
                revisions=ep.revisions,
                time=self.trace.timer.summary(),
            )
        return LoopOutcome(status, reason, ep.obs.step, ep.calls, ep.recoveries, ep.revisions, ep.state)

    # -- Algorithm 1 ----------------------------------------------------------------------------------------------

    def _episode(self, ep: _Episode) -> tuple[ExitStatus, str]:
        ep.state = self._ask(ep, lambda: self.manager.initialize(ep.env.instruction, ep.obs))  # (B, M) <- Initialize
        self.trace.write("belief", ep.obs.step, facts=[f.to_json() for f in ep.state.belief.facts()])
        self._plan(ep, "initial plan")  # G <- Project(Plan(x, B, M))
        graph = ep.state.graph
        while ep.left > 0 and not graph.is_complete():
            node = self._select(ep)
            if node is None:
                raise Terminated(f"no node is ready but {list(graph.pending())} are unfinished")
            if node.kind is NodeKind.COGNITIVE:
                self._cognitive(ep, node)
            else:
                self._motor(ep, node)
            graph = ep.state.graph
        if not graph.is_complete():
            raise BudgetExhausted(f"the task budget of {ep.env.step_budget} control steps is spent")
        verdict = self._ask(ep, lambda: self.manager.verify_goal(ep.state, ep.obs))
        self.trace.write(
            "goal", ep.obs.step, satisfied=verdict.satisfied, reason=verdict.reason, evidence=list(verdict.evidence)
        )
        if verdict.satisfied:
            return ExitStatus.SUCCESS, f"every required node is done and the goal is verified: {verdict.reason}"
        return ExitStatus.FAILURE, f"every required node is done but the goal is not verified: {verdict.reason}"

    def _select(self, ep: _Episode) -> Node | None:
        """SelectReadyNode: the node chosen for a retry, else the first ready node in plan order."""
        retry, ep.retry = ep.retry, None
        return ep.state.graph.node(retry) if retry is not None else ep.state.graph.next_ready()

    def _cognitive(self, ep: _Episode, node: Node) -> None:
        """Acquire evidence and update B, M, bindings; mark v complete and reproject the unexecuted graph."""
        state, step = ep.state, ep.obs.step
        state.graph.mark_running(node.id)
        self.trace.write("node_start", step, node=node.id, op=node.op, node_kind="cognitive")
        decision = self._ask(ep, lambda: self.manager.acquire(state, ep.obs, node.id), decision=True)
        self.trace.write("acquire", step, node=node.id, decision=decision.to_json())
        done = decision.decision in (D.ADVANCE, D.OBSERVE, D.CONTINUE)
        self._finish(ep, node, AttemptOutcome.DONE if done else AttemptOutcome.FAILED, step, decision.reason)
        if decision.decision is D.TERMINATE:
            raise Terminated(decision.reason or f"terminated at {node.id}")
        if done:
            self._revise(ep, f"after {node.id} ({node.op})")
        else:
            self._plan(ep, decision.reason or f"{node.id} could not be served", supersede=(node.id,))

    def _motor(self, ep: _Episode, node: Node) -> None:
        """Save (q0, u0), activate v, and run the fast loop until a decision ends the node."""
        state, cfg = ep.state, self.config
        if node.prompt is None:
            unbound = state.graph.unbound(node)
            raise Terminated(f"motor node {node.id} ({node.op}) has no executable prompt (unbound: {unbound})")
        budget = node.budget or cfg.default_node_budget
        attempt = state.memory.attempt_count(node.id) + 1
        start, start_step = ep.env.embodiment_state(), ep.obs.step
        state.graph.mark_running(node.id)
        self.trace.write(
            "node_start",
            start_step,
            node=node.id,
            op=node.op,
            node_kind="motor",
            prompt=node.prompt,
            attempt=attempt,
            budget=budget,
            q0=start.to_json(),
        )
        with self.trace.timer.part("wam"):
            ep.wam.reset(node.prompt)
        with self.trace.timer.part("progress"):
            self.progress.reset(node.prompt)
        self.parts.events.reset(node.id, budget, dict(state.graph.bindings))
        recent: deque[ProgressEstimate] = deque(maxlen=cfg.summary_window)
        while True:
            if ep.left == 0:
                self._finish(ep, node, AttemptOutcome.FAILED, start_step, "task budget spent", failure="budget")
                raise BudgetExhausted(f"the task budget of {ep.env.step_budget} control steps is spent at {node.id}")
            events = self._fast_loop(ep, recent)
            if not events:
                continue
            for event in events:
                self.trace.write("event", ep.obs.step, **_event_json(event))
            event = events[0]
            decision = self.parts.switching.settle(event) or self._decide(ep, node, event, recent, budget, attempt)
            decision = self.parts.restorer.review(event, decision)
            self.trace.write("decision", ep.obs.step, node=node.id, event=event.kind.value, **decision.to_json())
            if self._act(ep, node, decision, start, start_step, attempt):
                return

    def _fast_loop(self, ep: _Episode, recent: deque[ProgressEstimate]) -> list[Event]:
        """Infer one chunk and execute it, pushing each observation to the progress model; stop at an event."""
        timer = self.trace.timer
        with timer.part("wam"):
            chunk = ep.wam.infer(ep.obs)
        for action in chunk.actions:
            with timer.part("sim"):
                ep.obs = ep.env.step(action)
            with timer.part("progress"):
                estimate = self.progress.push(ep.obs)
            recent.append(estimate)
            events = self.parts.events.update(estimate, dict(ep.state.graph.bindings))
            if events or ep.left == 0:
                return events
        return []

    def _decide(
        self, ep: _Episode, node: Node, event: Event, recent: Sequence[ProgressEstimate], budget: int, attempt: int
    ) -> Decision:
        """(nu, d, Delta B, Delta beta, rho) <- T(x, o, B, G, M, r, s_hat), on the state the view gives."""
        view = self.parts.view.for_decision(ep.state)
        steps = recent[-1].step if recent else 0  # control steps of this attempt (estimates since the reset)
        summary = ProgressSummary.of(list(recent), steps, self.config.summary_window)
        execution = ExecutionState(node.id, budget, summary.steps, ep.left, attempt)
        context = DecisionContext.of(view, ep.obs, summary, execution, event)
        decision = self._ask(ep, lambda: self.manager.decide(view, context), decision=True)
        if view is not ep.state:  # the view kept nothing; execution still needs the bindings
            for var, entity in decision.binding_delta.items():
                ep.state.bind(var, entity, ep.obs.step, "decision", reason=decision.reason)
        return decision

    def _act(self, ep: _Episode, node: Node, decision: Decision, start: Any, start_step: int, attempt: int) -> bool:
        """Act on d; True when the node is no longer active."""
        kind, reason = decision.decision, decision.reason
        if kind is D.CONTINUE:
            self._after(ep, decision)
            return False
        if kind is D.OBSERVE:  # acquire additional evidence and update the task state
            self._ask(ep, lambda: self.manager.observe(ep.state, ep.obs))
            self._after(ep, decision)
            return False
        if kind is D.ADVANCE:
            self._finish(ep, node, AttemptOutcome.DONE, start_step, reason)
            self._after(ep, decision)
            return True
        failure = {D.REPLAN: "replan", D.RECOVER: "recover", D.TERMINATE: "terminate"}[kind]
        self._finish(ep, node, AttemptOutcome.FAILED, start_step, reason, failure=failure)
        if kind is D.TERMINATE:
            raise Terminated(reason or f"the Task Manager terminated at {node.id}")
        if kind is D.RECOVER:  # restore (q0, u0), clear the WAM, then retry v or revise the suffix
            with self.trace.timer.part("recovery"):
                ep.obs, record = self.parts.restorer.restore(
                    ep.env, ep.wam, start, node.prompt or "", node.id, attempt, reason
                )
            ep.recoveries += 1
            self.trace.write("recovery", ep.obs.step, **record.to_json())
            if not decision.revise:
                if attempt >= self.config.max_attempts:
                    raise Terminated(f"{node.id} failed {attempt} times (max_attempts {self.config.max_attempts})")
                ep.retry = node.id
                return True
        self._plan(ep, reason or f"{kind.value} at {node.id}", supersede=(node.id,))
        return True

    # -- plans ----------------------------------------------------------------------------------------------------

    def _plan(self, ep: _Episode, reason: str, supersede: Sequence[str] = ()) -> None:
        """Plan and project, replanning with the violations while the projection fails (bounded)."""
        state, violations = ep.state, ()
        initial = not state.graph.nodes
        for _ in range(self.config.max_projection_failures):
            raw = self._ask(ep, lambda v=violations: self.manager.plan(state, v))
            if not initial:
                raw = _namespaced(raw, f"r{len(state.memory.revisions()) + 1}_")
            self.trace.write("plan", ep.obs.step, reason=reason, plan=raw)
            result = self.parts.projector.project(raw, state.scene())
            self.trace.write("projection", ep.obs.step, result=result.to_json())
            if not isinstance(result, Infeasible):
                if initial:
                    state.adopt(result)
                else:
                    self._count_revision(ep)
                    revision = state.revise(result, reason, ep.obs.step, supersede=supersede)
                    self.trace.write("revision", ep.obs.step, revision=revision.to_json())
                return
            violations = result.violations
        raise Terminated(
            f"no executable plan after {self.config.max_projection_failures} projections: "
            f"{sorted({v.code.value for v in violations})}"
        )

    def _revise(self, ep: _Episode, reason: str) -> None:
        """Reproject the unexecuted suffix against the current belief and bindings; replan if it is infeasible."""
        state = ep.state
        if not state.graph.pending():
            return
        result = self.parts.projector.reproject(state.graph, state.scene())
        if isinstance(result, Infeasible):
            self.trace.write("projection", ep.obs.step, result=result.to_json())
            self._plan(ep, f"{reason}: the suffix is infeasible ({_codes(result.violations)})")
            return
        if [n.to_json() for n in result.nodes] != [n.to_json() for n in state.graph.nodes]:
            self._count_revision(ep)
            revision = state.revise(result, reason, ep.obs.step)
            self.trace.write("revision", ep.obs.step, revision=revision.to_json())

    def _after(self, ep: _Episode, decision: Decision) -> None:
        if decision.revise:
            self._revise(ep, decision.reason or "the Task Manager asked for a revision")

    def _count_revision(self, ep: _Episode) -> None:
        if ep.revisions >= self.config.max_revisions:  # counted only once it is allowed to happen
            raise Terminated(f"more than {self.config.max_revisions} plan revisions (max_revisions)")
        ep.revisions += 1

    # -- bookkeeping ----------------------------------------------------------------------------------------------

    def _finish(
        self,
        ep: _Episode,
        node: Node,
        outcome: AttemptOutcome,
        start_step: int,
        reason: str,
        failure: str | None = None,
    ) -> None:
        graph, step = ep.state.graph, ep.obs.step
        if graph.status(node.id) is NodeStatus.RUNNING:
            (graph.mark_done if outcome is AttemptOutcome.DONE else graph.mark_failed)(node.id)
        ep.state.memory.record_attempt(node.id, outcome, start_step, step, failure, reason[:500])
        self.trace.write("node_end", step, node=node.id, outcome=outcome.value, failure=failure, reason=reason)

    def _ask(self, ep: _Episode, call: Callable[[], T], decision: bool = False) -> T:
        """One Task Manager call, timed, counted and bounded."""
        if decision:
            ep.decisions += 1
            if ep.decisions > self.config.max_decisions:
                raise BudgetExhausted(f"more than {self.config.max_decisions} Task Manager decisions (max_decisions)")
        ep.calls += 1  # only a call that is made
        memory = ep.state.memory if ep.state is not None else None
        calls, bindings = (len(memory.calls()), len(memory.bindings())) if memory is not None else (0, 0)
        with self.trace.timer.part("manager"):
            result = call()
        state = result if isinstance(result, TaskState) else ep.state
        if state is not None:  # what the call recorded: its reasoner calls and binding events
            for record in state.memory.calls()[calls:]:
                self.trace.write("call", ep.obs.step, call=record.to_json())
            for record in state.memory.bindings()[bindings:]:
                self.trace.write("binding", ep.obs.step, binding=record.to_json())
        return result


def _event_json(event: Event) -> dict[str, Any]:
    return {
        "event": event.kind.value,
        "node": event.node_id,
        "node_step": event.step,
        "progress": event.progress,
        "completion": event.completion,
        "detail": event.detail,
    }


def _codes(violations: Sequence[Violation]) -> str:
    return ", ".join(sorted({v.code.value for v in violations}))


def _namespaced(raw: Any, prefix: str) -> Any:
    """A replan's node ids (and the deps among them) prefixed, so they never collide with executed nodes; a
    document that is not shaped like a plan is returned as it is (the projector reports what is wrong)."""
    if not isinstance(raw, dict) or not isinstance(raw.get("nodes"), list):
        return raw
    ids = {n["id"] for n in raw["nodes"] if isinstance(n, dict) and isinstance(n.get("id"), str)}
    nodes = []
    for n in raw["nodes"]:
        if isinstance(n, dict) and isinstance(n.get("id"), str):
            deps = n.get("deps", [])
            if isinstance(deps, list):
                deps = [prefix + d if isinstance(d, str) and d in ids else d for d in deps]
            n = {**n, "id": prefix + n["id"], "deps": deps}
        nodes.append(n)
    return {**raw, "nodes": nodes}
