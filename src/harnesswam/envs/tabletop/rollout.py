"""Run a task's reference decomposition through the scripted executor: demonstrations and suite self-checks.

The episode's three faces (`env.make_tabletop`) are used as the rule allows: the plan comes from the judge, the
steps go through the env, and the executor reads simulator truth through the privileged handle. Motor nodes run in
dependency order (`state.graph.TaskGraph`); each becomes one skill: its canonical prompt goes to `executor.reset`,
then the env is stepped with `executor.infer(obs)` chunks until the executor reports done/failed, or the
per-skill step cap or the task budget runs out. Cognitive nodes (`observe`) take no control steps. The skill
outcome comes from the executor's oracle status, which only demonstrations and tests may read.

A failed skill is retried up to `retries` times (a failed `place` whose object was dropped re-runs its `pick`
first), so demonstrations with injected failures contain failure segments followed by recoveries.
"""

from __future__ import annotations

import zlib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from harnesswam.envs.tabletop.env import TabletopEpisode, make_tabletop
from harnesswam.envs.tabletop.executor import FailureConfig, ScriptedExecutor
from harnesswam.skills.capabilities import CapabilityProfile
from harnesswam.state.graph import GraphError, TaskGraph
from harnesswam.types import Observation

DEFAULT_SKILL_STEPS = 400  # control steps one skill may take before it is cut off (outcome "timeout")


@dataclass(frozen=True)
class StepRecord:
    """One control step: the observation the action was computed from, and the action sent."""

    obs: Observation  # frame t (before the action)
    action: np.ndarray  # (8,) float64 as sent to env.step
    skill: int  # index of the running skill segment


@dataclass(frozen=True)
class SkillSegment:
    """One skill execution: frames start..end (inclusive) of the episode; end < start if it took no step."""

    node_id: str
    prompt: str
    start: int
    end: int
    outcome: str  # "success", the executor's failure kind, "timeout", "budget" or "unknown_prompt"
    injected: bool = False  # the failure was injected by the executor's FailureConfig (not spontaneous)
    op: str = ""  # the node's op (pick, place, open, close, press, go_home)


@dataclass(frozen=True)
class RolloutResult:
    """What one reference episode achieved."""

    task_id: str
    seed: int
    instruction: str
    segments: tuple[SkillSegment, ...]
    stages: tuple[bool, ...]  # psi_1..psi_K after the last step
    steps: int

    @property
    def success(self) -> bool:
        return all(self.stages)


def motor_order(plan: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The plan's nodes in the order `TaskGraph.next_ready` runs them when each succeeds (stable: plan order among
    ready nodes)."""
    try:
        graph = TaskGraph.from_plan(plan)
    except GraphError as exc:
        raise ValueError(f"reference plan is not a valid task graph: {exc}") from None
    by_id = {n["id"]: n for n in plan["nodes"]}
    order = []
    while (node := graph.next_ready()) is not None:
        graph.mark_running(node.id)
        graph.mark_done(node.id)
        order.append(by_id[node.id])
    if len(order) < len(by_id):
        raise ValueError("reference plan has a dependency cycle or a missing dependency")
    return order


def skill_prompt(profile: CapabilityProfile, node: Mapping[str, Any]) -> str:
    """The canonical prompt of a motor node."""
    return profile.render_prompt(node["op"], node["args"])


def run_reference(
    episode: TabletopEpisode,
    executor: ScriptedExecutor,
    profile: CapabilityProfile | None = None,
    *,
    max_skill_steps: int = DEFAULT_SKILL_STEPS,
    retries: int = 0,
) -> Iterator[StepRecord | SkillSegment]:
    """Execute the current episode's reference plan (`episode.env` already reset); yield every step and each
    finished skill segment in order. Stops early when the task's step budget is spent."""
    profile = profile or CapabilityProfile.scripted_tabletop()
    env = episode.env
    plan, obs = episode.judge.reference_plan(), env.observe()
    motor = [n for n in motor_order(plan) if n["kind"] == "motor"]
    queue: list[tuple[dict[str, Any], int]] = [(n, 0) for n in motor]  # (node, attempts so far)
    previous_pick: dict[str, dict[str, Any]] = {}
    segment = 0
    while queue:
        node, attempts = queue.pop(0)
        if node["op"] == "pick":
            previous_pick[node["args"]["object"]] = node
        prompt, start = skill_prompt(profile, node), obs.step
        outcome = "budget"
        executor.reset(prompt)
        while obs.step - start < max_skill_steps and obs.step < env.step_budget:
            outcome = _outcome(executor.status)
            if outcome is not None:
                break
            for action in executor.infer(obs).actions:
                yield StepRecord(obs, np.asarray(action, dtype=np.float64), segment)
                obs = env.step(action)
                if _outcome(executor.status) is not None or obs.step >= env.step_budget:
                    break
        else:
            outcome = _outcome(executor.status) or ("timeout" if obs.step - start >= max_skill_steps else "budget")
        injected = outcome not in ("success", "timeout", "budget") and bool(executor.status.injected)
        yield SkillSegment(node["id"], prompt, start, obs.step - 1, outcome, injected, node["op"])
        segment += 1
        if outcome == "budget":
            return
        if outcome != "success" and attempts < retries:
            redo = [(node, attempts + 1)]
            held = node["args"].get("object")
            if node["op"] == "place" and held in previous_pick and episode.privileged.symbolic_state().holding != held:
                redo.insert(0, (previous_pick[held], attempts + 1))
            queue[:0] = redo


def _outcome(status: Any) -> str | None:
    """The segment outcome for a finished executor status, None while it runs."""
    match status.phase:
        case "done":
            return "success"
        case "failed":
            return str(status.failure or "failed")
        case "unknown_prompt":
            return "unknown_prompt"
        case _:
            return None


def run_episode(
    task_id: str,
    seed: int,
    *,
    failures: FailureConfig | None = None,
    render: bool = False,
    image_size: int = 256,
    max_skill_steps: int = DEFAULT_SKILL_STEPS,
    retries: int = 0,
) -> RolloutResult:
    """Reset a fresh env on (`task_id`, `seed`), run the reference plan and report stages and segments."""
    episode, executor = make_reference_episode(task_id, seed, failures=failures, render=render, image_size=image_size)
    try:
        segments = [
            r
            for r in run_reference(episode, executor, max_skill_steps=max_skill_steps, retries=retries)
            if isinstance(r, SkillSegment)
        ]
        stages, steps = episode.judge.stage_status(), episode.privileged.step_index
        return RolloutResult(task_id, seed, episode.env.instruction, tuple(segments), stages, steps)
    finally:
        episode.close()


def make_reference_episode(
    task_id: str, seed: int, *, failures: FailureConfig | None = None, render: bool = False, image_size: int = 256
) -> tuple[TabletopEpisode, ScriptedExecutor]:
    """A reset tabletop episode and a `ScriptedExecutor` on its privileged handle (failures off unless a
    `FailureConfig` is given)."""
    episode = make_tabletop(task_id, image_size=image_size, render=render)
    episode.env.reset(seed)
    executor = ScriptedExecutor(
        episode.privileged,
        CapabilityProfile.scripted_tabletop(),
        failures=failures or FailureConfig.off(),
        seed=executor_seed(task_id, seed),
    )
    return episode, executor


def executor_seed(task_id: str, seed: int) -> int:
    """The executor's failure seed for episode (`task_id`, `seed`): distinct per task, so episodes of different
    tasks on one seed draw independent failures (the same seed for every task would repeat one draw sequence)."""
    return int(np.random.SeedSequence([seed, zlib.crc32(task_id.encode("utf-8"))]).generate_state(1)[0])


def segments_summary(segments: Sequence[SkillSegment]) -> str:
    """ "pick up the red cube: success (0-61); ..." for messages."""
    return "; ".join(f"{s.prompt}: {s.outcome} ({s.start}-{s.end})" for s in segments)
