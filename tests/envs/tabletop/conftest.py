"""A test-only TaskDef that builds scenes from SceneSpec directly (the task registry is tested elsewhere), with the
suite's real stage classes."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pytest

from harnesswam.envs.tabletop.spec import (
    CONTAINER_SLOTS,
    OBJECT_SLOTS,
    SLOT_JITTER,
    ContainerSpec,
    ObjectSpec,
    SceneSpec,
    Stage,
    TaskInstance,
)
from harnesswam.envs.tabletop.tasks.stages import At, Hold, Presses, Reach


def reached(obj: str, where: str, name: str = "reached") -> Stage:
    """Latched: satisfied from the first step `obj` rests at `where` (not held)."""
    return Reach(name, At(obj, where), history=False)


def at_now(obj: str, where: str, name: str = "at now") -> Stage:
    """End-judged: satisfied while `obj` rests at `where`."""
    return Hold(name, At(obj, where), history=False)


def presses(n: int, name: str = "presses") -> Stage:
    """End-judged: the button has been pressed exactly `n` times."""
    return Hold(name, Presses(n), history=True)


def _jitter(rng: np.random.Generator, xy: tuple[float, float]) -> tuple[float, float]:
    dx, dy = rng.uniform(-SLOT_JITTER, SLOT_JITTER, size=2)
    return (round(xy[0] + float(dx), 4), round(xy[1] + float(dy), 4))


def standard_scene(rng: np.random.Generator, drawer: str = "middle_drawer", opening: float = 0.0) -> SceneSpec:
    """Red cube and yellow cylinder on the table, blue cylinder in `drawer`, green cube in the bin, all containers."""
    slots = rng.permutation(sorted(OBJECT_SLOTS))
    return SceneSpec(
        objects=(
            ObjectSpec("red_cube", "red", "cube", xy=_jitter(rng, OBJECT_SLOTS[slots[0]])),
            ObjectSpec("yellow_cylinder", "yellow", "cylinder", xy=_jitter(rng, OBJECT_SLOTS[slots[1]])),
            ObjectSpec("blue_cylinder", "blue", "cylinder", inside=drawer),
            ObjectSpec("green_cube", "green", "cube", inside="bin"),
        ),
        containers=(
            ContainerSpec("plate", "plate", _jitter(rng, CONTAINER_SLOTS["c0"])),
            ContainerSpec("bowl", "bowl", _jitter(rng, CONTAINER_SLOTS["c1"])),
            ContainerSpec("bin", "bin", _jitter(rng, CONTAINER_SLOTS["c2"])),
        ),
        drawer_opening={drawer: opening},
        button=True,
    )


@dataclass
class SceneTask:
    """A TaskDef over a scene function; stages are rebuilt per instance (they keep history)."""

    scene_fn: Callable[[np.random.Generator], SceneSpec] = standard_scene
    stages_fn: Callable[[], tuple[Stage, ...]] = lambda: (reached("red_cube", "plate"), presses(1))
    id: str = "tabletop/test-scene-v0"
    family: str = "transfer"
    step_budget: int = 400
    instruction: str = "put the red cube on the plate, then press the button"
    plan: dict = field(default_factory=lambda: {"format": "harnesswam.plan/v1", "nodes": []})

    def sample(self, rng: np.random.Generator) -> TaskInstance:
        return TaskInstance(
            scene=self.scene_fn(rng), instruction=self.instruction, stages=self.stages_fn(), reference_plan=self.plan
        )


@pytest.fixture
def scene_task() -> SceneTask:
    return SceneTask()


def run_skill(env, executor, prompt: str, max_chunks: int = 40):
    """Execute one skill with `executor` in `env` to its end (or `max_chunks` chunks); return its status."""
    executor.reset(prompt)
    obs = env.observe()
    for _ in range(max_chunks):
        if executor.status.phase != "running":
            break
        for a in executor.infer(obs).actions:
            obs = env.step(a)
    return executor.status
