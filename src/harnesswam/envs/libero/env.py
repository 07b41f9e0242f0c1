"""A LIBERO episode's three faces, as the tabletop suite has them (`envs.tabletop.env`):

- `env`, a `LiberoEnv`: the `envs.base.Env` the runtime drives (exactly the protocol's names; nothing on it returns
  simulator truth);
- `judge`, a `LiberoJudge`: the stage checks psi_k of the BDDL goal, SR_RC, the reference plan, the verdict;
- `privileged`, a `LiberoPrivileged`: simulator truth for the scripted executor, the labelled oracle perception and
  tests, never a method's Task Manager.

`make_libero("libero/libero_10-0")` builds them over one `core.LiberoSim`.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import numpy as np

from harnesswam.envs.base import Verdict
from harnesswam.envs.libero.core import LiberoSim
from harnesswam.envs.libero.scene import LiberoScene
from harnesswam.envs.libero.stages import TransitionMonitor, reference_plan, stage_name
from harnesswam.envs.libero.tasks import STEP_BUDGET, LiberoTask
from harnesswam.types import EmbodimentState, Observation


class LiberoEnv:
    """The Env the runtime drives: LIBERO's 7-d OSC actions in, two upright views and q, u out."""

    __slots__ = ("_sim",)

    def __init__(self, sim: LiberoSim) -> None:
        self._sim = sim

    @property
    def task_id(self) -> str:
        return self._sim.task_id

    @property
    def instruction(self) -> str:
        return self._sim.instruction

    @property
    def step_budget(self) -> int:
        return STEP_BUDGET

    def reset(self, seed: int | None = None) -> Observation:
        """Official init state ``seed mod 50``, settled; step 0."""
        return self._sim.reset(seed)

    def step(self, action: np.ndarray) -> Observation:
        """One 20 Hz step of a 7-d OSC_POSE delta + gripper action (clipped to [-1, 1])."""
        return self._sim.step(action)

    def observe(self) -> Observation:
        return self._sim.observe()

    def view(self) -> Observation:
        return self._sim.view()

    def embodiment_state(self) -> EmbodimentState:
        return self._sim.embodiment_state()

    def drive_to(self, target: EmbodimentState, max_steps: int) -> Observation:
        """Joint-position control of arm and gripper toward `target` (LIBERO's JOINT_POSITION controller)."""
        return self._sim.drive_to(target, max_steps)

    def close(self) -> None:
        self._sim.close()


class LiberoJudge:
    """The `envs.base.EpisodeJudge` of a LIBERO episode: the goal's conjuncts as stages, and SR_RC."""

    __slots__ = ("_monitor", "_sim")

    def __init__(self, sim: LiberoSim, transitions: TransitionMonitor | None = None) -> None:
        self._sim = sim
        self._monitor = transitions or TransitionMonitor.of_goal(sim.problem.goal)
        sim.step_hooks.append(lambda: self._monitor.update(sim.predicate))
        sim.reset_hooks.append(self._monitor.reset)

    def stage_names(self) -> tuple[str, ...]:
        return tuple(stage_name(lit, self._sim.scene) for lit in self._sim.problem.goal)

    def stage_status(self) -> tuple[bool, ...]:
        """Each goal conjunct evaluated now by LIBERO (all true = LIBERO's check_success)."""
        return tuple(self._sim.predicate(lit) for lit in self._sim.problem.goal)

    def sr_rc(self) -> float:
        """RoboCerebra's SR_RC of the episode so far (`stages.TransitionMonitor`)."""
        return self._monitor.sr_rc

    def reference_plan(self) -> dict[str, Any]:
        return copy.deepcopy(reference_plan(self._sim.problem.goal, self._sim.scene, self._sim.problem.language))

    def verdict(self) -> Verdict:
        return Verdict(self.stage_names(), self.stage_status())

    def metrics(self) -> dict[str, float]:
        """The scores beside the stages an episode result carries: RoboCerebra's SR_RC."""
        return {"sr_rc": self.sr_rc()}


class LiberoPrivileged:
    """Simulator truth of a LIBERO episode (the scripted executor, the labelled oracle perception, tests)."""

    __slots__ = ("_sim",)

    def __init__(self, sim: LiberoSim) -> None:
        self._sim = sim

    @property
    def sim(self) -> LiberoSim:
        return self._sim

    @property
    def scene(self) -> LiberoScene:
        return self._sim.scene

    @property
    def step_index(self) -> int:
        return self._sim.step_index

    def predicate(self, literal: tuple[str, ...]) -> bool:
        return self._sim.predicate(literal)

    def held(self) -> str | None:
        """The entity id of the movable object both finger pads touch now, or None (`LiberoSim.held`)."""
        return self._sim.held()

    def embodiment_state(self) -> EmbodimentState:
        return self._sim.embodiment_state()


@dataclass(frozen=True)
class LiberoEpisode:
    """The three faces of one LIBERO core."""

    env: LiberoEnv
    judge: LiberoJudge
    privileged: LiberoPrivileged

    def close(self) -> None:
        self.env.close()


def make_libero(task: str | LiberoTask, **options: Any) -> LiberoEpisode:
    """An env, its judge and its privileged handle over one new core of `task` (then `env.reset(seed)`);
    `options` are `LiberoSim`'s: image_size=128, view_size=256."""
    sim = LiberoSim(task, **options)
    return LiberoEpisode(LiberoEnv(sim), LiberoJudge(sim), LiberoPrivileged(sim))
