"""A percept as observed scene facts citing one keyframe: what was seen, and nothing about what was not.

Per seen object: its type, ``visible``, and its place: ``holding`` when in the gripper, else ``in``/``on`` the
table, container or drawer with the suite's relation for that place's kind (`skills.ontology.relation_for`: on the
table and the plate, in the bowl, the bin and the drawers); an object seen on the floor is stated not on the table.
Per labelled entity (`EntityLabel`, a perceiver that names entities otherwise than by their ids): its type, its
``name`` and ``image_x``; places are then typed by the labels. Per seen container, drawer and the button: type and
``visible``; per drawer whose state could be told (its handle
seen, not hidden behind the arm), ``open``.
A seen object not in the gripper is stated not held. Hidden contents (a closed drawer, the bin from the agent
view) are not stated either way: not seen is not seen false (`state.belief` keeps what was seen before).
"""

from __future__ import annotations

from harnesswam.manager.perception.types import FLOOR, GRIPPER, IMAGE_X, NAME, Percept
from harnesswam.skills.ontology import EntityType, relation_for
from harnesswam.state.facts import HOLDING, TYPE, VISIBLE, EpistemicStatus, ReportedFact

TABLE = "table"
CONTAINER_KINDS = {"plate": EntityType.PLATE, "bowl": EntityType.BOWL, "bin": EntityType.BIN}
DRAWER_SUFFIX = "_drawer"
SEEN = 0.05  # a drawer whose handle template scored below this was not seen: its state is not stated


def place_type(place: str, percept: Percept | None = None) -> EntityType:
    """The entity type of a place: the type the percept's labels give it, else by the tabletop suite's ids (the
    table, a container named by its kind, a drawer)."""
    labelled = percept.type_of(place) if percept is not None else None
    if labelled is not None:
        return EntityType(labelled)
    if place == TABLE:
        return EntityType.TABLE
    if place in CONTAINER_KINDS:
        return CONTAINER_KINDS[place]
    if place.endswith(DRAWER_SUFFIX):
        return EntityType.DRAWER
    raise ValueError(f"not a place of the tabletop suite: {place!r}")


def percept_facts(percept: Percept, keyframe: str) -> tuple[ReportedFact, ...]:
    """The observed facts of `percept`, each citing `keyframe` with the perceiver's confidence."""
    if not isinstance(keyframe, str) or not keyframe:
        raise ValueError(f"percept_facts needs the keyframe id the observation was stored under, got {keyframe!r}")
    ev = (keyframe,)

    def fact(subject: str, predicate: str, obj: str | None, value: object, confidence: float) -> ReportedFact:
        conf = min(1.0, max(0.0, float(confidence)))
        return ReportedFact(subject, predicate, obj, value, EpistemicStatus.OBSERVED, conf, ev)

    out: list[ReportedFact] = [fact(TABLE, TYPE, None, EntityType.TABLE.value, 1.0)]
    for label in percept.labels:
        out += [
            fact(label.id, TYPE, None, EntityType(label.type).value, 1.0),
            fact(label.id, NAME, None, label.name, 1.0),
        ]
        if label.image_x is not None:
            out.append(fact(label.id, IMAGE_X, None, round(min(1.0, max(0.0, float(label.image_x))), 4), 1.0))
    labelled = {label.id for label in percept.labels}
    for c in percept.containers:
        out += [
            fact(c.id, TYPE, None, place_type(c.id, percept).value, c.confidence),
            fact(c.id, VISIBLE, None, True, c.confidence),
        ]
    for d in percept.drawers:
        out += [fact(d.id, TYPE, None, place_type(d.id, percept).value, 1.0), fact(d.id, VISIBLE, None, True, 1.0)]
        if d.open is not None and d.confidence >= SEEN:  # a handle hidden behind the arm says nothing
            out.append(fact(d.id, "open", None, d.open, d.confidence))
    if percept.button_visible:
        out += [fact("button", TYPE, None, EntityType.BUTTON.value, 1.0), fact("button", VISIBLE, None, True, 1.0)]
    for o in percept.objects:
        if o.id not in labelled:
            out.append(fact(o.id, TYPE, None, EntityType.OBJECT.value, o.confidence))
        out.append(fact(o.id, VISIBLE, None, True, o.confidence))
        if o.location == GRIPPER:
            out.append(fact(o.id, HOLDING, None, True, max(o.confidence, percept.holding_confidence)))
            continue
        if percept.holding != o.id:
            out.append(fact(o.id, HOLDING, None, False, percept.holding_confidence))
        if o.location == FLOOR:
            out.append(fact(o.id, "on", TABLE, False, o.confidence))
            continue
        relation = relation_for(place_type(o.location, percept))
        if relation is not None:
            out.append(fact(o.id, relation, o.location, True, o.confidence))
    return tuple(out)
