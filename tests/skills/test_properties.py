"""Property tests of the projection: total on arbitrary input, schema-valid, sound, idempotent, history-safe.

Two generators: `raw_plans` (plan-shaped documents with garbage mixed in, over the example scene) for the
properties that must hold on any input, and `plangen.valid_cases` (plans built by forward simulation over
generated scenes, 5-40 nodes) for soundness, idempotence and re-projection, checked by an independent simulator
over the list order and several random topological orders of each compiled plan. Each property counts what it
saw and asserts a floor, so a generator that drifts into mostly infeasible plans fails the test.
"""

from __future__ import annotations

import random
from collections import Counter
from typing import Any

from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from jsonschema import Draft202012Validator

from harnesswam.schemas import json_schema
from harnesswam.skills.compiler import compile_plan, reproject
from harnesswam.skills.results import CompiledPlan, Infeasible
from harnesswam.skills.scene import SceneState
from harnesswam.state.graph import Node

from .conftest import EXAMPLES
from .plangen import Case, State, check_order, final_state, topological_orders, valid_cases

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
COMPILED = Draft202012Validator(json_schema("compiled"))
OPS = [
    "pick",
    "place",
    "open",
    "close",
    "press",
    "go_home",
    "grab",
    "put",
    "shut",
    "transfer",
    "retrieve",
    "put_away",
    "press_times",
    "look_inside",
    "observe",
    "search",
    "verify",
    "pour",
    "teleport",
    "pick",
    "place",
    "open",
    "close",
    "transfer",
    "observe",
    "search",
]
ROLES = ["object", "target", "source", "times", "relation", "variable"]
VALUES = [
    "red_cube",
    "blue_cylinder",
    "plate",
    "bowl",
    "top_drawer",
    "middle_drawer",
    "bottom_drawer",
    "button",
    "table",
    "the red cube",
    "the upper drawer",
    "the object",
    "the drawer",
    "?d",
    "?x",
    "3",
    "in",
    "on",
    "zzz",
]
CONDS = [
    "holding(red_cube)",
    "free_gripper()",
    "open(top_drawer)",
    "not closed(middle_drawer)",
    "in(red_cube, top_drawer)",
    "on(blue_cylinder, plate)",
    "count(button, 1)",
    "visible(?d)",
    "bad((",
]

OBJECTS = ["red_cube", "blue_cylinder", "the cube", "?x"]
DRAWERS = ["top_drawer", "middle_drawer", "bottom_drawer", "?d"]
RECV = ["plate", "bowl", "table", "middle_drawer", "?d", "the dish"]
_O, _T, _D, _B = ("object", OBJECTS), ("target", RECV), ("target", DRAWERS), ("target", ["button"])
ROLES_OF = {
    "pick": (_O,),
    "grab": (_O,),
    "place": (_O, _T),
    "put": (_O, _T),
    "open": (_D,),
    "close": (_D,),
    "shut": (_D,),
    "press": (_B,),
    "go_home": (),
    "transfer": (_O, _T),
    "retrieve": (_O, ("source", DRAWERS), _T),
    "put_away": (_O, _D),
    "press_times": (_B, ("times", ["2"])),
    "look_inside": (_D,),
    "observe": (_D,),
    "search": (("variable", ["?d", "?x"]),),
    "verify": (_B,),
    "pour": (_O, ("target", ["bowl"])),
}

json_like = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=20,
)


@st.composite
def raw_plans(draw: st.DrawFn) -> dict[str, Any]:
    """Plan-shaped documents over the example scene's vocabulary, with some garbage mixed in."""
    n = draw(st.integers(1, 7))
    ids = [f"n{i}" for i in range(n)]
    nodes = []
    for i, nid in enumerate(ids):
        op = draw(st.sampled_from(OPS))
        good_kind = "cognitive" if op in ("observe", "search", "verify") else "motor"
        kind = good_kind if draw(st.integers(0, 9)) != 9 else draw(st.sampled_from(["motor", "cognitive"]))
        if draw(st.integers(0, 9)) != 9:
            args = {r: draw(st.sampled_from(pool)) for r, pool in ROLES_OF.get(op, ())}
        else:
            args = {
                r: draw(st.sampled_from(VALUES))
                for r in draw(st.lists(st.sampled_from(ROLES), max_size=3, unique=True))
            }
        later = draw(st.integers(0, 19)) == 19
        pool = ids if later else ids[:i]
        deps = draw(st.lists(st.sampled_from(pool), max_size=2, unique=True)) if pool else []
        deps = [d for d in deps if d != nid]
        sparse = draw(st.integers(0, 3)) < 3
        nodes.append(
            {
                "id": nid,
                "op": op,
                "args": args,
                "deps": deps,
                "kind": kind,
                "pre": [] if sparse else draw(st.lists(st.sampled_from(CONDS), max_size=2)),
                "eff": [] if sparse else draw(st.lists(st.sampled_from(CONDS[:7]), max_size=1)),
            }
        )
    variables = [{"name": "d", "type": "drawer"}, {"name": "x", "type": "object"}]
    return {"format": "harnesswam.plan/v1", "instruction": "x", "variables": variables, "nodes": nodes}


@st.composite
def scenes(draw: st.DrawFn) -> SceneState:
    data = SceneState.load(EXAMPLES / "drawer_to_plate.scene.json").to_json()
    for d in ("top_drawer", "middle_drawer", "bottom_drawer"):
        data["entities"][d]["state"]["open"] = draw(st.sampled_from([True, False, None]))
    if draw(st.booleans()):
        data["relations"] = [r for r in data["relations"] if r["subject"] != "blue_cylinder"]
        data["holding"] = "blue_cylinder"
    if draw(st.booleans()):
        data["bindings"] = {"d": draw(st.sampled_from(["top_drawer", "middle_drawer"]))}
    return SceneState.from_json(data)


def _check_result(result: Any) -> None:
    assert isinstance(result, CompiledPlan | Infeasible)
    errors = sorted(COMPILED.iter_errors(result.to_json()), key=str)
    assert not errors, errors[0]
    if isinstance(result, CompiledPlan):  # the compiler builds nodes without re-checking: the full checks agree
        assert all(Node(**n.to_json()) == n for n in result.nodes)


@SETTINGS
@given(doc=json_like, sc=scenes())
def test_compile_never_raises_on_arbitrary_json(doc: Any, sc: SceneState) -> None:
    result = compile_plan(doc, sc)
    _check_result(result)
    assert isinstance(result, Infeasible) and result.invalid_input


def test_every_result_validates_against_the_schema_and_compiled_ones_are_fixed_points() -> None:
    seen: Counter[str] = Counter()

    @SETTINGS
    @given(doc=raw_plans(), sc=scenes())
    def prop(doc: dict[str, Any], sc: SceneState) -> None:
        result = compile_plan(doc, sc)
        _check_result(result)
        seen["all"] += 1
        event(f"random plan: {'compiled' if result.executable else 'infeasible'}")
        if isinstance(result, CompiledPlan):
            seen["compiled"] += 1
            again = compile_plan(result.to_plan(), sc)
            assert isinstance(again, CompiledPlan)
            assert again.nodes == result.nodes and again.repairs == ()

    prop()
    _report("random plans, schema", seen)
    assert seen["all"] >= 100


ORDERS = 6  # random topological orders checked per compiled plan, besides the list order
VALID = settings(max_examples=160, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _report(name: str, seen: Counter[str]) -> None:
    print(f"\n{name}: {seen['compiled']} of {seen['all']} compiled, {seen['big']} with >= 5 nodes")


def _compile_case(case: Case, seen: Counter[str]) -> CompiledPlan | None:
    result = compile_plan(case.plan, SceneState.from_json(case.scene))
    _check_result(result)
    seen["all"] += 1
    event(f"valid plan: {'compiled' if result.executable else 'infeasible'}")
    if not isinstance(result, CompiledPlan):
        assert case.shuffled or case.repairs_needed, result.violations  # a plan valid as listed compiles
        return None
    seen["compiled"] += 1
    seen["big"] += len(result.nodes) >= 5
    return result


def test_accepted_plans_run_in_every_topological_order() -> None:
    seen: Counter[str] = Counter()

    @VALID
    @given(case=valid_cases(), rnd=st.randoms(use_true_random=False))
    def prop(case: Case, rnd: random.Random) -> None:
        result = _compile_case(case, seen)
        if result is None:
            return
        nodes = [n.to_json() for n in result.nodes]
        ids = [n["id"] for n in nodes]
        assert all(ids.index(d) < i for i, n in enumerate(nodes) for d in n["deps"])  # listed topologically
        for order in topological_orders(nodes, rnd, ORDERS, set()):
            assert check_order(case.scene, nodes, order) == [], order
        assert all(n["prompt"] is not None for n in nodes if n["kind"] == "motor")
        if not case.shuffled and not case.repairs_needed:  # then the compiler keeps the plan's own order
            end = final_state(case.scene, nodes)
            assert (end.holding, end.opened, end.loc, end.presses) == (
                case.final.holding,
                case.final.opened,
                case.final.loc,
                case.final.presses,
            )

    prop()
    _report("valid plans, soundness", seen)
    assert seen["big"] >= 100


def test_compiling_a_compiled_plan_returns_it_unchanged() -> None:
    seen: Counter[str] = Counter()

    @VALID
    @given(case=valid_cases())
    def prop(case: Case) -> None:
        result = _compile_case(case, seen)
        if result is None:
            return
        scene = SceneState.from_json(case.scene)
        again = compile_plan(result.to_plan(), scene)
        assert isinstance(again, CompiledPlan), again.violations
        assert again.nodes == result.nodes and again.variables == result.variables
        assert again.repairs == () and again.assumptions == result.assumptions

    prop()
    _report("valid plans, idempotence", seen)
    assert seen["big"] >= 100


def test_reprojection_after_executing_a_prefix_keeps_it_and_stays_sound() -> None:
    seen: Counter[str] = Counter()

    @VALID
    @given(case=valid_cases(), frac=st.floats(0, 1), rnd=st.randoms(use_true_random=False))
    def prop(case: Case, frac: float, rnd: random.Random) -> None:
        result = _compile_case(case, seen)
        if result is None:
            return
        graph, state = result.to_graph(), State.of(case.scene)
        for _ in range(int(frac * len(result.nodes))):  # run a prefix, in the runtime's order
            nxt = graph.next_ready()
            assert nxt is not None and state.run(result.node(nxt.id).to_json()) is None
            graph.mark_running(nxt.id)
            graph.mark_done(nxt.id)
        before = {nid: graph.node(nid) for nid in graph.started()}
        now = state.to_scene()
        again = reproject(graph, SceneState.from_json(now))
        _check_result(again)
        assert isinstance(again, CompiledPlan), again.violations
        nodes = again.nodes
        assert list(nodes[: len(before)]) == [before[n.id] for n in nodes[: len(before)]]
        assert {n.id for n in nodes[: len(before)]} == set(before)
        suffix = [n.to_json() for n in again.nodes[len(before) :]]
        assert suffix == [n.to_json() for n in result.nodes if n.id not in before]  # the evidence agreed
        assert again.repairs == ()
        for order in topological_orders(suffix, rnd, ORDERS, set(before)):
            assert check_order(now, suffix, order) == [], order
        graph.replace_suffix(nodes, again.variables)
        assert {nid: graph.node(nid) for nid in before} == before

    prop()
    _report("valid plans, re-projection", seen)
    assert seen["big"] >= 100


@SETTINGS
@given(doc=raw_plans(), sc=scenes(), k=st.integers(0, 6), sc2=scenes())
def test_reprojection_never_alters_started_nodes(doc: dict[str, Any], sc: SceneState, k: int, sc2: SceneState) -> None:
    result = compile_plan(doc, sc)
    event(f"random plan: {'compiled' if result.executable else 'infeasible'}")
    if not isinstance(result, CompiledPlan) or not result.nodes:
        return
    graph = result.to_graph()
    for i in range(k):
        nxt = graph.next_ready()
        if nxt is None:
            break
        graph.mark_running(nxt.id)
        if i < k - 1:
            graph.mark_done(nxt.id)
    before = {nid: graph.node(nid) for nid in graph.started()}
    again = reproject(graph, sc2)
    _check_result(again)
    if isinstance(again, CompiledPlan):
        nodes = again.nodes
        assert [n for n in nodes if n.id in before] == list(before.values())
        assert {n.id for n in nodes[: len(before)]} == set(before)
        graph.replace_suffix(nodes, again.variables)
        assert {nid: graph.node(nid) for nid in before} == before
