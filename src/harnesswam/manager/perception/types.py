"""What RGB perception reports about one observation: the records the embedded reasoner reads.

A `Perceiver` turns an `Observation` (two RGB views, q, u) into a `Percept` using only those and published
calibration (the appearance catalogue, the fixed agent camera, the arm's kinematic model, the fixed furniture).
It never reads simulator state. `Percept.facts(keyframe)` states the percept as observed scene facts citing the
keyframe the observation was stored under, each with the perceiver's confidence.

Entity ids are the suite's: objects ``<color>_<shape>`` (e.g. ``red_cube``), containers by kind (``plate``,
``bowl``, ``bin``), drawers ``top_drawer`` / ``middle_drawer`` / ``bottom_drawer``, ``button``, ``table``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

if TYPE_CHECKING:
    from harnesswam.state.facts import ReportedFact
    from harnesswam.types import Observation

GRIPPER = "gripper"  # SeenObject.location of a held object
FLOOR = "floor"  # SeenObject.location of an object seen below the table top
NAME = "name"  # the fact (entity, "name", None) -> the words a labelling perceiver reads the entity as
IMAGE_X = "image_x"  # the fact (entity, "image_x", None) -> its place across the agent view, 0 (left) .. 1 (right)


@dataclass(frozen=True)
class SeenObject:
    """One catalogue object seen in at least one view."""

    id: str  # "<color>_<shape>"
    location: str  # "table" | a container id | a drawer id | GRIPPER | FLOOR
    confidence: float  # in [0, 1]
    pixels: tuple[int, int]  # its pixel count in the (agent, wrist) views
    position: tuple[float, float, float] | None = None  # estimated world position (m), when it could be located


@dataclass(frozen=True)
class SeenContainer:
    """A plate, bowl or bin seen on the table."""

    id: str  # its kind: "plate" | "bowl" | "bin"
    position: tuple[float, float]  # estimated table position (m)
    confidence: float


@dataclass(frozen=True)
class SeenDrawer:
    """One drawer of the cabinet."""

    id: str
    opening: float  # estimated fraction open in [0, 1]
    open: bool | None  # None while it is between closed and open (mid-motion) or cannot be told
    confidence: float


@dataclass(frozen=True)
class EntityLabel:
    """What a perceiver that names entities otherwise than by their ids says about one (LIBERO's oracle
    perception: ``porcelain_mug`` is a "white mug"): its type, its name, and its place across the agent view."""

    id: str
    type: str  # an `skills.ontology.EntityType` value
    name: str  # the words it is read as ("white mug", "left plate" is told by image_x)
    image_x: float | None = None  # its place across the agent view: 0 the image's left edge, 1 its right


@dataclass(frozen=True)
class Percept:
    """Everything perceived in one observation (see the module docstring)."""

    step: int
    objects: tuple[SeenObject, ...]
    containers: tuple[SeenContainer, ...]
    drawers: tuple[SeenDrawer, ...]
    holding: str | None  # the object id in the gripper, None when it holds nothing
    holding_confidence: float
    button_visible: bool
    labels: tuple[EntityLabel, ...] = ()  # entity types and names, for scenes whose ids are not their kinds

    def type_of(self, entity_id: str) -> str | None:
        """The type a label gives the entity, if any (else the suite's id conventions apply)."""
        return next((lab.type for lab in self.labels if lab.id == entity_id), None)

    def object(self, object_id: str) -> SeenObject | None:
        """The seen object with this id, if it was seen."""
        return next((o for o in self.objects if o.id == object_id), None)

    def drawer(self, drawer_id: str) -> SeenDrawer | None:
        """The drawer with this id, if it was seen."""
        return next((d for d in self.drawers if d.id == drawer_id), None)

    def facts(self, keyframe: str) -> tuple[ReportedFact, ...]:
        """The percept as observed facts citing `keyframe` (types, visibility, places, drawer states, holding)."""
        from harnesswam.manager.perception.facts import percept_facts  # the perception package owns the mapping

        return percept_facts(self, keyframe)


@runtime_checkable
class Perceiver(Protocol):
    """RGB perception: an observation in, a percept out; nothing else is read."""

    def __call__(self, obs: Observation) -> Percept: ...
