"""The task state: decisions applied to belief, bindings and memory together; plans adopted and revised; its scene."""

from __future__ import annotations

import json
from typing import Any

import pytest

from harnesswam.manager.schema import parse_decision
from harnesswam.skills.compiler import compile_plan, reproject
from harnesswam.skills.results import CompiledPlan
from harnesswam.state.belief import SceneFact
from harnesswam.state.graph import GraphError, HistoryInvarianceError, NodeStatus
from harnesswam.state.task import DecisionRejected, TaskState
from harnesswam.types import Decision

SEARCH = {
    "format": "harnesswam.plan/v1",
    "instruction": "put the red cube from its drawer on the plate",
    "variables": [{"name": "target_drawer", "type": "drawer", "description": "the drawer holding the red cube"}],
    "nodes": [
        {"id": "n1", "op": "search", "args": {"variable": "?target_drawer"}, "deps": [], "kind": "cognitive"},
        {"id": "n2", "op": "open", "args": {"target": "?target_drawer"}, "deps": ["n1"], "kind": "motor"},
        {"id": "n3", "op": "pick", "args": {"object": "red_cube"}, "deps": ["n2"], "kind": "motor"},
        {"id": "n4", "op": "place", "args": {"object": "red_cube", "target": "plate"}, "deps": ["n3"], "kind": "motor"},
    ],
}


CUBE_IN_MIDDLE = {"subject": "red_cube", "predicate": "in", "object": "middle_drawer", "status": "observed"}
CUBE_IN_MIDDLE["evidence"] = ["k7"]


def decision(facts: list[dict[str, Any]] = (), bindings: dict[str, str | None] | None = None, **extra: Any) -> Decision:
    """A decision as a reasoner would return it (through the JSON reader)."""
    data = {"outcome": "success", "decision": "advance", "belief_delta": list(facts), "binding_delta": bindings or {}}
    return parse_decision({**data, **extra})


def seen(subject: str, predicate: str, obj: str | None, value: Any, step: int = 0) -> SceneFact:
    return SceneFact(subject, predicate, obj, value, "observed", 1.0, (f"k{step}",), step)


@pytest.fixture
def state() -> TaskState:
    """Three closed drawers, the red cube somewhere unseen, a plate on the table; the search plan adopted."""
    st = TaskState(SEARCH["instruction"])
    for drawer in ("top_drawer", "middle_drawer", "bottom_drawer"):
        st.belief.update(seen(drawer, "type", None, "drawer"))
        st.belief.update(seen(drawer, "open", None, False))
    st.belief.update(seen("red_cube", "type", None, "object"))
    st.belief.update(seen("plate", "type", None, "plate"))
    compiled = compile_plan(SEARCH, st.scene())
    assert isinstance(compiled, CompiledPlan), compiled
    st.adopt(compiled)
    return st


def test_a_decision_updates_belief_bindings_and_memory_together(state: TaskState) -> None:
    state.graph.mark_running("n1")
    fact = CUBE_IN_MIDDLE
    applied = state.apply(decision([fact], {"target_drawer": "middle_drawer"}, reason="seen"), step=7, evidence=["k7"])
    assert [str(a) for a in applied.admissions] == ["accepted"]
    assert state.belief.value("red_cube", "in", "middle_drawer") is True
    assert state.graph.bindings == {"target_drawer": "middle_drawer"}
    (record,) = state.memory.binding_history("target_drawer")
    assert (record.entity, record.step, record.source, record.evidence, record.reason) == (
        "middle_drawer",
        7,
        "decision",
        ("k7",),
        "seen",
    )
    assert applied.bindings == (record,)
    scene = state.scene()
    assert scene.bindings == {"target_drawer": "middle_drawer"}
    assert [(r.predicate, r.subject, r.object) for r in scene.relations] == [("in", "red_cube", "middle_drawer")]


def test_a_refused_binding_changes_nothing(state: TaskState) -> None:
    state.bind("target_drawer", "top_drawer", 3, "n1")
    state.graph.mark_running("n1")
    state.graph.mark_done("n1")
    state.graph.mark_running("n2")  # a started node uses the variable: its binding is history now
    before = (json.dumps(state.belief.to_json()), state.graph.to_json(), state.memory.to_json())
    fact = {"subject": "red_cube", "predicate": "visible", "value": True, "status": "observed", "evidence": ["k9"]}
    with pytest.raises(DecisionRejected, match=r"binding_delta\.target_drawer.*started node"):
        state.apply(decision([fact], {"target_drawer": "bottom_drawer"}), step=9)
    with pytest.raises(DecisionRejected, match=r"binding_delta\.nope: no such variable"):
        state.apply(decision([fact], {"nope": "plate"}), step=9)
    with pytest.raises(DecisionRejected, match="started node"):
        state.bind("target_drawer", None, 9, "decision")
    assert (json.dumps(state.belief.to_json()), state.graph.to_json(), state.memory.to_json()) == before


def test_revising_the_suffix_records_what_was_replaced_and_added(state: TaskState) -> None:
    state.graph.mark_running("n1")
    fact = CUBE_IN_MIDDLE
    state.apply(decision([fact], {"target_drawer": "middle_drawer"}), step=7)
    state.graph.mark_done("n1")
    executed = state.graph.node("n1")
    result = reproject(state.graph, state.scene())
    assert isinstance(result, CompiledPlan), result
    revision = state.revise(result, "target drawer bound", step=8)
    assert (revision.index, revision.reason, revision.step) == (1, "target drawer bound", 8)
    assert revision.replaced == ("n2",) and revision.added == ("n2",)  # only n2's prompt was unknown before
    assert state.memory.revisions() == (revision,)
    assert state.graph.node("n1") == executed and state.graph.status("n1") is NodeStatus.DONE
    assert state.graph.node("n2").prompt == "open the middle drawer"
    again = reproject(state.graph, state.scene())
    assert state.revise(again, "nothing new", step=9).replaced == ()  # an unchanged suffix replaces nothing


def test_a_revision_that_drops_a_variable_records_the_unbinding(state: TaskState) -> None:
    state.bind("target_drawer", "middle_drawer", 2, "initialize")
    plain = {**SEARCH, "variables": [], "nodes": [SEARCH["nodes"][2] | {"deps": []}, SEARCH["nodes"][3]]}
    compiled = compile_plan(plain, state.scene())
    assert isinstance(compiled, CompiledPlan), compiled
    revision = state.revise(compiled, "the cube is on the table after all", step=4)
    assert revision.replaced == ("n1", "n2", "n3") and revision.added == ("n3",)  # n4 is the same node as before
    assert state.graph.bindings == {}
    assert [(r.entity, r.source) for r in state.memory.binding_history("target_drawer")] == [
        ("middle_drawer", "initialize"),
        (None, "revision"),
    ]


def test_a_new_plan_cannot_be_adopted_after_execution_began(state: TaskState) -> None:
    state.graph.mark_running("n1")
    compiled = compile_plan(SEARCH, state.scene())
    with pytest.raises(HistoryInvarianceError, match="have started"):
        state.adopt(compiled)


def test_json_round_trip_and_one_owner_of_bindings(state: TaskState) -> None:
    state.bind("target_drawer", "middle_drawer", 2, "initialize", ["k2"], "seen")
    data = json.loads(json.dumps(state.to_json()))
    back = TaskState.from_json(data)
    assert back.to_json() == state.to_json()
    assert back.graph.bindings == {"target_drawer": "middle_drawer"}
    data["memory"]["bindings"] = []  # a graph binding the memory never recorded: two owners disagreeing
    with pytest.raises(GraphError, match="does not record it"):
        TaskState.from_json(data)
