"""The privileged simulation core of one tabletop task: physics, grasping, the button, stages and rendering.

`TabletopSim` owns the live MuJoCo model and data of the current episode. It is privileged: the runtime never
receives it. `harnesswam.envs.tabletop.env.make_tabletop` wraps one core in three faces: the `TabletopEnv` the
runtime drives (observations and actions only), the `TabletopJudge` (stage predicates, reference plan, verdict)
for evaluation and demonstrations, and the `TabletopPrivileged` handle the scripted executor is built with.

Control: one step = 50 ms = `control_substeps` (25) physics steps of 2 ms. An action is float64
``[7 joint targets (rad), gripper opening target in [0, 1]]``. Before it reaches the simulator every action is
clipped (the safety invariant): joint targets to the joint limits, toward the measured joints by at most
`MAX_TRACKING_ERROR`, then to at most `MAX_JOINT_DELTA` per step from the previous command (the final clip, so
the rate bound always holds); the gripper target to [0, 1] and at most `MAX_GRIPPER_DELTA` per step.

Grasping is physical: after each control step, if the gripper is being commanded closed and both finger pads
touch the same object (or a drawer handle), a weld between hand and that body is switched on at the current
relative pose; it is switched off as soon as the gripper is commanded open again. Nothing moves without the
fingers closing on it.

Two resolutions: every step's observation (what the WAM and the progress model see) is rendered at
``image_size``; `view()` renders the current state at ``view_size`` (what the Task Manager sees at its calls),
with a renderer of its own when the sizes differ. Rendering is most of a step's cost, so the stream can stay as
small as its consumers need (the progress model reads 64 px) while the Task Manager still gets sharp views.
With ``defer_views=True`` (what the evaluation uses) a step's views are rendered only when something reads them
(`Observation.deferred`), before the next step: a loop whose WAM reads only state and that runs no progress
model (WAM + Whole Task under the scripted executor) renders nothing but the Task Manager's views. Reading them
later is an error, so code that keeps observations keeps the default (eager).

With ``render=False`` no GL context is created and `Observation` images are read-only zero arrays of the right
shape (for fast rollouts and tests).
"""

from __future__ import annotations

import copy
import dataclasses
import time
from typing import Any, NamedTuple

import numpy as np

from harnesswam.envs.tabletop import scene as S
from harnesswam.envs.tabletop.render import DualCameraRenderer, RenderConfig, import_mujoco
from harnesswam.envs.tabletop.spec import DRAWERS, SymbolicState, TaskDef, TaskInstance
from harnesswam.envs.tabletop.symbolic import SymbolicReader
from harnesswam.errors import UserError
from harnesswam.types import EmbodimentState, Observation

N_JOINTS = len(S.ARM_JOINTS)
ACTION_DIM = N_JOINTS + 1
CONTROL_SUBSTEPS = 25  # physics steps per control step (2 ms each -> 50 ms, 20 Hz)
CONTROL_DT = 0.05  # seconds per control step
MAX_IMAGE_SIZE = 1024  # pixels: largest camera resolution (a square frame pair at 1024 is 6 MB)
MAX_JOINT_DELTA = 0.08  # rad: largest change of a joint target per control step (1.6 rad/s)
MAX_GRIPPER_DELTA = 0.25  # largest change of the gripper target per control step
MAX_TRACKING_ERROR = 0.35  # rad: joint targets stay within this of the measured joints (bounds actuator force)
DRIVE_TOL_Q = 0.01  # rad: drive_to stops when every joint is this close to its target ...
DRIVE_TOL_U = 0.03  # ... the gripper opening this close ...
DRIVE_TOL_QVEL = 0.05  # rad/s ... and the arm has come to rest
SETTLE_SUBSTEPS = 100  # physics steps run at reset so that objects come to rest before step 0
_KINEMATICS = ("xpos", "xquat", "xmat", "xipos", "ximat", "geom_xpos", "geom_xmat", "site_xpos", "site_xmat")
JOINT_LO = np.array([lo for lo, _ in S.JOINT_LIMITS])
JOINT_HI = np.array([hi for _, hi in S.JOINT_LIMITS])


class Physics(NamedTuple):
    """The live MuJoCo model and data of the current episode (privileged)."""

    model: Any
    data: Any


def resolve_task(task: str | TaskDef) -> TaskDef:
    """A TaskDef object as is, or a task id looked up in the task registry (an unknown id is a UserError)."""
    if not isinstance(task, str):
        return task
    from harnesswam.envs.tabletop.tasks import get_task

    return get_task(task)


class TabletopSim:
    """The privileged core of one tabletop task: `reset(seed)` samples an episode, `step(action)` advances 50 ms."""

    def __init__(
        self,
        task: str | TaskDef,
        image_size: int = 256,
        control_substeps: int = CONTROL_SUBSTEPS,
        render: bool = True,
        render_config: RenderConfig | None = None,
        view_size: int | None = None,
        defer_views: bool = False,
    ) -> None:
        if not 0 < image_size <= MAX_IMAGE_SIZE or control_substeps <= 0:
            raise UserError(
                f"image_size must be in 1..{MAX_IMAGE_SIZE} and control_substeps positive, got "
                f"{image_size}, {control_substeps}"
            )
        if view_size is not None and (type(view_size) is not int or not 0 < view_size <= MAX_IMAGE_SIZE):
            raise UserError(f"view_size must be an integer in 1..{MAX_IMAGE_SIZE} or None, got {view_size!r}")
        self._task = resolve_task(task)
        self.task_id: str = self._task.id
        self.step_budget: int = int(self._task.step_budget)
        self.instruction: str = ""
        self._substeps = control_substeps
        self._render = render
        self._render_config = render_config or RenderConfig(width=image_size, height=image_size)
        self._view_config = None  # the views' own renderer, when they have their own resolution
        if view_size is not None and (view_size, view_size) != (self._render_config.width, self._render_config.height):
            self._view_config = dataclasses.replace(self._render_config, width=view_size, height=view_size)
        self._mj = import_mujoco(render)
        self._renderer: DualCameraRenderer | None = None
        self._view_renderer: DualCameraRenderer | None = None
        self.render_seconds = 0.0  # wall time spent rendering, over the life of this core
        self.renders = 0  # view pairs rendered, over the life of this core
        self._defer = defer_views  # step observations render their views when first read (module docstring)
        self._episode = 0  # resets so far (a deferred observation's views belong to one step of one episode)
        self._instance: TaskInstance | None = None
        self._blank = np.zeros((self._render_config.height, self._render_config.width, 3), dtype=np.uint8)
        self._blank.flags.writeable = False

    # ----- episode -------------------------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> Observation:
        """Sample the episode from `np.random.default_rng(seed)`, build its scene and return step 0."""
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0):
            raise UserError(f"seed must be a non-negative integer, got {seed!r}")
        rng = np.random.default_rng(seed)
        inst = self._task.sample(rng)
        built = S.build_scene(inst.scene)
        model = self._mj.MjModel.from_xml_string(built.xml)
        data = self._mj.MjData(model)
        self._instance, self._built, self.instruction = inst, built, inst.instruction
        self._model, self._data = model, data
        self._ids(model)
        for name, value in built.initial_qpos.items():
            data.qpos[model.joint(name).qposadr[0]] = value
        data.ctrl[:N_JOINTS] = S.HOME_Q
        data.ctrl[N_JOINTS:] = S.FINGER_TRAVEL
        self._mj.mj_forward(model, data)
        self._mj.mj_step(model, data, nstep=SETTLE_SUBSTEPS)
        self._reader = SymbolicReader(model, data, inst.scene)
        self._step, self._presses, self._button_down, self._grip_u = 0, 0, False, 1.0
        self._episode += 1
        self._u_cmd = 1.0
        self._status = [False] * len(inst.stages)
        self._make_renderer(model)
        self._update_stages()
        return self.observe()

    def _ids(self, model: Any) -> None:
        self._qadr = np.array([model.joint(j).qposadr[0] for j in S.ARM_JOINTS])
        self._dadr = np.array([model.joint(j).dofadr[0] for j in S.ARM_JOINTS])
        self._pads = (model.geom("finger_left_pad").id, model.geom("finger_right_pad").id)
        self._hand = model.body("hand").id
        objects = [o.id for o in self._instance.scene.objects]
        self._grasp_geom: dict[int, str] = {model.geom(f"{o}_geom").id: o for o in objects}
        self._grasp_geom |= {model.geom(f"{d}_handle").id: d for d in DRAWERS}
        self._weld = {t: model.equality(f"grasp_{t}").id for t in [*objects, *DRAWERS]}

    def _make_renderer(self, model: Any) -> None:
        if not self._render:
            return
        self._close_renderers()
        self._renderer = DualCameraRenderer(model, self._render_config)
        if self._view_config is not None:  # on a copy: the offscreen buffer size lives in the model
            self._view_renderer = DualCameraRenderer(copy.copy(model), self._view_config)

    def _close_renderers(self) -> None:
        renderers, self._renderer, self._view_renderer = (self._renderer, self._view_renderer), None, None
        for renderer in renderers:
            if renderer is not None:
                renderer.close()

    def close(self) -> None:
        """Release the renderers' GL contexts."""
        self._close_renderers()

    def _require_episode(self) -> None:
        if self._instance is None:
            raise UserError("the environment has no episode yet: call reset(seed) first")

    # ----- control -------------------------------------------------------------------------------------------
    def safe_action(self, action: np.ndarray) -> np.ndarray:
        """The action after the safety clipping described in the module docstring (does not step)."""
        self._require_episode()
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (ACTION_DIM,):
            raise UserError(f"action must have shape ({ACTION_DIM},) [7 joint targets, gripper], got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise UserError(f"action has non-finite entries: {a.tolist()}")
        prev = self._data.ctrl[:N_JOINTS]
        meas = self._data.qpos[self._qadr]
        q = np.clip(a[:N_JOINTS], JOINT_LO, JOINT_HI)
        q = np.clip(q, meas - MAX_TRACKING_ERROR, meas + MAX_TRACKING_ERROR)
        q = np.clip(q, prev - MAX_JOINT_DELTA, prev + MAX_JOINT_DELTA)
        q = np.clip(q, JOINT_LO, JOINT_HI)
        u = float(np.clip(a[N_JOINTS], 0.0, 1.0))
        u = float(np.clip(u, self._u_cmd - MAX_GRIPPER_DELTA, self._u_cmd + MAX_GRIPPER_DELTA))
        return np.concatenate([q, [u]])

    def step(self, action: np.ndarray) -> Observation:
        """Clip `action` for safety, apply it for one control step and return the new observation."""
        safe = self.safe_action(action)
        self._data.ctrl[:N_JOINTS] = safe[:N_JOINTS]
        self._data.ctrl[N_JOINTS:] = safe[N_JOINTS] * S.FINGER_TRAVEL
        self._u_cmd = float(safe[N_JOINTS])
        self._mj.mj_step(self._model, self._data, nstep=self._substeps)
        self._update_grasp()
        self._update_button()
        self._step += 1
        self._update_stages()
        return self.observe()

    @property
    def last_command(self) -> np.ndarray:
        """The last action that reached the simulator (after clipping)."""
        self._require_episode()
        return np.concatenate([self._data.ctrl[:N_JOINTS], [self._u_cmd]])

    def drive_to(self, target: EmbodimentState, max_steps: int) -> Observation:
        """Joint-space control of arm and gripper toward `target` until within tolerance or `max_steps` steps."""
        self._require_episode()
        q0 = np.asarray(target.q, dtype=np.float64)
        if q0.shape != (N_JOINTS,):
            raise UserError(f"drive_to target needs {N_JOINTS} joints, got {q0.shape[0]}")
        action = np.concatenate([q0, [float(target.u)]])
        for _ in range(max_steps):
            if self._reached(q0, float(target.u)):
                break
            self.step(action)
        return self.observe()

    def _reached(self, q0: np.ndarray, u0: float) -> bool:
        q = self._data.qpos[self._qadr]
        qvel = self._data.qvel[self._dadr]
        return bool(
            np.max(np.abs(q - q0)) < DRIVE_TOL_Q
            and abs(self._reader.gripper_opening() - u0) < DRIVE_TOL_U
            and np.max(np.abs(qvel)) < DRIVE_TOL_QVEL
        )

    # ----- grasp and button ----------------------------------------------------------------------------------
    def _update_grasp(self) -> None:
        d = self._data
        held = next((t for t, e in self._weld.items() if d.eq_active[e]), None)
        if held is not None:
            if self._u_cmd > self._grip_u + 0.05:  # commanded open beyond the grasp width: release
                d.eq_active[self._weld[held]] = 0
            return
        if self._u_cmd >= self._reader.gripper_opening() - 0.01:  # not squeezing
            return
        touching: dict[int, set[str]] = {self._pads[0]: set(), self._pads[1]: set()}
        for g1, g2 in d.contact.geom[: d.ncon]:
            for pad, other in ((g1, g2), (g2, g1)):
                if pad in touching and other in self._grasp_geom:
                    touching[pad].add(self._grasp_geom[other])
        both = touching[self._pads[0]] & touching[self._pads[1]]
        if both:
            self._attach(sorted(both)[0])

    def _attach(self, target: str) -> None:
        m, d, mj = self._model, self._data, self._mj
        b1, b2 = self._hand, m.body(target).id
        eq = self._weld[target]
        r1 = d.xmat[b1].reshape(3, 3)
        m.eq_data[eq][:3] = 0.0
        m.eq_data[eq][3:6] = r1.T @ (d.xpos[b2] - d.xpos[b1])
        q1c = np.zeros(4)
        mj.mju_negQuat(q1c, d.xquat[b1])
        rel = np.zeros(4)
        mj.mju_mulQuat(rel, q1c, d.xquat[b2])
        m.eq_data[eq][6:10] = rel
        m.eq_data[eq][10] = 1.0
        d.eq_active[eq] = 1
        self._grip_u = self._reader.gripper_opening()

    def _update_button(self) -> None:
        depth = self._reader.button_depth()
        if not self._button_down and depth >= S.PRESS_DOWN:
            self._button_down = True
        elif self._button_down and depth <= S.PRESS_UP:
            self._button_down = False
            self._presses += 1

    def _update_stages(self) -> None:
        self._symbolic = self._reader.read(self._step, self._presses)
        for k, stage in enumerate(self._instance.stages):
            self._status[k] = bool(stage.update(self._symbolic))  # stages latch themselves (or judge at the end)

    # ----- observation and simulator truth ---------------------------------------------------------------------------
    def observe(self) -> Observation:
        """The current observation, both cameras rendered at image_size (unless render=False); with defer_views,
        rendered when its views are first read, which must be before the next step or reset."""
        self._require_episode()
        if self._renderer is None or not self._defer:
            return self._observation(self._renderer)
        step, episode = self._step, self._episode

        def views() -> tuple[np.ndarray, np.ndarray]:
            if (self._step, self._episode) != (step, episode) or self._renderer is None:
                raise RuntimeError(
                    f"the views of step {step} were read after the env moved on (now step {self._step}"
                    f"{'' if episode == self._episode else ' of a later episode'}): read them before stepping"
                )
            return self._render_pair(self._renderer)

        data = self._data
        return Observation.deferred(views, data.qpos[self._qadr].copy(), self._reader.gripper_opening(), step)

    def view(self) -> Observation:
        """The current observation at view_size (the same as `observe` when the core has one resolution)."""
        return self._observation(self._view_renderer or self._renderer)

    def _render_pair(self, renderer: DualCameraRenderer) -> tuple[np.ndarray, np.ndarray]:
        t0 = time.perf_counter()
        try:
            return renderer.render_pair(self._data)
        finally:
            self.render_seconds += time.perf_counter() - t0
            self.renders += 1

    def _observation(self, renderer: DualCameraRenderer | None) -> Observation:
        self._require_episode()
        agent, wrist = (self._blank, self._blank) if renderer is None else self._render_pair(renderer)
        return Observation(
            agent_rgb=agent,
            wrist_rgb=wrist,
            q=self._data.qpos[self._qadr].copy(),
            u=self._reader.gripper_opening(),
            step=self._step,
        )

    def embodiment_state(self) -> EmbodimentState:
        """Measured arm joints and gripper opening."""
        self._require_episode()
        return EmbodimentState(q=tuple(float(x) for x in self._data.qpos[self._qadr]), u=self._reader.gripper_opening())

    def stage_status(self) -> tuple[bool, ...]:
        """Stage predicates psi_1..psi_K as of the latest step (simulator truth).

        Each stage's `update` runs once per control step (and at reset); its latest return value is reported.
        Stages latch themselves ("has happened") or are end-judged ("holds now", e.g. exactly N presses)."""
        self._require_episode()
        return tuple(self._status)

    def reference_plan(self) -> dict[str, Any]:
        """A copy of the episode's reference decomposition."""
        self._require_episode()
        return copy.deepcopy(self._instance.reference_plan)

    def symbolic_state(self) -> SymbolicState:
        """Simulator truth in symbols at the current step."""
        self._require_episode()
        return self._symbolic

    def world_state(self) -> dict[str, Any]:
        """Everything the simulation and the scripted executor read, as a msgpack-able map (MuJoCo's integration
        state, the grasp welds' poses, button and gripper bookkeeping); `set_world_state` on a core of the same
        task and seed makes it equal (the served scripted WAM's mirror)."""
        self._require_episode()
        spec = self._mj.mjtState.mjSTATE_INTEGRATION
        mj = np.empty(self._mj.mj_stateSize(self._model, spec))
        self._mj.mj_getState(self._model, self._data, mj, spec)
        book = {"step": self._step, "presses": self._presses, "button_down": self._button_down}
        kinematics = {name: getattr(self._data, name).copy() for name in _KINEMATICS}
        return {"task": self.task_id, "mj": mj, "eq_data": self._model.eq_data.copy(), "grip_u": self._grip_u,
                "u_cmd": self._u_cmd, "kinematics": kinematics, **book}  # fmt: skip

    def set_world_state(self, state: dict[str, Any]) -> None:
        """Make this core's world equal to `world_state()` of another core of the same task and seed."""
        self._require_episode()
        spec = self._mj.mjtState.mjSTATE_INTEGRATION
        mj, eq = np.asarray(state.get("mj")), np.asarray(state.get("eq_data"))
        if state.get("task") != self.task_id or mj.shape != (self._mj.mj_stateSize(self._model, spec),):
            raise UserError(f"world state of {state.get('task')!r} {mj.shape} does not fit this {self.task_id} episode")
        if eq.shape != self._model.eq_data.shape:
            raise UserError(f"world state: eq_data {eq.shape} does not fit this episode's {self._model.eq_data.shape}")
        self._model.eq_data[:] = eq
        self._mj.mj_setState(self._model, self._data, np.array(mj, dtype=np.float64), spec)
        self._mj.mj_forward(self._model, self._data)
        for name in _KINEMATICS:  # as the last physics step left them: computed before it integrated qpos
            getattr(self._data, name)[:] = np.asarray(state["kinematics"][name])
        self._step, self._presses = int(state["step"]), int(state["presses"])
        self._button_down, self._grip_u, self._u_cmd = bool(state["button_down"]), state["grip_u"], state["u_cmd"]
        self._symbolic = self._reader.read(self._step, self._presses)

    @property
    def instance(self) -> TaskInstance:
        """The sampled episode."""
        self._require_episode()
        return self._instance

    @property
    def physics(self) -> Physics:
        """The live (model, data)."""
        self._require_episode()
        return Physics(self._model, self._data)

    @property
    def renderer(self) -> DualCameraRenderer | None:
        """The dual-camera renderer (None with render=False)."""
        return self._renderer

    @property
    def step_index(self) -> int:
        """Control steps since reset."""
        return self._step
