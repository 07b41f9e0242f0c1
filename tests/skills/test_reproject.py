"""Re-projection of the pending suffix after new evidence; executed nodes never change."""

from __future__ import annotations

from typing import Any

import pytest

from harnesswam.skills.compiler import compile_plan, reproject
from harnesswam.skills.results import CompiledPlan, Infeasible, ViolationCode
from harnesswam.skills.scene import SceneState
from harnesswam.state.graph import HistoryInvarianceError, NodeStatus

from .conftest import node, plan

SEARCH = plan(
    node("n1", "search", args={"variable": "?target_drawer"}, kind="cognitive"),
    node("n2", "open", deps=("n1",), args={"target": "?target_drawer"}),
    node("n3", "pick", deps=("n2",), args={"object": "red_cube"}, pre=["in(red_cube, ?target_drawer)"]),
    node("n4", "place", deps=("n3",), args={"object": "red_cube", "target": "plate"}),
    node("n5", "close", deps=("n4",), args={"target": "?target_drawer"}),
    variables=({"name": "target_drawer", "type": "drawer", "description": "the drawer holding the red cube"},),
)


@pytest.fixture
def hidden(scene_json: dict[str, Any]) -> dict[str, Any]:
    """The example scene with the red cube's location unknown."""
    scene_json["relations"] = [r for r in scene_json["relations"] if r["subject"] != "red_cube"]
    return scene_json


def test_motor_nodes_on_a_variable_a_search_binds_compile_without_prompts(hidden: dict[str, Any]) -> None:
    result = compile_plan(SEARCH, SceneState.from_json(hidden))
    assert isinstance(result, CompiledPlan)
    assert [n.prompt for n in result.nodes] == [
        None,
        None,
        "pick up the red cube",
        "place the red cube on the plate",
        None,
    ]
    assert ("n2", "closed(?target_drawer)") in [(a.node, a.condition) for a in result.assumptions]


def test_after_binding_reprojection_renders_prompts_and_keeps_the_executed_prefix(hidden: dict[str, Any]) -> None:
    graph = compile_plan(SEARCH, SceneState.from_json(hidden)).to_graph()
    graph.mark_running("n1")
    graph.mark_done("n1")
    graph.bind("target_drawer", "middle_drawer")
    hidden["relations"].append({"predicate": "in", "subject": "red_cube", "object": "middle_drawer"})
    before = graph.node("n1")
    result = reproject(graph, SceneState.from_json(hidden))
    assert isinstance(result, CompiledPlan)
    assert result.nodes[0] == compile_plan(SEARCH, SceneState.from_json(hidden)).nodes[0]
    assert [n.prompt for n in result.nodes[1:]] == [
        "open the middle drawer",
        "pick up the red cube",
        "place the red cube on the plate",
        "close the middle drawer",
    ]
    graph.replace_suffix(result.nodes, result.variables)
    assert graph.node("n1") == before and graph.status("n1") is NodeStatus.DONE
    assert graph.next_ready().prompt == "open the middle drawer"


def test_reprojection_repairs_the_suffix_from_the_current_scene(scene: SceneState, scene_json: dict[str, Any]) -> None:
    doc = plan(
        node("n1", "pick", args={"object": "blue_cylinder"}),
        node("n2", "place", deps=("n1",), args={"object": "blue_cylinder", "target": "bowl"}),
        node("n3", "pick", deps=("n2",), args={"object": "red_cube"}),
    )
    first = compile_plan(doc, scene)
    assert [n.id for n in first.nodes] == ["n1", "n2", "n3.open", "n3"]
    graph = first.to_graph()
    for nid in ("n1", "n2"):
        graph.mark_running(nid)
        graph.mark_done(nid)
    # new evidence: someone opened the top drawer meanwhile; the inserted open is now a no-op
    scene_json["entities"]["top_drawer"]["state"]["open"] = True
    scene_json["relations"] = [r for r in scene_json["relations"] if r["subject"] != "blue_cylinder"]
    scene_json["relations"].append({"predicate": "in", "subject": "blue_cylinder", "object": "bowl"})
    result = reproject(graph, SceneState.from_json(scene_json))
    assert isinstance(result, CompiledPlan)
    assert [n.id for n in result.nodes] == ["n1", "n2", "n3"]
    assert result.node("n3").deps == ("n2",)
    assert [r.kind.value for r in result.repairs] == ["drop_noop"]
    assert [result.node(i) for i in ("n1", "n2")] == [first.node(i) for i in ("n1", "n2")]


def test_a_running_node_is_kept_and_a_binder_that_finished_without_binding_leaves_the_variable_unbound(
    hidden: dict[str, Any],
) -> None:
    graph = compile_plan(SEARCH, SceneState.from_json(hidden)).to_graph()
    graph.mark_running("n1")
    running = reproject(graph, SceneState.from_json(hidden))
    assert isinstance(running, CompiledPlan) and running.nodes[0].id == "n1"
    graph.mark_done("n1")
    result = reproject(graph, SceneState.from_json(hidden))
    assert isinstance(result, Infeasible)
    assert result.codes() == (ViolationCode.UNBOUND_VARIABLE,) and result.violations[0].node == "n2"


def test_applying_a_reprojection_that_changed_a_started_node_is_refused(hidden: dict[str, Any]) -> None:
    graph = compile_plan(SEARCH, SceneState.from_json(hidden)).to_graph()
    graph.mark_running("n1")
    graph.mark_done("n1")
    graph.bind("target_drawer", "top_drawer")
    nodes = reproject(graph, SceneState.from_json(hidden)).nodes
    tampered = [
        type(nodes[0])(
            **{**nodes[0].to_json(), "deps": (), "pre": (), "eff": (), "kind": "cognitive", "term": "changed"}
        ),
        *nodes[1:],
    ]
    with pytest.raises(HistoryInvarianceError):
        graph.replace_suffix(tampered)


def test_the_find_the_cube_example_end_to_end() -> None:
    import json

    from .conftest import EXAMPLES

    doc = json.loads((EXAMPLES / "find_the_cube.json").read_text())
    scene_json = json.loads((EXAMPLES / "find_the_cube.scene.json").read_text())
    graph = compile_plan(doc, SceneState.from_json(scene_json)).to_graph()
    for nid in ("n1.open", "n1.observe", "n2"):
        graph.mark_running(nid)
        graph.mark_done(nid)
    # the observation found the cube in the (now open) top drawer and the search bound the variable to it
    graph.bind("target_drawer", "top_drawer")
    scene_json["entities"]["top_drawer"]["state"]["open"] = True
    scene_json["entities"]["red_cube"]["state"]["visible"] = True
    scene_json["relations"] = [{"predicate": "in", "subject": "red_cube", "object": "top_drawer"}]
    result = reproject(graph, SceneState.from_json(scene_json))
    assert isinstance(result, CompiledPlan)
    assert [r.kind.value for r in result.repairs] == ["drop_noop"]  # n3 would open the open top drawer
    assert [n.prompt for n in result.nodes if n.kind == "motor"] == [
        "open the top drawer",
        "pick up the red cube",
        "place the red cube on the plate",
        "close the top drawer",
    ]
    assert result.node("n4.pick").deps == ("n2",)
    graph.replace_suffix(result.nodes, result.variables)
    assert graph.next_ready().id == "n4.pick"
