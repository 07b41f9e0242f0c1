"""The decision context holds exactly the paper's inputs, as snapshots; the TaskManager protocol's shape."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from harnesswam.manager.context import (
    ContextError,
    DecisionContext,
    EvidenceView,
    ExecutionState,
    ProgressSummary,
)
from harnesswam.manager.protocol import TaskManager
from harnesswam.progress.base import ProgressEstimate
from harnesswam.state.belief import SceneBelief
from harnesswam.state.evidence import EvidenceStore
from harnesswam.state.facts import SceneFact
from harnesswam.state.graph import TaskGraph
from harnesswam.state.memory import TaskMemory
from harnesswam.types import Decision, Event, EventKind, GoalVerdict, Observation

PLAN = Path(__file__).resolve().parents[2] / "src" / "harnesswam" / "skills" / "examples" / "find_the_cube.json"


def live() -> dict[str, Any]:
    belief = SceneBelief()
    belief.update(SceneFact("top_drawer", "type", None, "drawer", "observed", 1.0, ("k0",), 0))
    memory = TaskMemory()
    memory.record_attempt("n1", "done", 0, 40, evidence=["k0"])
    evidence = EvidenceStore()
    evidence.add("k0", np.zeros((4, 4, 3), np.uint8), 0)
    rgb = np.full((8, 8, 3), 7, np.uint8)
    return {
        "instruction": "find the cube",
        "observation": Observation(rgb, rgb.copy(), np.zeros(7), 1.0, 42),
        "progress": ProgressSummary.of([ProgressEstimate(0.1 * i, 0.05 * i) for i in range(8)], steps=12, window=5),
        "belief": belief,
        "graph": TaskGraph.from_plan(json.loads(PLAN.read_text())),
        "memory": memory,
        "evidence": evidence,
        "execution": ExecutionState("n2", node_budget=200, node_steps=12, task_budget=1500, attempt=2),
        "event": Event(EventKind.STALL, 12, "n2", 0.7, 0.35, "no gain"),
    }


def test_a_snapshot_holds_copies_the_reasoner_cannot_use_to_change_the_live_state():
    state = live()
    ctx = DecisionContext.snapshot(**state)
    assert [f for f in DecisionContext.__dataclass_fields__] == [
        "instruction",
        "observation",
        "progress",
        "belief",
        "graph",
        "memory",
        "evidence",
        "execution",
        "event",
    ]
    ctx.belief.update(SceneFact("top_drawer", "open", None, True, "inferred", 0.5, (), 50))
    ctx.graph.bind("target_drawer", "top_drawer")
    ctx.memory.record_attempt("n2", "failed", 40, 52, failure="stall")
    assert state["belief"].get("top_drawer", "open") is None and len(state["belief"]) == 1
    assert state["graph"].bindings == {} and len(state["memory"].attempts()) == 1
    with pytest.raises(ValueError, match="read-only"):
        ctx.observation.agent_rgb[0, 0, 0] = 1
    state["observation"].agent_rgb[0, 0, 0] = 99  # the live frame changes later; the snapshot does not
    assert ctx.observation.agent_rgb[0, 0, 0] == 7 and ctx.observation.step == 42
    assert not hasattr(ctx.evidence, "add") and isinstance(ctx.evidence, EvidenceView)
    state["evidence"].add("k1", np.ones((4, 4, 3), np.uint8), 50)
    assert ctx.evidence.ids() == ("k0",) and "k1" not in ctx.evidence and len(ctx.evidence) == 1
    assert ctx.evidence.get("k0").shape == (4, 4, 3) and ctx.evidence.meta("k0").step == 0
    with pytest.raises(ContextError, match="unknown evidence id 'k1'"):
        ctx.evidence.get("k1")
    with pytest.raises(AttributeError):
        ctx.belief = SceneBelief()  # frozen


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("belief", {"facts": []}, "belief must be a SceneBelief"),
        ("graph", None, "graph must be a TaskGraph"),
        ("event", "stall", "event must be a Event"),
        ("execution", {"node": "n2"}, "execution must be a ExecutionState"),
        ("instruction", 3, "instruction must be a str"),
    ],
)
def test_nothing_else_can_be_handed_to_a_reasoner(field, value, message):
    ctx = DecisionContext.snapshot(**live())
    fields = {f: getattr(ctx, f) for f in DecisionContext.__dataclass_fields__}
    with pytest.raises(ContextError, match=message):
        DecisionContext(**(fields | {field: value}))
    with pytest.raises(TypeError):
        DecisionContext(**fields, privileged={"cube_pos": [0, 0, 0]})


def test_a_context_built_by_hand_must_carry_read_only_views():
    state = live()
    ctx = DecisionContext.snapshot(**state)
    fields = {f: getattr(ctx, f) for f in DecisionContext.__dataclass_fields__}
    with pytest.raises(ContextError, match=r"observation\.agent_rgb must be read-only"):
        DecisionContext(**(fields | {"observation": state["observation"]}))
    with pytest.raises(ContextError, match="observation must be an Observation"):
        DecisionContext.snapshot(**(state | {"observation": np.zeros(3)}))


def test_progress_summary_and_execution_state():
    s = ProgressSummary.of([ProgressEstimate(0.1 * i, 0.05 * i) for i in range(8)], steps=12, window=5)
    assert s.progress == pytest.approx((0.3, 0.4, 0.5, 0.6, 0.7)) and len(s.completion) == 5
    assert s.progress_trend == pytest.approx(0.1) and s.completion_trend == pytest.approx(0.05)
    assert ProgressSummary((), (), 0).progress_trend == 0.0
    with pytest.raises(ContextError, match="progress values must be numbers in"):
        ProgressSummary((1.5,), (0.1,), 3)
    with pytest.raises(ContextError, match="1 p_t but 2 c_t"):
        ProgressSummary((0.5,), (0.1, 0.2), 3)
    with pytest.raises(ContextError, match="steps must be an int >= the 2 estimates"):
        ProgressSummary((0.5, 0.6), (0.1, 0.2), 1)
    r = ExecutionState("n2", node_budget=200, node_steps=150, task_budget=900, attempt=3)
    assert r.retries == 2 and r.node_budget_left == 50
    with pytest.raises(ContextError, match="node_budget must be an int >= 1"):
        ExecutionState("n2", 0, 0, 10)
    with pytest.raises(ContextError, match="node must be a node id or None"):
        ExecutionState("", 10, 0, 10)


class _Scripted:
    """A Task Manager with the protocol's four methods (structure only; the protocol checks names)."""

    def initialize(self, instruction: str, obs: Observation) -> Any:
        return None

    def plan(self, state: Any, violations: Any = ()) -> Any:
        return {"format": "harnesswam.plan/v1", "nodes": []}

    def decide(self, state: Any, context: DecisionContext) -> Decision:
        return Decision("uncertain", "continue")

    def verify_goal(self, state: Any, obs: Observation) -> GoalVerdict:
        return GoalVerdict(False, "not yet")


def test_the_task_manager_protocol():
    assert isinstance(_Scripted(), TaskManager)

    class NoVerdict:
        initialize = _Scripted.initialize
        plan = _Scripted.plan
        decide = _Scripted.decide

    assert not isinstance(NoVerdict(), TaskManager)
