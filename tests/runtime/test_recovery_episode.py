"""Embodiment-state recovery on the real simulator: a pick whose grasp the scripted executor misses (an injected
failure) is detected by the Task Manager, the arm and gripper are driven back to (q0, u0), the belief and memory
are left as they were, and the retried pick succeeds (paper §Embodiment-State Recovery)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from harnesswam.envs.base import Env
from harnesswam.envs.tabletop.calibration import tabletop_calibration
from harnesswam.envs.tabletop.env import make_tabletop
from harnesswam.envs.tabletop.executor import FailureConfig, ScriptedExecutor
from harnesswam.manager.manager import TaskManager
from harnesswam.manager.perception.perceiver import TabletopPerceiver
from harnesswam.manager.reasoners.embedded import EmbeddedReasoner
from harnesswam.progress.estimator import ProgressEstimator
from harnesswam.runtime.components import EmbodimentRecovery, components_for
from harnesswam.runtime.config import HarnessConfig
from harnesswam.runtime.episode import run_episode
from harnesswam.runtime.harness import Harness
from harnesswam.runtime.recovery import RecoveryRecord
from harnesswam.runtime.trace import Trace
from harnesswam.skills.capabilities import CapabilityProfile
from harnesswam.types import Decision, EmbodimentState, Event, ExitStatus, Observation
from harnesswam.wam.base import WAM

# Only missed grasps, at even odds: with executor seed 24 the first pick's grasp is missed and the retry's is not
# (one uniform draw per WAM reset: 0.33 for the first attempt, 0.41 for the reset recovery makes, 0.57 for the retry).
MISSES = FailureConfig(missed_grasp=0.5, drop=0.0, partial_open=0.0, stall=0.0)
SEED = 24
JOINT_TOLERANCE = 0.02  # rad: the largest |q - q0| the drive back may leave
GRIPPER_TOLERANCE = 0.02


class WatchedRecovery:
    """The real recovery, with the episode's task state snapshotted just before and just after each restore."""

    def __init__(self, inner: EmbodimentRecovery) -> None:
        self.inner, self.harness = inner, None
        self.snapshots: list[tuple[Any, Any]] = []

    def review(self, event: Event, decision: Decision) -> Decision:
        return self.inner.review(event, decision)

    def restore(
        self, env: Env, wam: WAM, target: EmbodimentState, prompt: str, node: str, attempt: int, reason: str
    ) -> tuple[Observation, RecoveryRecord]:
        state = self.harness.current.state
        before = (state.belief.to_json(), state.memory.to_json(), dict(state.graph.bindings))
        out = self.inner.restore(env, wam, target, prompt, node, attempt, reason)
        self.snapshots.append((before, (state.belief.to_json(), state.memory.to_json(), dict(state.graph.bindings))))
        return out


@pytest.fixture(scope="module")
def episode() -> dict[str, Any]:
    config = HarnessConfig()
    profile = CapabilityProfile.scripted_tabletop()
    recovery = WatchedRecovery(EmbodimentRecovery(config.recovery_steps))
    parts = components_for(config, profile)
    parts = type(parts)(parts.projector, parts.events, parts.switching, recovery, parts.view)
    trace = Trace(keyframe_size=0)
    manager = TaskManager(EmbeddedReasoner(TabletopPerceiver(tabletop_calibration())))
    harness = Harness(manager, ProgressEstimator.load(), profile, config, trace, parts=parts)
    recovery.harness = harness
    ep = make_tabletop("tabletop/transfer-bin-v0", render=True, image_size=256)
    try:
        wam = ScriptedExecutor(ep.privileged, failures=MISSES, seed=SEED)
        result = run_episode(ep.env, ep.judge, wam, harness, seed=SEED)
    finally:
        ep.close()
    state = harness.current.state
    return {"result": result, "records": trace.records, "snapshots": recovery.snapshots, "state": state}


def test_a_missed_grasp_is_recovered_by_restore_and_retry(episode) -> None:
    result, records = episode["result"], episode["records"]
    assert result.status is ExitStatus.SUCCESS and all(result.stages.values()), result.reason
    assert result.recoveries == 1
    (recovery,) = [r for r in records if r["kind"] == "recovery"]
    starts = [r for r in records if r["kind"] == "node_start" and r["node"] == recovery["node"]]
    assert [s["op"] for s in starts] == ["pick", "pick"] and [s["attempt"] for s in starts] == [1, 2]
    ends = [r for r in records if r["kind"] == "node_end" and r["node"] == recovery["node"]]
    assert [(e["outcome"], e["failure"]) for e in ends] == [("failed", "recover"), ("done", None)]
    # the retry starts where the first attempt started: the drive back reached (q0, u0) within tolerance
    assert recovery["target"] == starts[0]["q0"]
    assert recovery["joint_error"] <= JOINT_TOLERANCE and recovery["gripper_error"] <= GRIPPER_TOLERANCE
    q0, q_retry = np.array(starts[0]["q0"]["q"]), np.array(starts[1]["q0"]["q"])
    assert np.max(np.abs(q_retry - q0)) <= JOINT_TOLERANCE
    assert abs(starts[1]["q0"]["u"] - starts[0]["q0"]["u"]) <= GRIPPER_TOLERANCE
    # the decision to recover was the Task Manager's, at an event, with the failed attempt in its reason
    (decision,) = [r for r in records if r["kind"] == "decision" and r["decision"] == "recover"]
    assert decision["node"] == recovery["node"] and decision["reason"]


def test_recovery_leaves_belief_memory_and_bindings_as_they_were(episode) -> None:
    ((before, after),) = episode["snapshots"]
    assert after == before


def test_the_memory_later_decisions_are_made_on_holds_every_attempt(episode) -> None:
    records, memory = episode["records"], episode["state"].memory
    (recovery,) = [r for r in records if r["kind"] == "recovery"]
    attempts = [a for a in memory.attempts() if a.node == recovery["node"]]
    assert [(a.outcome.value, a.failure) for a in attempts] == [("failed", "recover"), ("done", None)]
    later = [r for r in records if r["kind"] == "decision" and r["step"] > recovery["step"]]
    assert later and later[0]["node"] == recovery["node"]  # the retry was decided on with that memory
