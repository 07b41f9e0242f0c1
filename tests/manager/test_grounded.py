"""The grounded instruction reader: LIBERO-style instructions against a belief of named entities."""

from __future__ import annotations

import pytest

from harnesswam.manager._plan_writer import Goal
from harnesswam.manager.grounded import parse_grounded
from harnesswam.manager.perception.types import EntityLabel, Percept, SeenContainer, SeenDrawer, SeenObject
from harnesswam.manager.reasoners.base import Refusal
from harnesswam.skills.capabilities import CapabilityProfile
from harnesswam.skills.compiler import compile_plan
from harnesswam.skills.results import CompiledPlan
from harnesswam.skills.scene import SceneState
from harnesswam.state.belief import SceneBelief
from harnesswam.state.facts import SceneFact

MUGS = (  # LIBERO-10 task 4's scene as the oracle perception labels it
    EntityLabel("porcelain_mug", "object", "white mug", 0.28),
    EntityLabel("red_coffee_mug", "object", "red mug", 0.52),
    EntityLabel("white_yellow_mug", "object", "yellow and white mug", 0.62),
    EntityLabel("plate_1", "plate", "plate", 0.01),
    EntityLabel("plate_2", "plate", "plate", 0.98),
)


def _belief(labels, objects=(), containers=(), drawers=()) -> SceneBelief:
    percept = Percept(0, tuple(objects), tuple(containers), tuple(drawers), None, 1.0, False, tuple(labels))
    belief = SceneBelief()
    for f in percept.facts("kf0"):
        belief.update(SceneFact.from_report(f, step=0))
    return belief


def _on_table(*ids: str) -> list[SeenObject]:
    return [SeenObject(i, "table", 1.0, (500, 500), (0.0, 0.0, 0.9)) for i in ids]


def _mugs() -> SceneBelief:
    plates = [SeenContainer("plate_1", (0.0, -0.3), 1.0), SeenContainer("plate_2", (0.0, 0.3), 1.0)]
    return _belief(MUGS, _on_table("porcelain_mug", "red_coffee_mug", "white_yellow_mug"), plates)


def test_left_and_right_are_told_across_the_agent_view():
    text = "put the white mug on the left plate and put the yellow and white mug on the right plate"
    parsed = parse_grounded(text)
    belief = _mugs()
    plan = parsed.plan(belief)
    assert [(n["op"], n["args"]) for n in plan["nodes"]] == [
        ("put", {"object": "porcelain_mug", "target": "plate_1"}),
        ("put", {"object": "white_yellow_mug", "target": "plate_2"}),
    ]
    assert parsed.goals(belief) == (Goal("at", "porcelain_mug", "plate_1"), Goal("at", "white_yellow_mug", "plate_2"))


def test_the_plan_projects_onto_the_libero_profile():
    belief = _mugs()
    plan = parse_grounded("put the white mug on the left plate").plan(belief)
    compiled = compile_plan(plan, SceneState.from_belief(belief), CapabilityProfile.scripted_libero())
    assert isinstance(compiled, CompiledPlan)
    assert [n.prompt for n in compiled.nodes] == [
        "pick up the porcelain mug",
        "place the porcelain mug on the plate 1",
    ]


def test_both_and_a_drawer_closed_after():
    labels = (
        EntityLabel("alphabet_soup", "object", "alphabet soup", 0.4),
        EntityLabel("tomato_sauce", "object", "tomato sauce", 0.6),
        EntityLabel("basket", "bowl", "basket", 0.5),
        EntityLabel("akita_black_bowl", "object", "black bowl", 0.3),
        EntityLabel("bottom_drawer", "drawer", "bottom drawer", 0.7),
    )
    objects = _on_table("alphabet_soup", "tomato_sauce", "akita_black_bowl")
    drawers = [SeenDrawer("bottom_drawer", 1.0, True, 1.0)]
    belief = _belief(labels, objects, [SeenContainer("basket", (0.0, 0.0), 1.0)], drawers)
    both = parse_grounded("Put both the alphabet soup and the tomato sauce in the basket.").plan(belief)
    assert [n["args"]["object"] for n in both["nodes"]] == ["alphabet_soup", "tomato_sauce"]
    assert {n["args"]["target"] for n in both["nodes"]} == {"basket"}
    parsed = parse_grounded("put the black bowl in the bottom drawer of the cabinet and close it")
    plan = parsed.plan(belief)
    assert [(n["op"], n["args"].get("target")) for n in plan["nodes"]] == [
        ("put", "bottom_drawer"),
        ("close", "bottom_drawer"),
    ]
    assert plan["nodes"][1]["deps"] == [plan["nodes"][0]["id"]]
    assert Goal("closed", "bottom_drawer") in parsed.goals(belief)
    assert belief.value("basket", "type") == "bowl" and belief.get("alphabet_soup", "on", "table").value is True


@pytest.mark.parametrize(
    ("text", "why"),
    [
        ("put the white mug on the plate", "ambiguous"),  # two plates
        ("put the white mug to the right of the plate", "of no form"),  # a relation the ontology has no word for
        ("put the green mug on the left plate", "no entity in the scene is named 'the green mug'"),
        ("turn on the stove", "of no form"),
        ("close it", "nothing named before it"),
    ],
)
def test_what_does_not_ground_is_refused_by_name(text, why):
    parsed = parse_grounded(text)
    result = parsed if isinstance(parsed, Refusal) else parsed.plan(_mugs())
    assert isinstance(result, Refusal) and why in result.reason


def test_plural_names_every_entity_of_that_name():
    labels = (
        EntityLabel("moka_pot_1", "object", "moka pot", 0.3),
        EntityLabel("moka_pot_2", "object", "moka pot", 0.6),
        EntityLabel("plate", "plate", "plate", 0.5),
    )
    belief = _belief(labels, _on_table("moka_pot_1", "moka_pot_2"), [SeenContainer("plate", (0.0, 0.0), 1.0)])
    plan = parse_grounded("put both moka pots on the plate").plan(belief)
    assert [n["args"]["object"] for n in plan["nodes"]] == ["moka_pot_1", "moka_pot_2"]
    assert isinstance(parse_grounded("put the moka pot on the plate").plan(belief), Refusal)


def test_pick_then_place_it():
    labels = (EntityLabel("black_book", "object", "book", 0.3), EntityLabel("basket", "bowl", "basket", 0.5))
    belief = _belief(labels, _on_table("black_book"), [SeenContainer("basket", (0.0, 0.0), 1.0)])
    plan = parse_grounded("pick up the book and place it in the basket").plan(belief)
    assert [(n["op"], n["args"]) for n in plan["nodes"]] == [
        ("pick", {"object": "black_book"}),
        ("put", {"object": "black_book", "target": "basket"}),
    ]
