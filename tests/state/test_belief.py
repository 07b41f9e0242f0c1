"""Scene facts and their rules; the scene belief: each epistemic semantic, evidence tracing, location exclusivity,
scene JSON, JSON round trips."""

from __future__ import annotations

import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from harnesswam.errors import UserError
from harnesswam.skills.scene import SceneState
from harnesswam.state.belief import Admission, BeliefDelta, SceneBelief
from harnesswam.state.facts import BeliefError, EpistemicStatus, FactKey, ReportedFact, SceneFact

OBS, INF, UNK = EpistemicStatus.OBSERVED, EpistemicStatus.INFERRED, EpistemicStatus.UNKNOWN


def obs(s, p, o, v, step, *evidence, c=0.9):
    return SceneFact(s, p, o, v, OBS, c, evidence or (f"k{step}",), step)


def inf(s, p, o, v, step, *evidence, c=0.6):
    return SceneFact(s, p, o, v, INF, c, evidence, step)


def drawer_scene() -> SceneBelief:
    b = SceneBelief()
    for entity, etype in (("top_drawer", "drawer"), ("red_cube", "object"), ("plate", "plate"), ("button", "button")):
        b.update(obs(entity, "type", None, etype, 0, "k0"))
    b.update(obs("red_cube", "color", None, "red", 0, "k0"))
    b.update(obs("red_cube", "shape", None, "cube", 0, "k0"))
    return b


# -- not observed is not observed false ----------------------------------------------------------------------------


def test_occlusion_keeps_last_observed_facts():
    b = drawer_scene()
    b.update(obs("top_drawer", "open", None, True, 10, "k10"))
    b.update(obs("red_cube", "in", "top_drawer", True, 10, "k10"))
    b.update(obs("top_drawer", "open", None, False, 30, "k30"))  # the drawer is closed: the cube is out of view
    assert b.mark_unobservable("red_cube", 30, ["k30"]) is Admission.ACCEPTED
    fact = b.get("red_cube", "in", "top_drawer")
    assert fact.value is True and fact.status is OBS and fact.step == 10
    assert b.explain(("red_cube", "in", "top_drawer")) == ("k10",)
    assert b.value("red_cube", "visible") is False
    assert b.get("red_cube", "color").value == "red"
    scene = SceneState.from_belief(b).to_json()
    assert {"predicate": "in", "subject": "red_cube", "object": "top_drawer"} in scene["relations"]
    assert scene["entities"]["red_cube"]["state"] == {"visible": False}


def test_a_delta_with_unseen_entities_changes_only_their_visibility():
    b = drawer_scene()
    b.update(obs("red_cube", "on", "plate", True, 5))
    before = {f.key: f for f in b.facts() if f.predicate != "visible"}
    outcomes = b.apply(
        BeliefDelta(
            facts=(obs("button", "presses", None, 1, 20),), unseen=("red_cube", "plate"), step=20, evidence=("k20",)
        )
    )
    assert outcomes == (Admission.ACCEPTED,)
    assert {f.key: f for f in b.facts() if f.predicate != "visible" and f.subject != "button"} == {
        k: f for k, f in before.items() if f.subject != "button"
    }
    assert b.value("red_cube", "visible") is False and b.value("plate", "visible") is False
    assert b.get("red_cube", "visible").evidence == ("k20",)


def test_unknown_never_erases_a_known_value_but_invalidate_does():
    b = drawer_scene()
    b.update(obs("top_drawer", "open", None, True, 10))
    unknown = SceneFact("top_drawer", "open", None, None, UNK, 0.0, (), 20)
    assert b.update(unknown) is Admission.REJECTED_UNKNOWN
    assert b.value("top_drawer", "open") is True
    assert b.rejected(("top_drawer", "open", None))[-1].fact == unknown
    b.invalidate(("top_drawer", "open", None), 25, ["k25"])
    assert b.get("top_drawer", "open").status is UNK and b.value("top_drawer", "open") is None
    assert b.history(("top_drawer", "open", None))[-1].value is True
    with pytest.raises(BeliefError, match="current fact is from step 25"):
        b.invalidate(("top_drawer", "open", None), 3)


# -- observation and inference --------------------------------------------------------------------------------------


def test_a_direct_observation_supersedes_an_inference():
    b = drawer_scene()
    assert b.update(inf("red_cube", "in", "top_drawer", True, 12, "k5")) is Admission.ACCEPTED
    assert b.update(obs("red_cube", "in", "top_drawer", False, 12, "k12")) is Admission.ACCEPTED
    fact = b.get("red_cube", "in", "top_drawer")
    assert fact.status is OBS and fact.value is False and b.explain(fact.key) == ("k12",)
    assert b.history(fact.key) == (inf("red_cube", "in", "top_drawer", True, 12, "k5"),)


@pytest.mark.parametrize(
    ("inferred_step", "value", "outcome"),
    [
        (10, False, Admission.REJECTED_WEAKER),  # same step as the observation, contradicting it
        (10, True, Admission.REJECTED_WEAKER),  # same step, agreeing: nothing new
        (50, True, Admission.REJECTED_WEAKER),  # newer but agreeing: the observation stays the support
        (5, False, Admission.REJECTED_STALE),  # older
        (50, False, Admission.ACCEPTED),  # newer and different: e.g. inferred closed after a close skill
    ],
)
def test_an_inference_overrides_an_observation_only_from_a_newer_step(inferred_step, value, outcome):
    b = drawer_scene()
    b.update(obs("top_drawer", "open", None, True, 10, "k10"))
    assert b.update(inf("top_drawer", "open", None, value, inferred_step, "k-close")) is outcome
    current = b.get("top_drawer", "open")
    if outcome is Admission.ACCEPTED:
        assert current.status is INF and current.value is value
        assert b.history(current.key)[-1].status is OBS
    else:
        assert current == obs("top_drawer", "open", None, True, 10, "k10")
        assert b.rejected(current.key)[-1].outcome is outcome


# -- contradiction and history -----------------------------------------------------------------------------------


def test_contradictory_observations_keep_the_newer_and_record_the_older():
    b = drawer_scene()
    first = obs("top_drawer", "open", None, True, 10, "k10")
    second = obs("top_drawer", "open", None, False, 20, "k20")
    b.update(first)
    assert b.update(second) is Admission.ACCEPTED
    assert b.get("top_drawer", "open") == second
    assert b.history(second.key) == (first,)
    late = obs("top_drawer", "open", None, True, 15, "k15")  # arrives late, is older than the current one
    assert b.update(late) is Admission.REJECTED_STALE
    assert b.get("top_drawer", "open") == second
    assert b.rejected(second.key) == (b.rejected()[-1],) and b.rejected()[-1].fact == late
    same_step = obs("top_drawer", "open", None, True, 20, "k20b")  # same step: the later report wins
    assert b.update(same_step) is Admission.ACCEPTED
    assert b.history(second.key) == (first, second)


def test_repeated_observations_accumulate_evidence():
    b = drawer_scene()
    b.update(obs("red_cube", "on", "plate", True, 10, "k10"))
    b.update(obs("red_cube", "on", "plate", True, 20, "k20", "k20w"))
    fact = b.get("red_cube", "on", "plate")
    assert fact.step == 20 and b.explain(fact.key) == ("k10", "k20", "k20w")
    b.update(obs("red_cube", "on", "plate", False, 30, "k30"))
    assert b.explain(fact.key) == ("k30",)


def test_every_fact_traces_to_its_evidence():
    b = drawer_scene()
    b.update(obs("red_cube", "in", "top_drawer", True, 10, "k10"))
    b.update(obs("red_cube", "holding", None, True, 40, "k40"))
    assert b.explain(("red_cube", "type", None)) == ("k0",)
    assert b.explain(("red_cube", "holding", None)) == ("k40",)
    # the displaced location is an inference grounded in the observation that displaced it
    displaced = b.get("red_cube", "in", "top_drawer")
    assert displaced.value is False and displaced.status is INF and b.explain(displaced.key) == ("k40",)
    with pytest.raises(BeliefError, match="no fact"):
        b.explain(("red_cube", "on", "plate"))
    with pytest.raises(BeliefError, match="must cite at least one evidence id"):
        SceneFact("red_cube", "on", "plate", True, OBS, 1.0, (), 3)


# -- location exclusivity ------------------------------------------------------------------------------------------


def test_an_object_is_at_one_place_and_the_arm_holds_one_object():
    b = drawer_scene()
    b.update(obs("blue_cube", "type", None, "object", 0))
    b.update(obs("red_cube", "in", "top_drawer", True, 10))
    b.update(obs("red_cube", "holding", None, True, 40))
    scene = SceneState.from_belief(b)
    assert scene.holding == "red_cube" and scene.relations == ()
    b.update(obs("red_cube", "on", "plate", True, 60))
    assert b.value("red_cube", "holding") is False
    b.update(obs("blue_cube", "holding", None, True, 70))
    assert SceneState.from_belief(b).to_json()["holding"] == "blue_cube"
    assert SceneState.from_belief(b).to_json()["relations"] == [
        {"predicate": "on", "subject": "red_cube", "object": "plate"}
    ]
    b.update(obs("red_cube", "holding", None, True, 80))
    assert b.value("blue_cube", "holding") is False


def test_exclusivity_never_overrides_an_observation_of_the_same_step():
    b = drawer_scene()
    b.update(obs("red_cube", "in", "top_drawer", True, 10))
    b.update(obs("red_cube", "on", "plate", True, 10))  # a contradictory report within one observation
    assert b.value("red_cube", "in", "top_drawer") is True
    assert b.rejected(("red_cube", "in", "top_drawer"))[-1].outcome is Admission.REJECTED_WEAKER


# -- scene JSON ----------------------------------------------------------------------------------------------------


def test_scene_json_shape():
    b = drawer_scene()
    b.update(obs("top_drawer", "open", None, False, 3))
    b.update(obs("red_cube", "in", "top_drawer", True, 3))
    b.update(SceneFact("bottom_drawer", "type", None, "drawer", INF, 0.5, (), 3))
    scene = SceneState.from_belief(b, {"target_drawer": "top_drawer"}).to_json()
    assert scene == {
        "format": "harnesswam.scene/v1",
        "entities": {
            "bottom_drawer": {"type": "drawer", "state": {"open": None}, "attributes": {}},
            "button": {"type": "button", "state": {"presses": None}, "attributes": {}},
            "plate": {"type": "plate", "state": {}, "attributes": {}},
            "red_cube": {"type": "object", "state": {}, "attributes": {"color": "red", "shape": "cube"}},
            "top_drawer": {"type": "drawer", "state": {"open": False}, "attributes": {}},
        },
        "relations": [{"predicate": "in", "subject": "red_cube", "object": "top_drawer"}],
        "holding": None,
        "bindings": {"target_drawer": "top_drawer"},
    }
    assert json.loads(json.dumps(scene)) == scene


def test_scene_json_leaves_out_untyped_entities_and_state_a_type_does_not_have():
    b = drawer_scene()
    b.update(obs("mystery", "color", None, "green", 1))
    b.update(obs("red_cube", "on", "mystery", True, 1))
    b.update(obs("plate", "open", None, True, 1))  # a plate has no open state in the scene
    b.update(obs("plate", "fill", None, 0.5, 1))  # a float stays in the belief only
    scene = SceneState.from_belief(b).to_json()
    assert "mystery" not in scene["entities"] and scene["relations"] == []
    assert scene["entities"]["plate"] == {"type": "plate", "state": {}, "attributes": {}}
    assert b.value("red_cube", "on", "mystery") is True and b.value("plate", "fill") == 0.5
    SceneState.from_json(scene)


def test_scene_json_is_a_valid_compiler_scene():
    b = drawer_scene()
    b.update(obs("bowl", "type", None, "bowl", 0))
    b.update(obs("red_cube", "in", "top_drawer", True, 4))
    b.update(obs("red_cube", "on", "plate", True, 4))  # same-step contradiction: both stay true in the belief
    assert b.value("red_cube", "in", "top_drawer") is True and b.value("red_cube", "on", "plate") is True
    scene = SceneState.from_belief(b, {"target_drawer": "top_drawer"})
    assert [(r.predicate, r.subject, r.object) for r in scene.relations] == [("on", "red_cube", "plate")]
    assert scene.bindings == {"target_drawer": "top_drawer"} and scene.holding is None


# -- queries, validation, JSON -------------------------------------------------------------------------------------


def test_queries():
    b = drawer_scene()
    b.update(obs("red_cube", "in", "top_drawer", True, 10))
    assert [f.predicate for f in b.query(subject="red_cube")] == ["color", "in", "shape", "type"]
    assert [f.subject for f in b.query(predicate="type")] == ["button", "plate", "red_cube", "top_drawer"]
    assert [f.key for f in b.about("top_drawer")] == [
        FactKey("red_cube", "in", "top_drawer"),
        FactKey("top_drawer", "type", None),
    ]
    assert b.entities() == ("button", "plate", "red_cube", "top_drawer")
    assert str(FactKey("red_cube", "in", "top_drawer")) == "in(red_cube, top_drawer)"
    assert b.get("nothing", "here") is None and b.value("nothing", "here") is None


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"value": None}, "null exactly when the status is unknown"),
        ({"confidence": 1.5}, "confidence must be a number in [0, 1]"),
        ({"confidence": True}, "confidence must be a number"),
        ({"predicate": "color", "value": float("nan")}, "finite float"),
        ({"value": "yes"}, "value must be bool or null"),
        ({"predicate": "presses", "value": True}, "value must be int or null"),
        ({"predicate": "presses", "value": -1}, "presses must be >= 0"),
        ({"predicate": "in"}, "'in' needs an object"),
        ({"object": "b"}, "'open' takes no object"),
        ({"predicate": "on", "object": "a"}, "cannot be on itself"),
        ({"subject": "Red Cube"}, "subject must be a lowercase snake-case id"),
        ({"predicate": "color", "value": [1]}, "value must be"),
        ({"status": "guessed"}, "status must be one of"),
        ({"step": -1}, "step must be a non-negative integer"),
        ({"subject": ""}, "subject must be a lowercase snake-case id"),
        ({"evidence": "k1"}, "evidence must be a list"),
    ],
)
def test_malformed_facts_are_refused(kwargs, fragment):
    fields = {
        "subject": "a",
        "predicate": "open",
        "object": None,
        "value": True,
        "status": "observed",
        "confidence": 1.0,
        "evidence": ("k1",),
        "step": 0,
    } | kwargs
    with pytest.raises(BeliefError) as info:
        SceneFact(**fields)
    assert fragment in str(info.value) and isinstance(info.value, UserError)


def test_json_round_trip_and_strict_reading():
    b = drawer_scene()
    b.update(obs("red_cube", "in", "top_drawer", True, 10))
    b.update(obs("red_cube", "holding", None, True, 40))
    b.update(obs("red_cube", "in", "top_drawer", True, 5))  # rejected stale
    data = json.loads(json.dumps(b.to_json()))
    back = SceneBelief.from_json(data)
    assert back == b and back.to_json() == b.to_json() and SceneState.from_belief(back) == SceneState.from_belief(b)
    data["facts"][0]["extra"] = 1
    with pytest.raises(BeliefError, match=r"unknown key\(s\) \['extra'\]"):
        SceneBelief.from_json(data)
    with pytest.raises(BeliefError, match="format"):
        SceneBelief.from_json({**b.to_json(), "format": "x"})
    delta = BeliefDelta((obs("a", "open", None, True, 1),), ("b",), 1, ("k1",), 0.8)
    assert BeliefDelta.from_json(json.loads(json.dumps(delta.to_json()))) == delta


TYPES = {
    "red_cube": "object",
    "blue_cube": "object",
    "top_drawer": "drawer",
    "bowl": "bowl",
    "plate": "plate",
    "button": "button",
}
# physically typed facts: (subject, predicate, object, value strategy)
FACT_SHAPES = [
    *[(o, "in", c, st.booleans()) for o in ("red_cube", "blue_cube") for c in ("top_drawer", "bowl")],
    *[
        (o, "on", s, st.booleans())
        for o in ("red_cube", "blue_cube")
        for s in ("plate", "red_cube", "blue_cube")
        if s != o
    ],
    *[(o, "holding", None, st.booleans()) for o in ("red_cube", "blue_cube")],
    ("top_drawer", "open", None, st.booleans()),
    ("button", "presses", None, st.integers(0, 5)),
    *[(e, "visible", None, st.booleans()) for e in TYPES],
    ("red_cube", "color", None, st.sampled_from(["red", "blue"])),
    ("plate", "fill", None, st.floats(0, 1)),
]


@st.composite
def facts_strategy(draw) -> SceneFact:
    subject, predicate, obj, values = draw(st.sampled_from(FACT_SHAPES))
    status = draw(st.sampled_from(list(EpistemicStatus)))
    evidence = draw(st.lists(st.sampled_from(["k0", "k1", "k2"]), max_size=2).map(tuple))
    if status is OBS and not evidence:
        evidence = ("k0",)
    value = None if status is UNK else draw(values)
    return SceneFact(subject, predicate, obj, value, status, draw(st.floats(0, 1)), evidence, draw(st.integers(0, 20)))


@settings(max_examples=80, deadline=None)
@given(st.lists(facts_strategy(), max_size=30))
def test_random_updates_round_trip_and_keep_invariants(facts):
    b = SceneBelief()
    for entity, etype in TYPES.items():
        b.update(obs(entity, "type", None, etype, 0))
    for fact in facts:
        before = b.get(*fact.key)
        outcome = b.update(fact)
        after = b.get(*fact.key)
        if outcome is not Admission.ACCEPTED:
            assert after == before  # a rejected fact never changes its key
        if before is not None and before.status is OBS and fact.status is not OBS:
            assert after.status is not UNK  # nothing but an observation or invalidate erases an observation
    back = SceneBelief.from_json(json.loads(json.dumps(b.to_json())))
    assert back == b
    for f in b.facts():
        steps = [h.step for h in b.history(f.key)] + [f.step]
        assert steps == sorted(steps)  # a key's facts only move forward in time
        if f.status is OBS:
            assert b.explain(f.key)
    scene = SceneState.from_belief(b)
    assert SceneState.from_json(scene.to_json()) == scene  # always a scene the compiler accepts
    located = {r.subject for r in scene.relations}
    assert len(located) == len(scene.relations) and scene.holding not in located


def test_reported_facts_from_a_decision():
    reports = [
        {"subject": "red_cube", "predicate": "in", "object": "top_drawer", "status": "observed", "evidence": ["k7"]},
        {"subject": "top_drawer", "predicate": "open", "value": False, "status": "inferred", "confidence": 0.7},
        {"subject": "blue_cube", "predicate": "in", "object": "bowl", "status": "unknown"},
    ]
    b = drawer_scene()
    delta = BeliefDelta.from_reports(
        [ReportedFact.from_json(r) for r in reports], step=70, unseen=["plate"], evidence=["k7"]
    )
    assert delta == BeliefDelta.from_reports(reports, step=70, unseen=["plate"], evidence=["k7"])  # JSON or typed
    assert b.apply(delta) == (Admission.ACCEPTED,) * 3
    assert b.get("red_cube", "in", "top_drawer") == obs("red_cube", "in", "top_drawer", True, 70, "k7", c=1.0)
    assert b.get("top_drawer", "open").confidence == 0.7 and b.get("top_drawer", "open").step == 70
    assert b.get("blue_cube", "in", "bowl").status is UNK and b.value("blue_cube", "in", "bowl") is None
    assert b.value("plate", "visible") is False
    with pytest.raises(BeliefError, match="needs subject, predicate, status"):
        SceneFact.from_report({"subject": "a", "predicate": "open"}, 3)


@pytest.mark.parametrize(
    ("report", "field", "match"),
    [
        ({"subject": "Red Cube", "predicate": "visible", "status": "inferred"}, "subject", "lowercase snake-case"),
        ({"subject": "top_drawer", "predicate": "open", "value": 1, "status": "inferred"}, "value", "bool or null"),
        ({"subject": "cube", "predicate": "in", "object": "cube", "status": "inferred"}, "object", "itself"),
        ({"subject": "cube", "predicate": "on", "status": "inferred"}, "object", "needs an object"),
        ({"subject": "cube", "predicate": "in", "object": "bin", "value": True, "status": "unknown"}, "value", "null"),
        ({"subject": "cube", "predicate": "holding", "status": "observed"}, "evidence", "at least one evidence"),
        ({"subject": "button", "predicate": "presses", "value": -1, "status": "inferred"}, "value", "presses must be"),
        ({"subject": "cube", "predicate": "type", "status": "inferred"}, "value", "str or null"),  # true by default
        ({"subject": "cube", "predicate": "color", "status": "maybe"}, "status", "status must be one of"),
        ({"subject": "cube", "predicate": "type", "value": "cup", "status": "inferred"}, "value", "one of \\['object'"),
        ({"subject": "cube", "predicate": "weight", "value": 10**10, "status": "inferred"}, "value", "within"),
        ({"subject": "cube", "predicate": "color", "value": "r" * 201, "status": "inferred"}, "value", "at most 200"),
        ({"subject": "cube", "predicate": "color", "confidence": 2, "status": "inferred"}, "confidence", r"\[0, 1\]"),
    ],
)
def test_reported_fact_rules_name_the_field(report, field, match):
    with pytest.raises(BeliefError, match=match) as err:
        ReportedFact.from_json(report)
    assert err.value.field == field


def test_reported_fact_json_numbers_and_defaults():
    presses = ReportedFact.from_json({"subject": "button", "predicate": "presses", "value": 2.0, "status": "inferred"})
    assert presses.value == 2 and type(presses.value) is int  # a JSON number without a fraction is an integer
    assert presses.status is INF and presses.to_json() == {
        "subject": "button",
        "predicate": "presses",
        "object": None,
        "value": 2,
        "status": "inferred",
        "confidence": 1.0,
        "evidence": [],
    }
    assert ReportedFact.from_json(presses.to_json()) == presses
    assert presses.at(9) == SceneFact("button", "presses", None, 2, INF, 1.0, (), 9)
    with pytest.raises(BeliefError, match="value must be int or null"):
        ReportedFact.from_json({"subject": "button", "predicate": "presses", "value": 2.5, "status": "inferred"})


def test_the_value_bounds_are_what_a_scene_state_holds():
    """Any value a fact may hold fits the scene: the largest int and longest string pass, one more does not."""
    from harnesswam.state.facts import MAX_INT, MAX_TEXT

    b = SceneBelief()
    b.update(obs("red_cube", "type", None, "object", 0))
    b.update(obs("red_cube", "weight", None, MAX_INT, 0))
    b.update(obs("red_cube", "label", None, "x" * MAX_TEXT, 0))
    scene = SceneState.from_json(SceneState.from_belief(b).to_json())
    assert scene.to_json()["entities"]["red_cube"]["attributes"] == {"weight": MAX_INT, "label": "x" * MAX_TEXT}
    data = SceneState.from_belief(b).to_json()
    for key, value in (("weight", MAX_INT + 1), ("label", "x" * (MAX_TEXT + 1))):
        too_big = {**data, "entities": {"red_cube": {**data["entities"]["red_cube"], "attributes": {key: value}}}}
        with pytest.raises(UserError, match=f"attributes.{key}"):
            SceneState.from_json(too_big)
