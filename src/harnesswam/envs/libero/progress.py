"""An ORACLE progress signal for LIBERO: p_t and c_t read from simulator state, not estimated from the views.

It stands in for the learned progress estimator F_phi where none is trained on LIBERO (its virtualenv has no
torch), behind the same `progress.base.ProgressModel` protocol, so the fast loop and the `MilestoneDetector` run
unchanged. It reads privileged state, so it is an oracle: every result that uses it must carry
`ORACLE_PROGRESS_LABEL` (`LiberoOracleProgress.label`), and it takes only the episode's `LiberoPrivileged` handle
(TypeError for anything else), which the env side passes in; the Task Manager never sees it.

The prompt is read as the scripted executor reads it (`CapabilityProfile.scripted_libero().parse_prompt` over the
scene's entity ids; ``open the {target}`` and ``close the {target}`` by op name when the profile has no such
primitive). An unknown prompt, or an open / close of something without a joint, gives p = c = 0 at every step, so
the detector reports a stall. The references are taken at `reset`; each `push` reads the state now:

- pick X: p = 0.6 x the grip site's approach to X's collision box (1 - distance / distance at reset), + 0.2 while
  X is held, + 0.2 x X's lift over its bottom at reset (0..3 cm) while held; c = X held and its bottom >= 3 cm
  above its height at reset.
- place X rel T: p = 0.6 x X's horizontal approach to the target (its body origin to the region site's centre, or
  to T's origin) + 0.2 x its descent onto the target (its bottom's height over the region's floor or T's top,
  against that at reset; without it the descent onto a plate showed no gain for 80 steps and stalled) until
  LIBERO's predicate of the placement holds (``in X region`` for a target with a region, else
  ``on X T``; the executor's), then 0.9 while X is still held, 1.0 once released; c = the predicate holds and
  nothing is held.
- close T / open T: p = the fraction of the articulation's travel from its position at reset to the near end of
  LIBERO's closed (open) range, the mean over its joints; for a drawer, half of p is the hand's approach to its
  handle (the grip site's distance to it, against the distance at reset) and half that travel, so the approach
  over the cabinet is progress too (with travel alone p stayed 0 for the 80 steps of it and the stall detector
  ended every close); p = 1 and c = 1 once LIBERO's ``close`` (``open``) predicate holds.
- go_home: p = 1; c = the gripper open (u >= 0.9) and nothing held.

"Held" is `LiberoPrivileged.held()` (both finger pads touching the object, robosuite's grasp check).

With the detector's defaults, a scripted pick that succeeds shows a stall: the executor's P+I loop overshoots the
point above the object by a few centimetres and creeps back up for about 3 s before it descends, and no measure of
the approach gains over that creep. `LIBERO_MILESTONES` (a 4 s stall window) is the detector configuration that
tells this creep from a skill that has stopped (docs/libero.md).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from harnesswam.envs.libero.env import LiberoPrivileged
from harnesswam.envs.libero.executor import _World
from harnesswam.progress.base import ProgressEstimate
from harnesswam.progress.events import MilestoneConfig
from harnesswam.skills.capabilities import CapabilityProfile, PrimitiveCapability
from harnesswam.types import Observation

ORACLE_PROGRESS_LABEL = "oracle-progress"  # on every result that uses this signal
LIFT = 0.03  # m a picked object's bottom must rise over its height at reset (the executor's check)
MIN_REFERENCE = 0.05  # m: a distance at reset below this counts as this (a skill that starts at its goal)
OPEN_GRIPPER = 0.9  # u at least this is an open gripper (go_home)
LIBERO_MILESTONES = MilestoneConfig(stall_window=80)  # stall only after 4 s without gain (module docstring)
ARTICULATION_PROMPTS = {"open": "open the {target}", "close": "close the {target}"}  # when the profile has none

Signal = Callable[[], tuple[float, float]]  # (p, c) of the state now


def _with_articulation(profile: CapabilityProfile) -> CapabilityProfile:
    """`profile`, with ``open`` / ``close`` by op name when it has no such primitive."""
    missing = {
        op: PrimitiveCapability(op, text) for op, text in ARTICULATION_PROMPTS.items() if op not in profile.primitives
    }
    if not missing:
        return profile
    return CapabilityProfile(profile.name, profile.description, {**profile.primitives, **missing})


def _approach(distance: float, reference: float) -> float:
    return float(np.clip(1.0 - distance / reference, 0.0, 1.0))


class LiberoOracleProgress:
    """The labelled oracle progress signal of a LIBERO episode (`ProgressModel`; see the module docstring)."""

    label = ORACLE_PROGRESS_LABEL
    reads_views = False  # it reads simulator state: the loop need not render each step's views for it

    def __init__(self, privileged: LiberoPrivileged, profile: CapabilityProfile | None = None) -> None:
        if not isinstance(privileged, LiberoPrivileged):
            raise TypeError(
                f"LiberoOracleProgress needs the episode's LiberoPrivileged (make_libero(...).privileged), got "
                f"{type(privileged).__name__}"
            )
        self._p = privileged
        self._world = _World(privileged)
        self.profile = _with_articulation(profile or CapabilityProfile.scripted_libero())
        self._signal: Signal | None = None
        self._started = False
        self._k = 0
        self.skill: tuple[str, dict[str, str]] | None = None  # the parsed prompt (None: unknown)

    @property
    def metadata(self) -> dict[str, Any]:
        return {"name": ORACLE_PROGRESS_LABEL, "oracle": True, "profile": self.profile.name}

    def reset(self, prompt: str) -> None:
        """Start the skill `prompt` names; the references (distances, heights, joint positions) are read now."""
        self._started, self._k = True, 0
        self.skill = self.profile.parse_prompt(prompt, self._p.scene.entities)
        self._signal = None if self.skill is None else self._build(*self.skill)

    def push(self, obs: Observation) -> ProgressEstimate:
        """(p, c) of the simulator state now; `obs` must be the observation of the current step."""
        if not self._started:
            raise RuntimeError("LiberoOracleProgress: call reset(prompt) before push(obs)")
        step = getattr(obs, "step", None)
        if step != self._p.step_index:
            raise ValueError(
                f"the oracle progress signal reads the simulator's current state (step {self._p.step_index}); it "
                f"cannot score an observation of step {step!r}"
            )
        self._k += 1
        p, c = (0.0, 0.0) if self._signal is None else self._signal()
        if not (np.isfinite(p) and np.isfinite(c)):
            raise ValueError(f"the oracle progress signal of {self.skill} is not finite at step {step}: p={p}, c={c}")
        return ProgressEstimate(float(np.clip(p, 0.0, 1.0)), 1.0 if c else 0.0, step=self._k)

    # ----- the skills -------------------------------------------------------------------------------------
    def _build(self, op: str, args: dict[str, str]) -> Signal | None:
        match op:
            case "pick":
                return self._pick(args["object"])
            case "place":
                return self._place(args["object"], args["target"])
            case "open" | "close":
                return self._articulation(op, args["target"])
            case "go_home":
                return self._home
        raise ValueError(
            f"the LIBERO oracle progress signal has no definition for skill {op!r} (it knows pick, place, open, "
            f"close and go_home)"
        )

    def _box_distance(self, name: str) -> float:
        """The grip site's distance to the object's collision box (0 inside it)."""
        lo, hi = self._world.box(name)
        grip = self._world.grip_pose()[0]
        return float(np.linalg.norm(grip - np.clip(grip, lo, hi)))

    def _pick(self, obj: str) -> Signal:
        w, name = self._world, self._p.scene.entities[obj].bddl
        bottom0, d0 = w.bottom(name), max(self._box_distance(name), MIN_REFERENCE)

        def signal() -> tuple[float, float]:
            held = self._p.held() == obj
            rise = w.bottom(name) - bottom0
            p = 0.6 * _approach(self._box_distance(name), d0)
            if held:
                p += 0.2 + 0.2 * float(np.clip(rise / LIFT, 0.0, 1.0))
            return p, float(held and rise >= LIFT)

        return signal

    def _place(self, obj: str, target: str) -> Signal:
        w, scene = self._world, self._p.scene
        name, entity = scene.entities[obj].bddl, scene.entities[target]
        if entity.region is not None:  # the executor's `_place`: what LIBERO's predicate of the placement reads
            literal = ("in", name, entity.region)

            def centre() -> np.ndarray:
                return w.site(entity.region)[0]

            def floor() -> float:
                c, size = w.site(entity.region)
                return float(c[2] + size[2])
        else:
            literal = ("on", name, entity.bddl)

            def centre() -> np.ndarray:
                return w.origin(entity.bddl)

            def floor() -> float:
                return float(w.box(entity.bddl)[1][2])

        def horizontal() -> float:
            return float(np.linalg.norm((w.origin(name) - centre())[:2]))

        def height() -> float:  # the held object's bottom over the surface it is put on
            return max(w.bottom(name) - floor(), 0.0)

        h0, v0 = max(horizontal(), MIN_REFERENCE), max(height(), MIN_REFERENCE)

        def signal() -> tuple[float, float]:
            free = self._p.held() is None
            if self._p.predicate(literal):
                return (1.0, 1.0) if free else (0.9, 0.0)
            return 0.6 * _approach(horizontal(), h0) + 0.2 * _approach(height(), v0), 0.0

        return signal

    def _articulation(self, op: str, target: str) -> Signal | None:
        """The joints of the target's region (a drawer) or, when the region has none, of its fixture (the
        microwave's door: its heating region's site has no joint, and LIBERO's predicate of it is vacuous)."""
        e = self._p.sim.env.env
        entity = self._p.scene.entities[target]
        site = e.object_sites_dict.get(entity.region) if entity.region else None
        if site is not None and site.joints:
            name, joints, owner = entity.region, list(site.joints), e.get_object(site.parent_name)
        else:
            owner = e.get_object(entity.bddl) if entity.bddl in {**e.objects_dict, **e.fixtures_dict} else None
            name, joints = entity.bddl, list(getattr(owner, "joints", None) or [])
        ranges = (getattr(owner, "object_properties", None) or {}).get("articulation", {})
        key = f"default_{op}_ranges"
        if not joints or key not in ranges:
            return None  # nothing to open or close: an unknown prompt
        lo, hi = min(ranges[key]), max(ranges[key])
        model, data = self._p.sim.sim.model, self._p.sim.sim.data
        addrs = [model.get_joint_qpos_addr(j) for j in joints]
        q0 = np.array([data.qpos[a] for a in addrs])
        goal = np.clip(q0, lo, hi)  # the nearest end of the range
        literal = (op, name)
        slide = self._world.slide(entity.region) if entity.region else None  # a drawer: the hand goes to its handle

        def reach() -> float:
            assert slide is not None
            return float(np.linalg.norm(self._world.grip_pose()[0] - slide.handle()))

        r0 = max(reach(), MIN_REFERENCE) if slide is not None else 0.0

        def signal() -> tuple[float, float]:
            q = np.array([data.qpos[a] for a in addrs])
            travel = goal - q0
            done = np.abs(travel) < 1e-9
            fraction = float(np.mean(np.clip(np.where(done, 1.0, (q - q0) / np.where(done, 1.0, travel)), 0.0, 1.0)))
            achieved = self._p.predicate(literal)
            if slide is not None and not achieved:  # the approach to the handle first, then the travel
                fraction = 0.5 * _approach(reach(), r0) + 0.5 * fraction
            return (1.0 if achieved else fraction), float(achieved)

        return signal

    def _home(self) -> tuple[float, float]:
        return 1.0, float(self._p.embodiment_state().u >= OPEN_GRIPPER and self._p.held() is None)
