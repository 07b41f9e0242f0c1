"""Every scene variant compiles and steps one simulated second under random actions without a MuJoCo warning."""

from __future__ import annotations

import numpy as np
import pytest

from harnesswam.envs.tabletop import scene as S
from harnesswam.envs.tabletop.env import TabletopEpisode, make_tabletop
from harnesswam.envs.tabletop.spec import (
    CONTAINER_SLOTS,
    DRAWERS,
    OBJECT_SLOTS,
    ContainerSpec,
    ObjectSpec,
    SceneSpec,
)
from harnesswam.envs.tabletop.tasks import TASKS

from .conftest import SceneTask, standard_scene

THREE = ("red", "blue", "green")
KINDS = ("plate", "bowl", "bin")


def _variants() -> dict[str, SceneSpec]:
    rng = np.random.default_rng(0)
    out = {f"standard-{d}": standard_scene(rng, d) for d in DRAWERS}
    out["drawer-open"] = standard_scene(rng, "top_drawer", opening=1.0)
    out["bare"] = SceneSpec(objects=(ObjectSpec("red_cube", "red", "cube", xy=OBJECT_SLOTS["o0"]),))
    out["crowded"] = SceneSpec(
        objects=(
            ObjectSpec("red_cube", "red", "cube", inside="bowl"),
            ObjectSpec("green_cube", "green", "cube", inside="bowl"),
            ObjectSpec("blue_cube", "blue", "cube", inside="plate"),
            ObjectSpec("yellow_cube", "yellow", "cube", inside="bin"),
            ObjectSpec("purple_cylinder", "purple", "cylinder", inside="bottom_drawer"),
            ObjectSpec("orange_cylinder", "orange", "cylinder", inside="bottom_drawer"),
        ),
        containers=tuple(ContainerSpec(k, k, CONTAINER_SLOTS[s]) for k, s in zip(KINDS, CONTAINER_SLOTS, strict=True)),
        drawer_opening={"middle_drawer": 0.5},
        button=True,
    )
    return out


SCENES = _variants()
TASK_SEEDS = (0, 1, 2)


def _no_warnings(ep: TabletopEpisode) -> list[int]:
    return [int(w.number) for w in ep.privileged.physics.data.warning]


@pytest.mark.parametrize("name", sorted(SCENES))
def test_scene_compiles_and_steps_one_second_under_random_actions(name: str) -> None:
    spec = SCENES[name]
    ep = make_tabletop(SceneTask(scene_fn=lambda _r: spec, stages_fn=tuple), render=False)
    ep.env.reset(seed=1)
    rng = np.random.default_rng(7)
    lo, hi = np.append(S.JOINT_LIMITS, [[0, 1]], axis=0).T
    for _ in range(20):  # 20 control steps x 50 ms = 1 s
        ep.env.step(rng.uniform(lo, hi))
    assert ep.privileged.physics.data.time == pytest.approx(1.0 + 100 * 0.002, abs=1e-9)
    assert not any(_no_warnings(ep)), f"{name}: MuJoCo warnings {_no_warnings(ep)}"
    assert np.all(np.isfinite(ep.privileged.physics.data.qpos))


def _one_second_of_random_actions(ep: TabletopEpisode, rng: np.random.Generator) -> None:
    lo, hi = np.append(S.JOINT_LIMITS, [[0, 1]], axis=0).T
    for _ in range(20):  # 20 control steps x 50 ms = 1 s
        ep.env.step(rng.uniform(lo, hi))


@pytest.mark.parametrize("seed", TASK_SEEDS)
@pytest.mark.parametrize("task_id", sorted(TASKS))
def test_every_task_steps_one_second_without_warnings_on_several_seeds(task_id: str, seed: int) -> None:
    ep = make_tabletop(task_id, render=False)
    ep.env.reset(seed)
    t0 = ep.privileged.physics.data.time
    _one_second_of_random_actions(ep, np.random.default_rng(100 + seed))
    assert ep.privileged.physics.data.time - t0 == pytest.approx(1.0, abs=1e-9)
    assert not any(_no_warnings(ep)), f"{task_id} seed {seed}: MuJoCo warnings {_no_warnings(ep)}"
    assert np.all(np.isfinite(ep.privileged.physics.data.qpos))


def test_objects_start_where_the_spec_says() -> None:
    spec = _variants()["crowded"]
    ep = make_tabletop(SceneTask(scene_fn=lambda _r: spec, stages_fn=tuple), render=False)
    ep.env.reset(seed=0)
    loc = ep.privileged.symbolic_state().location
    assert loc == {
        "red_cube": "bowl",
        "green_cube": "bowl",
        "blue_cube": "plate",
        "yellow_cube": "bin",
        "purple_cylinder": "bottom_drawer",
        "orange_cylinder": "bottom_drawer",
    }
    assert ep.privileged.symbolic_state().drawer_opening["middle_drawer"] == pytest.approx(0.5, abs=0.01)
    assert (
        ep.privileged.symbolic_state().holding is None
        and ep.privileged.symbolic_state().gripper_opening == pytest.approx(1.0, abs=0.02)
    )


def test_home_pose_points_the_tool_straight_down_at_transit_height() -> None:
    ep = make_tabletop(SceneTask(), render=False)
    ep.env.reset(seed=0)
    m, d = ep.privileged.physics
    assert np.allclose(d.site_xpos[m.site("tcp").id], (0.45, 0.0, 0.30), atol=2e-3)
    assert np.allclose(d.site_xmat[m.site("tcp").id].reshape(3, 3) @ [0, 0, 1], (0, 0, -1), atol=1e-3)


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        (SceneSpec(objects=(ObjectSpec("red_cube", "red", "cube", inside="bowl"),)), "unknown container"),
        (SceneSpec(objects=(ObjectSpec("red_cube", "red", "cube", xy=(0.5, 0)),) * 2), "duplicate"),
        (SceneSpec(objects=tuple(ObjectSpec(f"{c}_cube", c, "cube", inside="top_drawer") for c in THREE)), "at most 2"),
        (SceneSpec(objects=(), drawer_opening={"top_drawer": 1.5}), "drawer_opening"),
    ],
)
def test_invalid_scene_specs_are_rejected_by_name(spec: SceneSpec, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        S.build_scene(spec)


@pytest.mark.parametrize(
    ("pos", "where"),
    [((0.40, -0.36, 0.05), "bin"), ((0.40, -0.12, 0.04), "bowl"), ((0.40, 0.11, 0.035), "plate"),
     ((0.60, 0.0, 0.02), "table"), ((0.9, 0.5, -0.7), "floor"), ((0.43, 0.49, 0.15), "middle_drawer")],
)  # fmt: skip
def test_locations_come_from_geometry(pos: tuple[float, float, float], where: str) -> None:
    spec = SceneSpec(
        objects=(ObjectSpec("red_cube", "red", "cube", xy=OBJECT_SLOTS["o0"]),),
        containers=tuple(ContainerSpec(k, k, CONTAINER_SLOTS[s]) for k, s in zip(("plate", "bowl", "bin"),
                         ("c0", "c1", "c2"), strict=True)),
    )  # fmt: skip
    ep = make_tabletop(SceneTask(scene_fn=lambda _r: spec, stages_fn=tuple), render=False)
    ep.env.reset(seed=0)
    model, data = ep.privileged.physics
    adr = model.joint("red_cube_free").qposadr[0]
    data.qpos[adr : adr + 3] = pos  # test only: put the object there and read its location
    data.qvel[model.joint("red_cube_free").dofadr[0] :][:6] = 0
    ep.env.step(ep.privileged.last_command)
    assert ep.privileged.symbolic_state().location["red_cube"] == where
