"""Scene-state parsing: valid documents round-trip; every kind of bad input is a UserError naming the path."""

from __future__ import annotations

from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from harnesswam.errors import UserError
from harnesswam.skills.ontology import EntityType, relation_for
from harnesswam.skills.scene import SceneState
from harnesswam.state.belief import SceneBelief, SceneFact


def test_round_trip(scene: SceneState) -> None:
    assert SceneState.from_json(scene.to_json()) == scene
    assert scene.entities["bottom_drawer"].state["open"] is None
    assert scene.of_type(EntityType.DRAWER) == ("top_drawer", "middle_drawer", "bottom_drawer")


def _set(data: dict[str, Any], path: tuple[Any, ...], value: Any) -> None:
    for key in path[:-1]:
        data = data[key]
    data[path[-1]] = value


@pytest.mark.parametrize(
    ("path", "value", "fragment"),
    [
        (("format",), "harnesswam.scene/v0", "format"),
        (("surprise",), 1, "surprise: unknown key"),
        (("entities", "red_cube", "type"), "sofa", "entities.red_cube.type"),
        (("entities", "Red Cube"), {"type": "object"}, "entities"),
        (("entities", "top_drawer", "state", "open"), "yes", "entities.top_drawer.state.open"),
        (("entities", "top_drawer", "state", "open"), 10**30, "entities.top_drawer.state.open"),
        (("entities", "button", "state", "presses"), -1, "a count >= 0"),
        (("entities", "plate", "state", "open"), True, "a plate has no 'open' state"),
        (("entities", "plate", "state", "weight"), 3, "unknown state key"),
        (("entities", "plate", "colour"), "red", "entities.plate.colour: unknown key"),
        (("relations",), [{"predicate": "in", "subject": "red_cube", "object": "sofa"}], "relations[0].object"),
        (("relations",), [{"predicate": "on", "subject": "red_cube", "object": "bowl"}], "a bowl takes 'in'"),
        (("relations",), [{"predicate": "in", "subject": "plate", "object": "bowl"}], "only objects"),
        (
            ("relations",),
            [
                {"predicate": "in", "subject": "red_cube", "object": "bowl"},
                {"predicate": "on", "subject": "red_cube", "object": "plate"},
            ],
            "already in 'bowl'",
        ),
        (("holding",), "plate", "holding"),
        (("holding",), "red_cube", "also in 'top_drawer'"),
        (("bindings",), {"d": "sofa"}, "bindings.d"),
        (("entities",), [], "entities"),
    ],
)
def test_bad_scenes_name_the_path(scene_json: dict[str, Any], path: tuple[Any, ...], value: Any, fragment: str) -> None:
    _set(scene_json, path, value)
    with pytest.raises(UserError) as info:
        SceneState.from_json(scene_json, source="s.json")
    message = str(info.value)
    assert message.startswith("s.json: ") and fragment in message and "\n" not in message


def test_not_an_object() -> None:
    with pytest.raises(UserError, match="scene"):
        SceneState.from_json([1, 2])


def test_load_reports_bad_files(tmp_path: Any) -> None:
    bad = tmp_path / "bad.json"
    for text, fragment in [
        ("{", "not valid JSON"),
        ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
        (
            "1" * 5000,
            r"^.*bad.json: an integer with more than 4300 digits at line 1; numbers this long are not allowed$",
        ),
        ('{"a": [{"id": "x", "id": "y"}]}', r"bad.json: a\[0\]: duplicate key 'id'$"),
        ('{"format": "x", "format": "x"}', r"bad.json: <document>: duplicate key 'format'$"),
    ]:
        bad.write_text(text)
        with pytest.raises(UserError, match=fragment) as info:
            SceneState.load(bad)
        assert "set_int_max_str_digits" not in str(info.value)
    bad.write_bytes(b"\xff\xfe{")
    with pytest.raises(UserError, match="not UTF-8"):
        SceneState.load(bad)
    with pytest.raises(UserError, match="not found"):
        SceneState.load(tmp_path / "missing.json")


def test_to_json_validates_against_the_published_schema(scene: SceneState) -> None:
    from jsonschema import Draft202012Validator

    from harnesswam.schemas import json_schema

    Draft202012Validator(json_schema("scene")).validate(scene.to_json())


# -- the scene of a belief ----------------------------------------------------------------------------------------

_IDS = ("red_cube", "bowl", "plate", "top_drawer", "button", "table", "gripper")
_TYPES = ("object", "bowl", "plate", "drawer", "button", "table")
_VALUES = st.one_of(
    st.booleans(),
    st.integers(-(10**9), 10**9),
    st.floats(allow_nan=False, allow_infinity=False),
    st.text(max_size=200),
)


@st.composite
def _belief_facts(draw: st.DrawFn) -> list[SceneFact]:
    facts = []
    for step in range(draw(st.integers(1, 25))):
        subject = draw(st.sampled_from(_IDS))
        predicate = draw(st.sampled_from(("type", "in", "on", "holding", "open", "presses", "visible", "color")))
        obj = draw(st.sampled_from([i for i in _IDS if i != subject])) if predicate in ("in", "on") else None
        value = {
            "type": st.sampled_from(_TYPES),
            "in": st.booleans(),
            "on": st.booleans(),
            "holding": st.booleans(),
            "open": st.booleans(),
            "presses": st.integers(0, 10**9),
            "visible": st.booleans(),
            "color": _VALUES,
        }[predicate]
        facts.append(SceneFact(subject, predicate, obj, draw(value), "observed", 1.0, (f"k{step}",), step))
    return facts


@settings(max_examples=300, deadline=None)
@given(facts=_belief_facts())
def test_the_scene_of_any_belief_is_a_scene_the_compiler_accepts(facts: list[SceneFact]) -> None:
    belief = SceneBelief()
    for fact in facts:
        belief.update(fact)
    scene = SceneState.from_belief(belief, {"target": "red_cube"})
    assert SceneState.from_json(scene.to_json()) == scene
    for rel in scene.relations:  # only objects are placed, each with the relation its place takes
        assert scene.entities[rel.subject].type is EntityType.OBJECT
        assert relation_for(scene.entities[rel.object].type) == rel.predicate


def test_the_scene_of_a_belief_leaves_out_what_a_scene_cannot_say() -> None:
    belief = SceneBelief()

    def see(subject: str, predicate: str, obj: str | None, value: object, step: int) -> None:
        belief.update(SceneFact(subject, predicate, obj, value, "observed", 1.0, (f"k{step}",), step))

    see("red_cube", "type", None, "object", 0)
    see("bowl", "type", None, "bowl", 0)
    see("fruit", "color", None, "yellow", 0)  # an entity of no known type
    see("red_cube", "on", "bowl", True, 1)  # a bowl takes "in"
    see("red_cube", "weight", None, 0.25, 1)  # a float: the scene format has none
    see("red_cube", "color", None, "red", 1)
    scene = SceneState.from_belief(belief, {"target": "fruit", "other": "bowl"})
    assert set(scene.entities) == {"bowl", "red_cube"} and scene.relations == ()
    assert dict(scene.entities["red_cube"].attributes) == {"color": "red"}
    assert scene.bindings == {"other": "bowl"}  # a binding to an entity the scene lacks is left out
    assert belief.value("red_cube", "on", "bowl") is True  # the belief keeps what the scene leaves out
