"""A scene fact f = (s, p, o, v, eta, c, E) and its rules: the one owner of what a fact may be.

`SceneFact` checks every rule when it is built (ids, the value type, arity and bounds of the known predicates,
value null exactly when the status is unknown, evidence for observed facts); `ReportedFact` is a fact as a
reasoner reports it, without its step, checked by building the SceneFact. The tables here (`KNOWN_PREDICATES`,
`MINIMUM`, `CHOICES`, `MAX_INT`, `MAX_TEXT`, `ID_PATTERN`, `NEEDS_EVIDENCE`) are what `manager.schema` derives the
published JSON-Schema conditions from. `state.belief` decides which facts become current.
"""

from __future__ import annotations

import enum
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

from harnesswam.errors import UserError
from harnesswam.skills.ontology import EntityType
from harnesswam.state._strict import check_keys

TYPE = "type"  # (entity, "type", None) -> entity type
VISIBLE = "visible"  # (entity, "visible", None) -> bool
HOLDING = "holding"  # (object, "holding", None) -> bool: the gripper holds the object
Value = bool | int | float | str | None  # the scene state shows bool/int/str; floats stay in the belief
# value type and arity (binary: has an object) of the predicates the scene state gives meaning to
KNOWN_PREDICATES: Mapping[str, tuple[type, bool]] = {
    TYPE: (str, False),
    VISIBLE: (bool, False),
    HOLDING: (bool, False),
    "open": (bool, False),
    "presses": (int, False),
    "in": (bool, True),
    "on": (bool, True),
}
MINIMUM: Mapping[str, int] = {"presses": 0}  # least value of the numeric known predicates
CHOICES: Mapping[str, tuple[str, ...]] = {TYPE: tuple(t.value for t in EntityType)}  # closed value sets
MAX_INT = 10**9  # |int value| at most this, and strings at most MAX_TEXT characters: what a scene state holds
MAX_TEXT = 200
ID_PATTERN = r"[a-z][a-z0-9_]{0,63}"  # entity ids and predicates: lowercase snake case
_ID = re.compile(ID_PATTERN)
REPORT_KEYS = ("subject", "predicate", "object", "value", "status", "confidence", "evidence")  # a ReportedFact


class BeliefError(UserError):
    """A malformed fact, delta or belief file; `field` names the fact field at fault, when there is one."""

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field


class EpistemicStatus(enum.StrEnum):
    """eta: how a fact is known."""

    OBSERVED = "observed"  # seen directly in the cited evidence
    INFERRED = "inferred"  # derived (from actions, other facts, memory), not seen
    UNKNOWN = "unknown"  # unresolved; the value is null


STATUSES = tuple(s.value for s in EpistemicStatus)
NEEDS_EVIDENCE = frozenset({EpistemicStatus.OBSERVED})  # statuses whose facts must cite an evidence id


class FactKey(NamedTuple):
    """(subject, predicate, object); object is None for unary predicates and attributes."""

    subject: str
    predicate: str
    object: str | None = None

    def __str__(self) -> str:
        args = self.subject if self.object is None else f"{self.subject}, {self.object}"
        return f"{self.predicate}({args})"


@dataclass(frozen=True)
class SceneFact:
    """One scene fact f = (s, p, o, v, eta, c, E) established at control step `step`."""

    subject: str
    predicate: str
    object: str | None
    value: Value  # bool/int/finite float/str; None exactly when status is unknown
    status: EpistemicStatus
    confidence: float  # in [0, 1]
    evidence: tuple[str, ...]  # ids of the keyframes (EvidenceStore) that support it; observed facts need one
    step: int  # control step at which the fact holds

    def __post_init__(self) -> None:
        for name in ("subject", "predicate"):
            if not isinstance(getattr(self, name), str) or not _ID.fullmatch(getattr(self, name)):
                raise BeliefError(f"fact {name} must be a lowercase snake-case id, got {getattr(self, name)!r}", name)
        where = f"fact {FactKey(self.subject, self.predicate, self.object if isinstance(self.object, str) else None)}"
        if self.object is not None and (not isinstance(self.object, str) or not _ID.fullmatch(self.object)):
            raise BeliefError(
                f"{where}: object must be a lowercase snake-case id or null, got {self.object!r}", "object"
            )
        try:
            object.__setattr__(self, "status", EpistemicStatus(self.status))
        except ValueError:
            raise BeliefError(f"{where}: status must be one of {list(STATUSES)}", "status") from None
        finite = type(self.value) is not float or math.isfinite(self.value)
        if self.value is not None and (type(self.value) not in (bool, int, float, str) or not finite):
            raise BeliefError(f"{where}: value must be a bool, int, finite float, string or null", "value")
        integral = type(self.value) is float and finite and self.value.is_integer()
        if integral and KNOWN_PREDICATES.get(self.predicate, (None,))[0] is int:
            object.__setattr__(self, "value", int(self.value))  # a JSON number without a fraction is an int
        too_big = type(self.value) is int and abs(self.value) > MAX_INT
        if too_big or (type(self.value) is str and len(self.value) > MAX_TEXT):
            raise BeliefError(
                f"{where}: value must be an int within +-{MAX_INT} or at most {MAX_TEXT} characters", "value"
            )
        if self.predicate in KNOWN_PREDICATES:
            want, binary = KNOWN_PREDICATES[self.predicate]
            if binary != (self.object is not None):
                raise BeliefError(
                    f"{where}: {self.predicate!r} {'needs an' if binary else 'takes no'} object", "object"
                )
            if binary and self.object == self.subject:
                raise BeliefError(f"{where}: an entity cannot be {self.predicate} itself", "object")
            if self.value is not None and type(self.value) is not want:
                raise BeliefError(f"{where}: value must be {want.__name__} or null, got {self.value!r}", "value")
            if self.predicate in CHOICES and self.value is not None and self.value not in CHOICES[self.predicate]:
                raise BeliefError(
                    f"{where}: value must be one of {list(CHOICES[self.predicate])}, got {self.value!r}", "value"
                )
            least = MINIMUM.get(self.predicate)
            if least is not None and self.value is not None and self.value < least:
                raise BeliefError(f"{where}: {self.predicate} must be >= {least}, got {self.value!r}", "value")
        if (self.value is None) != (self.status is EpistemicStatus.UNKNOWN):
            raise BeliefError(f"{where}: the value is null exactly when the status is unknown ({self.status})", "value")
        conf = self.confidence
        if isinstance(conf, bool) or not isinstance(conf, (int, float)) or not 0.0 <= conf <= 1.0:
            raise BeliefError(f"{where}: confidence must be a number in [0, 1], got {conf!r}", "confidence")
        object.__setattr__(self, "confidence", float(conf))
        if isinstance(self.evidence, str) or not isinstance(self.evidence, (list, tuple)):
            raise BeliefError(f"{where}: evidence must be a list of evidence ids, got {self.evidence!r}", "evidence")
        if not all(isinstance(e, str) and e for e in self.evidence):
            raise BeliefError(f"{where}: evidence ids must be non-empty strings, got {self.evidence!r}", "evidence")
        object.__setattr__(self, "evidence", tuple(dict.fromkeys(self.evidence)))
        if self.status in NEEDS_EVIDENCE and not self.evidence:
            raise BeliefError(f"{where}: an observed fact must cite at least one evidence id", "evidence")
        if type(self.step) is not int or self.step < 0:
            raise BeliefError(f"{where}: step must be a non-negative integer, got {self.step!r}", "step")

    @property
    def key(self) -> FactKey:
        return FactKey(self.subject, self.predicate, self.object)

    def to_json(self) -> dict[str, Any]:
        """The JSON object of this fact."""
        return {
            "subject": self.subject,
            "predicate": self.predicate,
            "object": self.object,
            "value": self.value,
            "status": self.status.value,
            "confidence": self.confidence,
            "evidence": list(self.evidence),
            "step": self.step,
        }

    @classmethod
    def from_json(cls, data: Any) -> SceneFact:
        """Read a fact object; unknown or missing keys raise `BeliefError`."""
        keys = ("subject", "predicate", "object", "value", "status", "confidence", "evidence", "step")
        check_keys(data, keys, "fact", BeliefError)
        return cls(**{k: data[k] for k in keys})

    @classmethod
    def from_report(cls, data: ReportedFact | Mapping[str, Any], step: int) -> SceneFact:
        """A fact from a reasoner's report (a `ReportedFact`, or its JSON object) stamped with `step`."""
        return (data if isinstance(data, ReportedFact) else ReportedFact.from_json(data)).at(step)


@dataclass(frozen=True)
class ReportedFact:
    """A fact as a reasoner reports it (one item of a decision's belief delta): a `SceneFact` without its step.

    Built only if it is applicable: the same rules as `SceneFact` hold (checked by building one), so applying it
    to a belief at any step never raises. In JSON ``object`` defaults to null, ``confidence`` to 1, ``evidence``
    to none, and ``value`` to true, or to null when the status is unknown (a value given with status unknown is
    an error, not dropped).
    """

    subject: str
    predicate: str
    object: str | None
    value: Value
    status: EpistemicStatus
    confidence: float = 1.0
    evidence: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        fact = self.at(0)
        for name in ("value", "status", "confidence", "evidence"):  # normalized as SceneFact stores them
            object.__setattr__(self, name, getattr(fact, name))

    def at(self, step: int) -> SceneFact:
        """The scene fact this report asserts at control step `step`."""
        fields = (self.subject, self.predicate, self.object, self.value, self.status, self.confidence)
        return SceneFact(*fields, self.evidence, step)

    def to_json(self) -> dict[str, Any]:
        """The JSON object of this report (every key present)."""
        data = self.at(0).to_json()
        del data["step"]
        return data

    @classmethod
    def from_json(cls, data: Any) -> ReportedFact:
        """Read a reported fact object: subject, predicate and status required; see the class doc for defaults."""
        if not isinstance(data, Mapping):
            raise BeliefError(f"a reported fact must be an object, got {type(data).__name__}")
        unknown = [k for k in data if k not in REPORT_KEYS]
        if unknown or "subject" not in data or "predicate" not in data or "status" not in data:
            raise BeliefError(f"reported fact {dict(data)!r}: needs subject, predicate, status; unknown keys {unknown}")
        status = data["status"]
        value = data.get("value", None if status == EpistemicStatus.UNKNOWN.value else True)
        evidence = data.get("evidence", ())
        evidence = tuple(evidence) if isinstance(evidence, list) else evidence
        confidence = data.get("confidence", 1.0)
        return cls(data["subject"], data["predicate"], data.get("object"), value, status, confidence, evidence)
