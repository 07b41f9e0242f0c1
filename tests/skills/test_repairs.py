"""One example per repair kind: what the compiler changes on its own, and that it lists each change."""

from __future__ import annotations

from typing import Any

from harnesswam.skills.compiler import compile_plan
from harnesswam.skills.results import CompiledPlan, RepairKind
from harnesswam.skills.scene import SceneState

from .conftest import node, plan

R = RepairKind


def _compiled(doc: dict[str, Any], scene: SceneState) -> CompiledPlan:
    result = compile_plan(doc, scene)
    assert isinstance(result, CompiledPlan), getattr(result, "violations", None)
    return result


def _kinds(result: CompiledPlan) -> list[RepairKind]:
    return [r.kind for r in result.repairs]


def test_normalize_operator(scene: SceneState) -> None:
    result = _compiled(plan(node("n1", "Pick_Up", args={"object": "blue_cylinder"})), scene)
    assert _kinds(result) == [R.NORMALIZE_OPERATOR]
    assert result.nodes[0].op == "pick" and result.nodes[0].prompt == "pick up the blue cylinder"


def test_resolve_alias(scene: SceneState) -> None:
    result = _compiled(plan(node("n1", "close", args={"target": "the upper drawer"})), scene_open(scene))
    assert _kinds(result) == [R.RESOLVE_ALIAS]
    assert result.nodes[0].args == {"target": "top_drawer"}
    assert result.nodes[0].prompt == "close the top drawer"


def scene_open(scene: SceneState) -> SceneState:
    data = scene.to_json()
    data["entities"]["top_drawer"]["state"]["open"] = True
    return SceneState.from_json(data)


def test_expand_composite_and_redirect_dependents(scene: SceneState) -> None:
    doc = plan(
        node("n1", "transfer", args={"object": "blue_cylinder", "target": "bowl"}), node("n2", "go_home", deps=("n1",))
    )
    result = _compiled(doc, scene)
    assert _kinds(result) == [R.EXPAND_COMPOSITE]
    assert [(n.id, n.op, n.origin) for n in result.nodes] == [
        ("n1.pick", "pick", "expanded:n1"),
        ("n1.place", "place", "expanded:n1"),
        ("n2", "go_home", "plan"),
    ]
    assert result.node("n1.place").deps == ("n1.pick",)
    assert result.node("n2").deps == ("n1.place",)
    assert result.node("n1.place").prompt == "place the blue cylinder in the bowl"


def test_correct_relation(scene: SceneState) -> None:
    doc = plan(
        node("n1", "pick", args={"object": "blue_cylinder"}),
        node("n2", "place", deps=("n1",), args={"object": "blue_cylinder", "target": "bowl", "relation": "on"}),
    )
    result = _compiled(doc, scene)
    assert _kinds(result) == [R.CORRECT_RELATION]
    assert result.node("n2").args == {"object": "blue_cylinder", "target": "bowl", "relation": "in"}
    assert result.node("n2").prompt == "place the blue cylinder in the bowl"


def test_a_correct_relation_is_kept_and_a_missing_one_added_without_a_repair(scene: SceneState) -> None:
    doc = plan(
        node("n1", "pick", args={"object": "blue_cylinder"}),
        node("n2", "place", deps=("n1",), args={"object": "blue_cylinder", "target": "plate", "relation": "on"}),
        node("n3", "pick", deps=("n2",), args={"object": "blue_cylinder"}),
        node("n4", "place", deps=("n3",), args={"object": "blue_cylinder", "target": "bowl"}),
    )
    result = _compiled(doc, scene)
    assert result.repairs == ()
    assert result.node("n2").args["relation"] == "on" and result.node("n4").args["relation"] == "in"


def test_insert_open_before_picking_from_a_closed_drawer(scene: SceneState) -> None:
    result = _compiled(plan(node("n1", "pick", args={"object": "red_cube"})), scene)
    assert _kinds(result) == [R.INSERT_OPEN]
    assert [n.prompt for n in result.nodes] == ["open the top drawer", "pick up the red cube"]
    assert result.node("n1").deps == ("n1.open",) and result.node("n1.open").origin == "repair:insert_open"


def test_insert_pick_before_placing_an_object_not_held(scene: SceneState) -> None:
    result = _compiled(plan(node("n1", "place", args={"object": "blue_cylinder", "target": "plate"})), scene)
    assert _kinds(result) == [R.INSERT_PICK]
    assert [n.prompt for n in result.nodes] == ["pick up the blue cylinder", "place the blue cylinder on the plate"]


def test_insert_open_then_pick_before_placing_an_object_shut_in_a_drawer(scene: SceneState) -> None:
    result = _compiled(plan(node("n1", "place", args={"object": "red_cube", "target": "plate"})), scene)
    assert _kinds(result) == [R.INSERT_OPEN, R.INSERT_PICK]
    assert [n.id for n in result.nodes] == ["n1.open", "n1.pick", "n1"]
    assert result.node("n1.pick").deps == ("n1.open",)


def test_insert_open_of_the_target_drawer_before_the_inserted_pick(scene: SceneState) -> None:
    doc = plan(node("n1", "place", args={"object": "blue_cylinder", "target": "middle_drawer"}))
    result = _compiled(doc, scene)
    assert [n.prompt for n in result.nodes] == [
        "open the middle drawer",
        "pick up the blue cylinder",
        "place the blue cylinder in the middle drawer",
    ]


def test_insert_dependency_implied_by_effects(scene: SceneState) -> None:
    doc = plan(node("n1", "open", args={"target": "top_drawer"}), node("n2", "pick", args={"object": "red_cube"}))
    result = _compiled(doc, scene)
    assert _kinds(result) == [R.INSERT_DEPENDENCY]
    assert result.node("n2").deps == ("n1",)


def test_drop_noop_and_rewire_dependents(scene: SceneState) -> None:
    doc = plan(
        node("n1", "open", args={"target": "middle_drawer"}),
        node("n2", "open", deps=("n1",), args={"target": "middle_drawer"}),
        node("n3", "close", deps=("n2",), args={"target": "middle_drawer"}),
    )
    result = _compiled(doc, scene)
    assert _kinds(result) == [R.DROP_NOOP]
    assert [n.id for n in result.nodes] == ["n1", "n3"]
    assert result.node("n3").deps == ("n1",)


def test_drop_noop_of_a_closed_drawer(scene: SceneState) -> None:
    result = _compiled(plan(node("n1", "close", args={"target": "top_drawer"})), scene)
    assert _kinds(result) == [R.DROP_NOOP] and result.nodes == ()


def test_unknown_drawer_state_is_an_assumption_not_a_repair(scene: SceneState) -> None:
    result = _compiled(plan(node("n1", "open", args={"target": "bottom_drawer"})), scene)
    assert result.repairs == ()
    assert [(a.node, a.condition) for a in result.assumptions] == [("n1", "closed(bottom_drawer)")]
    assert result.nodes[0].prompt == "open the bottom drawer"


def test_every_repair_kind_has_an_example() -> None:
    tested = {
        R.NORMALIZE_OPERATOR,
        R.RESOLVE_ALIAS,
        R.EXPAND_COMPOSITE,
        R.CORRECT_RELATION,
        R.INSERT_OPEN,
        R.INSERT_PICK,
        R.INSERT_DEPENDENCY,
        R.DROP_NOOP,
    }
    assert tested == set(RepairKind)


def test_insert_pick_of_a_searched_variable(scene: SceneState) -> None:
    doc = plan(
        node("n1", "search", args={"variable": "?x"}, kind="cognitive"),
        node("n2", "place", deps=("n1",), args={"object": "?x", "target": "plate"}),
        variables=({"name": "x", "type": "object"},),
    )
    result = _compiled(doc, scene)
    assert [(n.id, n.op, n.args.get("object"), n.prompt) for n in result.nodes] == [
        ("n1", "search", None, None),
        ("n2.pick", "pick", "?x", None),
        ("n2", "place", "?x", None),
    ]
    assert _kinds(result) == [R.INSERT_PICK]


def test_no_pick_is_inserted_just_to_release(scene_json: dict[str, Any]) -> None:
    from harnesswam.skills.capabilities import CapabilityProfile
    from harnesswam.skills.results import Infeasible, ViolationCode

    profile = CapabilityProfile.from_json(
        {
            **CapabilityProfile.scripted_tabletop().to_json(),
            "primitives": {"pick": {"prompt": "pick up the {object}"}, "release": {"prompt": "let go of the {object}"}},
        }
    )
    result = compile_plan(
        plan(node("n1", "release", args={"object": "blue_cylinder"})), SceneState.from_json(scene_json), profile
    )
    assert isinstance(result, Infeasible) and result.codes() == (ViolationCode.HOLDING_CONFLICT,)


def test_insert_open_before_the_pick_when_placing_into_a_closed_drawer(scene: SceneState) -> None:
    doc = plan(
        node("n1", "pick", args={"object": "blue_cylinder"}),
        node("n2", "place", deps=("n1",), args={"object": "blue_cylinder", "target": "middle_drawer"}),
    )
    result = _compiled(doc, scene)
    assert _kinds(result) == [R.INSERT_OPEN]
    assert [(n.id, n.prompt) for n in result.nodes] == [
        ("n1.open", "open the middle drawer"),
        ("n1", "pick up the blue cylinder"),
        ("n2", "place the blue cylinder in the middle drawer"),
    ]
    assert result.node("n1").deps == ("n1.open",) and result.node("n1.open").origin == "repair:insert_open"
    assert "the gripper is free only before n1" in result.repairs[0].message
    again = _compiled(result.to_plan(), scene)
    assert again.nodes == result.nodes and again.repairs == ()


def test_no_open_is_inserted_before_a_pick_that_was_not_the_last_motor_step(scene_json: dict[str, Any]) -> None:
    from harnesswam.skills.results import Infeasible, ViolationCode

    scene_json["relations"] = [r for r in scene_json["relations"] if r["subject"] != "blue_cylinder"]
    scene_json["holding"] = "blue_cylinder"  # picked before this plan: no pick of the plan to open before
    doc = plan(node("n1", "place", args={"object": "blue_cylinder", "target": "middle_drawer"}))
    result = compile_plan(doc, SceneState.from_json(scene_json))
    assert isinstance(result, Infeasible) and result.codes() == (ViolationCode.PRECONDITION_VIOLATED,)


def test_drop_noop_of_a_pick_of_the_object_already_held(scene: SceneState) -> None:
    doc = plan(
        node("n1", "pick", args={"object": "blue_cylinder"}),
        node("n2", "pick", deps=("n1",), args={"object": "blue_cylinder"}),
        node("n3", "place", deps=("n2",), args={"object": "blue_cylinder", "target": "bowl"}),
    )
    result = _compiled(doc, scene)
    assert _kinds(result) == [R.DROP_NOOP]
    assert result.repairs[0].node == "n2" and "blue_cylinder is already held" in result.repairs[0].message
    assert [n.id for n in result.nodes] == ["n1", "n3"] and result.node("n3").deps == ("n1",)


def test_retrieve_from_the_wrong_drawer_is_a_violated_precondition(scene: SceneState) -> None:
    from harnesswam.skills.results import Infeasible, ViolationCode

    doc = plan(node("n1", "retrieve", args={"object": "red_cube", "source": "middle_drawer", "target": "plate"}))
    result = compile_plan(doc, scene)
    assert isinstance(result, Infeasible)
    assert [(v.code, v.node) for v in result.violations] == [(ViolationCode.PRECONDITION_VIOLATED, "n1.pick")]
    assert result.violations[0].message == (
        "pick(object=red_cube) needs in(red_cube, middle_drawer), but red_cube is in top_drawer"
    )


def test_retrieve_from_the_right_drawer_carries_the_location_precondition(scene: SceneState) -> None:
    doc = plan(node("n1", "retrieve", args={"object": "red_cube", "source": "top_drawer", "target": "plate"}))
    result = _compiled(doc, scene)
    assert [n.op for n in result.nodes] == ["open", "pick", "place"]
    assert result.node("n1.pick").pre == ("in(red_cube, top_drawer)",)


def test_retrieve_of_an_object_of_unknown_location_is_an_assumption(scene_json: dict[str, Any]) -> None:
    scene_json["relations"] = [r for r in scene_json["relations"] if r["subject"] != "red_cube"]
    doc = plan(node("n1", "retrieve", args={"object": "red_cube", "source": "middle_drawer", "target": "plate"}))
    result = _compiled(doc, SceneState.from_json(scene_json))
    assert ("n1.pick", "in(red_cube, middle_drawer)") in [(a.node, a.condition) for a in result.assumptions]
    assert not any(r.kind is R.INSERT_OPEN for r in result.repairs)


def test_press_times_accepts_number_words(scene: SceneState) -> None:
    for times, want in (("two", 2), ("Twenty", 20), ("3", 3), ("one", 1)):
        result = _compiled(plan(node("n1", "press_times", args={"target": "button", "times": times})), scene)
        assert [n.op for n in result.nodes] == ["press"] * want


def test_press_times_rejects_other_counts_naming_the_value(scene: SceneState) -> None:
    from harnesswam.skills.results import Infeasible, ViolationCode

    for times in ("twenty-one", "zero", "0", "51", "2.5", "a few", "２"):
        result = compile_plan(plan(node("n1", "press_times", args={"target": "button", "times": times})), scene)
        assert isinstance(result, Infeasible) and result.codes() == (ViolationCode.TYPE_MISMATCH,), times
        assert repr(times) in result.violations[0].message
