"""The published JSON Schemas: in sync with docs/schemas/, and in agreement with the validators."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from jsonschema import Draft202012Validator

from harnesswam.cli import main
from harnesswam.errors import UserError
from harnesswam.skills.compiler import compile_plan
from harnesswam.skills.scene import SceneState
from harnesswam.skills.schema import MODELS, json_schema
from harnesswam.types import Decision

from .conftest import EXAMPLES
from .test_properties import json_like, raw_plans

DOCS = Path(__file__).resolve().parents[2] / "docs" / "schemas"
REGENERATE = "for n in plan scene compiled decision; do harnesswam schema $n > docs/schemas/$n.json; done"


@pytest.mark.parametrize("name", sorted(MODELS))
def test_docs_schemas_match_the_cli(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["schema", name]) == 0
    printed = json.loads(capsys.readouterr().out)
    Draft202012Validator.check_schema(printed)
    stored = json.loads((DOCS / f"{name}.json").read_text())
    assert printed == stored, f"docs/schemas/{name}.json is stale; regenerate with: {REGENERATE}"


def test_unknown_schema_name() -> None:
    with pytest.raises(UserError, match="unknown schema 'graph'"):
        json_schema("graph")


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


DECISION = Draft202012Validator(json_schema("decision"))
FACT = st.fixed_dictionaries(
    {
        "subject": st.sampled_from(["red_cube", ""]),
        "predicate": st.sampled_from(["in", "open"]),
        "status": st.sampled_from(["observed", "inferred", "unknown", "seen"]),
    },
    optional={
        "object": st.one_of(st.none(), st.just("top_drawer"), st.just(3)),
        "value": st.one_of(st.booleans(), st.integers(-5, 5), st.just("x"), st.none(), st.just([1])),
        "confidence": st.one_of(st.floats(-0.5, 1.5), st.just(1), st.just(True)),
        "evidence": st.one_of(st.lists(st.sampled_from(["k1", "k2", ""]), max_size=2), st.just("k1")),
        "extra": st.just(1),
    },
)
DECISIONS = st.fixed_dictionaries(
    {
        "outcome": st.sampled_from(["success", "failure", "uncertain", "maybe"]),
        "decision": st.sampled_from(["continue", "advance", "observe", "replan", "recover", "terminate", "jump"]),
    },
    optional={
        "belief_delta": st.lists(FACT, max_size=2),
        "binding_delta": st.dictionaries(
            st.sampled_from(["d", "x", "9bad"]), st.one_of(st.none(), st.sampled_from(["top_drawer", "Bad Id"]))
        ),
        "revise": st.one_of(st.booleans(), st.just(1)),
        "reason": st.text(max_size=5),
        "format": st.sampled_from(["harnesswam.decision/v1", "v0"]),
    },
)


@settings(max_examples=200, deadline=None)
@given(doc=DECISIONS)
def test_decision_schema_and_validator_agree(doc: dict[str, Any]) -> None:
    try:
        decision = Decision.from_json(doc)
        accepted = True
    except UserError:
        accepted = False
    assert accepted == DECISION.is_valid(doc), doc
    if accepted:
        assert Decision.from_json(decision.to_json()) == decision
        assert DECISION.is_valid(decision.to_json())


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
