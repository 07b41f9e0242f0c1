"""The task state: one object owning the scene belief B, the task graph G, the task memory M^task and the evidence
store M^evidence (paper eq. runtime_state without the execution state r, which the runtime keeps).

Every change to the task state goes through this object, so that what the paper keeps together stays together:

- `apply(decision, step)`: a Task Manager decision's belief delta Delta B (through `SceneBelief`'s precedence rules)
  and binding delta Delta beta (through the graph's history invariance), each binding event recorded in memory.
  Bindings are checked before anything changes: a decision whose binding delta the graph refuses raises
  `DecisionRejected` and leaves the state as it was.
- `adopt(compiled)`: the first executable plan; `revise(compiled, reason, step)`: a re-projected suffix, applied
  with `TaskGraph.replace_suffix` and recorded in memory as a `Revision` (bindings the revision drops are recorded
  as unbindings).
- `bind` / `unbind`: the one way to set beta; the graph owns the current binding, the memory its history.
- `scene()`: the `SceneState` the compiler checks plans against (`SceneState.from_belief` with the graph's beta).

Node attempts (`TaskMemory.record_attempt`) and node status transitions stay with the runtime, which calls
`memory` and `graph` for them.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from harnesswam.errors import UserError
from harnesswam.skills.scene import SceneState
from harnesswam.state._strict import check_keys
from harnesswam.state.belief import Admission, BeliefDelta, SceneBelief
from harnesswam.state.evidence import EvidenceStore
from harnesswam.state.graph import GraphError, HistoryInvarianceError, NodeStatus, TaskGraph
from harnesswam.state.memory import BindingRecord, Revision, TaskMemory

if TYPE_CHECKING:
    from harnesswam.skills.results import CompiledPlan
    from harnesswam.types import Decision

FORMAT = "harnesswam.task_state/v1"


class DecisionRejected(UserError):
    """A decision the task state cannot apply (a binding the graph refuses); nothing was changed."""


@dataclass(frozen=True)
class Applied:
    """What `TaskState.apply` did with one decision."""

    admissions: tuple[Admission, ...]  # the belief's verdict on each reported fact, in order
    bindings: tuple[BindingRecord, ...]  # the binding events recorded


class TaskState:
    """B, G, M^task and M^evidence of one episode (see the module docstring)."""

    def __init__(
        self,
        instruction: str,
        belief: SceneBelief | None = None,
        graph: TaskGraph | None = None,
        memory: TaskMemory | None = None,
        evidence: EvidenceStore | None = None,
    ) -> None:
        if not isinstance(instruction, str):
            raise UserError(f"instruction must be a string, got {instruction!r}")
        self.instruction = instruction
        self.belief = belief if belief is not None else SceneBelief()
        self.graph = graph if graph is not None else TaskGraph((), instruction=instruction)
        self.memory = memory if memory is not None else TaskMemory()
        self.evidence = evidence if evidence is not None else EvidenceStore()

    # -- decisions ----------------------------------------------------------------------------------------------

    def apply(self, decision: Decision, step: int, evidence: Iterable[str] = (), source: str = "decision") -> Applied:
        """Apply a decision's belief delta (facts observed at `step`) and binding delta, recording the bindings.

        `evidence` names the keyframes of the observation the decision was made on; it is recorded with the binding
        events. Raises `DecisionRejected` (and changes nothing) when the graph refuses a binding."""
        evidence = tuple(evidence)
        bindings = dict(decision.binding_delta)
        for var, entity in bindings.items():
            self._check_binding(var, entity)
        delta = BeliefDelta.from_reports(decision.belief_delta, step, evidence=evidence)
        admissions = self.belief.apply(delta)
        records = tuple(
            self._bind(var, entity, step, source, evidence, decision.reason) for var, entity in bindings.items()
        )
        return Applied(admissions, records)

    def bind(
        self, var: str, entity: str | None, step: int, source: str, evidence: Iterable[str] = (), reason: str = ""
    ) -> BindingRecord:
        """Set beta(var) = entity (None unbinds) under the graph's rules and record the event in memory."""
        self._check_binding(var, entity)
        return self._bind(var, entity, step, source, tuple(evidence), reason)

    def _bind(
        self, var: str, entity: str | None, step: int, source: str, evidence: tuple[str, ...], reason: str
    ) -> BindingRecord:
        record = BindingRecord(var, entity, step, source, evidence, reason)  # checks the fields before any change
        if entity is None:
            self.graph.unbind(var)
        else:
            self.graph.bind(var, entity)
        self.memory.record_binding(var, entity, step, source, evidence, reason)
        return record

    def _check_binding(self, var: str, entity: str | None) -> None:
        """Raise `DecisionRejected` if the graph would refuse beta(var) = entity."""
        if var not in {v.name for v in self.graph.variables}:
            declared = sorted(v.name for v in self.graph.variables)
            raise DecisionRejected(f"binding_delta.{var}: no such variable in the task graph; declared: {declared}")
        old = self.graph.bindings.get(var)
        if old == entity:
            return
        started = [n for n in self.graph.users_of(var) if self.graph.status(n) is not NodeStatus.PENDING]
        if old is not None and started:
            raise DecisionRejected(
                f"binding_delta.{var}: bound to {old!r} and used by started node(s) {started}; it cannot change"
            )

    # -- plans --------------------------------------------------------------------------------------------------

    def adopt(self, compiled: CompiledPlan) -> None:
        """Make a compiled plan the task graph, keeping the bindings of variables it still declares (nothing may
        have started yet: after that, plans change only through `revise`)."""
        if self.graph.started():
            raise HistoryInvarianceError(
                f"nodes {list(self.graph.started())} have started; revise the suffix instead of adopting a new plan"
            )
        declared = {v.name for v in compiled.variables}
        self.graph = compiled.to_graph({v: e for v, e in self.graph.bindings.items() if v in declared})

    def revise(self, compiled: CompiledPlan, reason: str, step: int, supersede: Iterable[str] = ()) -> Revision:
        """Apply a re-projected plan to the unexecuted suffix and record the revision (what was replaced and
        added); bindings of variables the revision no longer declares are recorded as unbindings."""
        change = self.graph.replace_suffix(compiled.nodes, compiled.variables, supersede)
        for var in change.unbound:
            self.memory.record_binding(var, None, step, "revision", reason=f"no longer declared: {reason}")
        return self.memory.record_revision(reason, change.replaced, change.added, step)

    # -- views --------------------------------------------------------------------------------------------------

    def scene(self) -> SceneState:
        """The scene state the compiler checks plans against: the belief's scene with the graph's bindings."""
        return SceneState.from_belief(self.belief, self.graph.bindings)

    def to_json(self) -> dict[str, Any]:
        """The JSON form (`harnesswam.task_state/v1`): belief, graph, memory and the evidence store's index."""
        return {
            "format": FORMAT,
            "instruction": self.instruction,
            "belief": self.belief.to_json(),
            "graph": self.graph.to_json(),
            "memory": self.memory.to_json(),
            "evidence": self.evidence.to_json(),
        }

    @classmethod
    def from_json(cls, data: Any, spill_dir: str | None = None) -> TaskState:
        """Rebuild a task state written by `to_json` (evidence payloads from `spill_dir`, see `EvidenceStore`)."""
        check_keys(data, ("format", "instruction", "belief", "graph", "memory", "evidence"), "task state", GraphError)
        if data["format"] != FORMAT:
            raise GraphError(f"task state: format must be {FORMAT!r}, got {data['format']!r}")
        state = cls(
            data["instruction"],
            SceneBelief.from_json(data["belief"]),
            TaskGraph.from_json(data["graph"]),
            TaskMemory.from_json(data["memory"]),
            EvidenceStore.from_json(data["evidence"], spill_dir=spill_dir),
        )
        for var, entity in state.graph.bindings.items():
            history = state.memory.binding_history(var)
            if not history or history[-1].entity != entity:
                raise GraphError(f"task state: the graph binds {var!r} to {entity!r} but memory does not record it")
        return state

    def __repr__(self) -> str:
        return f"TaskState({len(self.belief)} facts, {self.graph!r}, {len(self.memory.attempts())} attempts)"
