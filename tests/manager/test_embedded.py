"""The embedded reasoner behind the TaskManager: plans from the parser, decisions from the rules on a fresh percept,
goal verdicts from percept and belief, and its call details. Percepts are built directly (input data)."""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest

from harnesswam.manager.context import DecisionContext, ExecutionState, ProgressSummary
from harnesswam.manager.manager import TaskManager
from harnesswam.manager.perception.types import GRIPPER, Percept, SeenContainer, SeenDrawer, SeenObject
from harnesswam.manager.reasoners.base import Reasoner, Refusal
from harnesswam.manager.reasoners.embedded import EmbeddedReasoner, instruction_facts, untyped_entities
from harnesswam.skills.compiler import compile_plan
from harnesswam.skills.results import CompiledPlan, Violation, ViolationCode
from harnesswam.state.belief import BeliefDelta
from harnesswam.state.facts import EpistemicStatus, ReportedFact
from harnesswam.state.memory import CallKind
from harnesswam.state.task import TaskState
from harnesswam.types import DecisionKind, Event, EventKind, Observation, Terminated

DRAWERS = ("top_drawer", "middle_drawer", "bottom_drawer")


class Frames:
    """A perceiver that reads the percept prepared for each observation's step."""

    def __init__(self, by_step: dict[int, Percept]) -> None:
        self.by_step = by_step

    def __call__(self, obs: Observation) -> Percept:
        return self.by_step[obs.step]


def percept(step: int, holding: str | None = None, drawers_open: bool = False, **objects: str) -> Percept:
    seen = tuple(SeenObject(o, loc, 0.9, (40, 30)) for o, loc in objects.items())
    drawers = tuple(SeenDrawer(d, 1.0 if drawers_open else 0.0, drawers_open, 0.9) for d in DRAWERS)
    return Percept(step, seen, (), drawers, holding, 0.95, True)


def obs(step: int) -> Observation:
    return Observation(np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4, 3), np.uint8), np.zeros(7), 1.0, step)


def _seen(s: str, p: str, o: str | None = None, v: object = True, kf: str = "kf0") -> ReportedFact:
    return ReportedFact(s, p, o, v, EpistemicStatus.OBSERVED, 0.9, (kf,))


def state_with_scene(instruction: str) -> TaskState:
    state = TaskState(instruction)
    facts = [_seen(d, "type", v="drawer") for d in DRAWERS] + [_seen(d, "open", v=False) for d in DRAWERS]
    facts += [_seen("plate", "type", v="plate"), _seen("bin", "type", v="bin"), _seen("table", "type", v="table")]
    facts += [_seen("red_cube", "type", v="object"), _seen("red_cube", "on", "table")]
    state.evidence.add("kf0", b"frame", 0)
    state.belief.apply(BeliefDelta.from_reports(facts, 0))
    return state


def test_it_is_a_reasoner() -> None:
    assert isinstance(EmbeddedReasoner(Frames({})), Reasoner)
    with pytest.raises(TypeError, match="Perceiver"):
        EmbeddedReasoner(42)  # type: ignore[arg-type]


def test_plan_compiles_and_the_call_is_recorded_with_its_raw_json() -> None:
    manager = TaskManager(EmbeddedReasoner(Frames({})))
    state = state_with_scene("put the red cube on the plate")
    plan = manager.plan(state)
    assert isinstance(compile_plan(plan, state.scene()), CompiledPlan)
    (call,) = state.memory.calls(CallKind.PLAN)
    assert call.reasoner == "embedded" and call.latency_s >= 0 and json.loads(call.raw[0]) == plan


def test_an_unreadable_instruction_is_refused_and_terminates() -> None:
    manager = TaskManager(EmbeddedReasoner(Frames({})))
    state = state_with_scene("make me a sandwich")
    with pytest.raises(Terminated, match="sandwich"):
        manager.plan(state)
    assert "refusal" in json.loads(state.memory.calls(CallKind.PLAN)[-1].raw[0])


def test_a_replan_gets_fresh_ids_and_a_failed_projection_of_the_same_plan_is_refused() -> None:
    reasoner = EmbeddedReasoner(Frames({}))
    manager = TaskManager(reasoner)
    state = state_with_scene("put the red cube on the plate")
    compiled = compile_plan(manager.plan(state), state.scene())
    assert isinstance(compiled, CompiledPlan)
    state.adopt(compiled)
    again = manager.plan(state)
    assert all(n["id"].startswith("r2.") for n in again["nodes"])
    violation = Violation(ViolationCode.PRECONDITION_VIOLATED, "n1", "the plate is out of reach")
    refusal = reasoner.plan(state, [violation]).value
    assert isinstance(refusal, Refusal) and "out of reach" in refusal.reason


def test_a_revised_plan_carries_again_only_what_is_not_at_its_target_yet() -> None:
    manager = TaskManager(EmbeddedReasoner(Frames({})))
    state = state_with_scene("put the red cube and the blue cube in the bin")
    state.belief.apply(
        BeliefDelta.from_reports([_seen("blue_cube", "type", v="object"), _seen("blue_cube", "on", "table")], 0)
    )
    first = manager.plan(state)
    assert [n["args"]["object"] for n in first["nodes"]] == ["red_cube", "blue_cube"]
    compiled = compile_plan(first, state.scene())
    assert isinstance(compiled, CompiledPlan)
    state.adopt(compiled)
    # the red cube went in; the blue one was dropped on the table on its way: the revision carries only the blue one
    state.belief.apply(
        BeliefDelta.from_reports(
            [_seen("red_cube", "in", "bin", kf="kf9"), _seen("red_cube", "on", "table", v=False, kf="kf9")], 9
        )
    )
    revised = manager.plan(state)
    assert [(n["op"], n["args"]["object"]) for n in revised["nodes"]] == [("put", "blue_cube")]
    goals = manager.reasoner.reader(state.instruction).goals(state.belief)
    assert {(g.subject, g.place) for g in goals} == {("red_cube", "bin"), ("blue_cube", "bin")}  # both still checked


def _context(state: TaskState, step: int, node: str) -> DecisionContext:
    summary = ProgressSummary((0.9, 0.9), (0.9, 0.9), 60)
    event = Event(EventKind.LIKELY_COMPLETE, 60, node)
    return DecisionContext.of(state, obs(step), summary, ExecutionState(node, 300, 60, 900), event)


def test_decide_applies_the_percept_that_confirms_the_effect() -> None:
    frames = Frames({50: percept(50, holding="red_cube", red_cube=GRIPPER), 90: percept(90, red_cube="table")})
    manager = TaskManager(EmbeddedReasoner(frames))
    state = state_with_scene("put the red cube on the plate")
    compiled = compile_plan(manager.plan(state), state.scene())
    assert isinstance(compiled, CompiledPlan)
    state.adopt(compiled)
    pick = next(n.id for n in state.graph.nodes if n.op == "pick")
    place = next(n.id for n in state.graph.nodes if n.op == "place")
    advanced = manager.decide(state, _context(state, 50, pick))
    assert advanced.decision is DecisionKind.ADVANCE
    assert state.belief.value("red_cube", "holding") is True
    assert state.belief.get("red_cube", "holding").evidence == ("kf50",)
    dropped = manager.decide(state, _context(state, 90, place))
    assert dropped.decision is DecisionKind.RECOVER and "not at plate" in dropped.reason
    assert state.belief.value("red_cube", "on", "table") is True
    call = state.memory.calls(CallKind.DECIDE)[-1]
    assert call.reasoner == "embedded" and json.loads(call.raw[0])["decision"] == "recover"


def test_verify_goal_reads_the_percept_and_takes_what_is_hidden_from_the_belief() -> None:
    reasoner = EmbeddedReasoner(
        Frames({7: percept(7, red_cube="plate"), 8: percept(8, red_cube="table"), 9: percept(9)})
    )
    state = state_with_scene("put the red cube on the plate")
    assert reasoner.verify_goal(state, obs(7), "kf7").value.satisfied
    verdict = reasoner.verify_goal(state, obs(8), "kf8").value
    assert not verdict.satisfied and "table" in verdict.reason
    hidden = state_with_scene("put the red cube in the bin")
    hidden.belief.apply(BeliefDelta.from_reports([_seen("red_cube", "in", "bin", kf="kf3")], 3))
    hidden.evidence.add("kf3", b"frame", 3)
    verdict = reasoner.verify_goal(hidden, obs(9), "kf9").value  # the cube is not visible: the belief says bin
    assert verdict.satisfied and "kf3" in verdict.evidence


def test_verify_goal_counts_presses_from_memory() -> None:
    text = "press the button twice, then put the red cube on the plate"
    reasoner = EmbeddedReasoner(Frames({5: percept(5, red_cube="plate")}))
    manager = TaskManager(reasoner)
    state = state_with_scene(text)
    state.belief.apply(BeliefDelta.from_reports([_seen("button", "type", v="button")], 0))
    compiled = compile_plan(manager.plan(state), state.scene())
    assert isinstance(compiled, CompiledPlan)
    state.adopt(compiled)
    presses = [n.id for n in state.graph.nodes if n.op == "press"]
    state.memory.record_attempt(presses[0], "done", 0, 10)
    verdict = reasoner.verify_goal(state, obs(5), "kf5").value
    assert not verdict.satisfied and "1 verified presses, 2 asked for" in verdict.reason
    state.memory.record_attempt(presses[1], "done", 10, 20)
    assert reasoner.verify_goal(state, obs(5), "kf5").value.satisfied


def test_objects_the_instruction_names_but_nobody_saw_are_inferred_entities() -> None:
    state = state_with_scene("take the blue cylinder out of its drawer and put it on the plate")
    facts = instruction_facts(state, percept(0))  # the table is typed in this belief already
    assert {(f.subject, f.predicate, f.value) for f in facts} == {
        ("blue_cylinder", "type", "object"),
        ("blue_cylinder", "color", "blue"),
        ("blue_cylinder", "shape", "cylinder"),
    }
    assert all(f.status is EpistemicStatus.INFERRED for f in facts)
    assert instruction_facts(state, percept(0, blue_cylinder="table")) == ()


@pytest.mark.skipif(
    importlib.util.find_spec("harnesswam.manager.perception.facts") is None,
    reason="the percept-to-facts mapping (manager.perception.facts) is not in this tree",
)
def test_perceive_states_the_percept_as_facts_citing_the_keyframe() -> None:
    manager = TaskManager(EmbeddedReasoner(Frames({0: percept(0, red_cube="table")})))
    state = manager.initialize("put the red cube on the plate", obs(0))
    assert any("kf0" in f.evidence for f in state.belief.facts())
    assert state.memory.calls(CallKind.PERCEIVE)[0].reasoner == "embedded"


def test_entities_the_percept_reports_untyped_get_their_kind() -> None:
    state = TaskState("put the red cube on the plate")
    seen = Percept(
        0,
        (SeenObject("red_cube", "plate", 0.9, (30, 30)),),
        (SeenContainer("plate", (0.4, 0.1), 0.9),),
        (),
        None,
        0.9,
        True,
    )
    typed = (ReportedFact("plate", "type", None, "plate", EpistemicStatus.OBSERVED, 0.9, ("kf0",)),)
    facts = untyped_entities(typed, seen, state)
    assert {(f.subject, f.value) for f in facts} == {("red_cube", "object"), ("button", "button")}
