"""What the Task Manager is given at an event: exactly the inputs of the paper's decision (eq. task_manager_decision).

``(nu_k, d_k, Delta B_k, Delta beta_k, rho_k) = TaskManager(x, o_agent, o_wrist, s_hat, B, G, M, r)`` at event e_k:
`DecisionContext` holds the instruction x, the current views and proprioception (an `Observation`), the progress
summary s_hat (`ProgressSummary`), the belief B, the graph G, the memory M (the task memory and read access to
the evidence store), the execution state r (`ExecutionState`) and the event. It is a snapshot: the belief, graph
and memory are copies, the evidence is a read-only view of the items stored so far, the image and joint arrays are
read-only copies, so a reasoner cannot change the live task state through it; the Task Manager changes that state
only by returning a decision. Every field is type-checked, so nothing else can be handed to a reasoner.

`ExecutionState` and `ProgressSummary` live here beside the context they describe; the runtime builds both.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any, get_type_hints

from harnesswam.errors import UserError
from harnesswam.progress.base import ProgressEstimate
from harnesswam.state.belief import SceneBelief
from harnesswam.state.evidence import EvidenceMeta, EvidenceStore
from harnesswam.state.graph import TaskGraph
from harnesswam.state.memory import TaskMemory
from harnesswam.state.task import TaskState
from harnesswam.types import Event, Observation


class ContextError(UserError):
    """A decision context built from the wrong kind of value."""


@dataclass(frozen=True)
class ExecutionState:
    """r_k: where execution stands when the event fires."""

    node: str | None  # the active node id (None between nodes)
    node_budget: int  # T_k: control steps the node may use
    node_steps: int  # control steps used on the node so far (this attempt)
    task_budget: int  # control steps left of the task budget Omega
    attempt: int = 1  # 1 for the node's first attempt, 2 after one retry, ...

    def __post_init__(self) -> None:
        if self.node is not None and (not isinstance(self.node, str) or not self.node):
            raise ContextError(f"execution state: node must be a node id or None, got {self.node!r}")
        for name, least in (("node_budget", 1), ("node_steps", 0), ("task_budget", 0), ("attempt", 1)):
            value = getattr(self, name)
            if type(value) is not int or value < least:
                raise ContextError(f"execution state: {name} must be an int >= {least}, got {value!r}")

    @property
    def retries(self) -> int:
        """Retries of the active node before this attempt."""
        return self.attempt - 1

    @property
    def node_budget_left(self) -> int:
        return max(0, self.node_budget - self.node_steps)


@dataclass(frozen=True)
class ProgressSummary:
    """s_hat: the recent progress p_t and completion c_t of the active skill (oldest first), and their trends."""

    progress: tuple[float, ...]  # recent p_t, each in [0, 1]
    completion: tuple[float, ...]  # recent c_t, each in [0, 1], one per p_t
    steps: int  # control steps since the node started

    def __post_init__(self) -> None:
        object.__setattr__(self, "progress", _unit_series(self.progress, "progress"))
        object.__setattr__(self, "completion", _unit_series(self.completion, "completion"))
        if len(self.progress) != len(self.completion):
            raise ContextError(f"progress summary: {len(self.progress)} p_t but {len(self.completion)} c_t")
        if type(self.steps) is not int or self.steps < len(self.progress):
            raise ContextError(f"progress summary: steps must be an int >= the {len(self.progress)} estimates")

    @classmethod
    def of(cls, estimates: Sequence[ProgressEstimate], steps: int, window: int = 20) -> ProgressSummary:
        """The summary of the last `window` estimates of a node that has run `steps` control steps."""
        recent = list(estimates)[-window:] if window > 0 else []
        return cls(tuple(e.progress for e in recent), tuple(e.completion for e in recent), steps)

    @property
    def progress_trend(self) -> float:
        """Least-squares slope of p_t per control step over the window (0 with fewer than two estimates)."""
        return _slope(self.progress)

    @property
    def completion_trend(self) -> float:
        """Least-squares slope of c_t per control step over the window."""
        return _slope(self.completion)


class EvidenceView:
    """Read access to the keyframes stored up to a moment: payloads and metadata, no way to add or drop."""

    def __init__(self, store: EvidenceStore) -> None:
        if not isinstance(store, EvidenceStore):
            raise ContextError(f"evidence must be an EvidenceStore, got {type(store).__name__}")
        self._store = store
        self._ids = store.ids()

    def ids(self, kind: str | None = None) -> tuple[str, ...]:
        """Ids stored up to the snapshot, in insertion order (optionally of one kind)."""
        return tuple(i for i in self._ids if kind is None or self._store.meta(i).kind == kind)

    def meta(self, evidence_id: str) -> EvidenceMeta:
        return self._store.meta(self._known(evidence_id))

    def get(self, evidence_id: str) -> Any:
        """The payload (a keyframe; arrays as read-only views); reading it may reload it from the spill directory."""
        payload = self._store.get(self._known(evidence_id))
        if hasattr(payload, "view") and hasattr(payload, "setflags"):  # a numpy array: the store's copy stays intact
            payload = payload.view()
            payload.setflags(write=False)
        return payload

    def __contains__(self, evidence_id: object) -> bool:
        return evidence_id in self._ids

    def __len__(self) -> int:
        return len(self._ids)

    def _known(self, evidence_id: str) -> str:
        if evidence_id not in self._ids:
            raise ContextError(f"unknown evidence id {evidence_id!r} (not stored when this context was built)")
        return evidence_id


@dataclass(frozen=True)
class DecisionContext:
    """The Task Manager's inputs at event e_k (see the module docstring); build one with `snapshot`."""

    instruction: str  # x
    observation: Observation  # the current agent and wrist views, q, u, step
    progress: ProgressSummary  # s_hat
    belief: SceneBelief  # B_k (a copy)
    graph: TaskGraph  # G_k (a copy)
    memory: TaskMemory  # M^task (a copy); with `evidence`, the memory M
    evidence: EvidenceView  # read access to the evidence store
    execution: ExecutionState  # r_k
    event: Event  # e_k

    def __post_init__(self) -> None:
        for f in fields(self):
            want = _FIELD_TYPES[f.name]
            if not isinstance(getattr(self, f.name), want):
                got = type(getattr(self, f.name)).__name__
                raise ContextError(f"decision context: {f.name} must be a {want.__name__}, got {got}")
        for name in ("agent_rgb", "wrist_rgb", "q"):
            if getattr(getattr(getattr(self.observation, name), "flags", None), "writeable", True):
                raise ContextError(f"decision context: observation.{name} must be read-only (use snapshot)")

    @classmethod
    def snapshot(
        cls,
        instruction: str,
        observation: Observation,
        progress: ProgressSummary,
        belief: SceneBelief,
        graph: TaskGraph,
        memory: TaskMemory,
        evidence: EvidenceStore,
        execution: ExecutionState,
        event: Event,
    ) -> DecisionContext:
        """A context from the live state: copies of belief, graph, memory and views, a view of the evidence."""
        if not isinstance(observation, Observation):
            raise ContextError(f"decision context: observation must be an Observation, got {observation!r:.60}")
        for name, value, want in (("belief", belief, SceneBelief), ("graph", graph, TaskGraph)):
            if not isinstance(value, want):
                raise ContextError(f"decision context: {name} must be a {want.__name__}, got {type(value).__name__}")
        if not isinstance(memory, TaskMemory):
            raise ContextError(f"decision context: memory must be a TaskMemory, got {type(memory).__name__}")
        views = Observation(
            _read_only(observation.agent_rgb),
            _read_only(observation.wrist_rgb),
            _read_only(observation.q),
            float(observation.u),
            int(observation.step),
        )
        memory_copy = TaskMemory.from_json(memory.to_json())
        copies = (belief.copy(), graph.copy(), memory_copy, EvidenceView(evidence))
        return cls(instruction, views, progress, *copies, execution, event)

    @classmethod
    def of(
        cls,
        state: TaskState,
        observation: Observation,
        progress: ProgressSummary,
        execution: ExecutionState,
        event: Event,
    ) -> DecisionContext:
        """`snapshot` of the live task state (instruction, belief, graph, memory and evidence of `state`)."""
        return cls.snapshot(
            state.instruction,
            observation,
            progress,
            state.belief,
            state.graph,
            state.memory,
            state.evidence,
            execution,
            event,
        )


_FIELD_TYPES: dict[str, type] = get_type_hints(DecisionContext)  # every field is a plain class


def _read_only(array: Any) -> Any:
    """A copy of a numpy array that cannot be written (numpy itself is not imported here)."""
    if not hasattr(array, "copy") or not hasattr(array, "setflags"):
        raise ContextError(f"decision context: observation arrays must be numpy arrays, got {type(array).__name__}")
    out = array.copy()
    out.setflags(write=False)
    return out


def _unit_series(values: Any, name: str) -> tuple[float, ...]:
    out = tuple(values)
    for v in out:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not 0.0 <= v <= 1.0:
            raise ContextError(f"progress summary: {name} values must be numbers in [0, 1], got {v!r}")
    return tuple(float(v) for v in out)


def _slope(ys: tuple[float, ...]) -> float:
    n = len(ys)
    if n < 2:
        return 0.0
    mean_x, mean_y = (n - 1) / 2, sum(ys) / n
    num = sum((i - mean_x) * (y - mean_y) for i, y in enumerate(ys))
    return num / sum((i - mean_x) ** 2 for i in range(n))
