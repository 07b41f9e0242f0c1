"""Pydantic models of everything a reasoner returns, and the parsers that turn a reply into typed records.

Formats (their JSON Schemas are published by `harnesswam.schemas`):

- ``harnesswam.decision/v1`` (`DecisionModel`, `parse_decision` -> `types.Decision`): the reply at an event.
- ``harnesswam.verdict/v1`` (`GoalVerdictModel`, `parse_verdict` -> `types.GoalVerdict`): whether the goal holds.
- ``harnesswam.initial_belief/v1`` (`InitialBeliefModel`, `parse_initial_belief`): the facts a reasoner reads
  off the first observation, each a belief-delta fact like a decision's; the caller stamps them with the step of
  that observation.

The fact rules have one owner, `state.facts.SceneFact`. `FactModel`'s validator builds the `ReportedFact`
(which builds a SceneFact) and turns its `BeliefError` into an error on the field it names; the JSON-Schema
conditions (the id pattern, the value bounds, one if/then per known predicate, the status/value and
status/evidence rules) are generated from the belief's tables. So a reply that validates always applies to a
belief, and each value fits a scene state (entity types, value sizes). One rule is beyond JSON Schema: the subject and
object of a binary fact differ; the schema says so in words, the validator checks it. Numbers are JSON numbers:
an integer within +-MAX_INT is an int, any other number a float (kept in the belief, not shown in the scene).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Annotated, Any, TypeVar
from typing import Literal as L

from pydantic import ConfigDict, Field, StringConstraints, ValidationError, model_validator
from pydantic_core import PydanticCustomError

from harnesswam.errors import UserError
from harnesswam.skills.schema import EntityId, Text, VarName, _Strict, first_error
from harnesswam.state.facts import (
    CHOICES,
    ID_PATTERN,
    KNOWN_PREDICATES,
    MAX_INT,
    MAX_TEXT,
    MINIMUM,
    NEEDS_EVIDENCE,
    STATUSES,
    BeliefError,
    EpistemicStatus,
    ReportedFact,
)
from harnesswam.types import DECISION_FORMAT, Decision, DecisionKind, GoalVerdict, Outcome

VERDICT_FORMAT = "harnesswam.verdict/v1"
INITIAL_BELIEF_FORMAT = "harnesswam.initial_belief/v1"
MAX_FACTS = 1000  # facts in one reply

_FACT_ID = rf"^{ID_PATTERN}(?!\n)$"
_FACT_ID_WORDS = "an entity id or predicate is lowercase letters, digits and _, starting with a letter (at most 64)"
FactId = Annotated[str, StringConstraints(pattern=_FACT_ID)]
EvidenceId = Annotated[str, StringConstraints(min_length=1, max_length=200)]
FactValue = (
    bool
    | Annotated[int, Field(ge=-MAX_INT, le=MAX_INT)]
    | float
    | Annotated[str, StringConstraints(max_length=MAX_TEXT)]
    | None
)
_JSON_TYPE: Mapping[type, str] = {bool: "boolean", int: "integer", float: "number", str: "string"}
_UNKNOWN = EpistemicStatus.UNKNOWN.value
_M = TypeVar("_M", bound=_Strict)


class ReplyError(UserError):
    """A reasoner's reply that does not validate; the message names the JSON path of the first error."""


def _fact_rules(schema: dict[str, Any]) -> None:
    """The fact conditions of `state.facts`, as JSON Schema (an allOf of if/then), added to FactModel's schema."""
    rules: list[dict[str, Any]] = [
        {
            "if": {"properties": {"status": {"const": _UNKNOWN}}},
            "then": {"properties": {"value": {"type": "null"}}},
            "else": {"properties": {"value": {"not": {"type": "null"}}}},
        },
        {
            "if": {"properties": {"status": {"enum": sorted(s.value for s in NEEDS_EVIDENCE)}}},
            "then": {"required": ["evidence"], "properties": {"evidence": {"minItems": 1}}},
        },
    ]
    for predicate, (want, binary) in KNOWN_PREDICATES.items():
        value: dict[str, Any] = {"type": [_JSON_TYPE[want], "null"]}
        if want is int:
            value |= {"minimum": MINIMUM.get(predicate, -MAX_INT), "maximum": MAX_INT}
        if predicate in CHOICES:
            value["enum"] = [*CHOICES[predicate], None]
        then: dict[str, Any] = {"properties": {"object": {"type": "string" if binary else "null"}, "value": value}}
        if binary:
            then["required"] = ["object"]
        if want is not bool:  # the default value (true) does not fit: a known status needs an explicit value
            then |= {"if": {"properties": {"status": {"not": {"const": _UNKNOWN}}}}, "then": {"required": ["value"]}}
        rules.append({"if": {"properties": {"predicate": {"const": predicate}}}, "then": then})
    schema["allOf"] = rules


class FactModel(_Strict):
    """One fact of a belief delta: f = (s, p, o, v, eta, c, E) without its step (the event's step is used).

    Ids and predicates are lowercase snake case; the known predicates (type, visible, holding, open, presses, in,
    on) have a fixed value type and arity, and the subject and object of a binary fact differ (a rule JSON Schema
    cannot state: the validator checks it). The value defaults to true, or to null when the status is unknown; it
    is null exactly when the status is unknown. Observed facts cite at least one evidence id.
    """

    model_config = ConfigDict(json_schema_extra=_fact_rules)

    subject: FactId
    predicate: FactId
    object: FactId | None = None
    value: FactValue = Field(default=True, description="defaults to true, or to null when status is unknown")
    status: L[STATUSES]  # type: ignore[valid-type]
    confidence: Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)] = 1.0
    evidence: Annotated[list[EvidenceId], Field(max_length=1000)] = Field(default_factory=list)

    @model_validator(mode="before")
    @classmethod
    def _unknown_value_is_null(cls, data: Any) -> Any:
        if isinstance(data, Mapping) and "value" not in data and data.get("status") == _UNKNOWN:
            return {**data, "value": None}
        return data

    @model_validator(mode="after")
    def _applicable(self) -> FactModel:
        self.to_report()
        return self

    def to_report(self) -> ReportedFact:
        """The reported fact (the belief's rules are checked here, by building it)."""
        fields = (self.subject, self.predicate, self.object, self.value, self.status, self.confidence)
        try:
            return ReportedFact(*fields, tuple(self.evidence))
        except BeliefError as exc:
            raise PydanticCustomError("fact_rule", "{message}", {"field": exc.field, "message": str(exc)}) from None


class DecisionModel(_Strict):
    """What the Task Manager returns at an event (harnesswam.decision/v1)."""

    format: L[DECISION_FORMAT] = DECISION_FORMAT
    outcome: L[tuple(o.value for o in Outcome)]  # type: ignore[valid-type]
    decision: L[tuple(d.value for d in DecisionKind)]  # type: ignore[valid-type]
    belief_delta: Annotated[list[FactModel], Field(max_length=MAX_FACTS)] = Field(default_factory=list)
    binding_delta: dict[VarName, EntityId | None] = Field(default_factory=dict)
    revise: bool = False
    reason: Text = ""

    def to_decision(self) -> Decision:
        facts = tuple(f.to_report() for f in self.belief_delta)
        return Decision(self.outcome, self.decision, facts, self.binding_delta, self.revise, self.reason)


class GoalVerdictModel(_Strict):
    """Whether the instruction's goal holds in the current views and belief (harnesswam.verdict/v1)."""

    format: L[VERDICT_FORMAT] = VERDICT_FORMAT
    satisfied: bool
    reason: Text = ""
    evidence: Annotated[list[EvidenceId], Field(max_length=1000)] = Field(
        default_factory=list
    )  # keyframes the verdict rests on

    def to_verdict(self) -> GoalVerdict:
        return GoalVerdict(self.satisfied, self.reason, tuple(self.evidence))


class InitialBeliefModel(_Strict):
    """The facts a reasoner reads off the first observation (harnesswam.initial_belief/v1).

    Typically one ``type`` fact per entity it sees (the compiler type-checks only typed entities), their
    attributes (colour, shape), places (``in``/``on``) and states (``open``), citing the first keyframe's id.
    """

    format: L[INITIAL_BELIEF_FORMAT] = INITIAL_BELIEF_FORMAT
    facts: Annotated[list[FactModel], Field(max_length=MAX_FACTS)]
    reason: Text = ""


def parse_decision(data: Any) -> Decision:
    """Validate a reasoner's decision reply (a JSON text or value); `ReplyError` names the first bad path."""
    return _validate(DecisionModel, data, "decision").to_decision()


def parse_verdict(data: Any) -> GoalVerdict:
    """Validate a reasoner's goal verdict (a JSON text or value)."""
    return _validate(GoalVerdictModel, data, "verdict").to_verdict()


def parse_initial_belief(data: Any) -> tuple[ReportedFact, ...]:
    """Validate a reasoner's initial belief (a JSON text or value): its facts, to stamp with the first step."""
    return tuple(f.to_report() for f in _validate(InitialBeliefModel, data, "initial belief").facts)


def _validate(model: type[_M], data: Any, what: str) -> _M:
    if isinstance(data, str | bytes):
        try:
            data = json.loads(data)
        except ValueError as exc:
            raise ReplyError(f"{what}: not JSON: {exc}") from None
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise ReplyError(f"{what}: {reply_error(exc)}") from None


def reply_error(exc: ValidationError) -> str:
    """The first error as 'path: message'; a broken fact rule names the fact's field (belief_delta[0].value)."""
    err = exc.errors(include_url=False)[0]
    path = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in err["loc"]).lstrip(".")
    if err["type"] == "fact_rule":
        field = err.get("ctx", {}).get("field")
        return f"{path}{'.' + field if field else ''}: {err['msg']}"
    if err["type"] == "string_pattern_mismatch" and err.get("ctx", {}).get("pattern") == _FACT_ID:
        return f"{path}: {_FACT_ID_WORDS} (got {err['input']!r:.60})"
    return first_error(exc)
