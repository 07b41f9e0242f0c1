"""Property tests of the projection: total on arbitrary input, schema-valid, sound, idempotent, history-safe."""

from __future__ import annotations

from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from jsonschema import Draft202012Validator

from harnesswam.skills.compiler import compile_plan, reproject
from harnesswam.skills.conditions import parse_condition
from harnesswam.skills.ontology import ontology
from harnesswam.skills.results import CompiledPlan, Infeasible
from harnesswam.skills.scene import SceneState
from harnesswam.skills.schema import json_schema
from harnesswam.skills.world import World

from .conftest import EXAMPLES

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


@SETTINGS
@given(doc=json_like, sc=scenes())
def test_compile_never_raises_on_arbitrary_json(doc: Any, sc: SceneState) -> None:
    result = compile_plan(doc, sc)
    _check_result(result)
    assert isinstance(result, Infeasible) and result.invalid_input


@SETTINGS
@given(doc=raw_plans(), sc=scenes())
def test_every_result_validates_against_the_schema(doc: dict[str, Any], sc: SceneState) -> None:
    _check_result(compile_plan(doc, sc))


def resimulate(plan: CompiledPlan, scene: SceneState) -> list[str]:
    """Run the compiled nodes in runtime order in a fresh world; the preconditions found false."""
    var_types = {v["name"]: v["type"] for v in plan.variables}
    bound = {f"?{k}": v for k, v in scene.bound().items() if k in var_types}
    from harnesswam.skills.ontology import EntityType

    world = World.from_scene(scene, {k: EntityType(t) for k, t in var_types.items() if f"?{k}" not in bound})
    done: set[str] = set()
    order = list(plan.nodes)
    false = []
    while order:
        n = next(x for x in order if all(d in done for d in x.deps))
        order.remove(n)
        done.add(n.id)
        pre = [parse_condition(c).substitute(bound) for c in n.pre]
        args = {k: bound.get(v, v) for k, v in n.args.items()}
        prim = ontology().primitive(n.op) if n.kind == "motor" else None
        if prim is not None:
            pre += [x.substitute(args) for x in prim.pre]
        false += [f"{n.id}: {x}" for x in pre if world.evaluate(x) is False]
        if prim is not None:
            for x in prim.eff:
                world.apply(x.substitute(args), n.id)
            for c in n.eff:
                world.apply(parse_condition(c, effect=True).substitute(bound), n.id)
    return false


@SETTINGS
@given(doc=raw_plans(), sc=scenes())
def test_accepted_plans_simulate_without_violated_preconditions_and_are_fixed_points(
    doc: dict[str, Any], sc: SceneState
) -> None:
    result = compile_plan(doc, sc)
    if not isinstance(result, CompiledPlan):
        return
    assert resimulate(result, sc) == []
    assert all(
        n.prompt is not None
        for n in result.nodes
        if n.kind == "motor" and not any(v.startswith("?") and v[1:] not in sc.bound() for v in n.args.values())
    )
    again = compile_plan(result.to_plan(), sc)
    assert isinstance(again, CompiledPlan)
    assert again.nodes == result.nodes and again.variables == result.variables
    assert again.repairs == ()


@SETTINGS
@given(doc=raw_plans(), sc=scenes(), k=st.integers(0, 6), sc2=scenes())
def test_reprojection_never_alters_started_nodes(doc: dict[str, Any], sc: SceneState, k: int, sc2: SceneState) -> None:
    result = compile_plan(doc, sc)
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
        nodes = again.to_nodes()
        assert [n for n in nodes if n.id in before] == list(before.values())
        assert {n.id for n in nodes[: len(before)]} == set(before)
        graph.replace_suffix(nodes, again.to_variables())
        assert {nid: graph.node(nid) for nid in before} == before
