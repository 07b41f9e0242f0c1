"""The scene state (`harnesswam.scene/v1`) a plan is checked against: entities, relations, holding, bindings.

State values are bool / int / str, or null meaning *unknown*. Allowed state keys: ``open`` (drawers),
``presses`` (buttons), ``visible`` (any entity). ``holding: null`` means the gripper is empty. A relation
``in``/``on`` is what is believed true; an object with no relation has an unknown location.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from pydantic import ValidationError

from harnesswam.errors import UserError
from harnesswam.skills.jsonio import read_json
from harnesswam.skills.ontology import EntityType, relation_for
from harnesswam.skills.schema import SCENE_FORMAT, SceneModel, first_error
from harnesswam.state.belief import LOCATIONS, SceneBelief
from harnesswam.state.facts import HOLDING, TYPE, SceneFact

StateValue = bool | int | str | None
STATE_KEYS: Mapping[str, frozenset[EntityType] | None] = MappingProxyType(
    {"open": frozenset({EntityType.DRAWER}), "presses": frozenset({EntityType.BUTTON}), "visible": None}
)
_STATE_TYPES: Mapping[str, type] = MappingProxyType({"open": bool, "presses": int, "visible": bool})


@dataclass(frozen=True)
class Entity:
    """One scene entity."""

    id: str
    type: EntityType
    state: Mapping[str, StateValue] = field(default_factory=dict)
    attributes: Mapping[str, StateValue] = field(default_factory=dict)

    @property
    def name(self) -> str:
        """Display name: the id with underscores as spaces."""
        return self.id.replace("_", " ")


@dataclass(frozen=True)
class Relation:
    """``predicate(subject, object)`` believed true; predicate is "in" or "on"."""

    predicate: str
    subject: str
    object: str


@dataclass(frozen=True)
class SceneState:
    """What the compiler checks a plan against."""

    entities: Mapping[str, Entity]
    relations: tuple[Relation, ...] = ()
    holding: str | None = None  # the object in the gripper; None: the gripper is empty
    bindings: Mapping[str, str | None] = field(default_factory=dict)  # variable -> entity (None: unbound)

    def entity(self, entity_id: str) -> Entity | None:
        return self.entities.get(entity_id)

    def of_type(self, entity_type: EntityType) -> tuple[str, ...]:
        return tuple(e.id for e in self.entities.values() if e.type is entity_type)

    def bound(self) -> dict[str, str]:
        """Bindings that name an entity."""
        return {k: v for k, v in self.bindings.items() if v is not None}

    def to_json(self) -> dict[str, Any]:
        return {
            "format": SCENE_FORMAT,
            "entities": {
                e.id: {"type": e.type.value, "state": dict(e.state), "attributes": dict(e.attributes)}
                for e in self.entities.values()
            },
            "relations": [{"predicate": r.predicate, "subject": r.subject, "object": r.object} for r in self.relations],
            "holding": self.holding,
            "bindings": dict(self.bindings),
        }

    @classmethod
    def from_json(cls, data: Any, source: str = "scene") -> SceneState:
        """Validate a scene document; every error is a UserError naming the path."""
        try:
            model = SceneModel.model_validate(data)
        except ValidationError as exc:
            raise UserError(f"{source}: {first_error(exc)}") from None
        entities = {}
        for eid, em in model.entities.items():
            etype = EntityType(em.type)
            for key, value in em.state.items():
                _check_state(source, eid, etype, key, value)
            entities[eid] = Entity(eid, etype, MappingProxyType(dict(em.state)), MappingProxyType(dict(em.attributes)))
        relations, located = [], {}
        for i, rm in enumerate(model.relations):
            for part in ("subject", "object"):
                if getattr(rm, part) not in entities:
                    raise UserError(f"{source}: relations[{i}].{part}: unknown entity {getattr(rm, part)!r}")
            _check_relation(source, i, rm.predicate, entities[rm.subject], entities[rm.object])
            if rm.subject in located:
                raise UserError(f"{source}: relations[{i}]: {rm.subject!r} is already {located[rm.subject]}")
            located[rm.subject] = f"{rm.predicate} {rm.object!r}"
            relations.append(Relation(rm.predicate, rm.subject, rm.object))
        if model.holding is not None and model.holding in located:
            raise UserError(f"{source}: holding: {model.holding!r} is held but also {located[model.holding]}")
        if model.holding is not None and (
            model.holding not in entities or entities[model.holding].type is not EntityType.OBJECT
        ):
            raise UserError(f"{source}: holding: {model.holding!r} is not an object of the scene")
        for var, ent in model.bindings.items():
            if ent is not None and ent not in entities:
                raise UserError(f"{source}: bindings.{var}: unknown entity {ent!r}")
        return cls(MappingProxyType(entities), tuple(relations), model.holding, MappingProxyType(dict(model.bindings)))

    @classmethod
    def from_belief(cls, belief: SceneBelief, bindings: Mapping[str, str | None] | None = None) -> SceneState:
        """The scene state of a belief: what the belief holds that a scene can say; the rest stays in the belief.

        Entities: those with a known ``type`` fact, sorted. ``state``: ``visible`` when
        known, and the state keys of its type (``open`` for drawers, ``presses`` for buttons), null when unknown.
        ``attributes``: its other unary facts with a bool, int or str value (color, shape, ...; floats stay in the
        belief). ``relations``: per object, its latest accepted true ``in``/``on`` fact, when the place is a
        typed entity that takes that relation (`relation_for`), sorted; ``holding``: the object whose latest
        accepted true place fact is ``holding``, else null. ``bindings``: as given, sorted by variable, except those
        naming an entity the scene does not have (the compiler then sees the variable unbound). The result
        is always a scene `from_json` accepts (its JSON round-trips), whatever facts the belief was given.
        """
        typed = {e: EntityType(t) for e in belief.entities() if isinstance(t := belief.value(e, TYPE), str)}
        entities: dict[str, Entity] = {}
        for eid, etype in typed.items():
            state: dict[str, StateValue] = {k: None for k, types_ in STATE_KEYS.items() if types_ and etype in types_}
            attributes: dict[str, StateValue] = {}
            for fact in belief.query(subject=eid):
                if fact.object is not None or fact.predicate in (TYPE, HOLDING):
                    continue
                if fact.predicate in STATE_KEYS:
                    if fact.predicate in state or STATE_KEYS[fact.predicate] is None:
                        state[fact.predicate] = fact.value
                elif type(fact.value) in (bool, int, str):  # facts keep to the format's bounds (state.facts)
                    attributes[fact.predicate] = fact.value
            state = dict(sorted(state.items()))
            entities[eid] = Entity(eid, etype, MappingProxyType(state), MappingProxyType(attributes))
        place: dict[str, SceneFact] = {}  # object -> its latest accepted true place fact
        for f in belief.accepted_facts():
            if f.value is True and (f.predicate in LOCATIONS or f.predicate == HOLDING) and f.subject in typed:
                place.pop(f.subject, None)
                place[f.subject] = f
        relations, held = [], None
        for subject, f in place.items():
            if typed[subject] is not EntityType.OBJECT:
                continue
            if f.predicate == HOLDING:
                held = subject
            elif f.object in typed and relation_for(typed[f.object]) == f.predicate:
                relations.append(Relation(f.predicate, subject, f.object))
        relations.sort(key=lambda r: (r.predicate, r.subject, r.object))
        ordered = {v: e for v, e in sorted((bindings or {}).items()) if e is None or e in entities}
        return cls(MappingProxyType(entities), tuple(relations), held, MappingProxyType(ordered))

    @classmethod
    def load(cls, path: str | Path) -> SceneState:
        """Read a scene file."""
        return cls.from_json(read_json(path, "scene"), source=str(path))


def _check_state(source: str, eid: str, etype: EntityType, key: str, value: StateValue) -> None:
    where = f"{source}: entities.{eid}.state.{key}"
    if key not in STATE_KEYS:
        raise UserError(f"{where}: unknown state key; allowed: {sorted(STATE_KEYS)}")
    allowed = STATE_KEYS[key]
    if allowed is not None and etype not in allowed:
        raise UserError(f"{where}: a {etype.value} has no {key!r} state")
    want = _STATE_TYPES[key]
    if value is not None and (type(value) is not want or (key == "presses" and value < 0)):
        raise UserError(f"{where}: must be {'a count >= 0' if want is int else want.__name__} or null, got {value!r}")


def _check_relation(source: str, i: int, predicate: str, subject: Entity, obj: Entity) -> None:
    if subject.type is not EntityType.OBJECT:
        raise UserError(f"{source}: relations[{i}]: only objects are in or on something, not {subject.id!r}")
    if subject.id == obj.id:
        raise UserError(f"{source}: relations[{i}]: {subject.id!r} cannot be {predicate} itself")
    if relation_for(obj.type) != predicate:
        raise UserError(
            f"{source}: relations[{i}]: a {obj.type.value} takes {relation_for(obj.type)!r}, not {predicate!r}"
        )
