"""The graph side of Algorithm 1: plan and project (replanning with the violations, bounded), and revise the
unexecuted suffix when the bindings or the belief change.

Two planners:

- `Replanning` (HarnessWAM): a replan asks the Task Manager for a new plan of the suffix, namespaced so its ids
  never collide with executed nodes, and applies it with `TaskState.revise` (executed nodes never change); a
  revision reprojects the pending suffix against the current belief and bindings.
- `FixedPlan` (WAM + Static Plan, `runtime/baselines.py`): the plan made at the start is the plan: a replan ends
  the episode, and a revision only renders the prompts of the planned nodes for the variables bound since; the
  nodes the compiler would add or change are not taken.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from harnesswam.runtime.config import HarnessConfig
from harnesswam.runtime.run import Run
from harnesswam.runtime.trace import Trace
from harnesswam.skills.results import CompiledPlan, Infeasible, Violation
from harnesswam.types import Terminated

if TYPE_CHECKING:
    from harnesswam.manager.manager import TaskManager
    from harnesswam.runtime.components import Projector


class Replanning:
    """Plan, project, replan and revise (see the module docstring)."""

    name = "replanning"

    def __init__(self, manager: TaskManager, projector: Projector, config: HarnessConfig, trace: Trace) -> None:
        self.manager, self.projector, self.config, self.trace = manager, projector, config, trace

    def plan(self, run: Run, reason: str, supersede: Sequence[str] = ()) -> None:
        """G <- Project(Plan(x, B, M)), planning again with the violations while the projection fails (bounded);
        with a graph already there, the new plan replaces its unexecuted suffix (`supersede`: failed nodes)."""
        state, violations = run.state, ()
        initial = not state.graph.nodes
        for _ in range(self.config.max_projection_failures):
            raw = run.ask(lambda v=violations: self.manager.plan(state, v))
            if not initial:
                raw = namespaced(raw, f"r{len(state.memory.revisions()) + 1}_")
            self.trace.write("plan", run.obs.step, reason=reason, plan=raw)
            result = self.projector.project(raw, state.scene())
            self.trace.write("projection", run.obs.step, result=result.to_json())
            if not isinstance(result, Infeasible):
                if initial:
                    state.adopt(result)
                else:
                    self._apply(run, result, reason, supersede)
                return
            violations = result.violations
        raise Terminated(
            f"no executable plan after {self.config.max_projection_failures} projections: {codes(violations)}"
        )

    def revise(self, run: Run, reason: str) -> None:
        """Reproject the unexecuted suffix against the current belief and bindings; replan if it is infeasible."""
        state = run.state
        if not state.graph.pending():
            return
        result = self.projector.reproject(state.graph, state.scene())
        if isinstance(result, Infeasible):
            self.trace.write("projection", run.obs.step, result=result.to_json())
            self.plan(run, f"{reason}: the suffix is infeasible ({codes(result.violations)})")
            return
        if [n.to_json() for n in result.nodes] != [n.to_json() for n in state.graph.nodes]:
            self._apply(run, result, reason)

    def _apply(self, run: Run, result: CompiledPlan, reason: str, supersede: Sequence[str] = ()) -> None:
        if run.revisions >= self.config.max_revisions:  # counted only once it is allowed to happen
            raise Terminated(f"more than {self.config.max_revisions} plan revisions (max_revisions)")
        run.revisions += 1
        revision = run.state.revise(result, reason, run.obs.step, supersede=supersede)
        self.trace.write("revision", run.obs.step, revision=revision.to_json())


class FixedPlan(Replanning):
    """The initial plan, held fixed (see the module docstring)."""

    name = "fixed plan"

    def plan(self, run: Run, reason: str, supersede: Sequence[str] = ()) -> None:
        if run.state.graph.nodes:
            raise Terminated(f"static plan: no replanning ({reason})")
        super().plan(run, reason, supersede)

    def revise(self, run: Run, reason: str) -> None:
        state = run.state
        result = self.projector.reproject(state.graph, state.scene())
        if isinstance(result, Infeasible):
            # nothing to render: a node left without a prompt ends the episode when it is selected, saying this
            run.unprojected = "; ".join(v.message for v in result.violations)
            return
        prompts = {n.id: n.prompt for n in result.nodes}
        nodes = tuple(
            n if n.prompt is not None or prompts.get(n.id) is None else dataclasses.replace(n, prompt=prompts[n.id])
            for n in state.graph.nodes
        )
        if nodes != state.graph.nodes:
            self._apply(run, CompiledPlan(result.instruction, result.profile, state.graph.variables, nodes), reason)


def codes(violations: Sequence[Violation]) -> str:
    return ", ".join(sorted({v.code.value for v in violations}))


def namespaced(raw: Any, prefix: str) -> Any:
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
