"""The condition language: parsing, errors, and the three-valued world it is evaluated in."""

from __future__ import annotations

import pytest

from harnesswam.skills.conditions import ConditionError, Literal, parse_condition
from harnesswam.skills.scene import SceneState
from harnesswam.skills.world import World


@pytest.mark.parametrize(
    ("text", "lit"),
    [
        ("holding(red_cube)", Literal("holding", ("red_cube",))),
        ("  free_gripper( ) ", Literal("free_gripper", ())),
        ("not open(top_drawer)", Literal("open", ("top_drawer",), True)),
        ("not not closed(?d)", Literal("closed", ("?d",))),
        ("in(red_cube,top_drawer)", Literal("in", ("red_cube", "top_drawer"))),
        ("count(button, 3)", Literal("count", ("button", "3"))),
    ],
)
def test_parse(text: str, lit: Literal) -> None:
    assert parse_condition(text) == lit
    assert parse_condition(str(lit)) == lit


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("holding(red_cube", "must look like"),
        ("fly(red_cube)", "unknown predicate 'fly'"),
        ("in(red_cube)", "takes 2 argument(s), got 1"),
        ("count(button, many)", "must be an integer"),
        ("count(button, -1)", "non-negative"),
        ("count(button, +1)", "+k only in effects"),
        ("in(red_cube,, bowl)", "single commas"),
        ("open(top_drawer) and", "must look like"),
        ("open(top drawer)", "single commas"),
        ("holding(red_cube)$", "unexpected character '$'"),
        ("x" * 600, "longer than"),
    ],
)
def test_parse_errors_name_the_problem(text: str, fragment: str) -> None:
    with pytest.raises(ConditionError, match=None) as info:
        parse_condition(text)
    assert fragment in str(info.value)


def test_effect_rules() -> None:
    assert parse_condition("count(button, +2)", effect=True).args == ("button", "+2")
    with pytest.raises(ConditionError, match="derived"):
        parse_condition("accessible(red_cube)", effect=True)
    with pytest.raises(ConditionError, match="not a meaningful effect"):
        parse_condition("not free_gripper()", effect=True)


def test_three_valued_evaluation(scene: SceneState) -> None:
    w = World.from_scene(scene, {"d": scene.entities["top_drawer"].type})
    ev = lambda t: w.evaluate(parse_condition(t))  # noqa: E731
    assert ev("in(red_cube, top_drawer)") is True
    assert ev("accessible(red_cube)") is False  # inside the closed top drawer
    assert ev("visible(red_cube)") is False
    assert ev("closed(bottom_drawer)") is None  # its state is null in the scene
    assert ev("not closed(bottom_drawer)") is None
    assert ev("open(?d)") is None
    assert ev("free_gripper()") is True and ev("holding(?d)") is False
    assert ev("count(button, 0)") is True and ev("open(bowl)") is False


def test_effects_follow_single_arm_semantics(scene: SceneState) -> None:
    w = World.from_scene(scene, {})
    w.apply(parse_condition("open(top_drawer)", effect=True), "a")
    assert w.accessible("red_cube") is True and w.provenance[("open", "top_drawer")] == "a"
    w.apply(parse_condition("holding(red_cube)", effect=True), "b")
    assert w.evaluate(parse_condition("in(red_cube, top_drawer)")) is False and w.holding == "red_cube"
    w.apply(parse_condition("at(red_cube, plate)", effect=True), "c")
    assert w.location["red_cube"] == ("on", "plate") and w.holding is None
    w.apply(parse_condition("count(button, +1)", effect=True), "d")
    assert w.presses["button"] == 1


def test_an_effect_on_an_unbound_variable_makes_what_it_touches_unknown(scene: SceneState) -> None:
    w = World.from_scene(scene, {"d": scene.entities["top_drawer"].type})
    w.apply(parse_condition("open(?d)", effect=True), "a")
    assert w.opened == {"top_drawer": None, "middle_drawer": None, "bottom_drawer": None}
    w.apply(parse_condition("holding(?d)", effect=True), "b")
    assert w.evaluate(parse_condition("free_gripper()")) is False
    assert w.evaluate(parse_condition("holding(red_cube)")) is None
