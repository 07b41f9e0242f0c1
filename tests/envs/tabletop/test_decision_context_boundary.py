"""Privileged simulator state never reaches the Task Manager: a decision context built from a real tabletop
episode holds the rendered views and proprioception, and nothing else taken from the simulator."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from typing import Any

import numpy as np

from harnesswam.envs.tabletop.rollout import StepRecord, make_reference_episode, run_reference
from harnesswam.manager.context import DecisionContext, EvidenceView, ExecutionState, ProgressSummary
from harnesswam.progress.estimator import ProgressEstimator
from harnesswam.state.belief import SceneFact
from harnesswam.state.task import TaskState
from harnesswam.types import Event, EventKind

TASK = "tabletop/occlusion-search-v0"


def _reachable(root: Any) -> Iterator[Any]:
    """Every object reachable from `root` through attributes, mappings and sequences (each once)."""
    seen: set[int] = set()
    stack = [root]
    while stack:
        obj = stack.pop()
        if id(obj) in seen or isinstance(obj, (str, bytes, int, float, bool, type(None))):
            if isinstance(obj, float):
                yield obj
            continue
        seen.add(id(obj))
        yield obj
        if isinstance(obj, np.ndarray):
            continue
        if isinstance(obj, dict):
            stack.extend(obj.keys())
            stack.extend(obj.values())
        elif isinstance(obj, (list, tuple, set, frozenset)):
            stack.extend(obj)
        elif hasattr(obj, "items") and callable(obj.items):  # read-only mappings
            for k, v in obj.items():
                stack.extend((k, v))
        if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
            stack.extend(getattr(obj, f.name) for f in dataclasses.fields(obj))
        if hasattr(obj, "__dict__"):
            stack.extend(vars(obj).values())
        if isinstance(obj, EvidenceView):
            stack.extend(obj.get(i) for i in obj.ids())


def test_a_context_from_a_real_episode_holds_no_simulator_state() -> None:
    episode, executor = make_reference_episode(TASK, seed=5, render=True, image_size=64)
    try:
        estimator = ProgressEstimator.load()
        state = TaskState(episode.env.instruction)
        records = run_reference(episode, executor)
        first = next(r for r in records if isinstance(r, StepRecord))
        state.evidence.add("k0", first.obs.agent_rgb.copy(), step=first.obs.step)
        state.belief.update(SceneFact("top_drawer", "type", None, "drawer", "observed", 0.9, ("k0",), 0))
        estimator.reset(executor.prompt or "open the top drawer")
        estimates, obs = [], first.obs
        for rec in records:
            if not isinstance(rec, StepRecord):
                continue
            obs = rec.obs
            estimates.append(estimator.push(obs))
            if len(estimates) >= 30:
                break
        obs = episode.env.observe()
        context = DecisionContext.of(
            state,
            obs,
            ProgressSummary.of(estimates, steps=len(estimates)),
            ExecutionState(node="n1", node_budget=400, node_steps=len(estimates), task_budget=900),
            Event(EventKind.STALL, len(estimates), "n1", estimates[-1].progress, estimates[-1].completion),
        )
        sim = episode.privileged
        model, data = sim.physics
        arm = set(np.round(obs.q, 9).tolist())
        privileged = set(np.round(np.concatenate([data.qpos, data.qvel, data.xpos.ravel(), data.ctrl]), 9).tolist())
        privileged -= arm | {0.0, 1.0, -1.0, round(obs.u, 9)}
        sym = sim.symbolic_state()

        allowed = [obs.agent_rgb, obs.wrist_rgb, obs.q, first.obs.agent_rgb]
        for item in _reachable(context):
            module = type(item).__module__
            assert not module.startswith(("mujoco", "harnesswam.envs")), f"simulator object in the context: {item!r}"
            assert item is not sym and item is not model and item is not data
            if isinstance(item, np.ndarray):
                assert any(item.shape == a.shape and np.array_equal(item, a) for a in allowed), item.shape
            elif isinstance(item, float):
                assert round(item, 9) not in privileged, f"a simulator value reached the context: {item}"
        assert context.observation.q is not obs.q and np.array_equal(context.observation.q, obs.q)
        public = [getattr(context.observation, n) for n in ("agent_rgb", "wrist_rgb", "q")]
        public += [context.evidence.get(i) for i in context.evidence.ids()]
        assert not any(a.flags.writeable for a in public)  # the reasoner cannot write through what it is given
    finally:
        episode.close()
