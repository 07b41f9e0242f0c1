"""LIBERO's ORACLE perception: a `Percept` read from simulator truth, labelled as such wherever it is used.

No RGB perception of LIBERO's scenes exists in the project, so on the CPU the Task Manager's embedded reasoner sees a
LIBERO episode through `LiberoOraclePerceiver(privileged)`: every scene entity where LIBERO's own predicates put it,
with confidence 1. It reads, at the current step only:

- what the gripper holds (`LiberoPrivileged.held`: both finger pads in contact with the object);
- each movable object's place: in the gripper; else the first container or drawer whose region LIBERO's ``in``
  predicate puts it in, or the plate (or basket, ...) its ``on`` predicate puts it on; else the table. Its
  position is its body origin;
- each drawer's state (a cabinet's drawer region, the microwave) by LIBERO's ``open`` / ``close`` predicates
  (neither: mid-motion);
- a label per entity (`EntityLabel`): its type, its name (`scene.CATEGORY_NAMES`), and where it is across the agent
  view, its position projected through the agent-view camera (0 the image's left, 1 its right).

The Task Manager's reasoner over it is named `ORACLE_PERCEPTION_REASONER` in every call record, and every episode
result that used it carries `ORACLE_PERCEPTION_LABEL`: its figures bound what a real perception would reach with
the same reasoner, and are never presented as RGB perception. Only the env side can build it (it needs the
episode's `LiberoPrivileged`); nothing in `manager/` can obtain that handle.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from harnesswam.envs.libero.env import LiberoPrivileged
from harnesswam.envs.libero.scene import Entity
from harnesswam.manager.perception.types import GRIPPER, EntityLabel, Percept, SeenContainer, SeenDrawer, SeenObject
from harnesswam.skills.ontology import EntityType

if TYPE_CHECKING:
    from harnesswam.types import Observation

ORACLE_PERCEPTION_LABEL = "oracle-perception"
ORACLE_PERCEPTION_REASONER = "embedded+oracle-perception"  # `CallDetails.reasoner` of every call it serves
KNOWN_PIXELS = 10_000  # SeenObject.pixels: nominal, the privileged reader knows each object fully
CAMERA = "agentview"
TABLE = "table"
_PLACES = (EntityType.BOWL, EntityType.PLATE, EntityType.BIN, EntityType.DRAWER)
_DRAWER_REGIONS = ("_top_region", "_middle_region", "_bottom_region")


class LiberoOraclePerceiver:
    """A `Perceiver` (obs -> Percept) reading LIBERO's simulator state, not the pixels (module docstring)."""

    def __init__(self, privileged: LiberoPrivileged) -> None:
        if not isinstance(privileged, LiberoPrivileged):
            raise TypeError(
                f"LiberoOraclePerceiver needs the episode's LiberoPrivileged (make_libero(...).privileged), got "
                f"{type(privileged).__name__}"
            )
        self._p = privileged
        self._mj: Any = __import__("mujoco")

    def __call__(self, obs: Observation) -> Percept:
        """The true scene at `obs.step`, which must be the simulator's current step (truth is only ever current)."""
        step = getattr(obs, "step", None)
        if step != self._p.step_index:
            raise ValueError(
                f"the oracle perception reads the simulator's current state (step {self._p.step_index}); it cannot "
                f"perceive an observation of step {step!r}"
            )
        entities = self._p.scene.entities
        held = self._p.held()
        places = [e for e in entities.values() if e.type in _PLACES]
        objects, containers, drawers, labels = [], [], [], []
        for e in entities.values():
            position = self._position(e)
            labels.append(EntityLabel(e.id, e.type.value, e.name, self._image_x(position)))
            if e.type is EntityType.OBJECT:
                where = GRIPPER if held == e.id else self._place(e, places)
                xyz = tuple(float(v) for v in position)
                objects.append(SeenObject(e.id, where, 1.0, (KNOWN_PIXELS, KNOWN_PIXELS), xyz))  # type: ignore[arg-type]
            elif e.type is EntityType.DRAWER:
                state = self._drawer_state(e)
                opening = 1.0 if state else 0.0 if state is False else 0.5
                drawers.append(SeenDrawer(e.id, opening, state, 1.0))
            elif e.type in _PLACES:
                containers.append(SeenContainer(e.id, (float(position[0]), float(position[1])), 1.0))
        return Percept(
            step=self._p.step_index,
            objects=tuple(objects),
            containers=tuple(containers),
            drawers=tuple(drawers),
            holding=held,
            holding_confidence=1.0,
            button_visible=False,
            labels=tuple(labels),
        )

    # -- truth ---------------------------------------------------------------------------------------------------

    def _place(self, obj: Entity, places: list[Entity]) -> str:
        """The container, drawer or surface LIBERO's predicates put the object at, else the table."""
        for place in places:
            literal = ("in", obj.bddl, place.region) if place.region else ("on", obj.bddl, place.bddl)
            if place.bddl != obj.bddl and self._p.predicate(literal):
                return place.id
        return TABLE

    def _drawer_state(self, drawer: Entity) -> bool | None:
        """Open, closed, or None between the two, by LIBERO's predicates on the drawer region or the fixture."""
        region = drawer.region or ""
        arg = region if region.endswith(_DRAWER_REGIONS) else drawer.bddl
        if self._p.predicate(("open", arg)):
            return True
        if self._p.predicate(("close", arg)):
            return False
        return None

    def _md(self) -> tuple[Any, Any]:
        sim = self._p.sim.sim
        return sim.model._model, sim.data._data

    def _position(self, e: Entity) -> np.ndarray:
        """The world position of an entity: its root body, or for a drawer its region's site."""
        m, d = self._md()
        mj = self._mj
        if e.type is EntityType.DRAWER and e.region:
            sid = mj.mj_name2id(m, mj.mjtObj.mjOBJ_SITE, e.region)
            if sid >= 0:
                return d.site_xpos[sid].copy()
        env = self._p.sim.env.env
        holder = env.objects_dict.get(e.bddl) or env.fixtures_dict[e.bddl]
        body = mj.mj_name2id(m, mj.mjtObj.mjOBJ_BODY, holder.root_body)
        return d.xpos[body].copy()

    def _image_x(self, position: np.ndarray) -> float | None:
        """Where a world point is across the agent view (upright image: 0 left, 1 right), None behind the camera."""
        m, d = self._md()
        cam = self._mj.mj_name2id(m, self._mj.mjtObj.mjOBJ_CAMERA, CAMERA)
        rot = d.cam_xmat[cam].reshape(3, 3)
        local = rot.T @ (position - d.cam_xpos[cam])  # camera frame: x right, y up, looking along -z
        if local[2] >= -1e-6:
            return None
        half = math.tan(math.radians(float(m.cam_fovy[cam])) / 2)
        return float(np.clip(0.5 + 0.5 * (local[0] / -local[2]) / half, 0.0, 1.0))
