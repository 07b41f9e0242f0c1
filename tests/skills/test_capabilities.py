"""Capability profiles: loading, validation of templates, rendering and parsing canonical prompts."""

import json
from pathlib import Path

import pytest

from harnesswam.errors import UserError
from harnesswam.skills.capabilities import FORMAT, CapabilityProfile

ENTITIES = ("red_cube", "blue_cylinder", "top_drawer", "bowl", "plate", "button")


def _profile(primitives: dict) -> dict:
    return {"format": FORMAT, "name": "test", "primitives": primitives}


def test_shipped_profile_renders_and_parses_every_primitive_back() -> None:
    profile = CapabilityProfile.scripted_tabletop()
    cases = {
        "go_home": {},
        "pick": {"object": "red_cube"},
        "place": {"object": "blue_cylinder", "relation": "in", "target": "bowl"},
        "open": {"target": "top_drawer"},
        "close": {"target": "top_drawer"},
        "press": {"target": "button"},
    }
    assert set(cases) == set(profile.primitives)
    for op, args in cases.items():
        prompt = profile.render_prompt(op, args)
        assert profile.parse_prompt(prompt, ENTITIES) == (op, args)
        assert profile.parse_prompt(prompt.upper() + ".", ENTITIES) == (op, args)  # case and final period
    assert profile.render_prompt("place", cases["place"]) == "place the blue cylinder in the bowl"


@pytest.mark.parametrize(
    "prompt",
    [
        "grab the red cube",
        "pick up the purple cube",
        "place the red cube under the bowl",
        "pick up the red cube now",
        "",
    ],
)
def test_prompts_outside_the_vocabulary_do_not_parse(prompt: str) -> None:
    assert CapabilityProfile.scripted_tabletop().parse_prompt(prompt, ENTITIES) is None


def test_profile_json_round_trips(tmp_path: Path) -> None:
    profile = CapabilityProfile.scripted_tabletop()
    path = tmp_path / "p.json"
    path.write_text(json.dumps(profile.to_json()))
    assert CapabilityProfile.load(path) == profile


@pytest.mark.parametrize(
    ("template", "message"),
    [
        ("pick {object", "brace that is not a placeholder"),
        ("pick {object} {{", "brace that is not a placeholder"),
        ("pick {object!r}", "brace that is not a placeholder"),
        ("pick {Object}", "brace that is not a placeholder"),
        ("put {object} on {object}", "names a role twice"),
        ("  ", "empty"),
    ],
)
def test_malformed_templates_are_rejected_with_the_primitive_named(template: str, message: str) -> None:
    with pytest.raises(UserError, match=message) as info:
        CapabilityProfile.from_json(_profile({"pick": {"prompt": template}}))
    assert "primitives.pick" in str(info.value)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ([], "expected a JSON object"),
        ({"format": "other/v1", "name": "x", "primitives": {"pick": {"prompt": "pick"}}}, "'format' must be"),
        ({**_profile({"pick": {"prompt": "pick"}}), "extra": 1}, "unknown keys"),
        (_profile({}), "non-empty object"),
        (_profile({"pick": {"prompt": "pick", "x": 1}}), "a .prompt. and an optional .budget."),
        ({"format": FORMAT, "name": "", "primitives": {"pick": {"prompt": "pick"}}}, "'name'"),
    ],
)
def test_malformed_profiles_are_rejected(data: object, message: str) -> None:
    with pytest.raises(UserError, match=message):
        CapabilityProfile.from_json(data)


def test_unreadable_profile_paths_are_user_errors(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="not found"):
        CapabilityProfile.load(tmp_path / "missing.json")
    with pytest.raises(UserError, match="is a directory"):
        CapabilityProfile.load(tmp_path)
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(UserError, match="not valid JSON"):
        CapabilityProfile.load(bad)


def test_a_profile_file_with_a_repeated_key_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "dup.json"
    body = '"name": "a", "name": "b", "primitives": {"pick": {"prompt": "pick"}}'
    path.write_text(f'{{"format": "{FORMAT}", {body}}}')
    with pytest.raises(UserError, match="duplicate key 'name'"):
        CapabilityProfile.load(path)


def test_primitive_budgets_are_read_checked_and_optional() -> None:
    profile = CapabilityProfile.scripted_tabletop()
    assert profile.budget("pick") == 270 and profile.budget("put") is None
    doc = profile.to_json()
    doc["primitives"]["pick"].pop("budget")
    assert CapabilityProfile.from_json(doc).budget("pick") is None
    doc["primitives"]["pick"]["budget"] = 0
    with pytest.raises(UserError, match=r"primitives.pick.budget must be a positive integer"):
        CapabilityProfile.from_json(doc)
    doc["primitives"]["pick"] = {"prompt": "pick up the {object}", "time": 3}
    with pytest.raises(UserError, match="a 'prompt' and an optional 'budget'"):
        CapabilityProfile.from_json(doc)
