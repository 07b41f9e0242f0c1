"""The scripted oracle executor in the real simulator: skills succeed with failures off, fail honestly otherwise."""

from __future__ import annotations

import numpy as np
import pytest

from envs.tabletop.conftest import SceneTask, presses, reached, run_skill, standard_scene
from harnesswam.envs.tabletop.env import TabletopEpisode, make_tabletop
from harnesswam.envs.tabletop.executor import DEFAULT_HORIZON, FailureConfig, ScriptedExecutor, SkillStatus
from harnesswam.types import ActionChunk
from harnesswam.wam.base import WAM

SEEDS = (0, 1, 2)


def _episode(drawer: str = "middle_drawer", seed: int = 0, stages=tuple) -> TabletopEpisode:
    ep = make_tabletop(SceneTask(scene_fn=lambda r: standard_scene(r, drawer), stages_fn=stages), render=False)
    ep.env.reset(seed)
    return ep


def test_executor_is_a_wam_with_documented_metadata() -> None:
    ep = _episode()
    ex = ScriptedExecutor(ep.privileged, failures=FailureConfig.off())
    assert isinstance(ex, WAM)
    assert ex.metadata["action_horizon"] == DEFAULT_HORIZON and ex.metadata["oracle"] is True
    assert ex.status == SkillStatus("idle", None, 0)
    chunk = ex.infer(ep.env.observe())
    assert isinstance(chunk, ActionChunk) and chunk.actions.shape == (DEFAULT_HORIZON, 8)


@pytest.mark.parametrize("seed", SEEDS)
def test_pick_and_place_succeed_with_failures_off(seed: int) -> None:
    ep = _episode(seed=seed)
    ex = ScriptedExecutor(ep.privileged, failures=FailureConfig.off(), seed=seed)
    assert run_skill(ep.env, ex, "pick up the red cube").phase == "done"
    assert ep.privileged.symbolic_state().holding == "red_cube"
    assert run_skill(ep.env, ex, "place the red cube in the bowl").phase == "done"
    assert (
        ep.privileged.symbolic_state().location["red_cube"] == "bowl" and ep.privileged.symbolic_state().holding is None
    )
    assert run_skill(ep.env, ex, "pick up the yellow cylinder").phase == "done"
    assert run_skill(ep.env, ex, "place the yellow cylinder on the plate").phase == "done"
    assert ep.privileged.symbolic_state().location["yellow_cylinder"] == "plate"
    assert not any(int(w.number) for w in ep.privileged.physics.data.warning)


@pytest.mark.parametrize(("seed", "drawer"), [(0, "top_drawer"), (1, "middle_drawer"), (2, "bottom_drawer")])
def test_open_fetch_and_close_a_drawer_with_failures_off(seed: int, drawer: str) -> None:
    ep = _episode(drawer, seed)
    ex = ScriptedExecutor(ep.privileged, failures=FailureConfig.off(), seed=seed)
    assert run_skill(ep.env, ex, f"open the {drawer.replace('_', ' ')}").phase == "done"
    assert ep.privileged.symbolic_state().drawer_opening[drawer] > 0.85
    assert run_skill(ep.env, ex, "pick up the blue cylinder").phase == "done"
    assert run_skill(ep.env, ex, "place the blue cylinder on the table").phase == "done"
    assert ep.privileged.symbolic_state().location["blue_cylinder"] == "table"
    assert run_skill(ep.env, ex, f"close the {drawer.replace('_', ' ')}").phase == "done"
    assert ep.privileged.symbolic_state().drawer_opening[drawer] < 0.1
    assert run_skill(ep.env, ex, "go to the home pose").phase == "done"


@pytest.mark.parametrize("seed", SEEDS)
def test_each_press_counts_once(seed: int) -> None:
    ep = _episode(seed=seed, stages=lambda: (presses(2),))
    ex = ScriptedExecutor(ep.privileged, failures=FailureConfig.off(), seed=seed)
    assert run_skill(ep.env, ex, "press the button").phase == "done"
    assert ep.privileged.symbolic_state().button_presses == 1 and ep.judge.stage_status() == (False,)
    assert run_skill(ep.env, ex, "press the button").phase == "done"
    assert ep.privileged.symbolic_state().button_presses == 2 and ep.judge.stage_status() == (True,)


@pytest.mark.parametrize("prompt", ["put the red cube somewhere nice", "pick up the red ball", "open the fridge", ""])
def test_out_of_vocabulary_prompt_holds_still_and_makes_no_progress(prompt: str) -> None:
    ep = _episode(stages=lambda: (reached("red_cube", "plate"),))
    ex = ScriptedExecutor(ep.privileged, failures=FailureConfig.off())
    before = ep.privileged.symbolic_state()
    q_before = np.array(ep.env.embodiment_state().q)
    ex.reset(prompt)
    for _ in range(6):
        chunk = ex.infer(ep.env.observe())
        assert np.allclose(chunk.actions, ep.privileged.last_command)  # every action holds the current command
        for a in chunk.actions:
            ep.env.step(a)
    assert ex.status.phase == "unknown_prompt" and ex.status.steps == 60
    after = ep.privileged.symbolic_state()
    assert after.location == before.location and after.holding is None and ep.judge.stage_status() == (False,)
    for oid, p in after.object_pos.items():
        assert np.allclose(p, before.object_pos[oid], atol=1e-3)
    assert np.allclose(ep.env.embodiment_state().q, q_before, atol=0.01)


def test_picking_from_a_closed_drawer_fails_physically_with_a_precondition_failure() -> None:
    ep = _episode("middle_drawer")
    ex = ScriptedExecutor(ep.privileged, failures=FailureConfig.off())
    status = run_skill(ep.env, ex, "pick up the blue cylinder")
    assert status == SkillStatus("failed", "precondition", status.steps) and status.steps > 20  # it tried
    sym = ep.privileged.symbolic_state()
    assert sym.holding is None and sym.location["blue_cylinder"] == "middle_drawer"
    assert sym.drawer_opening["middle_drawer"] < 0.05


def test_placing_while_holding_nothing_fails_with_a_precondition_failure() -> None:
    ep = _episode()
    ex = ScriptedExecutor(ep.privileged, failures=FailureConfig.off())
    before = ep.privileged.symbolic_state().location
    status = run_skill(ep.env, ex, "place the red cube on the plate")
    assert status.phase == "failed" and status.failure == "precondition"
    assert ep.privileged.symbolic_state().location == before


def test_arguments_of_the_wrong_type_fail_without_motion() -> None:
    ep = _episode()
    ex = ScriptedExecutor(ep.privileged, failures=FailureConfig.off())
    ex.reset("pick up the top drawer")
    assert ex.status.phase == "failed" and ex.status.failure == "precondition"
    assert np.allclose(ex.infer(ep.env.observe()).actions, ep.privileged.last_command)


HIGH_FAILURES = FailureConfig(missed_grasp=0.5, drop=0.5, partial_open=0.5, stall=0.4)
SKILL_SEQUENCE = (
    "pick up the red cube",
    "place the red cube in the bowl",
    "open the top drawer",
    "go to the home pose",
)


def _failure_run(executor_seed: int) -> tuple[tuple[tuple[str, str | None, bool], ...], np.ndarray]:
    """Every skill of SKILL_SEQUENCE run to its end in one episode (scene seed 0) with high failure rates: the
    (phase, failure, injected) of each and every action sent."""
    ep = _episode(seed=0)
    ex = ScriptedExecutor(ep.privileged, failures=HIGH_FAILURES, seed=executor_seed)
    outcomes, actions = [], []
    for prompt in SKILL_SEQUENCE:
        ex.reset(prompt)
        obs = ep.env.observe()
        for _ in range(40):
            if ex.status.phase != "running":
                break
            for a in ex.infer(obs).actions:
                actions.append(a)
                obs = ep.env.step(a)
        outcomes.append((ex.status.phase, ex.status.failure, ex.status.injected))
    return tuple(outcomes), np.stack(actions)


def test_the_executor_seed_alone_decides_the_failures_and_actions_of_whole_skills() -> None:
    runs = {seed: (_failure_run(seed), _failure_run(seed)) for seed in (0, 1, 2)}
    for seed, ((out_a, act_a), (out_b, act_b)) in runs.items():
        assert out_a == out_b and np.array_equal(act_a, act_b), f"seed {seed}: two runs differ"
        assert any(injected for _, _, injected in out_a), f"seed {seed}: the high rates injected nothing"
    sequences = {seed: out for seed, ((out, _), _) in runs.items()}
    assert len(set(sequences.values())) == len(sequences), f"seeds draw the same failures: {sequences}"


def test_the_executor_is_built_with_the_privileged_handle_not_the_runtimes_env() -> None:
    ep = _episode()
    with pytest.raises(TypeError, match="TabletopPrivileged"):
        ScriptedExecutor(ep.env)


def test_failure_config_validates_rates() -> None:
    with pytest.raises(ValueError, match="missed_grasp"):
        FailureConfig(missed_grasp=1.5)
    with pytest.raises(ValueError, match="sum"):
        FailureConfig(partial_open=0.8, stall=0.5)
    assert FailureConfig.off().draw("pick", np.random.default_rng(0)) is None
