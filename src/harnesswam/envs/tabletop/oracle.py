"""The oracle: an UPPER BOUND for the tabletop suite, never a method. Privileged state and perfect verification.

The oracle is the embedded reasoner's decision and goal logic (`manager.rules`, `EmbeddedReasoner`) with two
privileged substitutions, behind the same `TaskManager` and the same loop as every method:

- `OraclePerceiver(privileged)`: the percept is read from the simulator's symbolic state
  (`TabletopPrivileged.symbolic_state()`), not from the pixels. Every object is reported where it truly is, with
  confidence 1: on the table, on the floor, in the gripper, in a container, and inside a closed drawer or the
  opaque bin (what no camera shows); every drawer's true opening; what the gripper holds; whether the scene has the
  button. The percept (`OraclePercept`) is a `Percept` in the RGB perceiver's vocabulary, so `Percept.facts`
  states it as the same observed facts; ``visible`` is true of every entity (the privileged reader sees through
  drawer fronts, the bin and the arm) and `SeenObject.pixels` is the nominal `KNOWN_PIXELS`, not a measurement.
  It also carries the button's true press count.
- `OracleReasoner(privileged)`: `plan` returns the episode's reference decomposition
  (`TaskInstance.reference_plan`: fully bound, canonical ops; no other reasoner ever sees it); a later call returns
  the reference nodes not yet done (a graph node is the reference node whose id it ends with, after the loop's
  namespacing prefix), their dependencies on done nodes dropped. `decide` is `manager.rules.decide` on the oracle
  percept, except that a press is confirmed only when the true press count rose by exactly one over the presses
  memory has verified (the rules, like a camera, cannot see a press happen); `perceive` and `verify_goal` are the
  embedded reasoner's over the oracle percept.

Every reply's `CallDetails.reasoner` is `ORACLE_LABEL`, so every call record of a trace says what produced it;
`ORACLE_METHOD` is the id an episode result and its file names carry. The privileged handle is passed in by the
env side (`make_tabletop(...).privileged`); nothing in `manager/` can obtain it. Results of the oracle bound what
perfect perception, perfect verification and the reference plan achieve with the same WAM; they are reported as
that bound and never compared as a method.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from harnesswam.envs.tabletop.env import TabletopPrivileged
from harnesswam.envs.tabletop.spec import DRAWERS, SymbolicState
from harnesswam.manager.perception.types import Percept, SeenContainer, SeenDrawer, SeenObject
from harnesswam.manager.reasoners.base import ORACLE_LABEL, CallDetails, Refusal, Reply
from harnesswam.manager.reasoners.embedded import EmbeddedReasoner
from harnesswam.manager.rules import RuleConfig, decide, verified_presses
from harnesswam.state.facts import EpistemicStatus, ReportedFact
from harnesswam.state.nodes import NodeStatus
from harnesswam.types import Decision, DecisionKind, EventKind, Outcome

if TYPE_CHECKING:
    from harnesswam.manager.context import DecisionContext
    from harnesswam.skills.results import Violation
    from harnesswam.state.graph import TaskGraph
    from harnesswam.state.task import TaskState
    from harnesswam.types import GoalVerdict, Observation

KNOWN_PIXELS = 10_000  # SeenObject.pixels of every object: nominal, the privileged reader knows each one fully
_SEPARATORS = "_.:-/"  # what may stand between a namespacing prefix and a reference node id
_OVER = (EventKind.LIKELY_COMPLETE, EventKind.STALL, EventKind.BUDGET_EXHAUSTED)  # the skill has ended


@dataclass(frozen=True)
class OraclePercept(Percept):
    """A `Percept` read from simulator truth, with the button's true press count (not in the RGB vocabulary)."""

    button_presses: int = 0  # presses counted since reset (a press is a down-then-up cycle)


class OraclePerceiver:
    """A `Perceiver` (obs -> Percept) that reads the simulator's symbolic state, not the observation's pixels."""

    def __init__(self, privileged: TabletopPrivileged) -> None:
        if not isinstance(privileged, TabletopPrivileged):
            raise TypeError(
                f"OraclePerceiver needs the episode's TabletopPrivileged (make_tabletop(...).privileged), got "
                f"{type(privileged).__name__}"
            )
        self._privileged = privileged

    def __call__(self, obs: Observation) -> OraclePercept:
        """The true scene at `obs.step`, which must be the simulator's current step (truth is only ever current)."""
        truth = self._privileged.symbolic_state()
        step = getattr(obs, "step", None)
        if step != truth.step:
            raise ValueError(
                f"the oracle reads the simulator's current state (step {truth.step}); it cannot perceive an "
                f"observation of step {step!r}"
            )
        scene = self._privileged.instance.scene
        objects = tuple(
            SeenObject(o.id, truth.location[o.id], 1.0, (KNOWN_PIXELS, KNOWN_PIXELS), truth.object_pos[o.id])
            for o in scene.objects
        )
        model, data = self._privileged.physics
        containers = []
        for c in scene.containers:
            x, y = (float(v) for v in data.xpos[model.body(c.id).id][:2])
            containers.append(SeenContainer(c.id, (x, y), 1.0))
        drawers = tuple(SeenDrawer(d, truth.drawer_opening[d], _drawer_state(truth, d), 1.0) for d in DRAWERS)
        return OraclePercept(
            step=truth.step,
            objects=objects,
            containers=tuple(containers),
            drawers=drawers,
            holding=truth.holding,
            holding_confidence=1.0,
            button_visible=scene.button,
            button_presses=truth.button_presses,
        )


def _drawer_state(truth: SymbolicState, drawer: str) -> bool | None:
    """Open, closed, or None between the two (mid-motion), by the thresholds the stage predicates use."""
    return True if truth.is_open(drawer) else False if truth.is_closed(drawer) else None


class OracleReasoner:
    """The upper bound behind the `Reasoner` protocol: reference plan, oracle percept, perfect press counts (see
    the module docstring). `privileged` is the episode's handle, passed in by the env side."""

    name = ORACLE_LABEL

    def __init__(self, privileged: TabletopPrivileged, rules: RuleConfig | None = None) -> None:
        self._privileged = privileged
        self.perceiver = OraclePerceiver(privileged)  # checks the handle
        self.rules = rules or RuleConfig()
        self._embedded = EmbeddedReasoner(self.perceiver, self.rules)

    def perceive(self, state: TaskState, obs: Observation, keyframe: str) -> Reply[tuple[ReportedFact, ...]]:
        return _labelled(self._embedded.perceive(state, obs, keyframe))

    def plan(self, state: TaskState, violations: Sequence[Violation] = ()) -> Reply[Any | Refusal]:
        start = time.perf_counter()
        reference = self._privileged.instance.reference_plan
        if violations:  # the oracle has one plan; the loop calls again only with the graph unchanged
            why = "; ".join(v.message for v in violations[:3])
            refusal = Refusal(f"the reference plan does not project ({why}) and the oracle has no other")
            return _reply(refusal, start, {"refusal": refusal.reason})
        doc = copy.deepcopy(reference) if not len(state.graph) else remaining_plan(reference, state.graph)
        return _reply(doc, start, doc)

    def decide(self, state: TaskState, context: DecisionContext, keyframe: str) -> Reply[Decision]:
        start = time.perf_counter()
        percept = self.perceiver(context.observation)
        decision = decide(context, percept, keyframe, self.rules)
        decision = self._press_truth(context, percept, keyframe, decision)
        return _reply(decision, start, decision.to_json())

    def verify_goal(self, state: TaskState, obs: Observation, keyframe: str) -> Reply[GoalVerdict]:
        return _labelled(self._embedded.verify_goal(state, obs, keyframe))

    def _press_truth(self, context: DecisionContext, percept: OraclePercept, kf: str, decision: Decision) -> Decision:
        """An advance of a press node only when the true count is one above the presses memory verified."""
        graph, execution, event = context.graph, context.execution, context.event
        node_id = execution.node or event.node_id
        if decision.decision is not DecisionKind.ADVANCE or node_id is None or graph.node(node_id).op != "press":
            return decision
        target = graph.resolved_args(node_id).get("target", "button")
        verified, true = verified_presses(graph, context.memory, target), percept.button_presses
        fact = ReportedFact(target, "presses", None, true, EpistemicStatus.OBSERVED, 1.0, (kf,))
        if true == verified + 1:
            why = f"{node_id} done: {target} pressed ({true} presses, {verified} verified before)"
            return Decision(Outcome.SUCCESS, DecisionKind.ADVANCE, (fact,), reason=why)
        if true > verified + 1:
            why = f"{target} pressed {true} times, {verified + 1} so far in the plan: an extra press cannot be undone"
            return Decision(Outcome.FAILURE, DecisionKind.TERMINATE, (fact,), reason=why)
        over = event.kind in _OVER or execution.node_budget_left == 0
        if not over:
            why = f"{event.kind.value} before {node_id} is over: {target} not pressed yet ({true} presses)"
            return Decision(Outcome.UNCERTAIN, DecisionKind.CONTINUE, reason=why)
        if execution.retries >= self.rules.max_retries:
            why = f"{node_id} failed after {execution.attempt} attempt(s): {target} was not pressed"
            return Decision(Outcome.FAILURE, DecisionKind.TERMINATE, (fact,), reason=why)
        return Decision(
            Outcome.FAILURE, DecisionKind.RECOVER, (fact,), reason=f"{node_id} failed: {target} not pressed"
        )


def remaining_plan(reference: dict[str, Any], graph: TaskGraph) -> dict[str, Any]:
    """The reference plan without the nodes `graph` has done, dependencies on done nodes dropped (the loop's
    projection of a replan knows only the plan's own nodes; done nodes are satisfied)."""
    done_ids = graph.with_status(NodeStatus.DONE)
    done = {n["id"] for n in reference["nodes"] if any(_is_reference(g, n["id"]) for g in done_ids)}
    nodes = [
        {**n, "deps": [d for d in n.get("deps", []) if d not in done]}
        for n in reference["nodes"]
        if n["id"] not in done
    ]
    return {**copy.deepcopy(reference), "nodes": copy.deepcopy(nodes)}


def _is_reference(graph_id: str, reference_id: str) -> bool:
    """Whether a graph node is the reference node: the same id, or the id behind a namespacing prefix."""
    if graph_id == reference_id:
        return True
    cut = len(graph_id) - len(reference_id)
    return cut > 0 and graph_id.endswith(reference_id) and graph_id[cut - 1] in _SEPARATORS


def _labelled(reply: Reply[Any]) -> Reply[Any]:
    return Reply(reply.value, dataclasses.replace(reply.details, reasoner=ORACLE_LABEL))


def _reply(value: Any, start: float, raw: Any) -> Reply[Any]:
    details = CallDetails(ORACLE_LABEL, time.perf_counter() - start, raw=(json.dumps(raw, sort_keys=True),))
    return Reply(value, details)
