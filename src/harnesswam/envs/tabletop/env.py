"""The tabletop suite's three faces of one episode, and the constructor that hands them out.

`make_tabletop(task)` builds one privileged `TabletopSim` core and returns a `TabletopEpisode` of

- `env`, a `TabletopEnv`: the `envs.base.Env` the runtime drives. Its public names are exactly the protocol's
  (task_id, instruction, step_budget, reset, step, observe, embodiment_state, drive_to, close); nothing on it
  returns simulator truth, so nothing privileged can reach a Task Manager through it;
- `judge`, a `TabletopJudge`: the `envs.base.EpisodeJudge` (stage predicates psi, reference plan, verdict), for
  evaluation and demonstrations only;
- `privileged`, a `TabletopPrivileged`: simulator truth (symbolic state, physics, the sampled instance, the last
  command), for the scripted executor, the oracle upper bound (`oracle.py`) and tests.

`TabletopEnv(task)` alone builds an env with a core no one else holds (a runtime that needs no judge).
The simulation itself (control, clipping, grasping) is documented in `core`.
"""

from __future__ import annotations

import copy
import importlib
from dataclasses import dataclass
from typing import Any

import numpy as np

from harnesswam.envs.base import Verdict
from harnesswam.envs.tabletop.core import (
    ACTION_DIM,
    CONTROL_DT,
    CONTROL_SUBSTEPS,
    JOINT_HI,
    JOINT_LO,
    MAX_GRIPPER_DELTA,
    MAX_IMAGE_SIZE,
    MAX_JOINT_DELTA,
    MAX_TRACKING_ERROR,
    N_JOINTS,
    Physics,
    TabletopSim,
    resolve_task,
)
from harnesswam.envs.tabletop.render import DualCameraRenderer
from harnesswam.envs.tabletop.spec import SymbolicState, TaskDef, TaskInstance
from harnesswam.errors import UserError
from harnesswam.types import EmbodimentState, Observation

__all__ = [
    "ACTION_DIM",
    "CONTROL_DT",
    "CONTROL_SUBSTEPS",
    "GYM_NAMESPACE",
    "JOINT_HI",
    "JOINT_LO",
    "MAX_GRIPPER_DELTA",
    "MAX_IMAGE_SIZE",
    "MAX_JOINT_DELTA",
    "MAX_TRACKING_ERROR",
    "N_JOINTS",
    "Physics",
    "TabletopEnv",
    "TabletopEpisode",
    "TabletopJudge",
    "TabletopPrivileged",
    "gym_id",
    "make_gym_env",
    "make_tabletop",
    "register_gym_envs",
    "resolve_task",
]


class TabletopEnv:
    """The Env the runtime drives: observations out, safety-clipped joint actions in (see `envs.base.Env`)."""

    __slots__ = ("_sim",)

    def __init__(self, task: str | TaskDef, **options: Any) -> None:
        """`options` are `TabletopSim`'s: image_size=256, control_substeps=25, render=True, render_config=None,
        view_size=None."""
        self._sim = TabletopSim(task, **options)

    @property
    def task_id(self) -> str:
        """The task's versioned id."""
        return self._sim.task_id

    @property
    def instruction(self) -> str:
        """The instruction of the current episode ("" before the first reset)."""
        return self._sim.instruction

    @property
    def step_budget(self) -> int:
        """The task's control-step budget Omega."""
        return self._sim.step_budget

    def reset(self, seed: int | None = None) -> Observation:
        """Sample the episode from `np.random.default_rng(seed)`, build its scene and return step 0."""
        return self._sim.reset(seed)

    def step(self, action: np.ndarray) -> Observation:
        """Clip `action` for safety, apply it for one control step and return the new observation."""
        return self._sim.step(action)

    def observe(self) -> Observation:
        """The current observation (renders both cameras unless render=False)."""
        return self._sim.observe()

    def view(self) -> Observation:
        """The current observation at the view resolution (`view_size`; the Task Manager's views)."""
        return self._sim.view()

    def embodiment_state(self) -> EmbodimentState:
        """Measured arm joints and gripper opening."""
        return self._sim.embodiment_state()

    def drive_to(self, target: EmbodimentState, max_steps: int) -> Observation:
        """Joint-space control of arm and gripper toward `target` until within tolerance or `max_steps` steps."""
        return self._sim.drive_to(target, max_steps)

    def close(self) -> None:
        """Release the renderer's GL context."""
        self._sim.close()


class TabletopJudge:
    """The `envs.base.EpisodeJudge` of a tabletop episode: reads the stages the core updates every step."""

    __slots__ = ("_sim",)

    def __init__(self, sim: TabletopSim) -> None:
        self._sim = sim

    def stage_names(self) -> tuple[str, ...]:
        """One name per stage predicate of the current episode."""
        return tuple(stage.name for stage in self._sim.instance.stages)

    def stage_status(self) -> tuple[bool, ...]:
        """Stage predicates psi_1..psi_K as of the latest step.

        Each stage's `update` runs once per control step (and at reset); its latest return value is reported.
        Stages latch themselves ("has happened") or are end-judged ("holds now", e.g. exactly N presses)."""
        return self._sim.stage_status()

    def reference_plan(self) -> dict[str, Any]:
        """A copy of the episode's reference decomposition (plan diagnostics and demos only)."""
        return copy.deepcopy(self._sim.instance.reference_plan)

    def verdict(self) -> Verdict:
        """The stages as they stand now; `success` when all hold, `sr_sub` the fraction that holds."""
        return Verdict(self.stage_names(), self.stage_status())


class TabletopPrivileged:
    """Simulator truth of a tabletop episode: for the scripted executor (an oracle), the labelled oracle upper bound
    (`oracle.py`) and tests, never a method's Task Manager. Read-only by convention; `physics` is the live (model,
    data)."""

    __slots__ = ("_sim",)

    def __init__(self, sim: TabletopSim) -> None:
        self._sim = sim

    @property
    def instance(self) -> TaskInstance:
        """The sampled episode (scene, stages, reference plan, hidden parameters)."""
        return self._sim.instance

    @property
    def physics(self) -> Physics:
        """The live (model, data) of the current episode."""
        return self._sim.physics

    @property
    def last_command(self) -> np.ndarray:
        """The last action that reached the simulator (after clipping)."""
        return self._sim.last_command

    def world_state(self) -> dict[str, Any]:
        """The core's `TabletopSim.world_state()` (what a served scripted WAM's mirror is set to)."""
        return self._sim.world_state()

    @property
    def step_index(self) -> int:
        """Control steps since reset."""
        return self._sim.step_index

    @property
    def renderer(self) -> DualCameraRenderer | None:
        """The dual-camera renderer (None with render=False)."""
        return self._sim.renderer

    @property
    def render_seconds(self) -> float:
        """Wall time the core has spent rendering (both resolutions), for cost breakdowns."""
        return self._sim.render_seconds

    @property
    def renders(self) -> int:
        """View pairs the core has rendered (both resolutions)."""
        return self._sim.renders

    def symbolic_state(self) -> SymbolicState:
        """Simulator truth in symbols at the current step."""
        return self._sim.symbolic_state()

    def embodiment_state(self) -> EmbodimentState:
        """Measured arm joints and gripper opening."""
        return self._sim.embodiment_state()

    def safe_action(self, action: np.ndarray) -> np.ndarray:
        """`action` after the safety clipping (does not step)."""
        return self._sim.safe_action(action)


@dataclass(frozen=True)
class TabletopEpisode:
    """The three faces of one tabletop core: hand `env` to the runtime, `judge` to evaluation and demos,
    `privileged` to the scripted executor."""

    env: TabletopEnv
    judge: TabletopJudge
    privileged: TabletopPrivileged

    def close(self) -> None:
        """Release the renderer's GL context."""
        self.env.close()


def make_tabletop(task: str | TaskDef, **options: Any) -> TabletopEpisode:
    """An env, its judge and its privileged handle over one new core of `task` (call `env.reset(seed)` next);
    `options` are `TabletopSim`'s: image_size=256, control_substeps=25, render=True, render_config=None,
    view_size=None, defer_views=False."""
    env = TabletopEnv(task, **options)
    sim = env._sim
    return TabletopEpisode(env, TabletopJudge(sim), TabletopPrivileged(sim))


# ----- gymnasium ---------------------------------------------------------------------------------------------
GYM_NAMESPACE = "harnesswam"


def gym_id(task_id: str) -> str:
    """``tabletop/<name>-v<k>`` -> ``harnesswam/tabletop-<name>-v<k>``."""
    family, _, rest = task_id.partition("/")
    if family != "tabletop" or not rest:
        raise UserError(f"not a tabletop task id: {task_id!r} (expected 'tabletop/<name>-v<k>')")
    return f"{GYM_NAMESPACE}/tabletop-{rest}"


def make_gym_env(task: str | TaskDef, **kwargs: Any) -> Any:
    """A `gymnasium.Env` over a tabletop episode of `task` (see `TabletopGymEnv`)."""
    gym = importlib.import_module("harnesswam.envs.tabletop._gym")
    return gym.TabletopGymEnv(task, **kwargs)


def register_gym_envs() -> tuple[str, ...]:
    """Register ``harnesswam/tabletop-<name>-v<k>`` for every task of the registry (idempotent); return the ids.

    Importing `harnesswam.envs.tabletop` calls this when gymnasium is installed."""
    import gymnasium

    from harnesswam.envs.tabletop.tasks import TASKS

    ids = []
    for task_id in TASKS:
        env_id = gym_id(task_id)
        if env_id not in gymnasium.registry:
            gymnasium.register(
                id=env_id, entry_point="harnesswam.envs.tabletop._gym:TabletopGymEnv", kwargs={"task": task_id}
            )
        ids.append(env_id)
    return tuple(ids)
