"""Schema-valid means applicable: adversarial decision replies, judged by the published schema and the validator.

For every generated reply: the jsonschema verdict (published schema) equals the validator's, save the one rule
JSON Schema cannot state (a binary fact's subject and object differ), which only the validator enforces; every
accepted reply applies to a fresh belief and to a populated one without an exception; every rejected one is a
`ReplyError` whose message starts with a JSON path that exists in the reply (or names a missing required key).

The enumerations (statuses, outcomes, decisions, known predicates) are read from the published schema, so a
table that grows is covered. hypothesis-jsonschema would generate from the schema directly, but its current
release calls a hypothesis internal that no longer exists, so the replies are built here.
"""

from __future__ import annotations

import json
import re
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from jsonschema import Draft202012Validator

from harnesswam.manager.schema import ReplyError, parse_decision
from harnesswam.schemas import json_schema
from harnesswam.skills.scene import SceneState
from harnesswam.state.belief import BeliefDelta, SceneBelief
from harnesswam.state.facts import SceneFact

SCHEMA = json_schema("decision")
VALIDATOR = Draft202012Validator(SCHEMA)
FACT_SCHEMA = SCHEMA["$defs"]["FactModel"]
STATUSES = FACT_SCHEMA["properties"]["status"]["enum"]
PREDICATES = [r["if"]["properties"]["predicate"]["const"] for r in FACT_SCHEMA["allOf"] if "predicate" in str(r["if"])]
OUTCOMES = SCHEMA["properties"]["outcome"]["enum"]
KINDS = SCHEMA["properties"]["decision"]["enum"]

TEXT = st.text(st.characters(exclude_categories=("Cs",)), max_size=8)  # JSON text: no lone surrogates
IDS = st.sampled_from(["red_cube", "top_drawer", "bowl", "plate", "button", "a" * 64, "d2", "x_"])
BAD_IDS = st.sampled_from(["Red Cube", "", "a" * 65, "9x", "x\n", "_x", "red-cube", "cube "])
JSON_SCALAR = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**70), 2**70),
    st.integers(-3, 10),
    st.floats(allow_nan=False, allow_infinity=False),
    st.sampled_from([0.0, 1.0, 2.0, -1.0, 0.5, 1e300, 10**9, 10**9 + 1, "cup", "x" * 201]),
    TEXT,
    st.just("x" * 10_001),
)
JSON_VALUE = st.one_of(JSON_SCALAR, st.lists(JSON_SCALAR, max_size=2), st.dictionaries(TEXT, JSON_SCALAR, max_size=2))
EVIDENCE = st.one_of(
    st.lists(st.sampled_from(["k0", "k7", "kf-12", "k7"]), max_size=3),
    st.lists(st.one_of(TEXT, JSON_SCALAR), max_size=2),
    JSON_SCALAR,
)


SPOILED = {  # an adversarial value per fact key
    "subject": BAD_IDS | JSON_SCALAR,
    "predicate": BAD_IDS | JSON_SCALAR | st.sampled_from(["Open", "in "]),
    "object": BAD_IDS | JSON_SCALAR | IDS,
    "value": JSON_VALUE,
    "status": st.sampled_from(["seen", "Observed"]) | JSON_SCALAR,
    "confidence": st.floats(-0.5, 1.5) | st.sampled_from([True, "0.5", 1.0000001]) | JSON_SCALAR,
    "evidence": EVIDENCE,
}


@st.composite
def facts(draw: st.DrawFn) -> Any:
    """A fact-shaped object: each key present or not, each value well-formed or adversarial."""
    subject = draw(_mostly(IDS, SPOILED["subject"]))
    fact: dict[str, Any] = {}
    if draw(_chance(0.9)):
        fact["subject"] = subject
    if draw(_chance(0.9)):
        fact["predicate"] = draw(_mostly(st.sampled_from([*PREDICATES, "color"]), SPOILED["predicate"]))
    if draw(_chance(0.9)):
        fact["status"] = draw(_mostly(st.sampled_from(STATUSES), SPOILED["status"]))
    if draw(st.booleans()):
        fact["object"] = draw(_mostly(st.none() | st.just(subject) | IDS, SPOILED["object"]))
    if draw(st.booleans()):
        fact["value"] = draw(_mostly(st.booleans() | st.none(), SPOILED["value"]))
    if draw(st.booleans()):
        fact["confidence"] = draw(SPOILED["confidence"])
    if draw(st.booleans()):
        fact["evidence"] = draw(EVIDENCE)
    if draw(_chance(0.05)):
        fact[draw(st.sampled_from(["step", "extra", "Subject"]))] = draw(JSON_SCALAR)
    return fact


_VALUES = {"type": st.sampled_from(["object", "drawer", "bowl"]), "presses": st.integers(0, 5) | st.just(2.0)}


@st.composite
def well_formed_facts(draw: st.DrawFn) -> Any:
    """A fact the rules accept, built from the schema's enumerations; then, half the time, one key spoiled."""
    predicate = draw(st.sampled_from([*PREDICATES, "color", "shape"]))
    status = draw(st.sampled_from(STATUSES))
    subject = draw(IDS)
    fact: dict[str, Any] = {"subject": subject, "predicate": predicate, "status": status}
    if predicate in ("in", "on"):
        fact["object"] = draw(IDS.filter(lambda o: o != subject))
    if status == "unknown":
        if draw(st.booleans()):
            fact["value"] = None
    elif predicate in _VALUES or draw(st.booleans()):
        fact["value"] = draw(
            _VALUES.get(predicate, st.booleans() | (TEXT if predicate in ("color", "shape") else st.nothing()))
        )
    if status == "observed" or draw(st.booleans()):
        fact["evidence"] = draw(st.lists(st.sampled_from(["k0", "k7", "kf-12"]), min_size=1, max_size=3))
    if draw(st.booleans()):
        fact["confidence"] = draw(st.floats(0.0, 1.0) | st.sampled_from([0, 1]))
    if draw(_chance(0.35)):
        key = draw(st.sampled_from(sorted(SPOILED)))
        if draw(_chance(0.8)):
            fact[key] = draw(SPOILED[key])
        else:
            fact.pop(key, None)
    return fact


BINDING_KEYS = st.one_of(st.sampled_from(["d", "target", "_x", "X1", "a" * 64, "a" * 65, "9bad", "Bad Key", ""]), TEXT)
BINDINGS = st.dictionaries(BINDING_KEYS, st.one_of(st.none(), IDS, BAD_IDS, JSON_SCALAR), max_size=3)


def _mostly(good: st.SearchStrategy[Any], bad: st.SearchStrategy[Any]) -> st.SearchStrategy[Any]:
    """`good` nine times in ten, else `bad`: a reply spoiled in one place is more telling than one spoiled all over."""
    return _chance(0.9).flatmap(lambda ok: good if ok else bad)


def _chance(p: float) -> st.SearchStrategy[bool]:
    """True with probability about p (hypothesis favours an integer range's ends, and these are symmetric)."""
    return st.integers(0, 999).map(lambda i: i < 1000 * p)


@st.composite
def replies(draw: st.DrawFn) -> Any:
    """A decision-shaped reply with adversarial parts, or now and then any JSON value at all."""
    if draw(_chance(0.03)):
        return draw(JSON_VALUE)
    doc: dict[str, Any] = {}
    if draw(_chance(0.95)):
        doc["outcome"] = draw(_mostly(st.sampled_from(OUTCOMES), st.sampled_from(["maybe"]) | JSON_SCALAR))
    if draw(_chance(0.95)):
        doc["decision"] = draw(_mostly(st.sampled_from(KINDS), st.sampled_from(["jump"]) | JSON_SCALAR))
    if draw(_chance(0.8)):
        some = st.lists(_mostly(well_formed_facts(), facts()), max_size=3)
        doc["belief_delta"] = draw(_mostly(some, JSON_VALUE))
    if draw(st.booleans()):
        doc["binding_delta"] = draw(
            _mostly(st.dictionaries(st.sampled_from(["d", "x"]), IDS | st.none()), BINDINGS | JSON_VALUE)
        )
    if draw(st.booleans()):
        doc["revise"] = draw(_mostly(st.booleans(), JSON_SCALAR))
    if draw(st.booleans()):
        doc["reason"] = draw(_mostly(TEXT, JSON_SCALAR))
    if draw(st.booleans()):
        doc["format"] = draw(
            _mostly(st.just("harnesswam.decision/v1"), st.sampled_from(["harnesswam.decision/v2", None]))
        )
    if draw(_chance(0.05)):
        doc["extra"] = draw(JSON_SCALAR)
    return doc


def populated() -> SceneBelief:
    """A belief with current observed and inferred facts (places, states, attributes) at step 50."""
    belief = SceneBelief()
    for entity, etype in (("red_cube", "object"), ("top_drawer", "drawer"), ("bowl", "bowl"), ("button", "button")):
        belief.update(SceneFact(entity, "type", None, etype, "observed", 1.0, ("k0",), 0))
    belief.update(SceneFact("red_cube", "in", "top_drawer", True, "observed", 0.9, ("k5",), 50))
    belief.update(SceneFact("bowl", "holding", None, True, "inferred", 0.6, (), 50))
    belief.update(SceneFact("top_drawer", "open", None, True, "observed", 0.9, ("k5",), 50))
    belief.update(SceneFact("button", "presses", None, 2, "inferred", 0.8, (), 50))
    belief.update(SceneFact("red_cube", "color", None, "red", "observed", 1.0, ("k0",), 50))
    return belief


_PATH = re.compile(r"^decision: (<document>|[A-Za-z_]+)[^\n]*: \S")  # a path (keys may hold anything), then why


def _check_path(doc: Any, message: str) -> None:
    """The message starts with a JSON path whose first step exists in the reply (or is a missing required key)."""
    match = _PATH.match(message)
    assert match, message
    head = match.group(1)
    if head == "<document>":
        return
    assert isinstance(doc, dict) and (head in doc or head in ("outcome", "decision")), message
    index = re.match(rf"^decision: {head}\[(\d+)\]", message)
    if index:
        assert int(index.group(1)) < len(doc[head]), message


def _is_json(doc: Any) -> bool:
    try:
        json.dumps(doc, allow_nan=False)
    except (ValueError, TypeError):
        return False
    return True


@settings(max_examples=700, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(doc=replies(), step=st.integers(0, 100))
def test_schema_valid_means_applicable(doc: Any, step: int) -> None:
    assert _is_json(doc)
    by_schema = VALIDATOR.is_valid(doc)
    try:
        decision = parse_decision(json.dumps(doc))  # the reply as it arrives: JSON text
    except ReplyError as exc:
        message = str(exc)
        _check_path(doc, message)
        if by_schema:  # only the rule JSON Schema cannot state may separate them
            assert re.search(r"\.object: fact (in|on)\((\w+), \2\): an entity cannot be (in|on) itself$", message), (
                message
            )
        return
    assert by_schema, f"the validator accepted a reply the published schema rejects: {doc}"
    for belief in (SceneBelief(), populated()):
        belief.apply(BeliefDelta.from_reports(decision.belief_delta, step, unseen=["bowl"], evidence=["k9"]))
        scene = SceneState.from_belief(belief, decision.binding_delta)
        assert SceneState.from_json(scene.to_json()) == scene
        assert SceneBelief.from_json(json.loads(json.dumps(belief.to_json()))) == belief
    assert VALIDATOR.is_valid(decision.to_json()) and parse_decision(decision.to_json()) == decision


TYPED_VALUES = (True, False, 0, 1, -1, 1.0, 1.5, 10**9, 10**12, "drawer", "cup", "x" * 201, "", None, [True], {"v": 1})
ABSENT = object()


def _judge(doc: dict[str, Any]) -> None:
    """The property for one reply: same verdict (save the in-itself rule), accepted means applicable."""
    by_schema = VALIDATOR.is_valid(doc)
    try:
        decision = parse_decision(doc)
    except ReplyError as exc:
        _check_path(doc, str(exc))
        assert not by_schema or re.search(r"an entity cannot be (in|on) itself$", str(exc)), (doc, str(exc))
        return
    assert by_schema, f"the validator accepted a reply the published schema rejects: {doc}"
    for belief in (SceneBelief(), populated()):
        belief.apply(BeliefDelta.from_reports(decision.belief_delta, 60, unseen=["bowl"], evidence=["k9"]))
        scene = SceneState.from_belief(belief, decision.binding_delta)
        assert SceneState.from_json(scene.to_json()) == scene


def test_every_known_predicate_with_every_json_type() -> None:
    """Each known predicate x value of each JSON type x status x object x evidence, exhaustively."""
    count = 0
    for predicate in [*PREDICATES, "color"]:
        for value in (*TYPED_VALUES, ABSENT):
            for status in STATUSES:
                for obj in (ABSENT, None, "bowl", "red_cube"):
                    for evidence in (ABSENT, [], ["k1"]):
                        fact = {"subject": "red_cube", "predicate": predicate, "status": status}
                        for key, v in (("value", value), ("object", obj), ("evidence", evidence)):
                            if v is not ABSENT:
                                fact[key] = v
                        _judge({"outcome": "uncertain", "decision": "observe", "belief_delta": [fact]})
                        count += 1
    assert count == 8 * (len(TYPED_VALUES) + 1) * 3 * 4 * 3


@pytest.mark.parametrize(
    "fact",
    [
        {"subject": "red_cube", "predicate": "in", "object": "red_cube", "status": "inferred"},
        {"subject": "red_cube", "predicate": "on", "object": "red_cube", "status": "unknown"},
    ],
)
def test_the_one_rule_beyond_json_schema(fact: dict[str, Any]) -> None:
    """The schema accepts a fact about an entity in itself; the validator refuses it, naming the object."""
    doc = {"outcome": "uncertain", "decision": "observe", "belief_delta": [fact]}
    assert VALIDATOR.is_valid(doc)
    with pytest.raises(ReplyError, match=r"belief_delta\[0\]\.object: .* cannot be (in|on) itself"):
        parse_decision(doc)
    assert "subject and object of a binary fact differ" in FACT_SCHEMA["description"]


def test_the_generators_reach_both_verdicts_and_every_known_predicate() -> None:
    """The property above is not vacuous: replies are accepted and rejected, and so are facts of each predicate."""
    assert set(PREDICATES) == {"type", "visible", "holding", "open", "presses", "in", "on"}
    fact_validator = Draft202012Validator({"$ref": "#/$defs/FactModel", "$defs": SCHEMA["$defs"]})
    seen: set[tuple[bool, str]] = set()
    replies_seen: set[bool] = set()

    @settings(
        max_examples=400, deadline=None, derandomize=True, database=None, suppress_health_check=[HealthCheck.too_slow]
    )
    @given(doc=replies())
    def collect(doc: Any) -> None:
        replies_seen.add(VALIDATOR.is_valid(doc))
        delta = doc.get("belief_delta") if isinstance(doc, dict) else None
        for fact in delta if isinstance(delta, list) else ():
            if isinstance(fact, dict) and fact.get("predicate") in PREDICATES:
                seen.add((fact_validator.is_valid(fact), fact["predicate"]))

    collect()
    assert replies_seen == {True, False}
    assert seen == {(ok, p) for ok in (True, False) for p in PREDICATES}, sorted(seen)
