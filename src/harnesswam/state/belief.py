"""The scene belief B_k: evidence-grounded facts f = (s, p, o, v, eta, c, E) (paper eq. scene_fact).

Facts are keyed by (subject, predicate, object). `SceneBelief.update` decides whether a submitted fact becomes
current by these rules, in order (`Admission` names each result):

1. No current fact for the key: accepted.
2. An `unknown` fact never erases a known value: it is accepted only over another unknown fact
   (`REJECTED_UNKNOWN`). To retract a value on purpose, call `invalidate`.
3. A fact older (smaller step) than the current one is stale (`REJECTED_STALE`): the newer one stays.
4. An `inferred` fact never overrides an `observed` fact of the same step, nor one with the same value
   (`REJECTED_WEAKER`); an inference from a *newer* step does override an older observation (the drawer seen open
   at step 10 is inferred closed after a close skill at step 50).
5. Otherwise accepted: an observation supersedes an inference of equal or older step, and of two contradictory
   observations the newer one (a later step, or the later call at the same step) stays.

On acceptance the old fact moves to the key's history. When the accepted fact repeats the current value with the
same status, the evidence ids are merged, so `explain` lists every keyframe that supports the value.

Not observed is not observed false: `mark_unobservable` records ``visible = false`` for an entity and leaves every
other fact about it untouched. Location is exclusive: an object is at one place at a time, where a place is
``in(x, c)``, ``on(x, s)`` or ``holding(x)``, and the single arm holds one object. Accepting a true place fact
therefore submits, for each other current true place fact it excludes, an inferred ``false`` with the same step
and evidence, under the same rules (so it never overrides an observation of the same step).

The scene state the compiler checks plans against is derived from a belief by `skills.scene.SceneState.from_belief`
(`state.task.TaskState.scene` calls it).
"""

from __future__ import annotations

import enum
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from harnesswam.state._strict import as_list, check_keys
from harnesswam.state.facts import (
    HOLDING,
    VISIBLE,
    BeliefError,
    EpistemicStatus,
    FactKey,
    SceneFact,
    Value,
)

FORMAT = "harnesswam.belief/v1"
LOCATIONS = frozenset({"in", "on"})  # (object, "in"|"on", container) -> bool


class Admission(enum.StrEnum):
    """What `SceneBelief.update` did with a submitted fact."""

    ACCEPTED = "accepted"  # it is now the current fact for its key
    REJECTED_STALE = "rejected_stale"  # older than the current fact
    REJECTED_WEAKER = "rejected_weaker"  # an inference against an observation it may not override
    REJECTED_UNKNOWN = "rejected_unknown"  # an unknown fact against a known value


@dataclass(frozen=True)
class Rejection:
    """A submitted fact that did not become current, and why."""

    fact: SceneFact
    outcome: Admission


@dataclass(frozen=True)
class BeliefDelta:
    """A belief update from one observation event: facts to submit, entities not seen (see `mark_unobservable`)."""

    facts: tuple[SceneFact, ...] = ()
    unseen: tuple[str, ...] = ()  # entities the observation did not show: only their visibility changes
    step: int = 0  # step of the observation (for the visible=false facts)
    evidence: tuple[str, ...] = ()  # keyframes of the observation (for the visible=false facts)
    confidence: float = 1.0  # confidence of the visible=false facts

    def to_json(self) -> dict[str, Any]:
        """The JSON object of this delta."""
        return {
            "facts": [f.to_json() for f in self.facts],
            "unseen": list(self.unseen),
            "step": self.step,
            "evidence": list(self.evidence),
            "confidence": self.confidence,
        }

    @classmethod
    def from_reports(
        cls, facts: Iterable[Any], step: int, unseen: Iterable[str] = (), evidence: Iterable[str] = ()
    ) -> BeliefDelta:
        """A delta from reported facts (see `SceneFact.from_report`) observed at `step`."""
        return cls(tuple(SceneFact.from_report(f, step) for f in facts), tuple(unseen), step, tuple(evidence))

    @classmethod
    def from_json(cls, data: Any) -> BeliefDelta:
        """Read a delta object."""
        _check_keys(data, ("facts", "unseen", "step", "evidence", "confidence"), "belief delta")
        return cls(
            tuple(SceneFact.from_json(f) for f in _list(data["facts"], "belief delta: facts")),
            tuple(_list(data["unseen"], "belief delta: unseen")),
            data["step"],
            tuple(_list(data["evidence"], "belief delta: evidence")),
            data["confidence"],
        )


@dataclass
class SceneBelief:
    """B_k: the current fact per key, the history of replaced facts and the rejected submissions."""

    _facts: dict[FactKey, SceneFact] = field(default_factory=dict)  # in order of acceptance (oldest first)
    _history: dict[FactKey, list[SceneFact]] = field(default_factory=dict)  # replaced facts, oldest first
    _rejected: list[Rejection] = field(default_factory=list)  # in order of submission

    # -- updates ------------------------------------------------------------------------------------------------

    def update(self, fact: SceneFact) -> Admission:
        """Submit one fact; the module docstring gives the precedence rules."""
        if not isinstance(fact, SceneFact):
            raise BeliefError(f"expected a SceneFact, got {fact!r}")
        outcome = self._admit(fact)
        if outcome is Admission.ACCEPTED and fact.value is True:
            for excluded in self._excluded_by(fact):
                self._admit(excluded)
        return outcome

    def apply(self, delta: BeliefDelta) -> tuple[Admission, ...]:
        """Apply one observation's delta: visibility of unseen entities first, then each fact in order."""
        for entity in delta.unseen:
            self.mark_unobservable(entity, delta.step, delta.evidence, delta.confidence)
        return tuple(self.update(f) for f in delta.facts)

    def mark_unobservable(
        self, entity: str, step: int, evidence: Iterable[str] = (), confidence: float = 1.0
    ) -> Admission:
        """Record that `entity` is not visible at `step`; every other fact about it stays as it was."""
        evidence = tuple(evidence)
        status = EpistemicStatus.OBSERVED if evidence else EpistemicStatus.INFERRED
        return self.update(SceneFact(entity, VISIBLE, None, False, status, confidence, evidence, step))

    def invalidate(self, key: FactKey | tuple[str, str, str | None], step: int, evidence: Iterable[str] = ()) -> None:
        """Deliberately retract a value (e.g. after the object was dropped): the key becomes unknown."""
        key = FactKey(*key)
        cur = self._facts.get(key)
        if cur is not None and step < cur.step:
            raise BeliefError(f"cannot invalidate {key} at step {step}: its current fact is from step {cur.step}")
        self._replace(SceneFact(*key, None, EpistemicStatus.UNKNOWN, 0.0, tuple(evidence), step))

    def _admit(self, fact: SceneFact) -> Admission:
        cur = self._facts.get(fact.key)
        outcome = _decide(fact, cur)
        if outcome is not Admission.ACCEPTED:
            self._rejected.append(Rejection(fact, outcome))
            return outcome
        if cur is not None and cur.value == fact.value and cur.status is fact.status and fact.value is not None:
            merged = tuple(dict.fromkeys(cur.evidence + fact.evidence))
            fact = SceneFact(*fact.key, fact.value, fact.status, fact.confidence, merged, fact.step)
        self._replace(fact)
        return outcome

    def _replace(self, fact: SceneFact) -> None:
        cur = self._facts.pop(fact.key, None)
        if cur is not None:
            self._history.setdefault(fact.key, []).append(cur)
        self._facts[fact.key] = fact

    def _excluded_by(self, fact: SceneFact) -> list[SceneFact]:
        """Inferred-false facts for the current true place facts that `fact` (a true place fact) excludes."""
        if fact.predicate not in LOCATIONS and fact.predicate != HOLDING:
            return []
        out = []
        for other in list(self._facts.values()):
            if other.key == fact.key or other.value is not True:
                continue
            same_object_place = other.subject == fact.subject and _is_place(other.key)
            other_held = fact.predicate == HOLDING and other.predicate == HOLDING
            if same_object_place or other_held:
                out.append(
                    SceneFact(*other.key, False, EpistemicStatus.INFERRED, fact.confidence, fact.evidence, fact.step)
                )
        return out

    # -- queries ------------------------------------------------------------------------------------------------

    def get(self, subject: str, predicate: str, object: str | None = None) -> SceneFact | None:
        """The current fact for this key, or None."""
        return self._facts.get(FactKey(subject, predicate, object))

    def value(self, subject: str, predicate: str, object: str | None = None) -> Value:
        """The current value for this key; None when there is no fact or it is unknown."""
        fact = self.get(subject, predicate, object)
        return None if fact is None else fact.value

    def facts(self) -> tuple[SceneFact, ...]:
        """All current facts, sorted by key."""
        return tuple(self._facts[k] for k in sorted(self._facts, key=_sort_key))

    def accepted_facts(self) -> tuple[SceneFact, ...]:
        """All current facts in the order they were accepted (oldest first)."""
        return tuple(self._facts.values())

    def query(
        self,
        subject: str | None = None,
        predicate: str | None = None,
        object: str | None = None,
    ) -> tuple[SceneFact, ...]:
        """Current facts matching every given field (None matches anything), sorted by key."""
        return tuple(
            f
            for f in self.facts()
            if (subject is None or f.subject == subject)
            and (predicate is None or f.predicate == predicate)
            and (object is None or f.object == object)
        )

    def about(self, entity: str) -> tuple[SceneFact, ...]:
        """Current facts with this entity as subject or object, sorted by key."""
        return tuple(f for f in self.facts() if entity in (f.subject, f.object))

    def entities(self) -> tuple[str, ...]:
        """Every entity that is the subject or object of a current fact, sorted."""
        return tuple(sorted({k.subject for k in self._facts} | {k.object for k in self._facts if k.object}))

    def history(self, key: FactKey | tuple[str, str, str | None]) -> tuple[SceneFact, ...]:
        """Facts that were current for this key and were replaced, oldest first."""
        return tuple(self._history.get(FactKey(*key), ()))

    def rejected(self, key: FactKey | tuple[str, str, str | None] | None = None) -> tuple[Rejection, ...]:
        """Submitted facts that did not become current (for one key, or all), in submission order."""
        return tuple(r for r in self._rejected if key is None or r.fact.key == FactKey(*key))

    def explain(self, key: FactKey | tuple[str, str, str | None]) -> tuple[str, ...]:
        """The evidence ids supporting the current fact for this key; `BeliefError` if there is none."""
        fact = self._facts.get(FactKey(*key))
        if fact is None:
            raise BeliefError(f"no fact for {FactKey(*key)}")
        return fact.evidence

    def __len__(self) -> int:
        return len(self._facts)

    def copy(self) -> SceneBelief:
        """An independent copy (facts are immutable and shared)."""
        history = {k: list(v) for k, v in self._history.items()}
        return SceneBelief(dict(self._facts), history, list(self._rejected))

    # -- JSON ---------------------------------------------------------------------------------------------------

    def to_json(self) -> dict[str, Any]:
        """The lossless JSON form (`harnesswam.belief/v1`)."""
        return {
            "format": FORMAT,
            "facts": [f.to_json() for f in self._facts.values()],
            "history": [
                {"key": list(k), "facts": [f.to_json() for f in hist]}
                for k, hist in sorted(self._history.items(), key=lambda kv: _sort_key(kv[0]))
            ],
            "rejected": [{"fact": r.fact.to_json(), "outcome": r.outcome.value} for r in self._rejected],
        }

    @classmethod
    def from_json(cls, data: Any) -> SceneBelief:
        """Rebuild a belief written by `to_json`."""
        _check_keys(data, ("format", "facts", "history", "rejected"), "belief")
        if data["format"] != FORMAT:
            raise BeliefError(f"belief: format must be {FORMAT!r}, got {data['format']!r}")
        belief = cls()
        for f in _list(data["facts"], "belief: facts"):
            fact = SceneFact.from_json(f)
            if fact.key in belief._facts:
                raise BeliefError(f"belief: two current facts for {fact.key}")
            belief._facts[fact.key] = fact
        for entry in _list(data["history"], "belief: history"):
            _check_keys(entry, ("key", "facts"), "belief: history entry")
            key = FactKey(*_list(entry["key"], "belief: history key"))
            belief._history[key] = [SceneFact.from_json(f) for f in _list(entry["facts"], "belief: history")]
        for entry in _list(data["rejected"], "belief: rejected"):
            _check_keys(entry, ("fact", "outcome"), "belief: rejected entry")
            try:
                outcome = Admission(entry["outcome"])
            except ValueError:
                raise BeliefError(f"belief: unknown rejection outcome {entry['outcome']!r}") from None
            belief._rejected.append(Rejection(SceneFact.from_json(entry["fact"]), outcome))
        return belief


def _decide(new: SceneFact, cur: SceneFact | None) -> Admission:
    """The precedence rules of the module docstring."""
    if cur is None:
        return Admission.ACCEPTED
    if new.status is EpistemicStatus.UNKNOWN and cur.status is not EpistemicStatus.UNKNOWN:
        return Admission.REJECTED_UNKNOWN
    if new.step < cur.step:
        return Admission.REJECTED_STALE
    if (
        new.status is EpistemicStatus.INFERRED
        and cur.status is EpistemicStatus.OBSERVED
        and (new.step == cur.step or new.value == cur.value)
    ):
        return Admission.REJECTED_WEAKER
    return Admission.ACCEPTED


def _is_place(key: FactKey) -> bool:
    return key.predicate in LOCATIONS or key.predicate == HOLDING


def _sort_key(key: FactKey) -> tuple[str, str, str]:
    return key.subject, key.predicate, key.object or ""


def _check_keys(data: Any, keys: tuple[str, ...], where: str) -> None:
    check_keys(data, keys, where, BeliefError)


def _list(value: Any, where: str) -> list[Any]:
    return as_list(value, where, BeliefError)
