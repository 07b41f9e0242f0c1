"""The scripted LIBERO skill executor: an ORACLE controller standing in for a learned WAM in LIBERO.

It is not a learned policy. Built on the episode's `LiberoPrivileged` handle, it reads simulator truth (the
collision boxes of the objects, region sites, the gripper site) to script its motions, with the limits a learned
WAM has behind the `wam.base.WAM` protocol, as the tabletop executor does:

- it understands only the canonical prompts of its capability profile (`CapabilityProfile.scripted_libero`),
  parsed over the scene's entity ids (`scene.LiberoScene`); any other prompt gets phase "unknown_prompt" and
  actions that hold the pose;
- it acts only through LIBERO's OSC_POSE actions; a grasp holds only if the fingers physically close on the object,
  so a precondition false in the world (placing while holding nothing) fails the way a policy fails;
- it fails at seeded rates (`FailureConfig`, the tabletop executor's): a missed grasp closes the fingers 6 cm
  above the object, a drop opens the gripper half-way through the transit, a stall holds the arm still. A close
  grasps and carries nothing, so only a stall is drawn for it (as in the tabletop executor).

Skills: pick (top-down; hollow objects by the rim), place in / on (an open cabinet drawer: on its bottom panel, in
the gap its front wall and the handles above leave), close a cabinet drawer (a push on its handle with the closed
fingers until LIBERO's own `close` predicate holds; a blocked drawer never gets there and the skill fails on its
effect; one already shut is pressed against its stop, which LIBERO reads as closed), go home (holds still).

Control: a P+I Cartesian loop on the grip site (notes/libero.md: a pure P command stalls 1-2 cm short against
joint friction), straight segments at most 2.5 cm per step, the gripper pointing down and yawed so the fingers close
across the object's shorter side. `infer` returns `DEFAULT_HORIZON` actions computed from the pose at the chunk's
start. `status` is an oracle too (demos and tests only).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from harnesswam.envs.libero.env import LiberoPrivileged
from harnesswam.envs.tabletop.executor.scripted import FailureConfig, SkillStatus
from harnesswam.skills.capabilities import CapabilityProfile
from harnesswam.skills.ontology import EntityType
from harnesswam.types import ActionChunk, Observation

DEFAULT_HORIZON = 5  # actions per chunk (0.25 s at 20 Hz)
STALL_STEPS = 20
KP, KI, I_MAX = 8.0, 1.0, 0.3  # per-chunk gains of the P+I loop (action units per metre; a chunk moves ~0.25 a m)
KR = 0.4  # rotation gain (action units per radian)
VMAX = 0.5  # at most 0.025 m per step
MISSED_GRASP_OFFSET = 0.06
HOLLOW = ("mug", "bowl")  # BDDL categories grasped by the rim: wider than the 8 cm finger opening, or hollow
RIM_DEPTH = 0.018  # m below the rim where the fingers pinch its wall (notes/libero.md)
PUSH_PITCH = np.pi / 4  # close: fingers down and 45 deg into the push (notes/libero.md: a level push hit link 6)
PUSH_STANDOFF = 0.05  # m in front of the drawer's handle where the push starts
PUSH_CLEARANCE = 0.08  # m above the handle at which the hand comes over to the push's start
PUSH_OVERTRAVEL = 0.02  # m the push aims past the closed position (the joint's stop ends the travel)
PUSH_PRESS_STEPS = 10  # steps the hand keeps pressing once LIBERO reads the drawer closed


@dataclass(frozen=True)
class Segment:
    """Move the grip site to `pos` with rotation `rot` (or hold, `pos` None, for `hold` steps), gripper `grip`."""

    pos: np.ndarray | None
    rot: np.ndarray | None
    grip: float
    tol: float = 0.01
    max_steps: int = 150
    hold: int = 0
    until: Callable[[], bool] | None = None  # ends the segment early when true (a push that reached its stop)


def _rotvec(R: np.ndarray) -> np.ndarray:
    """The axis-angle vector of a rotation matrix."""
    angle = float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))
    if angle < 1e-9:
        return np.zeros(3)
    axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if np.linalg.norm(axis) < 1e-9:  # angle ~ pi: the axis from the diagonal
        axis = np.sqrt(np.clip((np.diag(R) + 1.0) / 2.0, 0.0, None))
    return axis / np.linalg.norm(axis) * angle


def _nearest_yaw(yaw: float, rot: np.ndarray) -> float:
    """`yaw` or `yaw` + pi, whichever is nearer the gripper's yaw now (the fingers are symmetric): the smaller
    rotation keeps joint 7 inside its +-2.9 rad range (notes/libero.md; a turn past it never converges)."""
    now = float(np.arctan2(rot[1, 0], rot[0, 0]))
    return min((yaw + k * np.pi for k in (-2, -1, 0, 1, 2)), key=lambda y: abs(np.angle(np.exp(1j * (y - now)))))


def _reach(lo: np.ndarray, hi: np.ndarray, direction: np.ndarray) -> float:
    """How far the box (lo, hi) reaches along the unit `direction`."""
    return float((lo + hi) / 2 @ direction + (hi - lo) / 2 @ np.abs(direction))


def _pushing(direction: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """The closed fingers pointing down and `PUSH_PITCH` into the horizontal push `direction`, the hand's wide side
    across the push; of the two finger signs, the one nearer the gripper's rotation `rot` now (joint 7's range)."""
    ahead = direction / np.linalg.norm(direction)
    z = np.sin(PUSH_PITCH) * ahead + np.cos(PUSH_PITCH) * np.array([0.0, 0.0, -1.0])
    side = np.cross(np.array([0.0, 0.0, 1.0]), ahead)
    options = []
    for x in (side, -side):
        R = np.column_stack([x, np.cross(z, x), z])
        options.append((float(np.linalg.norm(_rotvec(R @ rot.T))), R))
    return min(options, key=lambda t: t[0])[1]


def _down(yaw: float) -> np.ndarray:
    """The gripper pointing down, yawed by `yaw` about the vertical."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ np.diag([1.0, -1.0, -1.0])


class _World:
    """Geometry read from the simulator through the privileged handle."""

    def __init__(self, privileged: LiberoPrivileged) -> None:
        self.p = privileged
        self.mj = __import__("mujoco")

    @property
    def _md(self) -> tuple[Any, Any]:
        sim = self.p.sim.sim
        return sim.model._model, sim.data._data

    def grip_pose(self) -> tuple[np.ndarray, np.ndarray]:
        m, d = self._md
        sid = self.mj.mj_name2id(m, self.mj.mjtObj.mjOBJ_SITE, "gripper0_grip_site")
        return d.site_xpos[sid].copy(), d.site_xmat[sid].reshape(3, 3).copy()

    def _subtree(self, bddl_name: str) -> tuple[int, set[int]]:
        m, _ = self._md
        e = self.p.sim.env.env
        holder = e.objects_dict.get(bddl_name) or e.fixtures_dict[bddl_name]
        root = self.mj.mj_name2id(m, self.mj.mjtObj.mjOBJ_BODY, holder.root_body)
        bodies = {b for b in range(m.nbody) if self._under(m, b, root)}
        return root, bodies

    @staticmethod
    def _under(m: Any, body: int, root: int) -> bool:
        while body > 0:
            if body == root:
                return True
            body = m.body_parentid[body]
        return False

    def _geoms(self, bodies: set[int]) -> list[int]:
        m, _ = self._md
        return [g for g in range(m.ngeom)
                if m.geom_bodyid[g] in bodies and (m.geom_contype[g] or m.geom_conaffinity[g])]  # fmt: skip

    def box(self, bddl_name: str, frame: np.ndarray | None = None, origin: np.ndarray | None = None):
        """The axis-aligned box (lo, hi) of an object's collision geoms, in the world or in `frame` at `origin`."""
        m, d = self._md
        _, bodies = self._subtree(bddl_name)
        Rf = np.eye(3) if frame is None else frame
        o = np.zeros(3) if origin is None else origin
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        for g in self._geoms(bodies):
            Rg = d.geom_xmat[g].reshape(3, 3)
            center = Rf.T @ (d.geom_xpos[g] + Rg @ m.geom_aabb[g][:3] - o)
            ext = np.abs(Rf.T @ Rg) @ m.geom_aabb[g][3:]
            lo, hi = np.minimum(lo, center - ext), np.maximum(hi, center + ext)
        return lo, hi

    def grasp_yaw(self, bddl_name: str) -> float:
        """The yaw that closes the fingers (the gripper's x axis) across the object's shorter horizontal side."""
        _, d = self._md
        root, _ = self._subtree(bddl_name)
        Rb, pb = d.xmat[root].reshape(3, 3), d.xpos[root]
        lo, hi = self.box(bddl_name, Rb, pb)
        size = hi - lo
        sides = [(size[i], Rb[:, i]) for i in range(3) if abs(Rb[2, i]) < 0.7] or [(1.0, np.array([1.0, 0, 0]))]
        short = min(sides, key=lambda t: t[0])[1]
        yaw = float(np.arctan2(short[1], short[0]))
        return (yaw + np.pi / 2) % np.pi - np.pi / 2

    def origin(self, bddl_name: str) -> np.ndarray:
        """The world position of the object's root body."""
        _, d = self._md
        root, _ = self._subtree(bddl_name)
        return d.xpos[root].copy()

    def centre_grasp(self, bddl_name: str) -> tuple[np.ndarray, float]:
        """The box centre, at 60 % of the height (at most 4 cm below the top), fingers across the shorter side."""
        lo, hi = self.box(bddl_name)
        c = (lo + hi) / 2
        return np.array([c[0], c[1], max(lo[2] + 0.6 * (hi[2] - lo[2]), hi[2] - 0.04)]), self.grasp_yaw(bddl_name)

    def rim_grasp(self, bddl_name: str) -> tuple[np.ndarray, float]:
        """A pinch of the rim wall of a hollow object (mug, bowl) on the side facing the robot's base and away from
        a handle, `RIM_DEPTH` below the rim, the fingers closing radially across the wall."""
        m, d = self._md
        root, _ = self._subtree(bddl_name)
        lo, hi = self.box(bddl_name)
        centre = d.xpos[root][:2].copy()  # the cup's axis: the body origin (the box leans toward a handle)
        handle = (lo[:2] + hi[:2]) / 2 - centre
        base = d.xpos[self.mj.mj_name2id(m, self.mj.mjtObj.mjOBJ_BODY, "robot0_base")][:2] - centre
        best, score = None, -np.inf
        for u in (np.array([1.0, 0.0]), np.array([-1.0, 0.0]), np.array([0.0, 1.0]), np.array([0.0, -1.0])):
            s = float(u @ base) / (np.linalg.norm(base) + 1e-9) - (2.0 if float(u @ handle) > 0.01 else 0.0)
            if s > score:
                best, score = u, s
        reach = float(np.max(np.abs(np.where(best > 0, hi[:2] - centre, lo[:2] - centre)) * np.abs(best)))
        radius = reach - 0.006  # the wall's middle, a few mm inside the box's edge
        xy = centre + best * radius
        yaw = float(np.arctan2(best[1], best[0]))
        return np.array([xy[0], xy[1], hi[2] - RIM_DEPTH]), (yaw + np.pi / 2) % np.pi - np.pi / 2

    def site(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        m, d = self._md
        sid = self.mj.mj_name2id(m, self.mj.mjtObj.mjOBJ_SITE, name)
        return d.site_xpos[sid].copy(), m.site_size[sid].copy()

    def bottom(self, bddl_name: str) -> float:
        return float(self.box(bddl_name)[0][2])

    def _geom_box(self, g: int) -> tuple[np.ndarray, np.ndarray]:
        m, d = self._md
        Rg = d.geom_xmat[g].reshape(3, 3)
        centre, ext = d.geom_xpos[g] + Rg @ m.geom_aabb[g][:3], np.abs(Rg) @ m.geom_aabb[g][3:]
        return centre - ext, centre + ext

    def _site_body(self, region: str) -> int:
        m, _ = self._md
        sid = self.mj.mj_name2id(m, self.mj.mjtObj.mjOBJ_SITE, region)
        return int(m.site_bodyid[sid]) if sid >= 0 else -1

    def slide(self, region: str) -> _Slide | None:
        """The drawer a region site rides on (its body's slide joint, from the cabinet's MJCF), or None."""
        m, body = self._md[0], self._site_body(region)
        first = m.body_jntadr[body] if body >= 0 else 0
        joints = [j for j in range(first, first + (m.body_jntnum[body] if body >= 0 else 0))
                  if m.jnt_type[j] == self.mj.mjtJoint.mjJNT_SLIDE]  # fmt: skip
        if not joints:
            return None
        lo, hi = (float(x) for x in m.jnt_range[joints[0]])
        closed = hi if abs(hi) < abs(lo) else lo  # the end of the travel nearer the modelled rest (0) is shut
        return _Slide(self, body, joints[0], int(m.jnt_qposadr[joints[0]]), closed, np.sign(closed - (lo + hi) / 2))

    def drawer_opening(self, region: str, slide: _Slide) -> np.ndarray:
        """Where to put an object in an open drawer: the region site's centre, moved toward the drawer's front to
        the middle of the gap between the drawer's front wall and what stands out of the cabinet above it (the
        handles of the drawers above, 3 cm proud of its face) when that gap ends short of the centre. Measured on
        LIBERO-10 task 3: the gap is 9.6-10 cm, a bowl 10.7 cm, so on most init states the descent ends on a rim
        and the opened fingers let the bowl drop the last few centimetres into the drawer."""
        m, d = self._md
        shut = slide.axis()
        centre, size = self.site(region)
        sid = self.mj.mj_name2id(m, self.mj.mjtObj.mjOBJ_SITE, region)
        front = float(centre @ shut) - float(np.abs(d.site_xmat[sid].reshape(3, 3).T @ shut) @ size)
        cabinet = int(m.body_parentid[slide.body])
        others = [b for b in range(m.nbody) if b == cabinet or (m.body_parentid[b] == cabinet and b != slide.body)]
        face = min(-_reach(lo, hi, -shut) for b in others for lo, hi in self.body_boxes(b))
        s = min(float(centre @ shut), (front + face) / 2)
        return centre + shut * (s - float(centre @ shut))

    def body_boxes(self, body: int) -> list[tuple[np.ndarray, np.ndarray]]:
        """The world boxes of one body's collision geoms."""
        return [self._geom_box(g) for g in self._geoms({body})]

    def floor_under(self, region: str) -> float | None:
        """The top of the highest collision geom of the region's body that lies under the region site's centre
        and below it (a drawer's bottom panel), or None."""
        centre, _ = self.site(region)
        tops = [float(hi[2]) for lo, hi in self.body_boxes(self._site_body(region))
                if np.all(lo[:2] <= centre[:2]) and np.all(centre[:2] <= hi[:2]) and hi[2] < centre[2]]  # fmt: skip
        return max(tops) if tops else None


@dataclass(frozen=True)
class _Slide:
    """A drawer's slide joint: where its qpos is, which end of its range is shut, which way shuts it."""

    world: _World
    body: int
    joint: int
    qadr: int
    closed: float  # qpos at the shut end of the range
    sign: float  # +1 when shutting raises qpos

    @property
    def q(self) -> float:
        return float(self.world._md[1].qpos[self.qadr])

    def axis(self) -> np.ndarray:
        """The world direction the drawer moves as it shuts."""
        return self.sign * self.world._md[1].xaxis[self.joint].copy()

    def handle(self) -> np.ndarray:
        """The middle of the drawer's outermost face (its handle's front), where a push shuts it."""
        out = -self.axis()
        lo, hi = max(self.world.body_boxes(self.body), key=lambda box: _reach(*box, out))
        return (lo + hi) / 2 + out * float((hi - lo) / 2 @ np.abs(out))


class LiberoScriptedExecutor:
    """Oracle scripted skills in LIBERO behind the WAM protocol (see the module docstring)."""

    def __init__(
        self,
        privileged: LiberoPrivileged,
        profile: CapabilityProfile | None = None,
        failures: FailureConfig | None = None,
        seed: int = 0,
        horizon: int = DEFAULT_HORIZON,
    ) -> None:
        if not isinstance(privileged, LiberoPrivileged):
            raise TypeError(f"the scripted LIBERO executor needs the episode's LiberoPrivileged, got {privileged!r}")
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        self._p, self._world = privileged, _World(privileged)
        self.profile = profile or CapabilityProfile.scripted_libero()
        self.failures = failures or FailureConfig()
        self.horizon = horizon
        self._rng = np.random.default_rng(seed)
        self._skill: Iterator[Segment] | None = None
        self._segment: Segment | None = None
        self._seg_steps = 0
        self._integral = np.zeros(3)
        self._phase, self._failure, self._steps, self._injected = "idle", None, 0, False
        self._check: Any = None
        self._grip = -1.0

    @property
    def metadata(self) -> dict[str, Any]:
        return {"name": "scripted-libero", "oracle": True, "action_space": "libero-osc-pose-7",
                "horizon": self.horizon, "profile": self.profile.name}  # fmt: skip

    @property
    def status(self) -> SkillStatus:
        """Oracle status of the current skill (demos and tests only)."""
        return SkillStatus(self._phase, self._failure, self._steps, self._injected)

    # ----- the protocol -----------------------------------------------------------------------------------
    def reset(self, prompt: str) -> None:
        """Start the skill `prompt` names (canonical prompts of the profile only)."""
        self._steps, self._failure, self._injected, self._seg_steps = 0, None, False, 0
        self._integral[:] = 0.0
        self._segment, self._check = None, None
        parsed = self.profile.parse_prompt(prompt, self._p.scene.entities)
        if parsed is None:
            self._phase, self._skill = "unknown_prompt", None
            return
        op, args = parsed
        injected = self.failures.draw(op, self._rng)
        self._injected = injected is not None
        self._phase = "running"
        self._skill = self._script(op, args, injected)

    def infer(self, obs: Observation) -> ActionChunk:
        """`horizon` copies of the action the loop computes from the pose now (one command per chunk)."""
        a = self._next_action()
        self._steps += self.horizon
        self._seg_steps += self.horizon
        return ActionChunk(np.repeat(a[None, :], self.horizon, axis=0), {"phase": self._phase})

    # ----- control ----------------------------------------------------------------------------------------
    def _hold_action(self) -> np.ndarray:
        return np.array([0, 0, 0, 0, 0, 0, self._grip], dtype=np.float64)

    def _advance_segment(self) -> Segment | None:
        try:
            self._segment = next(self._skill) if self._skill is not None else None
        except StopIteration:
            self._segment = None
        self._seg_steps, self._integral[:] = 0, 0.0
        if self._segment is None and self._phase == "running":
            ok = self._check() if self._check is not None else True
            self._phase = "done" if ok else "failed"
            if not ok:
                self._failure = self._failure or ("injected" if self._injected else "effect")
        return self._segment

    def _next_action(self) -> np.ndarray:
        if self._phase != "running":
            return self._hold_action()
        seg = self._segment or self._advance_segment()
        while seg is not None:
            if seg.pos is None:
                if self._seg_steps < seg.hold:
                    self._grip = seg.grip
                    return self._hold_action()
            else:
                pos, rot = self._world.grip_pose()
                dp = seg.pos - pos
                rv = _rotvec(seg.rot @ rot.T) if seg.rot is not None else np.zeros(3)
                moving = np.linalg.norm(dp) >= seg.tol or np.linalg.norm(rv) >= 0.05
                if moving and self._seg_steps < seg.max_steps and not (seg.until is not None and seg.until()):
                    self._integral = np.clip(self._integral + dp, -I_MAX, I_MAX)
                    self._grip = seg.grip
                    a = np.zeros(7)
                    a[:3] = np.clip(KP * dp + KI * self._integral, -VMAX, VMAX)
                    a[3:6] = np.clip(KR * rv, -0.5, 0.5)
                    a[6] = seg.grip
                    return a
            seg = self._advance_segment()
        return self._hold_action()

    # ----- the skills -------------------------------------------------------------------------------------
    def _bddl(self, entity: str) -> str:
        return self._p.scene.entities[entity].bddl

    def _script(self, op: str, args: dict[str, str], injected: str | None) -> Iterator[Segment]:
        if injected == "stall":
            self._failure = "stall"
            self._check = lambda: False
            yield Segment(None, None, self._grip, hold=STALL_STEPS)
            return
        if op == "pick":
            yield from self._pick(self._bddl(args["object"]), injected == "missed_grasp")
        elif op == "place":
            yield from self._place(args["object"], args["target"], injected == "drop")
        elif op == "close":
            yield from self._close(args["target"])
        elif op == "go_home":
            self._check = lambda: True
            yield Segment(None, None, -1.0, hold=10)

    def _pick(self, name: str, missed: bool) -> Iterator[Segment]:
        w = self._world
        start = w.bottom(name)
        self._check = lambda: w.bottom(name) > start + 0.03
        if missed:
            self._failure = "missed_grasp"
        hollow = any(word in self._p.sim.problem.objects.get(name, "") for word in HOLLOW)
        grasp = w.rim_grasp if hollow else w.centre_grasp
        point, yaw = grasp(name)
        R = _down(_nearest_yaw(yaw, w.grip_pose()[1]))
        yield Segment(point + np.array([0.0, 0.0, 0.08]), R, -1.0)
        point, _ = grasp(name)  # read again: the object may have settled
        yield Segment(point + np.array([0.0, 0.0, MISSED_GRASP_OFFSET if missed else 0.0]), R, -1.0, tol=0.006)
        top = w.box(name)[1][2]
        yield Segment(None, None, 1.0, hold=12)
        yield Segment(np.array([point[0], point[1], top + 0.15]), R, 1.0, max_steps=80)

    def _held_offset(self, name: str) -> np.ndarray:
        """Where the grip site is relative to the held object's origin, in the horizontal plane: placing puts the
        object (its body origin, what LIBERO's predicates read), not the fingers, over the target (a mug is held by
        its rim)."""
        offset = self._world.grip_pose()[0] - self._world.origin(name)
        offset[2] = 0.0
        return offset

    def _place(self, obj: str, target: str, drop: bool) -> Iterator[Segment]:
        w, scene = self._world, self._p.scene
        name, entity = self._bddl(obj), scene.entities[target]
        if entity.region is not None:
            literal = ("in", name, entity.region)
            centre, size = w.site(entity.region)
            floor = centre[2] + size[2]  # a container's region site sits on its floor
            slide = w.slide(entity.region)
            if slide is not None:  # a cabinet drawer: its site fills the drawer's box
                floor = w.floor_under(entity.region) or floor
                centre = w.drawer_opening(entity.region, slide)
        else:
            literal = ("on", name, entity.bddl)
            _, hi_t = w.box(entity.bddl)
            centre, floor = w.origin(entity.bddl), hi_t[2]
        self._check = lambda: self._p.predicate(literal)
        if drop:
            self._failure = "drop"
        lo, hi = w.box(name)
        height = hi[2] - lo[2]
        _, R = w.grip_pose()
        above = np.array([centre[0], centre[1], floor + height + 0.10])
        if drop:
            here, _ = w.grip_pose()
            yield Segment((here + above) / 2, R, 1.0)
            yield Segment(None, None, -1.0, hold=10)
            return
        yield Segment(above + self._held_offset(name), R, 1.0)
        grip_to_bottom = w.grip_pose()[0][2] - w.bottom(name)
        low = np.array([centre[0], centre[1], floor + grip_to_bottom + 0.02]) + self._held_offset(name)
        yield Segment(low, R, 1.0, max_steps=60)
        yield Segment(None, None, -1.0, hold=10)
        here, _ = w.grip_pose()
        yield Segment(here + np.array([0.0, 0.0, 0.12]), R, -1.0, max_steps=60)

    def _close(self, target: str) -> Iterator[Segment]:
        """Push a cabinet drawer shut by its handle with the closed fingers (pitched into the push), press it
        against its stop until LIBERO's own `close` predicate holds, then back off. A drawer that is blocked does
        not reach its stop and the effect check fails; one already shut is pushed against its stop."""
        w, entity = self._world, self._p.scene.entities[target]
        slide = w.slide(entity.region) if entity.type is EntityType.DRAWER and entity.region else None
        if slide is None:
            # not a drawer: no push makes sense; a hinged door (the microwave's) has no scripted motion yet
            self._failure = "precondition" if entity.type is not EntityType.DRAWER else "unsupported"
            self._check = lambda: False
            yield Segment(None, None, self._grip, hold=DEFAULT_HORIZON)
            return
        literal = ("close", entity.region)
        self._check = lambda: self._p.predicate(literal)
        shut = slide.axis()
        handle = slide.handle()
        R = _pushing(shut, w.grip_pose()[1])
        start = handle - shut * PUSH_STANDOFF
        yield Segment(start + np.array([0.0, 0.0, PUSH_CLEARANCE]), R, 1.0)
        yield Segment(start, R, 1.0, max_steps=60)
        travel = abs(slide.closed - slide.q)
        end = handle + shut * (travel + PUSH_OVERTRAVEL)
        yield Segment(end, R, 1.0, tol=0.005, max_steps=120, until=lambda: self._p.predicate(literal))
        yield Segment(None, None, 1.0, hold=PUSH_PRESS_STEPS)
        here, _ = w.grip_pose()
        yield Segment(here - shut * PUSH_STANDOFF + np.array([0.0, 0.0, PUSH_CLEARANCE]), R, 1.0, max_steps=60)
