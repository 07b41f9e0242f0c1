"""The plan formats' JSON Schemas agree with their validators; errors are described in words."""

from __future__ import annotations

import json
from typing import Any

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from jsonschema import Draft202012Validator

from harnesswam.schemas import json_schema
from harnesswam.skills.compiler import compile_plan
from harnesswam.skills.scene import SceneState
from harnesswam.skills.schema import MODELS

from .conftest import EXAMPLES
from .test_properties import json_like, raw_plans


def test_examples_validate() -> None:
    plan = json.loads((EXAMPLES / "drawer_to_plate.json").read_text())
    scene = json.loads((EXAMPLES / "drawer_to_plate.scene.json").read_text())
    Draft202012Validator(json_schema("plan")).validate(plan)
    Draft202012Validator(json_schema("scene")).validate(scene)
    compiled = compile_plan(plan, SceneState.from_json(scene)).to_json()
    Draft202012Validator(json_schema("compiled")).validate(compiled)


PLAN = Draft202012Validator(json_schema("plan"))
TRICKY = st.sampled_from(
    [
        "",
        " ",
        "?",
        "?1x",
        "?ok",
        "n 1",
        "-n",
        "x" * 201,
        10**12,
        -1,
        0,
        1.5,
        True,
        None,
        [],
        {},
        ["n0", "n0"],
        {"Bad Key": "x"},
        {"object": ""},
        {"object": "?"},
        "drawer",
        "\ud800",
    ]
)
KEYS = st.sampled_from(
    ["id", "op", "args", "deps", "kind", "pre", "eff", "term", "rec", "required", "prompt", "budget", "origin", "bogus"]
)


@st.composite
def mutated_plans(draw: st.DrawFn) -> Any:
    """A plan-shaped document with one field replaced by a tricky value, or one key added or removed."""
    doc = draw(raw_plans())
    target = draw(st.sampled_from(["node", "node", "top", "variable"]))
    value = draw(st.one_of(TRICKY, json_like))
    if target == "node":
        node = doc["nodes"][draw(st.integers(0, len(doc["nodes"]) - 1))]
        key = draw(KEYS)
        if draw(st.booleans()) and key in node:
            del node[key]
        else:
            node[key] = value
    elif target == "top":
        doc[draw(st.sampled_from(["format", "instruction", "variables", "nodes", "extra"]))] = value
    else:
        doc["variables"][0][draw(st.sampled_from(["name", "type", "description", "extra"]))] = value
    return doc


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(doc=st.one_of(raw_plans(), mutated_plans(), json_like))
def test_plan_schema_and_validator_agree(doc: Any) -> None:
    """They agree on every document of valid Unicode (JSON Schema cannot say that strings hold no lone surrogate)."""
    from pydantic import ValidationError

    assume(not _surrogates(doc))
    try:
        MODELS["plan"].model_validate(doc)
        accepted = True
    except ValidationError:
        accepted = False
    assert accepted == PLAN.is_valid(doc)


def _surrogates(doc: Any) -> bool:
    try:
        json.dumps(doc, ensure_ascii=False).encode("utf-8")
    except UnicodeEncodeError:
        return True
    except (TypeError, ValueError):
        return False
    return False


def test_lone_surrogates_are_invalid_structure() -> None:
    doc = {
        "format": "harnesswam.plan/v1",
        "nodes": [{"id": "n1", "op": "\ud800", "args": {}, "deps": [], "kind": "motor"}],
    }
    scene = SceneState.load(EXAMPLES / "drawer_to_plate.scene.json")
    result = compile_plan(doc, scene)
    assert not result.executable and result.invalid_input and result.violations[0].node == "n1"
    json.dumps(result.to_json())  # the verdict itself is printable as ASCII JSON


@pytest.mark.parametrize(
    ("node", "fragment"),
    [
        ({"id": "-x"}, "nodes[0].id: an id is letters, digits and _ . : / -, starting with a letter or digit"),
        ({"op": " "}, "nodes[0].op: must not be empty or only spaces"),
        ({"args": {"object": " a"}}, "nodes[0].args.object: an argument is an entity mention"),
        ({"origin": "elsewhere"}, "nodes[0].origin: origin is 'plan', 'expanded:<node id>' or 'repair:<repair kind>'"),
    ],
)
def test_pattern_errors_are_described_in_words(node: dict[str, Any], fragment: str) -> None:
    from pydantic import ValidationError

    from harnesswam.skills.schema import PlanModel, first_error

    doc = {
        "format": "harnesswam.plan/v1",
        "nodes": [{"id": "n1", "op": "go_home", "args": {}, "deps": [], "kind": "motor", **node}],
    }
    with pytest.raises(ValidationError) as info:
        PlanModel.model_validate(doc)
    message = first_error(info.value)
    assert message.startswith(fragment) and "(?!" not in message and "pattern" not in message, message
