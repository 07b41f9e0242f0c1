"""Reference decompositions through the real scripted executor in the real simulator, failures off."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from harnesswam.envs.tabletop.rollout import (
    SkillSegment,
    StepRecord,
    executor_seed,
    make_reference_episode,
    motor_order,
    run_episode,
    run_reference,
    segments_summary,
)
from harnesswam.envs.tabletop.tasks import TASKS

SEEDS = range(5)


@pytest.mark.slow
@pytest.mark.parametrize("task_id", sorted(TASKS))
def test_reference_plan_completes_every_task_on_five_seeds(task_id: str) -> None:
    for seed in SEEDS:
        result = run_episode(task_id, seed)
        why = f"{task_id} seed {seed}: stages {result.stages}; {segments_summary(result.segments)}"
        assert all(s.outcome == "success" for s in result.segments), why
        assert result.success, why
        assert result.steps * 1.5 <= TASKS[task_id].step_budget, f"budget too tight: {result.steps} steps; {why}"


def test_records_and_segments_tile_the_episode() -> None:
    ep, executor = make_reference_episode("tabletop/counting-press-interleaved-v0", 1)
    try:
        plan = ep.judge.reference_plan()
        records = list(run_reference(ep, executor))
        steps = [r for r in records if isinstance(r, StepRecord)]
        segments = [r for r in records if isinstance(r, SkillSegment)]
        motor = [n for n in motor_order(plan) if n["kind"] == "motor"]
        assert [s.node_id for s in segments] == [n["id"] for n in motor], "one segment per motor node, in order"
        assert [r.obs.step for r in steps] == list(range(len(steps))) == list(range(ep.privileged.step_index))
        assert segments[0].start == 0 and segments[-1].end == len(steps) - 1
        assert all(b.start == a.end + 1 for a, b in itertools.pairwise(segments))
        for seg in segments:
            assert {r.skill for r in steps[seg.start : seg.end + 1]} == {segments.index(seg)}
        assert segments[0].prompt == "press the button" and segments[-1].prompt == "press the button"
        assert all(r.action.shape == (8,) and np.isfinite(r.action).all() for r in steps)
        assert all(ep.judge.stage_status())
    finally:
        ep.close()


def test_an_extra_press_makes_exactly_n_false_in_the_env() -> None:
    ep, executor = make_reference_episode("tabletop/counting-press-v0", 0)
    try:
        list(run_reference(ep, executor))
        assert ep.judge.stage_status() == (True, True)
        executor.reset("press the button")
        obs = ep.env.observe()
        while executor.status.phase == "running":
            for action in executor.infer(obs).actions:
                obs = ep.env.step(action)
        assert ep.privileged.symbolic_state().button_presses == ep.privileged.instance.params["n"] + 1
        assert ep.judge.stage_status() == (False, True)
    finally:
        ep.close()


def test_failed_skills_are_labelled_and_a_dropped_object_is_picked_again() -> None:
    from harnesswam.envs.tabletop.executor import FailureConfig

    always_drop = FailureConfig(missed_grasp=0.0, drop=1.0, partial_open=0.0, stall=0.0)
    result = run_episode("tabletop/sequence-refill-v0", 0, failures=always_drop, retries=1)
    ops = [(s.prompt.split()[0], s.outcome) for s in result.segments]
    assert ops[:4] == [("pick", "success"), ("place", "drop"), ("pick", "success"), ("place", "drop")]
    assert result.segments[2].prompt == result.segments[0].prompt, "the retry re-picks the dropped object"
    assert [(s.op, s.injected) for s in result.segments[:4]] == [("pick", False), ("place", True)] * 2
    assert {o for _, o in ops} <= {"success", "drop", "budget"}
    assert not result.success
    ends_by_budget = result.segments[-1].outcome == "budget"
    assert ends_by_budget == (result.steps >= TASKS["tabletop/sequence-refill-v0"].step_budget)


def test_episodes_of_different_tasks_on_one_seed_draw_independent_failures() -> None:
    from harnesswam.envs.tabletop.executor import FailureConfig

    def draws(task_id: str, seed: int) -> list[str | None]:
        rng = np.random.default_rng(executor_seed(task_id, seed))
        return [FailureConfig(missed_grasp=0.5).draw("pick", rng) for _ in range(32)]

    ids = sorted(TASKS)
    assert draws(ids[0], 0) == draws(ids[0], 0), "deterministic per (task, seed)"
    assert len({tuple(draws(t, 0)) for t in ids}) == len(ids), "one seed must not repeat a draw sequence across tasks"
    assert draws(ids[0], 0) != draws(ids[0], 1)
