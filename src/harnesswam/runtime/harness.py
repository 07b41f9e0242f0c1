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

from collections import deque
from collections.abc import Sequence
from typing import Any, TypeVar

from harnesswam.envs.base import Env
from harnesswam.manager.context import DecisionContext, ExecutionState, ProgressSummary
from harnesswam.manager.manager import TaskManager
from harnesswam.progress.base import ProgressEstimate, ProgressModel
from harnesswam.runtime.components import Components, components_for
from harnesswam.runtime.config import HarnessConfig
from harnesswam.runtime.run import LoopOutcome, Run, event_record
from harnesswam.runtime.trace import Trace
from harnesswam.skills.capabilities import CapabilityProfile
from harnesswam.state.memory import AttemptOutcome
from harnesswam.state.nodes import Node, NodeKind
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
from harnesswam.wam.base import WAM, feed_back

T = TypeVar("T")
D = DecisionKind


class Harness:
    """Algorithm 1 over a Task Manager, a progress model and a WAM's capability profile (module docstring).

    `parts` replaces the components the config selects (the baselines use this)."""

    def __init__(
        self,
        manager: TaskManager,
        progress: ProgressModel,
        profile: CapabilityProfile,
        config: HarnessConfig | None = None,
        trace: Trace | None = None,
        parts: Components | None = None,
    ) -> None:
        self.manager, self.progress, self.profile = manager, progress, profile
        self.config = config or HarnessConfig()
        self.parts = parts or components_for(self.config, profile)
        self.trace = trace or Trace()
        self.planner = self.parts.planning(manager, self.parts.projector, self.config, self.trace)
        self.current: Run | None = None  # the episode in progress (the last one after `run` returned)
        # a progress model that does not read the views (`reads_views = False`: LIBERO's oracle signal) leaves each
        # step's views unrendered unless the WAM reads them
        self._render_steps = bool(getattr(progress, "reads_views", True))

    def run(self, env: Env, wam: WAM, obs: Observation) -> LoopOutcome:
        """One episode from its first observation `obs`. Whatever a component raises ends the episode with status
        error (the trace records the exception and its traceback); only interrupts propagate."""
        run = self.current = Run(env, wam, obs, self.trace, self.config)
        self.trace.start(env, obs, self.config.ablation, self.planner.name)
        status, reason = ExitStatus.ERROR, "interrupted"
        try:
            status, reason = self._episode(run)
        except EpisodeEnd as end:
            status, reason = end.status, end.reason
        except Exception as exc:  # a component failed: the episode ends in error, with a complete trace
            status, reason = ExitStatus.ERROR, f"{type(exc).__name__}: {exc}"
            self.trace.error(run.obs.step, exc)
        finally:
            self.trace.end(run.obs.step, status.value, reason, run.calls, run.recoveries, run.revisions)
        return run.outcome(status, reason)

    # -- Algorithm 1 ----------------------------------------------------------------------------------------------

    def _episode(self, run: Run) -> tuple[ExitStatus, str]:
        run.state = run.ask(lambda: self.manager.initialize(run.env.instruction, run.look()))  # (B, M)
        self.planner.plan(run, "initial plan")  # G <- Project(Plan(x, B, M))
        graph = run.state.graph
        while run.left > 0 and not graph.is_complete():
            node = self._select(run)
            if node is None:
                raise Terminated(f"no node is ready but {list(graph.pending())} are unfinished")
            (self._cognitive if node.kind is NodeKind.COGNITIVE else self._motor)(run, node)
            graph = run.state.graph
        if not graph.is_complete():
            raise BudgetExhausted(f"the task budget of {run.env.step_budget} control steps is spent")
        verdict = run.ask(lambda: self.manager.verify_goal(run.state, run.look()))
        self.trace.write(
            "goal", run.obs.step, satisfied=verdict.satisfied, reason=verdict.reason, evidence=list(verdict.evidence)
        )
        if verdict.satisfied:
            return ExitStatus.SUCCESS, f"every required node is done and the goal is verified: {verdict.reason}"
        return ExitStatus.FAILURE, f"every required node is done but the goal is not verified: {verdict.reason}"

    def _select(self, run: Run) -> Node | None:
        """SelectReadyNode: the node chosen for a retry, else the first ready node in plan order."""
        retry, run.retry = run.retry, None
        return run.state.graph.node(retry) if retry is not None else run.state.graph.next_ready()

    def _cognitive(self, run: Run, node: Node) -> None:
        """Acquire evidence and update B, M, bindings; mark v complete and reproject the unexecuted graph."""
        state, step = run.state, run.obs.step
        state.graph.mark_running(node.id)
        self.trace.write("node_start", step, node=node.id, op=node.op, node_kind="cognitive")
        view = self.parts.view.for_decision(state)
        decision = run.ask(lambda: self.manager.acquire(view, run.look(), node.id), decision=True, state=view)
        run.keep_bindings(view, decision.reason)
        self.trace.write("acquire", step, node=node.id, decision=decision.to_json())
        done = decision.decision in (D.ADVANCE, D.OBSERVE, D.CONTINUE)
        run.finish(node, AttemptOutcome.DONE if done else AttemptOutcome.FAILED, step, decision.reason)
        if decision.decision is D.TERMINATE:
            raise Terminated(decision.reason or f"terminated at {node.id}")
        if done:
            self.planner.revise(run, f"after {node.id} ({node.op})")
        else:
            self.planner.plan(run, decision.reason or f"{node.id} could not be served", supersede=(node.id,))

    def _motor(self, run: Run, node: Node) -> None:
        """Save (q0, u0), activate v, and run the fast loop until a decision ends the node."""
        state, cfg = run.state, self.config
        if node.prompt is None:
            unbound = state.graph.unbound(node)
            why = f"unbound: {', '.join(unbound)}" if unbound else run.unprojected or "not rendered by the compiler"
            raise Terminated(f"motor node {node.id} ({node.op}) has no executable prompt ({why})")
        budget = node.budget or self.profile.budget(node.op) or cfg.default_node_budget  # T_k
        attempt = state.memory.attempt_count(node.id) + 1
        start, start_step = run.env.embodiment_state(), run.obs.step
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
            run.wam.reset(node.prompt)
        with self.trace.timer.part("progress"):
            self.progress.reset(node.prompt)
        self.parts.events.reset(node.id, budget, dict(state.graph.bindings))
        recent: deque[ProgressEstimate] = deque(maxlen=cfg.summary_window)
        while True:
            if run.left == 0:
                run.finish(node, AttemptOutcome.FAILED, start_step, "task budget spent", failure="budget")
                raise BudgetExhausted(f"the task budget of {run.env.step_budget} control steps is spent at {node.id}")
            events = self._fast_loop(run, node, recent)
            for event in events:
                self.trace.write("event", run.obs.step, **event_record(event))
            if not events:
                continue
            event = events[0]
            decision = self.parts.switching.settle(event) or self._decide(run, node, event, recent, budget, attempt)
            decision = self.parts.restorer.review(event, decision)
            self.trace.write("decision", run.obs.step, node=node.id, event=event.kind.value, **decision.to_json())
            if self._act(run, node, decision, start, start_step, attempt):
                return

    def _fast_loop(self, run: Run, node: Node, recent: deque[ProgressEstimate]) -> list[Event]:
        """Infer one chunk and execute it, pushing each observation to the progress model; stop at an event. The
        executed observations go back to a WAM that takes feedback (`wam.base.feed_back`)."""
        timer, first, events, executed = self.trace.timer, run.obs.step + 1, [], []
        with timer.part("wam"):
            chunk = run.wam.infer(run.obs)
        for action in chunk.actions:
            with timer.part("sim"):
                run.obs = run.env.step(action)
                if self._render_steps:  # the progress model reads them: rendered here, timed as simulation
                    run.obs.views()
            executed.append(run.obs)
            with timer.part("progress"):
                estimate = self.progress.push(run.obs)
            recent.append(estimate)
            self.trace.frame(run.obs, estimate, node.id)
            events = self.parts.events.update(estimate, dict(run.state.graph.bindings))
            if events or run.left == 0:
                break
        with timer.part("wam"):
            feed_back(run.wam, executed)
        n = run.obs.step - first + 1
        if n > 0:
            shown = list(recent)[-n:]
            self.trace.write(
                "progress",
                run.obs.step,
                node=node.id,
                first=first,
                p=[round(e.progress, 4) for e in shown],
                c=[round(e.completion, 4) for e in shown],
            )
        return events

    def _decide(
        self, run: Run, node: Node, event: Event, recent: Sequence[ProgressEstimate], budget: int, attempt: int
    ) -> Decision:
        """(nu, d, Delta B, Delta beta, rho) <- T(x, o, B, G, M, r, s_hat), on the state the view gives."""
        view = self.parts.view.for_decision(run.state)
        steps = recent[-1].step if recent else 0  # control steps of this attempt (estimates since the reset)
        summary = ProgressSummary.of(list(recent), steps, self.config.summary_window)
        execution = ExecutionState(node.id, budget, summary.steps, run.left, attempt)
        context = DecisionContext.of(view, run.look(), summary, execution, event)
        decision = run.ask(lambda: self.manager.decide(view, context), decision=True, state=view)
        run.keep_bindings(view, decision.reason)
        return decision

    def _act(self, run: Run, node: Node, decision: Decision, start: Any, start_step: int, attempt: int) -> bool:
        """Act on d; True when the node is no longer active."""
        kind, reason = decision.decision, decision.reason
        if kind in (D.CONTINUE, D.OBSERVE, D.ADVANCE):
            if kind is D.OBSERVE:  # acquire additional evidence and update the task state
                run.ask(lambda: self.manager.observe(run.state, run.look()))
            if kind is D.ADVANCE:
                run.finish(node, AttemptOutcome.DONE, start_step, reason)
            if decision.revise:
                self.planner.revise(run, reason or "the Task Manager asked for a revision")
            return kind is D.ADVANCE
        failure = {D.REPLAN: "replan", D.RECOVER: "recover", D.TERMINATE: "terminate"}[kind]
        run.finish(node, AttemptOutcome.FAILED, start_step, reason, failure=failure)
        if kind is D.TERMINATE:
            raise Terminated(reason or f"the Task Manager terminated at {node.id}")
        if kind is D.RECOVER:  # restore (q0, u0), clear the WAM, then retry v or revise the suffix
            with self.trace.timer.part("recovery"):
                run.obs, record = self.parts.restorer.restore(
                    run.env, run.wam, start, node.prompt or "", node.id, attempt, reason
                )
            run.recoveries += 1
            self.trace.write("recovery", run.obs.step, **record.to_json())
            self.trace.frame(run.obs, None, node.id)
            if not decision.revise:
                if attempt >= self.config.max_attempts:
                    raise Terminated(f"{node.id} failed {attempt} times (max_attempts {self.config.max_attempts})")
                run.retry = node.id
                return True
        self.planner.plan(run, reason or f"{kind.value} at {node.id}", supersede=(node.id,))
        return True
