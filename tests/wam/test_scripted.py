"""The scripted oracle executor in the real simulator: skills succeed with failures off, fail honestly otherwise."""

from __future__ import annotations

import numpy as np
import pytest

from envs.tabletop.conftest import LocationStage, PressStage, SceneTask, run_skill, standard_scene
from harnesswam.envs.tabletop.env import TabletopEnv
from harnesswam.types import ActionChunk
from harnesswam.wam.base import WAM
from harnesswam.wam.scripted import DEFAULT_HORIZON, FailureConfig, ScriptedExecutor, SkillStatus

SEEDS = (0, 1, 2)


def _env(drawer: str = "middle_drawer", seed: int = 0, stages=tuple) -> TabletopEnv:
    env = TabletopEnv(SceneTask(scene_fn=lambda r: standard_scene(r, drawer), stages_fn=stages), render=False)
    env.reset(seed)
    return env


def test_executor_is_a_wam_with_documented_metadata() -> None:
    env = _env()
    ex = ScriptedExecutor(env, failures=FailureConfig.off())
    assert isinstance(ex, WAM)
    assert ex.metadata["action_horizon"] == DEFAULT_HORIZON and ex.metadata["oracle"] is True
    assert ex.status == SkillStatus("idle", None, 0)
    chunk = ex.infer(env.observe())
    assert isinstance(chunk, ActionChunk) and chunk.actions.shape == (DEFAULT_HORIZON, 8)


@pytest.mark.parametrize("seed", SEEDS)
def test_pick_and_place_succeed_with_failures_off(seed: int) -> None:
    env = _env(seed=seed)
    ex = ScriptedExecutor(env, failures=FailureConfig.off(), seed=seed)
    assert run_skill(env, ex, "pick up the red cube").phase == "done"
    assert env.symbolic_state().holding == "red_cube"
    assert run_skill(env, ex, "place the red cube in the bowl").phase == "done"
    assert env.symbolic_state().location["red_cube"] == "bowl" and env.symbolic_state().holding is None
    assert run_skill(env, ex, "pick up the yellow cylinder").phase == "done"
    assert run_skill(env, ex, "place the yellow cylinder on the plate").phase == "done"
    assert env.symbolic_state().location["yellow_cylinder"] == "plate"
    assert not any(int(w.number) for w in env.physics.data.warning)


@pytest.mark.parametrize(("seed", "drawer"), [(0, "top_drawer"), (1, "middle_drawer"), (2, "bottom_drawer")])
def test_open_fetch_and_close_a_drawer_with_failures_off(seed: int, drawer: str) -> None:
    env = _env(drawer, seed)
    ex = ScriptedExecutor(env, failures=FailureConfig.off(), seed=seed)
    assert run_skill(env, ex, f"open the {drawer.replace('_', ' ')}").phase == "done"
    assert env.symbolic_state().drawer_opening[drawer] > 0.85
    assert run_skill(env, ex, "pick up the blue cylinder").phase == "done"
    assert run_skill(env, ex, "place the blue cylinder on the table").phase == "done"
    assert env.symbolic_state().location["blue_cylinder"] == "table"
    assert run_skill(env, ex, f"close the {drawer.replace('_', ' ')}").phase == "done"
    assert env.symbolic_state().drawer_opening[drawer] < 0.1
    assert run_skill(env, ex, "go to the home pose").phase == "done"


@pytest.mark.parametrize("seed", SEEDS)
def test_each_press_counts_once(seed: int) -> None:
    env = _env(seed=seed, stages=lambda: (PressStage(2),))
    ex = ScriptedExecutor(env, failures=FailureConfig.off(), seed=seed)
    assert run_skill(env, ex, "press the button").phase == "done"
    assert env.symbolic_state().button_presses == 1 and env.subtask_status() == (False,)
    assert run_skill(env, ex, "press the button").phase == "done"
    assert env.symbolic_state().button_presses == 2 and env.subtask_status() == (True,)


@pytest.mark.parametrize("prompt", ["put the red cube somewhere nice", "pick up the red ball", "open the fridge", ""])
def test_out_of_vocabulary_prompt_holds_still_and_makes_no_progress(prompt: str) -> None:
    env = _env(stages=lambda: (LocationStage("red_cube", "plate"),))
    ex = ScriptedExecutor(env, failures=FailureConfig.off())
    before = env.symbolic_state()
    q_before = np.array(env.embodiment_state().q)
    ex.reset(prompt)
    for _ in range(6):
        chunk = ex.infer(env.observe())
        assert np.allclose(chunk.actions, env.last_command)  # every action holds the current command
        for a in chunk.actions:
            env.step(a)
    assert ex.status.phase == "unknown_prompt" and ex.status.steps == 60
    after = env.symbolic_state()
    assert after.location == before.location and after.holding is None and env.subtask_status() == (False,)
    for oid, p in after.object_pos.items():
        assert np.allclose(p, before.object_pos[oid], atol=1e-3)
    assert np.allclose(env.embodiment_state().q, q_before, atol=0.01)


def test_picking_from_a_closed_drawer_fails_physically_with_a_precondition_failure() -> None:
    env = _env("middle_drawer")
    ex = ScriptedExecutor(env, failures=FailureConfig.off())
    status = run_skill(env, ex, "pick up the blue cylinder")
    assert status == SkillStatus("failed", "precondition", status.steps) and status.steps > 20  # it tried
    sym = env.symbolic_state()
    assert sym.holding is None and sym.location["blue_cylinder"] == "middle_drawer"
    assert sym.drawer_opening["middle_drawer"] < 0.05


def test_placing_while_holding_nothing_fails_with_a_precondition_failure() -> None:
    env = _env()
    ex = ScriptedExecutor(env, failures=FailureConfig.off())
    before = env.symbolic_state().location
    status = run_skill(env, ex, "place the red cube on the plate")
    assert status.phase == "failed" and status.failure == "precondition"
    assert env.symbolic_state().location == before


def test_arguments_of_the_wrong_type_fail_without_motion() -> None:
    env = _env()
    ex = ScriptedExecutor(env, failures=FailureConfig.off())
    ex.reset("pick up the top drawer")
    assert ex.status.phase == "failed" and ex.status.failure == "precondition"
    assert np.allclose(ex.infer(env.observe()).actions, env.last_command)


def test_same_seed_same_failures_and_actions() -> None:
    def actions(seed: int) -> np.ndarray:
        env = _env(seed=0)
        ex = ScriptedExecutor(env, failures=FailureConfig(missed_grasp=0.5), seed=seed)
        ex.reset("pick up the red cube")
        return np.concatenate([ex.infer(env.observe()).actions for _ in range(1)])

    assert np.array_equal(actions(4), actions(4))


def test_failure_config_validates_rates() -> None:
    with pytest.raises(ValueError, match="missed_grasp"):
        FailureConfig(missed_grasp=1.5)
    with pytest.raises(ValueError, match="sum"):
        FailureConfig(partial_open=0.8, stall=0.5)
    assert FailureConfig.off().draw("pick", np.random.default_rng(0)) is None
