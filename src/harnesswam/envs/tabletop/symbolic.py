"""SymbolicState from simulator truth: where each object is, drawer openings, button presses, what is held.

Locations come from geometry: an object held by an active grasp weld is in the "gripper"; one whose centre lies
in a drawer's interior box (in the drawer's moving frame) is in that drawer; one within a container's footprint
and below its rim (plus an object size) is in/on that container; one below the table top is on the "floor";
anything else (on the table, on the cabinet, on another object) is on the "table".
"""

from __future__ import annotations

from typing import Any

import numpy as np

from harnesswam.envs.tabletop import scene as S
from harnesswam.envs.tabletop.spec import DRAWERS, SceneSpec, SymbolicState


class SymbolicReader:
    """Reads a `SymbolicState` from one (model, data) of a scene built from `spec`."""

    def __init__(self, model: Any, data: Any, spec: SceneSpec) -> None:
        self._model, self._data, self._spec = model, data, spec
        self._obj_body = {o.id: model.body(o.id).id for o in spec.objects}
        self._drawer_body = {d: model.body(d).id for d in DRAWERS}
        self._drawer_qadr = {d: model.joint(f"{d}_slide").qposadr[0] for d in DRAWERS}
        self._weld = {t: model.equality(f"grasp_{t}").id for t in [*self._obj_body, *DRAWERS]}
        self._finger_qadr = [model.joint(f"{f}_slide").qposadr[0] for f in ("finger_left", "finger_right")]
        self._button_qadr = model.joint("button_slide").qposadr[0] if spec.button else None

    def holding(self) -> str | None:
        """The object attached to the hand by an active grasp weld, if any."""
        for oid in self._obj_body:
            if self._data.eq_active[self._weld[oid]]:
                return oid
        return None

    def held_drawer(self) -> str | None:
        """The drawer whose handle the hand is gripping, if any."""
        for d in DRAWERS:
            if self._data.eq_active[self._weld[d]]:
                return d
        return None

    def gripper_opening(self) -> float:
        """u in [0, 1]: mean finger travel over its maximum."""
        q = self._data.qpos[self._finger_qadr]
        return float(np.clip(np.mean(q) / S.FINGER_TRAVEL, 0.0, 1.0))

    def drawer_opening(self, drawer: str) -> float:
        """Fraction open in [0, 1]."""
        return float(np.clip(self._data.qpos[self._drawer_qadr[drawer]] / S.DRAWER_TRAVEL, 0.0, 1.0))

    def button_depth(self) -> float:
        """How far the button cap is pushed in, as a fraction of its travel (0 when there is no button)."""
        if self._button_qadr is None:
            return 0.0
        return float(np.clip(-self._data.qpos[self._button_qadr] / S.BUTTON_TRAVEL, 0.0, 1.0))

    def location(self, oid: str, held: str | None) -> str:
        """Symbolic location of object `oid` (see the module docstring)."""
        if oid == held:
            return "gripper"
        p = self._data.xpos[self._obj_body[oid]]
        for d in DRAWERS:
            if self._in_drawer(p, d):
                return d
        for c in self._spec.containers:
            if self._in_container(p, c.id, c.kind):
                return c.id
        if p[2] < -0.02:
            return "floor"
        return "table"

    def _in_drawer(self, p: np.ndarray, drawer: str) -> bool:
        b = self._drawer_body[drawer]
        local = self._data.xmat[b].reshape(3, 3).T @ (p - self._data.xpos[b])
        return bool(
            abs(local[0]) <= S.DRAWER_INNER_HALF_X
            and 0.0 <= local[1] <= S.DRAWER_INNER_DEPTH
            and 0.0 <= local[2] <= S.DRAWER_WALL_H + S.OBJECT_HALF
        )

    def _in_container(self, p: np.ndarray, cid: str, kind: str) -> bool:
        c = self._data.xpos[self._model.body(cid).id]
        dx, dy = p[0] - c[0], p[1] - c[1]
        half = S.container_inner_half(kind)
        inside_xy = (dx * dx + dy * dy <= half * half) if kind != "bin" else (abs(dx) <= half and abs(dy) <= half)
        top = S.container_rim_z(kind) + 2 * S.OBJECT_HALF + 0.01
        return bool(inside_xy and 0.0 <= p[2] - c[2] <= top)

    def read(self, step: int, presses: int) -> SymbolicState:
        """The symbolic state now; `presses` is the env's press counter."""
        held = self.holding()
        return SymbolicState(
            step=step,
            object_pos={o: tuple(float(v) for v in self._data.xpos[b]) for o, b in self._obj_body.items()},
            location={o: self.location(o, held) for o in self._obj_body},
            drawer_opening={d: self.drawer_opening(d) for d in DRAWERS},
            button_presses=presses,
            holding=held,
            gripper_opening=self.gripper_opening(),
        )
