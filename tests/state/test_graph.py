"""Task graph: construction from plans, readiness, transitions, bindings, history invariance, JSON round trips."""

from __future__ import annotations

import copy
import dataclasses
import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from harnesswam.errors import HarnessError, UserError
from harnesswam.state.graph import (
    FORMAT,
    GraphError,
    HistoryInvarianceError,
    Node,
    NodeKind,
    NodeStatus,
    TaskGraph,
    TransitionError,
    Variable,
)

PLAN = {
    "format": "harnesswam.plan/v1",
    "instruction": "find the drawer with the red cube, close all drawers, then put the cube on the plate",
    "variables": [{"name": "target_drawer", "type": "drawer", "description": "the drawer seen to hold the red cube"}],
    "nodes": [
        {"id": "n1", "op": "open", "args": {"target": "top_drawer"}, "deps": [], "kind": "motor"},
        {"id": "n2", "op": "observe", "args": {"target": "top_drawer"}, "deps": ["n1"], "kind": "cognitive"},
        {
            "id": "n3",
            "op": "pick",
            "args": {"object": "red_cube"},
            "deps": ["n2"],
            "kind": "motor",
            "pre": ["open(?target_drawer)", "in(red_cube, ?target_drawer)"],
            "eff": ["holding(red_cube)"],
            "term": "the red cube is lifted",
            "rec": "retry",
            "required": True,
        },
        {"id": "n4", "op": "close", "args": {"target": "?target_drawer"}, "deps": ["n3"], "kind": "motor"},
        {
            "id": "n5",
            "op": "place",
            "args": {"object": "red_cube", "relation": "on", "target": "plate"},
            "deps": ["n3"],
            "kind": "motor",
        },
    ],
}


def plan(**changes):
    data = copy.deepcopy(PLAN)
    data.update(changes)
    return data


def run(g: TaskGraph, *ids: str) -> None:
    for nid in ids:
        g.mark_running(nid)
        g.mark_done(nid)


def motor(nid: str, deps=(), op="press", **kw) -> Node:
    return Node(nid, op, kw.pop("args", {"target": "button"}), tuple(deps), NodeKind.MOTOR, **kw)


# -- construction -------------------------------------------------------------------------------------------------


def test_from_plan_builds_pending_graph_in_plan_order():
    g = TaskGraph.from_plan(PLAN)
    assert [n.id for n in g.nodes] == ["n1", "n2", "n3", "n4", "n5"]
    assert all(g.status(n.id) is NodeStatus.PENDING for n in g)
    assert g.node("n3").pre == ("open(?target_drawer)", "in(red_cube, ?target_drawer)")
    assert g.node("n2").kind is NodeKind.COGNITIVE
    assert g.variables == (Variable("target_drawer", "drawer", "the drawer seen to hold the red cube"),)
    assert g.instruction.startswith("find the drawer")
    assert g.users_of("target_drawer") == ("n3", "n4")
    assert TaskGraph.from_plan(json.dumps(PLAN)) == g


@pytest.mark.parametrize(
    ("mutate", "fragment"),
    [
        (lambda p: p.update(format="harnesswam.plan/v0"), "format must be 'harnesswam.plan/v1'"),
        (lambda p: p.update(extra=1), "unknown key(s) ['extra']"),
        (lambda p: p.pop("nodes"), "missing required key(s) ['nodes']"),
        (lambda p: p["nodes"][1].pop("kind"), "nodes[1] (id 'n2'): missing required key(s) ['kind']"),
        (lambda p: p["nodes"][1].update(colour="red"), "(id 'n2'): unknown key(s) ['colour']"),
        (lambda p: p["nodes"][2].update(kind="mental"), "node 'n3': kind must be one of"),
        (lambda p: p["nodes"][0]["args"].update(target=3), "args['target'] must be a non-empty string, got 3"),
        (lambda p: p["nodes"][0].update(deps="n2"), "deps must be a list of strings"),
        (lambda p: p["nodes"][4].update(id="n1"), "duplicate node id 'n1'"),
        (lambda p: p["nodes"][1].update(deps=["n9"]), "node 'n2' depends on 'n9', which is not in the graph"),
        (lambda p: p["nodes"][0].update(deps=["n4"]), "cycle"),
        (lambda p: p["nodes"][0].update(deps=["n1"]), "depends on itself"),
        (lambda p: p["nodes"][3]["args"].update(target="?nowhere"), "undeclared variable(s) ['?nowhere']"),
        (lambda p: p["nodes"][3]["args"].update(target="?bad name"), "not a valid variable reference"),
        (lambda p: p["nodes"][3].update(id="n 4"), "node id 'n 4' must be"),
        (lambda p: p["nodes"][3].update(budget=0), "budget must be a positive integer"),
        (lambda p: p["nodes"][3].update(required="yes"), "required must be true or false"),
        (lambda p: p["variables"].append({"name": "target_drawer", "type": "drawer"}), "duplicate variable"),
        (lambda p: p["variables"][0].pop("type"), "variables[0]: missing required key(s) ['type']"),
        (lambda p: p.update(nodes={"n1": {}}), "nodes must be a list"),
    ],
)
def test_from_plan_rejects_bad_structure_naming_the_problem(mutate, fragment):
    bad = plan()
    mutate(bad)
    with pytest.raises(GraphError) as info:
        TaskGraph.from_plan(bad)
    assert isinstance(info.value, UserError)
    assert fragment in str(info.value)


@pytest.mark.parametrize("value", ["not json {", "[1, 2]", 3, None, ["x"]])
def test_from_plan_rejects_non_objects(value):
    with pytest.raises(GraphError):
        TaskGraph.from_plan(value)


def test_long_chain_is_checked_without_recursion():
    nodes = [
        {"id": f"n{i}", "op": "press", "args": {}, "deps": [f"n{i - 1}"] if i else [], "kind": "motor"}
        for i in range(10_000)
    ]
    g = TaskGraph.from_plan({"format": "harnesswam.plan/v1", "nodes": nodes})
    assert [n.id for n in g.ready()] == ["n0"]
    nodes[0]["deps"] = ["n9999"]
    with pytest.raises(GraphError, match="cycle"):
        TaskGraph.from_plan({"format": "harnesswam.plan/v1", "nodes": nodes})


# -- readiness and transitions -----------------------------------------------------------------------------------


def test_ready_follows_dependencies_in_plan_order():
    g = TaskGraph.from_plan(PLAN)
    assert [n.id for n in g.ready()] == ["n1"]
    run(g, "n1", "n2", "n3")
    assert [n.id for n in g.ready()] == ["n4", "n5"]
    assert g.next_ready().id == "n4"
    run(g, "n4")
    assert not g.is_complete()
    run(g, "n5")
    assert g.is_complete() and g.next_ready() is None


def test_optional_nodes_do_not_block_completion():
    g = TaskGraph([motor("a"), motor("b", required=False)])
    run(g, "a")
    assert g.is_complete()


def test_transitions_and_retry():
    g = TaskGraph.from_plan(PLAN)
    with pytest.raises(TransitionError, match="not ready"):
        g.mark_running("n2")
    with pytest.raises(TransitionError, match="only a running node"):
        g.mark_done("n1")
    g.mark_running("n1")
    with pytest.raises(TransitionError, match="already running"):
        g.mark_running("n1")
    g.mark_failed("n1")
    assert g.status("n1") is NodeStatus.FAILED and g.ready() == []
    g.mark_running("n1")  # retry
    g.mark_done("n1")
    assert g.started() == ("n1",) and g.executed() == ("n1",)
    with pytest.raises(GraphError, match="unknown node id 'zz'"):
        g.status("zz")


@pytest.mark.parametrize("transition", ["mark_running", "mark_done", "mark_failed"])
def test_a_done_node_never_changes_status(transition):
    g = TaskGraph.from_plan(PLAN)
    run(g, "n1")
    with pytest.raises(HistoryInvarianceError):
        getattr(g, transition)("n1")
    assert g.status("n1") is NodeStatus.DONE
    assert isinstance(HistoryInvarianceError("x"), HarnessError)


# -- bindings ----------------------------------------------------------------------------------------------------


def test_bind_and_resolved_args():
    g = TaskGraph.from_plan(PLAN)
    n4 = g.node("n4")
    assert g.resolved_args(n4) == {"target": "?target_drawer"}
    assert g.unbound("n4") == ("target_drawer",)
    g.bind("target_drawer", "middle_drawer")
    g.bind("target_drawer", "top_drawer")  # nothing started uses it yet: rebinding is allowed
    assert g.resolved_args("n4") == {"target": "top_drawer"}
    assert g.resolved_conditions("n3")[0] == ("open(top_drawer)", "in(red_cube, top_drawer)")
    assert dict(g.bindings) == {"target_drawer": "top_drawer"}
    assert g.node("n4").args["target"] == "?target_drawer"  # the definition keeps the variable
    with pytest.raises(GraphError, match="unknown variable 'other'"):
        g.bind("other", "plate")
    with pytest.raises(GraphError, match="must be an entity id"):
        g.bind("target_drawer", "")


def test_rebinding_a_variable_used_by_a_started_node_is_refused():
    g = TaskGraph.from_plan(PLAN)
    run(g, "n1", "n2")
    g.bind("target_drawer", "top_drawer")
    g.mark_running("n3")  # n3's preconditions use ?target_drawer
    g.bind("target_drawer", "top_drawer")  # same entity: not a change
    with pytest.raises(HistoryInvarianceError, match="cannot rebind"):
        g.bind("target_drawer", "bottom_drawer")
    with pytest.raises(HistoryInvarianceError, match="cannot unbind"):
        g.unbind("target_drawer")
    assert g.bindings["target_drawer"] == "top_drawer"


def test_a_started_node_may_bind_its_variable_for_the_first_time():
    g = TaskGraph([Node("find", "observe", {"target": "?d"}, (), NodeKind.COGNITIVE)], [Variable("d", "drawer")])
    g.mark_running("find")
    g.bind("d", "top_drawer")
    g.mark_done("find")
    assert g.resolved_args("find") == {"target": "top_drawer"}


# -- revision ----------------------------------------------------------------------------------------------------


def test_replace_suffix_keeps_started_nodes_and_replaces_pending_ones():
    g = TaskGraph.from_plan(PLAN)
    run(g, "n1", "n2")
    g.mark_running("n3")
    new = [motor("r1", ["n3"], op="close", args={"target": "top_drawer"}), motor("r2", ["r1"])]
    g.replace_suffix([g.node("n1"), *new])  # repeating a started node unchanged is allowed
    assert [n.id for n in g.nodes] == ["n1", "n2", "n3", "r1", "r2"]
    assert [g.status(n) for n in ("n1", "n2", "n3", "r1")] == ["done", "done", "running", "pending"]
    g.mark_done("n3")
    assert [n.id for n in g.ready()] == ["r1"]


def test_replace_suffix_refuses_to_redefine_any_started_node():
    g = TaskGraph.from_plan(PLAN)
    run(g, "n1", "n2")
    g.mark_running("n3")
    g.mark_failed("n3")
    before = g.to_json()
    for nid in ("n1", "n2", "n3"):
        original = g.node(nid)
        for change in (
            {"op": "grab"},
            {"args": {"target": "bowl"}},
            {"term": "other"},
            {"rec": "skip"},
            {"required": not original.required},
            {"prompt": "p"},
            {"budget": 5},
            {"origin": "repair:x"},
            {"pre": ("visible(plate)",)},
            {"eff": ("holding(red_cube)", "open(top_drawer)")},
        ):
            with pytest.raises(HistoryInvarianceError, match=f"node '{nid}' has started"):
                g.replace_suffix([dataclasses.replace(original, **change)])
    assert g.to_json() == before  # a refused revision leaves the graph untouched


def test_replace_suffix_validates_the_result():
    g = TaskGraph.from_plan(PLAN)
    run(g, "n1")
    with pytest.raises(GraphError, match="not in the graph"):
        g.replace_suffix([motor("x", ["n2"])])  # n2 was pending, so it is gone
    with pytest.raises(GraphError, match="cycle"):
        g.replace_suffix([motor("x", ["y"]), motor("y", ["x"])])
    with pytest.raises(GraphError, match="duplicate"):
        g.replace_suffix([motor("x"), motor("x")])
    with pytest.raises(GraphError, match="undeclared"):
        g.replace_suffix([motor("x", args={"target": "?v"})])
    g.replace_suffix([motor("x", args={"target": "?v"})], variables=[Variable("v", "button")])
    assert g.variables == (Variable("v", "button"),)


def test_replace_suffix_keeps_variables_of_started_nodes():
    g = TaskGraph.from_plan(PLAN)
    run(g, "n1", "n2", "n3")
    g.bind("target_drawer", "top_drawer")
    with pytest.raises(HistoryInvarianceError, match="it must stay"):
        g.replace_suffix([], variables=[])
    with pytest.raises(HistoryInvarianceError, match="type cannot change"):
        g.replace_suffix([], variables=[Variable("target_drawer", "bowl")])
    g.replace_suffix([], variables=[Variable("target_drawer", "drawer", "reworded"), Variable("w", "bowl")])
    assert g.bindings == {"target_drawer": "top_drawer"} and g.variable("target_drawer").description == "reworded"


def test_supersede_a_failed_node():
    g = TaskGraph.from_plan(PLAN)
    run(g, "n1", "n2")
    g.mark_running("n3")
    g.mark_failed("n3")
    with pytest.raises(GraphError, match="superseded"):
        g.replace_suffix([motor("again", ["n3"])], supersede=["n3"])
    with pytest.raises(TransitionError, match="only failed"):
        g.replace_suffix([], supersede=["n1"])
    g.replace_suffix([motor("again", ["n2"], op="pick", args={"object": "red_cube"})], supersede=["n3"])
    assert g.superseded == ("n3",) and g.status("n3") is NodeStatus.FAILED
    with pytest.raises(TransitionError, match="superseded"):
        g.mark_running("n3")
    run(g, "again")
    assert g.is_complete()
    assert TaskGraph.from_json(g.to_json()) == g


# -- JSON --------------------------------------------------------------------------------------------------------


def test_json_round_trip_keeps_statuses_bindings_and_compiled_fields():
    g = TaskGraph.from_plan(PLAN)
    run(g, "n1", "n2")
    g.bind("target_drawer", "top_drawer")
    g.mark_running("n3")
    g.replace_suffix([motor("r", ["n3"], prompt="press the button", budget=80, origin="repair:insert_open")])
    data = json.loads(json.dumps(g.to_json()))
    assert data["format"] == FORMAT
    back = TaskGraph.from_json(data)
    assert back == g and back.to_json() == g.to_json()
    assert back.status("n3") is NodeStatus.RUNNING and back.node("r").budget == 80
    assert back.bindings == {"target_drawer": "top_drawer"}
    copied = g.copy()
    copied.mark_done("n3")
    assert g.status("n3") is NodeStatus.RUNNING


@pytest.mark.parametrize(
    ("mutate", "fragment"),
    [
        (lambda d: d.update(format="harnesswam.plan/v1"), "format must be 'harnesswam.graph/v1'"),
        (lambda d: d["status"].update(n2="sleeping"), "status of node 'n2' must be one of"),
        (lambda d: d["status"].pop("n2"), "status is missing for node(s) ['n2']"),
        (lambda d: d["status"].update(n2="done"), "node 'n2' is done but its dependencies ['n1'] are not done"),
        (lambda d: d["bindings"].update(nope="x"), "unknown variable 'nope'"),
        (lambda d: d.pop("superseded"), "missing required key(s) ['superseded']"),
        (lambda d: d.update(superseded=["n1"]), "superseded but is pending"),
    ],
)
def test_from_json_rejects_inconsistent_graphs(mutate, fragment):
    data = TaskGraph.from_plan(PLAN).to_json()
    mutate(data)
    with pytest.raises(GraphError) as info:
        TaskGraph.from_json(data)
    assert fragment in str(info.value)


# -- properties --------------------------------------------------------------------------------------------------

IDS = [f"n{i}" for i in range(12)]


@st.composite
def random_graphs(draw) -> TaskGraph:
    """A random DAG (deps only on earlier nodes) with variables, random legal progress and bindings."""
    count = draw(st.integers(1, 10))
    variables = [Variable(f"v{i}", draw(st.sampled_from(["drawer", "object", "bowl"]))) for i in range(3)]
    nodes = []
    for i in range(count):
        deps = draw(st.lists(st.sampled_from(IDS[:i]), unique=True, max_size=3)) if i else []
        arg = draw(st.sampled_from(["red_cube", "plate", "?v0", "?v1", "?v2"]))
        nodes.append(
            Node(
                IDS[i],
                draw(st.sampled_from(["pick", "open", "observe", "look around"])),
                {"x": arg},
                tuple(deps),
                draw(st.sampled_from(list(NodeKind))),
                pre=tuple(draw(st.lists(st.sampled_from(["open(?v0)", "visible(plate)"]), max_size=2))),
                required=draw(st.booleans()),
                budget=draw(st.none() | st.integers(1, 500)),
                prompt=draw(st.none() | st.text(max_size=8)),
                term=draw(st.text(max_size=8)),
            )
        )
    g = TaskGraph(nodes, variables, instruction=draw(st.text(max_size=20)))
    apply_random_ops(g, draw(st.lists(st.integers(0, 10**6), max_size=25)))
    return g


def apply_random_ops(g: TaskGraph, choices: list[int]) -> None:
    """Apply a sequence of legal operations chosen by the integers."""
    entities = ["top_drawer", "bowl", "red_cube"]
    for c in choices:
        running = g.with_status(NodeStatus.RUNNING)
        failed = [n for n in g.with_status(NodeStatus.FAILED) if n not in g.superseded]
        match c % 5:
            case 0 if g.ready():
                g.mark_running(g.ready()[c // 5 % len(g.ready())].id)
            case 1 if running:
                (g.mark_done if c % 2 else g.mark_failed)(running[c // 5 % len(running)])
            case 2 if failed:
                g.mark_running(failed[0])
            case 3:
                var = f"v{c // 5 % 3}"
                if not any(g.status(n) is not NodeStatus.PENDING for n in g.users_of(var)) or var not in g.bindings:
                    g.bind(var, entities[c // 15 % 3])
            case 4:
                done = g.with_status(NodeStatus.DONE)
                nid = f"s{len(g)}_{c % 97}"
                if nid not in g.started():
                    suffix = [Node(nid, "press", {"target": "button"}, done[-1:], NodeKind.MOTOR)]
                    g.replace_suffix(suffix, supersede=failed[:1] if c % 3 == 0 else ())


@settings(max_examples=60, deadline=None)
@given(random_graphs())
def test_random_graphs_round_trip_json(g):
    text = json.dumps(g.to_json(), sort_keys=True)
    back = TaskGraph.from_json(json.loads(text))
    assert back == g
    assert json.dumps(back.to_json(), sort_keys=True) == text
    assert [n.id for n in back.ready()] == [n.id for n in g.ready()]


@settings(max_examples=60, deadline=None)
@given(random_graphs(), st.lists(st.integers(0, 10**6), max_size=30))
def test_legal_operations_never_change_started_nodes(g, choices):
    for c in choices:
        before = {nid: (g.node(nid), g.status(nid)) for nid in g.started()}
        used = {v: g.bindings[v] for v in g.bindings if any(u in before for u in g.users_of(v))}
        apply_random_ops(g, [c])
        for nid, (node, status) in before.items():
            assert g.node(nid) == node
            if status is NodeStatus.DONE:
                assert g.status(nid) is NodeStatus.DONE
        assert all(g.bindings[v] == e for v, e in used.items())


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text(max_size=6),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=20,
)
node_fields = st.fixed_dictionaries(
    {
        "id": st.sampled_from(["n1", "n2", "n3", "", "n 1", 3]),
        "op": st.text(max_size=5) | json_values,
        "args": st.dictionaries(
            st.sampled_from(["object", "target", ""]),
            st.sampled_from(["red_cube", "?target_drawer", "?", "?x y", ""]) | json_values,
        ),
        "deps": st.lists(st.sampled_from(["n1", "n2", "n3", "n9"]), max_size=3) | json_values,
        "kind": st.sampled_from(["motor", "cognitive", "other"]) | json_values,
    },
    optional={
        "pre": st.lists(st.text(max_size=8)) | json_values,
        "required": json_values,
        "budget": st.integers(-2, 5) | json_values,
        "prompt": json_values,
        "extra": json_values,
    },
)


@settings(max_examples=100, deadline=None)
@given(
    st.one_of(
        json_values,
        st.fixed_dictionaries(
            {"format": st.just("harnesswam.plan/v1") | json_values, "nodes": st.lists(node_fields, max_size=4)},
            optional={"variables": st.just(PLAN["variables"]) | json_values, "instruction": json_values},
        ),
    )
)
def test_from_plan_raises_only_graph_errors_on_arbitrary_input(data):
    try:
        g = TaskGraph.from_plan(data)
    except GraphError as exc:
        assert str(exc)
    else:
        assert TaskGraph.from_json(g.to_json()) == g
