"""The parts of the loop that the ablation switches exchange, one protocol each, two implementations each.

- `Projector` (raw plan -> executable graph): `CheckedProjection` (the compiler) | `UncheckedProjection` (raw
  nodes become prompts).
- `EventSource` (when the Task Manager is asked): `ProgressEvents` (milestones) | `PeriodicEvents` (every K steps).
- `Switching` (who ends a node at a completion event): `SemanticSwitching` (the Task Manager verifies) |
  `ProgressOnlySwitching` (the estimator's event advances).
- `Restorer` (what a failure leads to): `EmbodimentRecovery` (restore (q0, u0)) | `NoRecovery` (the episode ends).
- `StateView` (the task state a decision is made on): `FullState` | `CurrentViewOnly` (no belief, no memory).
- the planner (how the graph may change): `planning.Replanning` | `planning.FixedPlan` (WAM + Static Plan).

`components_for(config, profile)` picks them from a `HarnessConfig`; the loop never looks at the switches. The
baselines (`runtime/baselines.py`) are other choices of the same parts.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

from harnesswam.envs.base import Env
from harnesswam.progress.base import ProgressEstimate
from harnesswam.progress.events import MilestoneDetector
from harnesswam.runtime.config import HarnessConfig
from harnesswam.runtime.planning import Replanning
from harnesswam.runtime.recovery import RecoveryRecord, restore
from harnesswam.skills.capabilities import CapabilityProfile, display_name
from harnesswam.skills.compiler import compile_plan, reproject
from harnesswam.skills.ontology import relation_for
from harnesswam.skills.results import CompiledPlan, Infeasible, Violation, ViolationCode
from harnesswam.skills.scene import SceneState
from harnesswam.state.graph import TaskGraph
from harnesswam.state.nodes import GraphError, NodeKind
from harnesswam.state.task import TaskState
from harnesswam.types import Decision, DecisionKind, EmbodimentState, Event, EventKind, Observation, Outcome
from harnesswam.wam.base import WAM

# -- projection ------------------------------------------------------------------------------------------------


class Projector(Protocol):
    def project(self, raw: Any, scene: SceneState) -> CompiledPlan | Infeasible: ...
    def reproject(self, graph: TaskGraph, scene: SceneState) -> CompiledPlan | Infeasible: ...


@dataclass(frozen=True)
class CheckedProjection:
    """Executable-space projection by the compiler (paper §Executable-Space Projection)."""

    profile: CapabilityProfile

    def project(self, raw: Any, scene: SceneState) -> CompiledPlan | Infeasible:
        return compile_plan(raw, scene, self.profile)

    def reproject(self, graph: TaskGraph, scene: SceneState) -> CompiledPlan | Infeasible:
        return reproject(graph, scene, self.profile)


@dataclass(frozen=True)
class UncheckedProjection:
    """ "w/o executable projection": each raw node becomes a graph node as written. A motor node's prompt is the
    profile's canonical prompt when its op is a primitive of the profile, else its op and arguments in words; no
    capability, argument, precondition, holding-state or dependency check, no repair. Only a document that is not
    a plan at all (no node list, a malformed node) is refused."""

    profile: CapabilityProfile

    def project(self, raw: Any, scene: SceneState) -> CompiledPlan | Infeasible:
        try:
            graph = TaskGraph.from_plan(raw)
        except GraphError as exc:
            return Infeasible((Violation(ViolationCode.INVALID_STRUCTURE, None, str(exc)),))
        nodes = []
        for n in graph.nodes:
            prompt = None if n.kind is NodeKind.COGNITIVE else self._prompt(n.op, dict(n.args), scene)
            nodes.append(type(n)(**{**_node_fields(n), "prompt": prompt}))
        return CompiledPlan(graph.instruction, self.profile.name, graph.variables, tuple(nodes))

    def reproject(self, graph: TaskGraph, scene: SceneState) -> CompiledPlan | Infeasible:
        return CompiledPlan(graph.instruction, self.profile.name, graph.variables, graph.nodes)

    def _prompt(self, op: str, args: Mapping[str, str], scene: SceneState) -> str:
        target = scene.entities.get(args.get("target", ""))
        relation = {"relation": relation_for(target.type)} if target is not None and "relation" not in args else {}
        try:
            return self.profile.render_prompt(op, {**args, **relation})
        except (KeyError, ValueError):
            words = " ".join(display_name(v.lstrip("?")) for v in args.values())
            return f"{op} {words}".strip()


def _node_fields(node: Any) -> dict[str, Any]:
    names = ("id", "op", "args", "deps", "kind", "pre", "eff", "term", "rec", "required", "prompt", "budget", "origin")
    return {k: getattr(node, k) for k in names}


# -- events ----------------------------------------------------------------------------------------------------


class EventSource(Protocol):
    def reset(self, node_id: str, budget: int, bindings: Mapping[str, str]) -> None: ...
    def update(self, estimate: ProgressEstimate, bindings: Mapping[str, str]) -> list[Event]: ...


class ProgressEvents:
    """Progress-conditioned events (paper §Progress-Conditioned Event Control): `progress.events`."""

    def __init__(self, config: HarnessConfig) -> None:
        self._detector = MilestoneDetector(config.milestones)

    def reset(self, node_id: str, budget: int, bindings: Mapping[str, str]) -> None:
        self._detector.reset(node_id, budget, bindings)

    def update(self, estimate: ProgressEstimate, bindings: Mapping[str, str]) -> list[Event]:
        return self._detector.update(estimate, bindings=bindings)


class PeriodicEvents:
    """ "w/o progress events": an event every `every` control steps of the node, and at its budget."""

    def __init__(self, every: int) -> None:
        self.every = every
        self._node, self._budget, self._steps = "", 1, 0

    def reset(self, node_id: str, budget: int, bindings: Mapping[str, str]) -> None:
        self._node, self._budget, self._steps = node_id, budget, 0

    def update(self, estimate: ProgressEstimate, bindings: Mapping[str, str]) -> list[Event]:
        self._steps += 1
        p, c = float(estimate.progress), float(estimate.completion)
        if self._steps == self._budget:
            return [Event(EventKind.BUDGET_EXHAUSTED, self._steps, self._node, p, c, "node budget spent")]
        if self._steps % self.every == 0:
            return [Event(EventKind.PERIODIC, self._steps, self._node, p, c, f"every {self.every} steps")]
        return []


# -- switching -------------------------------------------------------------------------------------------------


class Switching(Protocol):
    def settle(self, event: Event) -> Decision | None:
        """A decision taken without the Task Manager, or None to ask it."""
        ...


class SemanticSwitching:
    """Every event goes to the Task Manager, which advances only on visual confirmation."""

    def settle(self, event: Event) -> Decision | None:
        return None


class ProgressOnlySwitching:
    """ "progress-only switching": the estimator's completion event advances the node unverified."""

    def settle(self, event: Event) -> Decision | None:
        if event.kind is EventKind.LIKELY_COMPLETE:
            return Decision(Outcome.UNCERTAIN, DecisionKind.ADVANCE, reason="progress-only switching: completion event")
        return None


# -- recovery --------------------------------------------------------------------------------------------------


class Restorer(Protocol):
    def review(self, event: Event, decision: Decision) -> Decision:
        """The decision as this recovery policy lets it stand."""
        ...

    def restore(
        self, env: Env, wam: WAM, target: EmbodimentState, prompt: str, node: str, attempt: int, reason: str
    ) -> tuple[Observation, RecoveryRecord]: ...


@dataclass(frozen=True)
class EmbodimentRecovery:
    """Restore (q0, u0) by joint control and clear the WAM (`runtime.recovery`)."""

    max_steps: int

    def review(self, event: Event, decision: Decision) -> Decision:
        return decision

    def restore(
        self, env: Env, wam: WAM, target: EmbodimentState, prompt: str, node: str, attempt: int, reason: str
    ) -> tuple[Observation, RecoveryRecord]:
        return restore(env, wam, target, prompt, self.max_steps, node, attempt, reason)


@dataclass(frozen=True)
class NoRecovery:
    """ "w/o recovery": a detected failure (a recover decision) or a spent node budget (unless the node is advanced)
    ends the episode instead of restoring the embodiment and retrying or revising."""

    def review(self, event: Event, decision: Decision) -> Decision:
        spent = event.kind is EventKind.BUDGET_EXHAUSTED and decision.decision is not DecisionKind.ADVANCE
        if decision.decision is DecisionKind.RECOVER or spent:
            why = "node budget spent" if spent else f"failure detected: {decision.reason}"
            return Decision(decision.outcome, DecisionKind.TERMINATE, reason=f"w/o recovery: {why}")
        return decision

    def restore(
        self, env: Env, wam: WAM, target: EmbodimentState, prompt: str, node: str, attempt: int, reason: str
    ) -> tuple[Observation, RecoveryRecord]:
        raise AssertionError("NoRecovery.review turns every recover decision into terminate")


# -- the state a decision is made on ---------------------------------------------------------------------------


class StateView(Protocol):
    def for_decision(self, state: TaskState) -> TaskState: ...


class FullState:
    """The Task Manager decides on the live task state (belief, graph, memory, evidence)."""

    def for_decision(self, state: TaskState) -> TaskState:
        return state


class CurrentViewOnly:
    """ "w/o task state": each decision is made on a fresh task state holding only the instruction and the graph
    being executed (the loop needs it to know the active node); no belief, no memory, no earlier evidence. What
    the decision adds to that state is dropped after it, except the binding delta, which the runtime applies to
    its graph so that execution can go on."""

    def for_decision(self, state: TaskState) -> TaskState:
        return TaskState(state.instruction, graph=state.graph.copy())


@dataclass(frozen=True)
class Components:
    projector: Projector
    events: EventSource
    switching: Switching
    restorer: Restorer
    view: StateView
    planning: type[Replanning] = Replanning


def components_for(config: HarnessConfig, profile: CapabilityProfile) -> Components:
    """The components a config's switches select (see the module docstring)."""
    return Components(
        CheckedProjection(profile) if config.projection else UncheckedProjection(profile),
        ProgressEvents(config) if config.progress_events else PeriodicEvents(config.periodic_steps),
        SemanticSwitching() if config.semantic_verification else ProgressOnlySwitching(),
        EmbodimentRecovery(config.recovery_steps) if config.recovery else NoRecovery(),
        FullState() if config.task_state else CurrentViewOnly(),
    )
