"""The scripted skill executor: an ORACLE controller standing in for a learned WAM in the tabletop suite.

It is not a learned policy. It is constructed with the episode's `TabletopPrivileged` handle (from
`envs.tabletop.env.make_tabletop`) and reads privileged simulator state through it (object, handle and button
positions; what the gripper holds; the last command) to script its motions. It obeys the limits a learned WAM has
behind the same `wam.base.WAM` protocol:

- it understands only the canonical prompts of its capability profile, parsed with
  `CapabilityProfile.parse_prompt` over the scene's entity ids (plus "table"); any other prompt gets phase
  "unknown_prompt" and actions that hold the current pose;
- it acts only through joint-position actions that go through the env's safety clipping; grasps happen only
  when the fingers physically close on an object (the env's grasp check), so a precondition that is false in
  the world (picking an object inside a closed drawer, placing while holding nothing) fails the way a policy
  fails: the arm moves there, grasps nothing, and the status reports failure "precondition";
- it fails at seeded, configurable rates (`FailureConfig`), physically: a missed grasp closes the fingers above
  the object, a drop opens the gripper mid-transit, a partial opening stops the pull at 40 %, a stall stops the
  arm part-way for `STALL_STEPS` steps.

Control: damped-least-squares IK on the *commanded* joint vector (see `executor._ik`) along straight tool-centre
segments, pointing straight down. `infer` returns `DEFAULT_HORIZON` (10) actions = 0.5 s per chunk.
`status` is an oracle too: for demonstrations and tests only; the runtime must not read it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from harnesswam.envs.tabletop import scene as S
from harnesswam.envs.tabletop.core import CONTROL_DT, JOINT_HI, JOINT_LO, MAX_GRIPPER_DELTA, MAX_JOINT_DELTA
from harnesswam.envs.tabletop.env import TabletopPrivileged
from harnesswam.envs.tabletop.executor import _skills as K
from harnesswam.envs.tabletop.executor._ik import ArmIK
from harnesswam.envs.tabletop.spec import DRAWERS, SceneSpec, SymbolicState
from harnesswam.skills.capabilities import CapabilityProfile
from harnesswam.skills.ontology import EntityType, Trait, has_trait, relation_for
from harnesswam.types import ActionChunk, Observation

DEFAULT_HORIZON = 10  # actions per chunk (0.5 s at 20 Hz)
STALL_STEPS = 20  # an injected stall holds the arm still this long before the skill reports failure
FAILURE_KINDS = ("missed_grasp", "drop", "partial_open", "stall", "precondition")
PHASES = ("idle", "running", "done", "failed", "unknown_prompt")
HOME_TOLERANCE = 0.05  # rad: go_home succeeds when every joint is this close to HOME_Q


@dataclass(frozen=True)
class FailureConfig:
    """Per-attempt failure probabilities of the injected failures, by kind (defaults documented in docs/)."""

    missed_grasp: float = 0.10  # pick: the fingers close 7 cm above the object
    drop: float = 0.05  # place: the gripper opens during the transit
    partial_open: float = 0.10  # open: the pull stops at 40 % of the travel
    stall: float = 0.03  # any skill: the arm stops part-way and holds still
    enabled: bool = True  # False: no failure is ever injected

    def __post_init__(self) -> None:
        for name in ("missed_grasp", "drop", "partial_open", "stall"):
            rate = getattr(self, name)
            if not 0.0 <= rate <= 1.0:
                raise ValueError(f"FailureConfig.{name} must be in [0, 1], got {rate}")
        worst = max(self.missed_grasp, self.drop, self.partial_open) + self.stall
        if worst > 1.0:
            raise ValueError(f"FailureConfig: a skill's failure rates sum to {worst} > 1")

    @classmethod
    def off(cls) -> FailureConfig:
        """No injected failures."""
        return cls(enabled=False)

    @classmethod
    def scaled(cls, scale: float) -> FailureConfig:
        """The default rates times `scale` (ValueError for a negative or non-finite scale, or rates over 1)."""
        if not 0.0 <= scale < float("inf"):  # also rejects NaN
            raise ValueError(f"the failure scale must be a non-negative number, got {scale}")
        default = cls()
        return cls(**{k: getattr(default, k) * scale for k in ("missed_grasp", "drop", "partial_open", "stall")})

    def draw(self, op: str, rng: np.random.Generator) -> str | None:
        """The failure to inject into one attempt of `op`, if any (one uniform draw per attempt)."""
        r = float(rng.uniform())
        if not self.enabled:
            return None
        primary = {"pick": ("missed_grasp", self.missed_grasp), "place": ("drop", self.drop),
                   "open": ("partial_open", self.partial_open)}.get(op)  # fmt: skip
        edge = 0.0
        if primary is not None:
            edge = primary[1]
            if r < edge:
                return primary[0]
        return "stall" if r < edge + self.stall else None


@dataclass(frozen=True)
class SkillStatus:
    """Oracle status of the current skill (demos and tests only)."""

    phase: str  # one of PHASES
    failure: str | None  # one of FAILURE_KINDS when phase == "failed"
    steps: int  # actions emitted for this skill so far
    injected: bool = False  # True when the failure was injected by FailureConfig; False for spontaneous ones


@dataclass(frozen=True)
class _EnvWorld:
    """What the skill scripts read at the start of a segment: the commanded tool position then, and simulator
    truth through the privileged handle."""

    privileged: TabletopPrivileged
    tcp_pos: np.ndarray  # commanded tool-centre position when the segment starts

    def tcp(self) -> np.ndarray:
        return self.tcp_pos.copy()

    def symbolic(self) -> SymbolicState:
        return self.privileged.symbolic_state()

    def body_pos(self, name: str) -> np.ndarray:
        model, data = self.privileged.physics
        return data.xpos[model.body(name).id].copy()

    def geom_pos(self, name: str) -> np.ndarray:
        model, data = self.privileged.physics
        return data.geom_xpos[model.geom(name).id].copy()

    @property
    def scene(self) -> SceneSpec:
        return self.privileged.instance.scene


class ScriptedExecutor:
    """Oracle scripted skills behind the WAM protocol, reading simulator truth through the episode's privileged
    handle (see the module docstring)."""

    def __init__(
        self,
        privileged: TabletopPrivileged,
        profile: CapabilityProfile | None = None,
        failures: FailureConfig | None = None,
        seed: int = 0,
        horizon: int = DEFAULT_HORIZON,
    ) -> None:
        if horizon <= 0:
            raise ValueError(f"horizon must be positive, got {horizon}")
        if not isinstance(privileged, TabletopPrivileged):
            raise TypeError(
                f"ScriptedExecutor needs the episode's TabletopPrivileged handle (make_tabletop(...).privileged), "
                f"got {type(privileged).__name__}"
            )
        self._priv = privileged
        self._profile = profile or CapabilityProfile.scripted_tabletop()
        self._failures = failures if failures is not None else FailureConfig()
        self._rng = np.random.default_rng(seed)
        self._horizon = horizon
        self._ik: ArmIK | None = None
        self._ik_model: Any = None
        self._phase, self._failure, self._steps, self._was_injected = "idle", None, 0, False
        self._script: list[K.Seg] = []
        self._chunk_start = 0
        self.prompt: str | None = None

    @property
    def metadata(self) -> dict[str, Any]:
        """Backend facts."""
        return {
            "name": "scripted-tabletop",
            "oracle": True,
            "action_horizon": self._horizon,
            "action_dim": len(S.ARM_JOINTS) + 1,
            "camera_keys": ("agent", "wrist"),
            "control_hz": 20,
        }

    # ----- protocol ------------------------------------------------------------------------------------------
    def reset(self, prompt: str) -> None:
        """Start the skill named by `prompt` (a canonical prompt of the profile), or hold if it is not one."""
        self.prompt = prompt
        self._steps, self._failure, self._script, self._seg_i, self._was_injected = 0, None, [], 0, False
        self._seg_k, self._seg_n, self._end_step, self._stall_left, self._stall_at = 0, 0, None, None, None
        self._sync()
        ids = (*self._priv.instance.scene.entity_ids(), "table")
        parsed = self._profile.parse_prompt(prompt, ids)
        if parsed is None:
            self._phase = "unknown_prompt"
            return
        self._op, self._args = parsed
        self._sym0 = self._priv.symbolic_state()
        precondition = self._precondition(self._op, self._args, self._sym0)
        self._injected = self._failures.draw(self._op, self._rng)
        script = self._build(self._op, self._args)
        if script is None:  # arguments of the wrong type: no motion makes sense
            self._phase, self._failure = "failed", "precondition"
            return
        self._precondition_ok = precondition
        self._script = script
        if self._injected == "stall":  # before (or at) the segment that has the skill's effect
            effect = next((i for i, s in enumerate(script) if i > 0 and s.tag in _EFFECT_TAGS), len(script) - 1)
            self._stall_at = int(self._rng.integers(1, effect + 1))
        self._phase = "running"

    def infer(self, obs: Observation) -> ActionChunk:
        """The next `horizon` actions; holds still unless a skill is running."""
        self._finish_if_due()
        self._sync()
        self._chunk_start = self._steps
        actions = np.stack([self._next_action() for _ in range(self._horizon)])
        return ActionChunk(actions=actions, info={"phase": self._phase, "prompt": self.prompt})

    @property
    def status(self) -> SkillStatus:
        """Oracle phase, failure kind and step count of the current skill."""
        self._finish_if_due()
        return SkillStatus(phase=self._phase, failure=self._failure, steps=self._steps, injected=self._was_injected)

    # ----- script execution ----------------------------------------------------------------------------------
    def _sync(self) -> None:
        model, _ = self._priv.physics
        if self._ik is None or self._ik_model is not model:
            self._ik, self._ik_model = ArmIK(model), model
        cmd = self._priv.last_command
        self._q, self._u = cmd[:-1].copy(), float(cmd[-1])

    def _hold(self) -> np.ndarray:
        return np.concatenate([self._q, [self._u]])

    def _next_action(self) -> np.ndarray:
        self._steps += 1
        if self._phase != "running" or self._end_step is not None:
            return self._hold()
        if self._stall_left is not None:
            self._stall_left -= 1
            if self._stall_left <= 0:
                self._mark_end()
            return self._hold()
        if self._seg_k == 0:
            if self._stall_at is not None and self._seg_i == self._stall_at:
                self._stall_left = STALL_STEPS
                return self._hold()
            self._start_segment()
        seg = self._script[self._seg_i]
        self._seg_k += 1
        alpha = _smooth(self._seg_k / self._seg_n)
        match seg.kind:
            case K.SegKind.MOVE:
                pos = self._p0 + alpha * (self._p1 - self._p0)
                q = self._ik.solve(self._q, pos)
            case K.SegKind.JOINTS:
                q = self._p0 + alpha * (self._p1 - self._p0)
            case K.SegKind.HOLD:
                q = self._q
        self._q = np.clip(np.clip(q, self._q - MAX_JOINT_DELTA, self._q + MAX_JOINT_DELTA), JOINT_LO, JOINT_HI)
        u_goal = self._u if seg.u is None else seg.u
        if seg.release_at is not None and self._seg_k >= seg.release_at * self._seg_n:
            u_goal = K.OPEN_U
        self._u = float(np.clip(u_goal, self._u - MAX_GRIPPER_DELTA, self._u + MAX_GRIPPER_DELTA))
        if self._seg_k >= self._seg_n:
            self._seg_i, self._seg_k = self._seg_i + 1, 0
            if self._seg_i >= len(self._script):
                self._mark_end()
        return self._hold()

    def _start_segment(self) -> None:
        seg = self._script[self._seg_i]
        match seg.kind:
            case K.SegKind.MOVE:
                self._p0 = self._ik.forward(self._q)[0]
                self._p1 = seg.target(_EnvWorld(self._priv, self._p0))
                dist = float(np.linalg.norm(self._p1 - self._p0))
                self._seg_n = max(seg.steps, math.ceil(dist / (seg.speed * CONTROL_DT)))
            case K.SegKind.JOINTS:
                self._p0 = self._q.copy()
                self._p1 = seg.target(_EnvWorld(self._priv, self._ik.forward(self._q)[0]))
                span = float(np.max(np.abs(self._p1 - self._p0)))
                self._seg_n = max(seg.steps, math.ceil(span / (0.6 * MAX_JOINT_DELTA)))
            case K.SegKind.HOLD:
                self._seg_n = seg.steps

    def _mark_end(self) -> None:
        """The last action has been emitted; the outcome is read once the env has executed it."""
        self._end_step = self._priv.step_index + (self._steps - self._chunk_start)

    def _finish_if_due(self) -> None:
        if self._phase != "running" or self._end_step is None or self._priv.step_index < self._end_step:
            return
        if self._injected == "stall":  # the script never finished
            self._phase, self._failure, self._was_injected = "failed", "stall", True
            return
        if self._succeeded(self._op, self._args, self._priv.symbolic_state()):
            self._phase, self._failure = "done", None
            return
        self._phase, self._was_injected = "failed", self._injected is not None
        # a spontaneous failure keeps the label of its physical effect, with injected=False
        self._failure = self._injected or ("precondition" if not self._precondition_ok else _DEFAULT_FAILURE[self._op])

    # ----- skills --------------------------------------------------------------------------------------------
    def _build(self, op: str, args: dict[str, str]) -> list[K.Seg] | None:
        kinds = self._priv.instance.scene.entity_types()
        receptacle = has_trait(kinds.get(args.get("target", ""), EntityType.OBJECT), Trait.RECEPTACLE)
        inj = self._injected
        match op:
            case "go_home":
                return K.go_home()
            case "pick" if kinds.get(args["object"]) is EntityType.OBJECT:
                return K.pick(args["object"], missed=inj == "missed_grasp")
            case "place" if kinds.get(args["object"]) is EntityType.OBJECT and receptacle:
                drop = float(self._rng.uniform(0.15, 0.35)) if inj == "drop" else None
                return K.place(args["object"], args["target"], drop=drop)
            case "open" if kinds.get(args["target"]) is EntityType.DRAWER:
                frac = K.PARTIAL_OPEN_FRACTION if inj == "partial_open" else K.FULL_OPEN_FRACTION
                return K.open_drawer(args["target"], frac)
            case "close" if kinds.get(args["target"]) is EntityType.DRAWER:
                return K.close_drawer(args["target"])
            case "press" if kinds.get(args["target"]) is EntityType.BUTTON:
                return K.press()
        return None

    def _precondition(self, op: str, args: dict[str, str], sym: SymbolicState) -> bool:
        match op:
            case "pick":
                where = sym.location.get(args["object"])
                return sym.holding is None and not (where in DRAWERS and not sym.is_open(where))
            case "place":
                target = args["target"]
                relation_ok = self._relation_ok(args)
                return sym.holding == args["object"] and relation_ok and (target not in DRAWERS or sym.is_open(target))
            case "open" | "close":
                return sym.holding is None
        return True

    def _relation_ok(self, args: dict[str, str]) -> bool:
        """The prompt's spatial word is the one the ontology gives the target's type."""
        kind = self._priv.instance.scene.entity_types().get(args["target"])
        return kind is not None and args["relation"] == relation_for(kind)

    def _succeeded(self, op: str, args: dict[str, str], sym: SymbolicState) -> bool:
        match op:
            case "pick":
                return sym.holding == args["object"]
            case "place":
                relation_ok = self._relation_ok(args)
                return relation_ok and sym.holding is None and sym.location[args["object"]] == args["target"]
            case "open":
                return sym.is_open(args["target"])
            case "close":
                return sym.is_closed(args["target"])
            case "press":
                return sym.button_presses > self._sym0.button_presses
            case "go_home":
                q = self._priv.embodiment_state().q
                return max(abs(a - b) for a, b in zip(q, S.HOME_Q, strict=True)) < HOME_TOLERANCE
        return False


_EFFECT_TAGS = ("grip", "pull", "press", "home")  # segments that change the world (a stall comes before them)
_DEFAULT_FAILURE = {"pick": "missed_grasp", "place": "drop", "open": "partial_open", "close": "stall",
                    "press": "stall", "go_home": "stall"}  # fmt: skip


def _smooth(x: float) -> float:
    """Smoothstep easing of a segment's progress."""
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)
