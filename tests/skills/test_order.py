"""The simulated order is binding: a single arm runs motor nodes one at a time, so every topological order of a
compiled plan is the simulated one for its motor nodes, and the simulation prefers nodes that can run."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

from harnesswam.skills.compiler import compile_plan
from harnesswam.skills.results import CompiledPlan, Infeasible, RepairKind, ViolationCode
from harnesswam.skills.scene import SceneState

from .conftest import node, plan

SERIAL = "serialize single-arm motor order"


def _compiled(doc: dict[str, Any], scene: SceneState) -> CompiledPlan:
    result = compile_plan(doc, scene)
    assert isinstance(result, CompiledPlan), getattr(result, "violations", None)
    return result


def topological_orders(result: CompiledPlan) -> Iterator[list[str]]:
    """Every topological order of a small compiled graph."""
    deps = {n.id: set(n.deps) for n in result.nodes}

    def extend(done: list[str]) -> Iterator[list[str]]:
        if len(done) == len(deps):
            yield list(done)
        for nid in deps:
            if nid not in done and deps[nid] <= set(done):
                yield from extend([*done, nid])

    return extend([])


def _motor_orders(result: CompiledPlan) -> set[tuple[str, ...]]:
    motor = {n.id for n in result.nodes if n.kind == "motor"}
    return {tuple(x for x in order if x in motor) for order in topological_orders(result)}


def test_a_ready_node_whose_preconditions_fail_waits_for_one_that_can_run(scene: SceneState) -> None:
    doc = plan(
        node("n1", "pick", args={"object": "blue_cylinder"}),
        node("n2", "press", args={"target": "button"}),
        node("n3", "place", deps=("n1",), args={"object": "blue_cylinder", "target": "bowl"}),
    )
    result = _compiled(doc, scene)
    assert [n.id for n in result.nodes] == ["n1", "n3", "n2"]
    assert result.node("n3").deps == ("n1",) and result.node("n2").deps == ("n3",)
    assert [(r.kind, r.node) for r in result.repairs] == [(RepairKind.INSERT_DEPENDENCY, "n2")]
    assert result.repairs[0].message == "n2 needs free_gripper(), which n3 establishes; added the edge n3 -> n2"
    assert _motor_orders(result) == {("n1", "n3", "n2")}


def test_independent_motor_nodes_are_chained_in_the_simulated_order(scene: SceneState) -> None:
    doc = plan(
        node("n1", "open", args={"target": "middle_drawer"}), node("n2", "pick", args={"object": "blue_cylinder"})
    )
    result = _compiled(doc, scene)
    assert result.node("n2").deps == ("n1",)
    assert [(r.kind, r.node) for r in result.repairs] == [(RepairKind.INSERT_DEPENDENCY, "n2")]
    assert result.repairs[0].message.startswith(SERIAL)
    assert _motor_orders(result) == {("n1", "n2")}  # a runtime can no longer pick before opening


def test_every_topological_order_of_a_branching_plan_is_the_simulated_one(scene: SceneState) -> None:
    doc = plan(
        node("n1", "open", args={"target": "middle_drawer"}),
        node("n2", "press", args={"target": "button"}),
        node("n3", "observe", args={"target": "middle_drawer"}, kind="cognitive"),
        node("n4", "pick", args={"object": "blue_cylinder"}),
        node("n5", "press", args={"target": "button"}),
        node("n6", "place", deps=("n4",), args={"object": "blue_cylinder", "target": "middle_drawer"}),
        node("n7", "close", args={"target": "middle_drawer"}),
    )
    result = _compiled(doc, scene)
    assert _motor_orders(result) == {("n1", "n2", "n4", "n6", "n5", "n7")}
    assert result.node("n3").deps == ()  # a cognitive node without preconditions is left free


def test_a_cognitive_node_with_preconditions_stays_between_its_motor_neighbours(scene: SceneState) -> None:
    doc = plan(
        node("n1", "press", args={"target": "button"}),
        node("n2", "verify", deps=("n1",), args={"target": "button"}, kind="cognitive", pre=["count(button, 1)"]),
        node("n3", "press", args={"target": "button"}),
    )
    result = _compiled(doc, scene)
    assert set(result.node("n3").deps) == {"n1", "n2"}
    assert [o.index("n2") < o.index("n3") for o in topological_orders(result)] == [True]


def test_when_no_ready_node_can_run_the_first_is_taken_and_its_violation_reported(scene: SceneState) -> None:
    held = scene.to_json()
    held["relations"] = [r for r in held["relations"] if r["subject"] != "blue_cylinder"]
    held["holding"] = "blue_cylinder"
    doc = plan(node("n1", "open", args={"target": "middle_drawer"}), node("n2", "press", args={"target": "button"}))
    result = compile_plan(doc, SceneState.from_json(held))
    assert isinstance(result, Infeasible)
    assert [(v.code, v.node) for v in result.violations] == [(ViolationCode.HOLDING_CONFLICT, "n1")]


def test_chaining_keeps_compiled_plans_fixed_points(scene: SceneState) -> None:
    doc = plan(
        node("n1", "pick", args={"object": "blue_cylinder"}),
        node("n2", "press", args={"target": "button"}),
        node("n3", "place", deps=("n1",), args={"object": "blue_cylinder", "target": "bowl"}),
    )
    result = _compiled(doc, scene)
    again = _compiled(result.to_plan(), scene)
    assert again.nodes == result.nodes and again.repairs == ()
