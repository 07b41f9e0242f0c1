"""What a reasoner returns: decisions, goal verdicts and initial beliefs parse into typed records or fail on a path."""

from __future__ import annotations

import json

import pytest

from harnesswam.errors import UserError
from harnesswam.manager.schema import ReplyError, parse_decision, parse_initial_belief, parse_verdict
from harnesswam.skills.scene import SceneState
from harnesswam.state.belief import Admission, BeliefDelta, SceneBelief
from harnesswam.state.facts import EpistemicStatus, ReportedFact
from harnesswam.types import Decision, DecisionKind, GoalVerdict, Outcome

BASE = {"outcome": "success", "decision": "advance"}


def fact(**kw):
    return {"subject": "red_cube", "predicate": "in", "object": "top_drawer", "status": "inferred", **kw}


def test_a_decision_parses_into_the_typed_record_and_applies():
    reply = {
        "format": "harnesswam.decision/v1",
        "outcome": "success",
        "decision": "advance",
        "reason": "cube seen",
        "belief_delta": [
            fact(status="observed", evidence=["k7", "k7"]),
            {"subject": "top_drawer", "predicate": "open", "value": False, "status": "inferred", "confidence": 0.7},
            {"subject": "blue_cube", "predicate": "in", "object": "bowl", "status": "unknown"},
            {"subject": "button", "predicate": "presses", "value": 3.0, "status": "inferred"},
        ],
        "binding_delta": {"target": "top_drawer", "old": None},
        "revise": True,
    }
    decision = parse_decision(json.dumps(reply))  # the reply text
    assert decision == parse_decision(reply)  # or the parsed value
    assert decision.outcome is Outcome.SUCCESS and decision.decision is DecisionKind.ADVANCE and decision.revise
    first, _, unknown, presses = decision.belief_delta
    assert first.evidence == ("k7",) and first.status is EpistemicStatus.OBSERVED and first.value is True
    assert unknown.value is None and presses.value == 3 and type(presses.value) is int
    assert dict(decision.binding_delta) == {"target": "top_drawer", "old": None}
    with pytest.raises(TypeError):
        decision.binding_delta["x"] = "y"  # read-only
    assert parse_decision(decision.to_json()) == decision
    belief = SceneBelief()
    admitted = belief.apply(BeliefDelta.from_reports(decision.belief_delta, step=70))
    assert admitted == (Admission.ACCEPTED,) * 4 and belief.value("button", "presses") == 3


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (
            {"belief_delta": [fact(subject="Red Cube")]},
            "belief_delta[0].subject: an entity id or predicate is lowercase",
        ),
        (
            {"belief_delta": [fact(predicate="open", object=None, value=1)]},
            "belief_delta[0].value: fact open(red_cube)",
        ),
        ({"belief_delta": [fact(object="red_cube")]}, "belief_delta[0].object: fact in(red_cube, red_cube): an entity"),
        ({"belief_delta": [fact(predicate="open")]}, "belief_delta[0].object: fact open(red_cube, top_drawer): 'open'"),
        (
            {"belief_delta": [fact(status="unknown", value=True)]},
            "belief_delta[0].value: fact in(red_cube, top_drawer)",
        ),
        (
            {"belief_delta": [fact(status="observed")]},
            "belief_delta[0].evidence: fact in(red_cube, top_drawer): an obs",
        ),
        ({"belief_delta": [fact(), fact(confidence=1.5)]}, "belief_delta[1].confidence: "),
        ({"belief_delta": [fact(value=[1])]}, "belief_delta[0].value: value of a type or size not allowed here"),
        ({"belief_delta": [fact(extra=1)]}, "belief_delta[0].extra: unknown key"),
        ({"binding_delta": {"x": "Bad Id"}}, "binding_delta.x: an entity id or role is lowercase"),
        ({"binding_delta": {"9x": "cube"}}, "binding_delta.9x.[key]: a variable name is letters"),
        ({"outcome": "maybe"}, "outcome: "),
        ({"revise": 1}, "revise: "),
        ({"format": "harnesswam.decision/v0"}, "format: "),
        ({"decision": None}, "decision: "),
    ],
)
def test_a_bad_decision_names_the_json_path(change, message):
    with pytest.raises(ReplyError) as err:
        parse_decision({**BASE, **change})
    assert str(err.value).startswith(f"decision: {message}"), err.value
    assert isinstance(err.value, UserError)


def test_a_decision_reply_that_is_not_an_object_or_not_json():
    with pytest.raises(ReplyError, match="decision: not JSON"):
        parse_decision("{oops")
    with pytest.raises(ReplyError, match="decision: <document>: "):
        parse_decision([1])
    with pytest.raises(ReplyError, match="decision: outcome: missing required key"):
        parse_decision({"decision": "advance"})


def test_the_typed_decision_checks_its_field_types():
    report = ReportedFact("red_cube", "visible", None, True, "inferred")
    decision = Decision("failure", "recover", [report], {"d": None}, reason="dropped")
    assert decision.outcome is Outcome.FAILURE and decision.belief_delta == (report,)
    with pytest.raises(UserError, match="outcome must be one of"):
        Decision("maybe", "advance")
    with pytest.raises(UserError, match="belief_delta must hold ReportedFacts"):
        Decision("success", "advance", [fact()])
    with pytest.raises(UserError, match="binding_delta must map"):
        Decision("success", "advance", binding_delta={"d": 3})
    with pytest.raises(UserError, match="revise must be a bool"):
        Decision("success", "advance", revise=1)


def test_goal_verdicts():
    verdict = parse_verdict(
        {"format": "harnesswam.verdict/v1", "satisfied": True, "reason": "on plate", "evidence": ["k9"]}
    )
    assert verdict == GoalVerdict(True, "on plate", ("k9",))
    assert parse_verdict('{"satisfied": false}') == GoalVerdict(False)
    with pytest.raises(ReplyError, match="verdict: satisfied: missing required key"):
        parse_verdict({"reason": "?"})
    with pytest.raises(ReplyError, match=r"verdict: evidence\[0\]: "):
        parse_verdict({"satisfied": True, "evidence": [""]})
    with pytest.raises(UserError, match="satisfied must be a bool"):
        GoalVerdict("yes")


def test_initial_beliefs():
    facts = parse_initial_belief(
        {
            "format": "harnesswam.initial_belief/v1",
            "facts": [
                {
                    "subject": "red_cube",
                    "predicate": "type",
                    "value": "object",
                    "status": "observed",
                    "evidence": ["k0"],
                },
                {"subject": "red_cube", "predicate": "color", "value": "red", "status": "observed", "evidence": ["k0"]},
                {
                    "subject": "top_drawer",
                    "predicate": "type",
                    "value": "drawer",
                    "status": "observed",
                    "evidence": ["k0"],
                },
                {"subject": "top_drawer", "predicate": "open", "status": "unknown"},
            ],
        }
    )
    belief = SceneBelief()
    belief.apply(BeliefDelta.from_reports(facts, step=0))
    scene = SceneState.from_belief(belief).to_json()
    assert scene["entities"]["red_cube"] == {"type": "object", "state": {}, "attributes": {"color": "red"}}
    assert scene["entities"]["top_drawer"]["state"] == {"open": None}
    with pytest.raises(ReplyError, match=r"initial belief: facts\[0\].value: fact type\(cube\): value must be str"):
        parse_initial_belief({"facts": [{"subject": "cube", "predicate": "type", "status": "inferred"}]})
    with pytest.raises(ReplyError, match="initial belief: facts: missing required key"):
        parse_initial_belief({})
