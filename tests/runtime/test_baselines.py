"""The two WAM baselines on the real simulator, with the scripted executor as the WAM and the embedded reasoner:
WAM + Whole Task and WAM + Static Plan (`runtime/baselines.py`)."""

from __future__ import annotations

import pytest

from harnesswam.envs.tabletop.calibration import tabletop_calibration
from harnesswam.envs.tabletop.env import make_tabletop
from harnesswam.envs.tabletop.executor import FailureConfig, ScriptedExecutor
from harnesswam.errors import UserError
from harnesswam.manager.manager import TaskManager
from harnesswam.manager.perception.perceiver import TabletopPerceiver
from harnesswam.manager.reasoners.base import ORACLE_LABEL, ORACLE_METHOD
from harnesswam.manager.reasoners.embedded import EmbeddedReasoner
from harnesswam.progress.estimator import ProgressEstimator
from harnesswam.runtime.baselines import WholeTask, make_runner, method_label
from harnesswam.runtime.config import preset
from harnesswam.runtime.episode import run_episode
from harnesswam.runtime.harness import Harness
from harnesswam.runtime.planning import FixedPlan
from harnesswam.runtime.trace import Trace
from harnesswam.skills.capabilities import CapabilityProfile
from harnesswam.types import ExitStatus

PROFILE = CapabilityProfile.scripted_tabletop()


@pytest.fixture(scope="module")
def estimator() -> ProgressEstimator:
    return ProgressEstimator.load()


def _manager() -> TaskManager:
    return TaskManager(EmbeddedReasoner(TabletopPerceiver(tabletop_calibration())))


def _episode(task: str, seed: int, method: str, estimator: ProgressEstimator, image_size: int = 256):
    ep = make_tabletop(task, render=True, image_size=image_size)
    try:
        wam = ScriptedExecutor(ep.privileged, failures=FailureConfig.off(), seed=seed)
        trace = Trace(keyframe_size=0)
        runner = make_runner(method, _manager(), estimator, PROFILE, preset(), trace)
        result = run_episode(ep.env, ep.judge, wam, runner, seed=seed, method=method)
        return result, trace.records
    finally:
        ep.close()


def test_make_runner_builds_each_method_and_refuses_what_does_not_apply(estimator) -> None:
    assert isinstance(make_runner("whole-task", None, None, PROFILE), WholeTask)
    static = make_runner("static-plan", _manager(), estimator, PROFILE)
    assert isinstance(static, Harness) and static.parts.planning is FixedPlan
    full = make_runner("harnesswam", _manager(), estimator, PROFILE, preset("wo-recovery"))
    assert isinstance(full, Harness) and full.config.ablation == "wo-recovery"
    with pytest.raises(UserError, match="apply to harnesswam, not to the static-plan"):
        make_runner("static-plan", _manager(), estimator, PROFILE, preset("wo-recovery"))
    with pytest.raises(UserError, match="unknown method 'planner'"):
        make_runner("planner", _manager(), estimator, PROFILE)
    with pytest.raises(UserError, match="needs a Task Manager"):
        make_runner("harnesswam", None, estimator, PROFILE)
    assert method_label(ORACLE_METHOD) == ORACLE_LABEL and "upper bound" in ORACLE_LABEL
    assert method_label("static-plan") == "static-plan"


def test_whole_task_gives_the_global_instruction_for_the_whole_budget_and_the_scripted_executor_cannot_act(
    estimator,
) -> None:
    """The scripted executor understands only canonical skill prompts: under the global instruction it holds still
    for the whole budget, and the judge finds no stage done. This is what the baseline measures with it."""
    result, records = _episode("tabletop/sequence-refill-v0", 4, "whole-task", estimator, image_size=64)
    start = next(r for r in records if r["kind"] == "episode_start")
    assert result.status is ExitStatus.BUDGET and result.steps == start["budget"]
    assert result.manager_calls == 0 and not any(result.stages.values())
    (node,) = [r for r in records if r["kind"] == "node_start"]
    assert node["prompt"] == start["instruction"]
    assert not [r for r in records if r["kind"] in ("call", "plan", "decision", "event")]


def test_static_plan_runs_its_plan_without_asking_the_task_manager_at_events(estimator) -> None:
    result, records = _episode("tabletop/transfer-bin-v0", 5, "static-plan", estimator)
    assert result.status is ExitStatus.SUCCESS and all(result.stages.values()), result.reason
    decisions = [r for r in records if r["kind"] == "decision"]
    assert decisions and all(r["reason"].startswith("static plan:") for r in decisions)
    kinds = [r["call"]["kind"] for r in records if r["kind"] == "call"]
    assert "decide" not in kinds and kinds.count("plan") == 1  # one plan, never a decision by the Task Manager
    assert not [r for r in records if r["kind"] in ("recovery", "revision")]


def test_static_plan_without_memory_cannot_find_what_it_saw_in_a_drawer_that_is_closed_again(estimator) -> None:
    """Occlusion search: the plan looks into every drawer and closes it, then searches. Static Plan serves the
    search from the current view only (no memory), sees nothing, and cannot replan: the episode fails where the
    full method succeeds (tests/runtime/test_harness_episodes.py, the same seed)."""
    result, records = _episode("tabletop/occlusion-search-v0", 11, "static-plan", estimator)
    assert result.status is ExitStatus.FAILURE and result.reason.startswith("static plan: no replanning")
    assert not all(result.stages.values())
    assert not [r for r in records if r["kind"] == "binding"]
    assert [r["kind"] for r in records if r["kind"] in ("plan", "revision")] == ["plan"]


def test_static_plan_says_why_a_node_it_cannot_revise_has_no_prompt(estimator) -> None:
    """Sequence reveal: the plan binds the hidden object's variable to what the Task Manager saw once; Static Plan
    keeps no memory, so the next revision no longer projects (the entity left the scene belief) and the node stays
    without a prompt. The episode ends naming that projection failure, not an empty list of unbound variables."""
    result, _ = _episode("tabletop/sequence-reveal-v0", 10000, "static-plan", estimator, image_size=128)
    assert result.status is ExitStatus.FAILURE
    assert "has no executable prompt" in result.reason and "unbound: )" not in result.reason
    assert "unbound" not in result.reason and "scene" in result.reason, result.reason
