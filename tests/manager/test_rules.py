"""The decision rules, table-driven: each rule with a percept built for it, and the ambiguity cases."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from harnesswam.manager.context import DecisionContext, ExecutionState, ProgressSummary
from harnesswam.manager.perception.types import GRIPPER, Percept, SeenDrawer, SeenObject
from harnesswam.manager.rules import RuleConfig, binding_for, decide, nonempty_drawers, verified_presses
from harnesswam.state.belief import BeliefDelta
from harnesswam.state.facts import EpistemicStatus, ReportedFact
from harnesswam.state.graph import PLAN_FORMAT, TaskGraph
from harnesswam.state.task import TaskState
from harnesswam.types import DecisionKind, Event, EventKind, Observation, Outcome

KF = "kf100"
D = DecisionKind


def _node(nid: str, op: str, kind: str = "motor", pre: tuple[str, ...] = (), **args: str) -> dict[str, Any]:
    return {"id": nid, "op": op, "args": args, "deps": [], "kind": kind, "pre": list(pre)}


def graph() -> TaskGraph:
    nodes = [
        _node("open", "open", target="top_drawer"),
        _node("pick", "pick", pre=("in(red_cube, top_drawer)",), object="red_cube"),
        _node("place", "place", object="red_cube", target="plate"),
        _node("bin", "place", object="red_cube", target="bin"),
        _node("close", "close", target="top_drawer"),
        _node("p1", "press", target="button"),
        _node("p2", "press", target="button"),
        _node("p3", "press", target="button"),
        _node("later", "pick", object="?thing"),
        _node("find", "search", kind="cognitive", target="red_cube", variable="?where"),
        _node("home", "go_home"),
    ]
    variables = [{"name": "thing", "type": "object"}, {"name": "where", "type": "drawer"}]
    return TaskGraph.from_plan({"format": PLAN_FORMAT, "instruction": "t", "variables": variables, "nodes": nodes})


def percept(
    holding: str | None = None,
    hconf: float = 0.95,
    objects: dict[str, tuple[str, float, tuple[int, int]]] | None = None,
    drawers: dict[str, tuple[float, bool | None, float]] | None = None,
    button: bool = True,
) -> Percept:
    objs = tuple(SeenObject(i, loc, c, px) for i, (loc, c, px) in (objects or {}).items())
    ds = tuple(SeenDrawer(i, o, s, c) for i, (o, s, c) in (drawers or {}).items())
    return Percept(100, objs, (), ds, holding, hconf, button)


def context(
    node: str | None,
    event: EventKind = EventKind.LIKELY_COMPLETE,
    progress: tuple[float, ...] = (0.9, 0.9, 0.9),
    attempt: int = 1,
    steps: int = 50,
    done: tuple[str, ...] = (),
) -> DecisionContext:
    state = TaskState("t", graph=graph())
    for i, nid in enumerate(done):
        state.memory.record_attempt(nid, "done", i * 10, i * 10 + 5)
    obs = Observation(np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4, 3), np.uint8), np.zeros(7), 1.0, 100)
    summary = ProgressSummary(progress, tuple(min(1.0, p) for p in progress), max(steps, len(progress)))
    execution = ExecutionState(node, 200, steps, 1000, attempt)
    return DecisionContext.of(state, obs, summary, execution, Event(event, steps, node))


HELD = {"red_cube": (GRIPPER, 0.9, (40, 80))}
RISING = (0.2, 0.3, 0.4, 0.5)
CASES: list[tuple[str, dict[str, Any], dict[str, Any], DecisionKind, Outcome]] = [
    ("pick confirmed", {"node": "pick"}, {"holding": "red_cube", "objects": HELD}, D.ADVANCE, Outcome.SUCCESS),
    (
        "pick: object not in the gripper",
        {"node": "pick", "event": EventKind.STALL},
        {"objects": {"red_cube": ("top_drawer", 0.9, (30, 30))}},
        D.RECOVER,
        Outcome.FAILURE,
    ),
    (
        "pick failed with no retry left",
        {"node": "pick", "event": EventKind.STALL, "attempt": 3},
        {"objects": {"red_cube": ("top_drawer", 0.9, (30, 30))}},
        D.TERMINATE,
        Outcome.FAILURE,
    ),
    ("pick: gripper unclear", {"node": "pick"}, {"holding": "red_cube", "hconf": 0.3}, D.OBSERVE, Outcome.UNCERTAIN),
    (
        "pick: premature stall, progress rising",
        {"node": "pick", "event": EventKind.STALL, "progress": RISING},
        {},
        D.CONTINUE,
        Outcome.UNCERTAIN,
    ),
    ("open confirmed", {"node": "open"}, {"drawers": {"top_drawer": (0.9, True, 0.9)}}, D.ADVANCE, Outcome.SUCCESS),
    (
        "open: drawer not open",
        {"node": "open"},
        {"drawers": {"top_drawer": (0.0, False, 0.9)}},
        D.RECOVER,
        Outcome.FAILURE,
    ),
    ("open: mid-motion", {"node": "open"}, {"drawers": {"top_drawer": (0.4, None, 0.9)}}, D.OBSERVE, Outcome.UNCERTAIN),
    ("open: drawer unseen", {"node": "open"}, {}, D.OBSERVE, Outcome.UNCERTAIN),
    ("close confirmed", {"node": "close"}, {"drawers": {"top_drawer": (0.0, False, 0.9)}}, D.ADVANCE, Outcome.SUCCESS),
    (
        "place confirmed",
        {"node": "place"},
        {"objects": {"red_cube": ("plate", 0.9, (30, 20))}},
        D.ADVANCE,
        Outcome.SUCCESS,
    ),
    (
        "place: object not at the target",
        {"node": "place"},
        {"objects": {"red_cube": ("table", 0.9, (30, 20))}},
        D.RECOVER,
        Outcome.FAILURE,
    ),
    (
        "place: object still held",
        {"node": "place"},
        {"holding": "red_cube", "objects": HELD},
        D.RECOVER,
        Outcome.FAILURE,
    ),
    ("place: object not visible", {"node": "place"}, {}, D.OBSERVE, Outcome.UNCERTAIN),
    (
        "place: object barely visible",
        {"node": "place"},
        {"objects": {"red_cube": ("plate", 0.9, (4, 3))}},
        D.OBSERVE,
        Outcome.UNCERTAIN,
    ),
    (
        "place: low confidence",
        {"node": "place"},
        {"objects": {"red_cube": ("plate", 0.3, (30, 30))}},
        D.OBSERVE,
        Outcome.UNCERTAIN,
    ),
    ("place in the opaque bin: released, out of sight", {"node": "bin"}, {}, D.ADVANCE, Outcome.SUCCESS),
    ("place in the bin: gripper unclear", {"node": "bin"}, {"hconf": 0.2}, D.OBSERVE, Outcome.UNCERTAIN),
    ("press seen done", {"node": "p1"}, {}, D.ADVANCE, Outcome.SUCCESS),
    ("press: button unseen", {"node": "p1"}, {"button": False}, D.OBSERVE, Outcome.UNCERTAIN),
    (
        "ambiguous with the budget spent: recover",
        {"node": "place", "event": EventKind.BUDGET_EXHAUSTED, "steps": 200},
        {},
        D.RECOVER,
        Outcome.FAILURE,
    ),
    (
        "budget spent, no retry left: terminate",
        {"node": "place", "event": EventKind.BUDGET_EXHAUSTED, "steps": 200, "attempt": 3},
        {},
        D.TERMINATE,
        Outcome.FAILURE,
    ),
    (
        "the object to pick is seen elsewhere: the binding changed",
        {"node": "pick"},
        {"objects": {"red_cube": ("plate", 0.9, (30, 30))}},
        D.REPLAN,
        Outcome.UNCERTAIN,
    ),
    ("condition change", {"node": "place", "event": EventKind.CONDITION_CHANGE}, {}, D.REPLAN, Outcome.UNCERTAIN),
    ("a node with an unbound variable", {"node": "later"}, {}, D.REPLAN, Outcome.UNCERTAIN),
    ("no active node", {"node": None}, {}, D.OBSERVE, Outcome.UNCERTAIN),
    ("an effectless skill cites the gripper state", {"node": "home"}, {}, D.ADVANCE, Outcome.SUCCESS),
    ("an effectless skill, gripper unclear", {"node": "home"}, {"hconf": 0.1}, D.OBSERVE, Outcome.UNCERTAIN),
    ("a cognitive node at an event", {"node": "find"}, {}, D.OBSERVE, Outcome.UNCERTAIN),
]


@pytest.mark.parametrize(("name", "ctx", "seen", "want", "outcome"), CASES, ids=[c[0] for c in CASES])
def test_rule(name: str, ctx: dict[str, Any], seen: dict[str, Any], want: DecisionKind, outcome: Outcome) -> None:
    decision = decide(context(**ctx), percept(**seen), KF)
    assert (decision.decision, decision.outcome) == (want, outcome), decision.reason
    assert decision.reason
    if want is D.ADVANCE:  # an advance always cites observed facts of this keyframe
        assert any(f.status is EpistemicStatus.OBSERVED and KF in f.evidence for f in decision.belief_delta)
    if want is D.REPLAN:
        assert decision.revise


FLAT = (0.5, 0.5, 0.5)  # not rising: a premature-event continue does not apply
TIMING: list[tuple[str, dict[str, Any], dict[str, Any], DecisionKind]] = [
    # an effect not reached yet is no failure before the skill is over ...
    ("place, still held, at a regression", {"node": "place", "event": EventKind.REGRESSION},
     {"holding": "red_cube", "objects": HELD}, D.CONTINUE),
    ("pick, gripper empty, at a periodic call", {"node": "pick", "event": EventKind.PERIODIC},
     {"objects": {"red_cube": ("top_drawer", 0.9, (40, 80))}}, D.CONTINUE),
    ("open, still closed, at a regression", {"node": "open", "event": EventKind.REGRESSION},
     {"drawers": {"top_drawer": (0.0, False, 0.9)}}, D.CONTINUE),
    # ... it is once the skill is over
    ("place, still held, at a stall", {"node": "place", "event": EventKind.STALL},
     {"holding": "red_cube", "objects": HELD}, D.RECOVER),
    ("place, still held, at a completion event", {"node": "place", "event": EventKind.LIKELY_COMPLETE},
     {"holding": "red_cube", "objects": HELD}, D.RECOVER),
    # ... and at once when the percept shows it cannot come about any more
    ("place, dropped on the table, at a regression", {"node": "place", "event": EventKind.REGRESSION},
     {"objects": {"red_cube": ("table", 0.9, (40, 80))}}, D.RECOVER),
    ("pick holding another object, at a regression", {"node": "pick", "event": EventKind.REGRESSION},
     {"holding": "blue_cube", "objects": {"blue_cube": (GRIPPER, 0.9, (40, 80))}}, D.RECOVER),
]  # fmt: skip


@pytest.mark.parametrize(("name", "ctx", "seen", "want"), TIMING, ids=[c[0] for c in TIMING])
def test_a_failure_is_judged_when_the_skill_is_over_or_cannot_succeed(
    name: str, ctx: dict[str, Any], seen: dict[str, Any], want: DecisionKind
) -> None:
    decision = decide(context(progress=FLAT, **ctx), percept(**seen), KF)
    assert decision.decision is want, decision.reason


def test_the_count_comes_from_memory_not_the_image() -> None:
    same = percept()
    first = decide(context("p1"), same, KF)
    third = decide(context("p3", done=("p1", "p2")), same, KF)
    count = {d: next(f.value for f in x.belief_delta if f.predicate == "presses") for d, x in ((1, first), (3, third))}
    assert count == {1: 1, 3: 3}
    state = TaskState("t", graph=graph())
    state.memory.record_attempt("p1", "failed", 0, 5)
    state.memory.record_attempt("p1", "done", 6, 9)
    state.memory.record_attempt("pick", "done", 10, 12)
    assert verified_presses(state.graph, state.memory) == 1


def test_thresholds_are_configurable() -> None:
    seen = percept(holding="red_cube", hconf=0.5, objects=HELD)
    assert decide(context("pick"), seen, KF).decision is D.OBSERVE
    assert decide(context("pick"), seen, KF, RuleConfig(min_confidence=0.4)).decision is D.ADVANCE


def _belief_state(facts: list[ReportedFact]) -> TaskState:
    state = TaskState("t", graph=graph())
    state.belief.apply(BeliefDelta.from_reports(facts, 5))
    return state


def _obs(s: str, p: str, o: str | None = None, v: object = True) -> ReportedFact:
    return ReportedFact(s, p, o, v, EpistemicStatus.OBSERVED, 0.9, ("kf5",))


def test_search_binds_the_drawer_the_object_was_seen_in_even_after_it_closed() -> None:
    state = _belief_state([_obs("top_drawer", "open", v=True), _obs("red_cube", "in", "top_drawer")])
    state.belief.apply(BeliefDelta.from_reports([_obs("top_drawer", "open", v=False)], 9))
    found = binding_for(state.graph.node("find"), state.graph, state.belief, state.memory)
    assert found.bindings == {"where": "top_drawer"}, found.reason
    assert "kf5" in found.evidence  # the keyframe taken while the drawer was open


def test_search_without_evidence_binds_nothing() -> None:
    state = _belief_state([_obs("top_drawer", "open", v=True)])
    found = binding_for(state.graph.node("find"), state.graph, state.belief, state.memory)
    assert found.bindings == {} and "not seen" in found.reason


def _cognitive(op: str, var: str, vtype: str, **args: str) -> TaskState:
    nodes = [
        _node("c", op, kind="cognitive", variable=f"?{var}", **args),
        _node("place", "place", object="a", target="b"),
    ]
    plan = {"format": PLAN_FORMAT, "variables": [{"name": var, "type": vtype}], "nodes": nodes}
    return TaskState("t", graph=TaskGraph.from_plan(plan))


@pytest.mark.parametrize(
    ("op", "var", "vtype", "args", "facts", "want"),
    [
        ("search", "object_on_plate", "object", {"region": "plate"}, [_obs("red_cube", "on", "plate")], "red_cube"),
        ("search", "object_on_plate", "object", {"region": "plate"}, [], None),
        (
            "search",
            "object_on_plate",
            "object",
            {"region": "plate"},
            [_obs("red_cube", "on", "plate"), _obs("blue_cube", "on", "plate")],
            None,
        ),
        (
            "bind",
            "empty_drawer",
            "drawer",
            {},
            [_obs(d, "open", v=True) for d in ("top_drawer", "middle_drawer")] + [_obs("red_cube", "in", "top_drawer")],
            "middle_drawer",
        ),
        ("bind", "empty_drawer", "drawer", {}, [_obs("red_cube", "in", "top_drawer")], None),
        ("bind", "stash_drawer", "drawer", {}, [_obs("red_cube", "in", "top_drawer")], "middle_drawer"),
        ("bind", "mystery", "object", {}, [], None),
    ],
)
def test_binding_rules(op: str, var: str, vtype: str, args: dict, facts: list, want: str | None) -> None:
    state = _cognitive(op, var, vtype, **args)
    state.belief.apply(BeliefDelta.from_reports(facts, 5))
    found = binding_for(state.graph.node("c"), state.graph, state.belief, state.memory)
    assert found.bindings == ({var: want} if want else {}), found.reason


def test_first_moved_and_first_found_come_from_memory() -> None:
    state = _cognitive("bind", "first_moved", "object")
    assert binding_for(state.graph.node("c"), state.graph, state.belief, state.memory).bindings == {}
    state.memory.record_attempt("place", "done", 0, 10)
    assert binding_for(state.graph.node("c"), state.graph, state.belief, state.memory).bindings == {"first_moved": "a"}
    nodes = [
        _node("s1", "search", kind="cognitive", region="top_drawer", variable="?found_in_top_drawer"),
        _node("s2", "search", kind="cognitive", region="middle_drawer", variable="?found_in_middle_drawer"),
        _node("c", "bind", kind="cognitive", variable="?first_found"),
    ]
    names = ("found_in_top_drawer", "found_in_middle_drawer", "first_found")
    plan = {"format": PLAN_FORMAT, "variables": [{"name": n, "type": "object"} for n in names], "nodes": nodes}
    state = TaskState("t", graph=TaskGraph.from_plan(plan))
    state.bind("found_in_middle_drawer", "blue_cube", 20, "s2")
    state.bind("found_in_top_drawer", "red_cube", 10, "s1")
    assert binding_for(state.graph.node("c"), state.graph, state.belief, state.memory).bindings == {
        "first_found": "red_cube"
    }


def test_nonempty_drawers_needs_every_drawer_seen() -> None:
    facts = [_obs(d, "open", v=True) for d in ("top_drawer", "middle_drawer")] + [_obs("red_cube", "in", "top_drawer")]
    state = _belief_state(facts)
    assert nonempty_drawers(state.belief) is None
    state.belief.apply(BeliefDelta.from_reports([_obs("bottom_drawer", "open", v=True)], 6))
    assert nonempty_drawers(state.belief) == 1


REVISE: list[tuple[str, dict[str, Any], dict[str, Any], bool]] = [
    # the object a place carries is gone from the gripper: a retry would carry nothing, so the suffix is re-planned
    ("place, dropped on the table", {"node": "place", "event": EventKind.REGRESSION},
     {"objects": {"red_cube": ("table", 0.9, (40, 80))}}, True),
    ("place, released beside the target", {"node": "place", "event": EventKind.STALL},
     {"objects": {"red_cube": ("table", 0.9, (40, 80))}}, True),
    # still in the gripper, or a pick that missed: the same node is retried from its start state
    ("place, still held", {"node": "place", "event": EventKind.STALL}, {"holding": "red_cube", "objects": HELD}, False),
    ("pick, gripper empty", {"node": "pick", "event": EventKind.STALL},
     {"objects": {"red_cube": ("top_drawer", 0.9, (40, 80))}}, False),
]  # fmt: skip


@pytest.mark.parametrize(("name", "ctx", "seen", "revise"), REVISE, ids=[c[0] for c in REVISE])
def test_a_recovery_revises_the_plan_when_the_carried_object_is_gone(
    name: str, ctx: dict[str, Any], seen: dict[str, Any], revise: bool
) -> None:
    decision = decide(context(progress=FLAT, **ctx), percept(**seen), KF)
    assert decision.decision is D.RECOVER, decision.reason
    assert decision.revise is revise, decision.reason
    assert ("no longer in the gripper" in decision.reason) is revise


def test_an_unclear_gripper_does_not_revise() -> None:
    seen = percept(hconf=0.3, objects={"red_cube": ("table", 0.9, (40, 80))})
    decision = decide(context("place", EventKind.STALL, progress=FLAT), seen, KF)
    assert decision.decision is D.RECOVER and not decision.revise, decision.reason
