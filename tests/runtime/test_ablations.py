"""Each ablation switch on the real simulator changes the behaviour it names (paper, ablation table).

Every episode is `tabletop/transfer-bin-v0` at executor seed 24 with only missed grasps injected, so the first
pick's grasp is missed and the retry's is not (`test_recovery_episode.py` runs the full method on it: the failure is
detected, recovered and the task done). The switches' components are tested one by one in `test_components.py`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import pytest

from harnesswam.envs.tabletop.calibration import tabletop_calibration
from harnesswam.envs.tabletop.env import make_tabletop
from harnesswam.envs.tabletop.executor import FailureConfig, ScriptedExecutor
from harnesswam.manager.manager import TaskManager
from harnesswam.manager.perception.perceiver import TabletopPerceiver
from harnesswam.manager.reasoners.base import Reply
from harnesswam.manager.reasoners.embedded import EmbeddedReasoner
from harnesswam.progress.estimator import ProgressEstimator
from harnesswam.runtime.config import preset
from harnesswam.runtime.episode import run_episode
from harnesswam.runtime.harness import Harness
from harnesswam.runtime.trace import Trace
from harnesswam.skills.capabilities import CapabilityProfile
from harnesswam.types import ExitStatus

TASK, SEED = "tabletop/transfer-bin-v0", 24
MISSES = FailureConfig(missed_grasp=0.5, drop=0.0, partial_open=0.0, stall=0.0)
PROFILE = CapabilityProfile.scripted_tabletop()


class SeenStates:
    """The embedded reasoner, noting what each decision was made on (instrumentation, not a replacement)."""

    def __init__(self, inner: EmbeddedReasoner) -> None:
        self.inner, self.name = inner, inner.name
        self.decided_on: list[dict[str, int]] = []

    def perceive(self, state: Any, obs: Any, keyframe: str) -> Reply[Any]:
        return self.inner.perceive(state, obs, keyframe)

    def plan(self, state: Any, violations: Sequence[Any] = ()) -> Reply[Any]:
        return self.inner.plan(state, violations)

    def decide(self, state: Any, context: Any, keyframe: str) -> Reply[Any]:
        seen = {"facts": len(state.belief.facts()), "attempts": len(state.memory.attempts())}
        self.decided_on.append(seen | {"keyframes": len(state.evidence.ids())})
        return self.inner.decide(state, context, keyframe)

    def verify_goal(self, state: Any, obs: Any, keyframe: str) -> Reply[Any]:
        return self.inner.verify_goal(state, obs, keyframe)


_RUNS: dict[str, dict[str, Any]] = {}


@pytest.fixture(scope="module")
def estimator() -> ProgressEstimator:
    return ProgressEstimator.load()


def _run(name: str, estimator: ProgressEstimator) -> dict[str, Any]:
    if name not in _RUNS:
        reasoner = SeenStates(EmbeddedReasoner(TabletopPerceiver(tabletop_calibration())))
        trace = Trace(keyframe_size=0)
        harness = Harness(TaskManager(reasoner), estimator, PROFILE, preset(name), trace)
        ep = make_tabletop(TASK, render=True, image_size=256)
        try:
            wam = ScriptedExecutor(ep.privileged, failures=MISSES, seed=SEED)
            result = run_episode(ep.env, ep.judge, wam, harness, seed=SEED)
        finally:
            ep.close()
        _RUNS[name] = {"result": result, "records": trace.records, "seen": reasoner.decided_on}
    return _RUNS[name]


def _kinds(records: list[dict[str, Any]], kind: str) -> list[dict[str, Any]]:
    return [r for r in records if r["kind"] == kind]


def test_without_task_state_each_decision_sees_only_the_current_view(estimator) -> None:
    run = _run("wo-task-state", estimator)
    assert run["seen"], "the Task Manager was never asked"
    # one keyframe (the current views), no belief, no memory of attempts: not even of the failed pick
    assert all(s == {"facts": 0, "attempts": 0, "keyframes": 1} for s in run["seen"])
    assert run["result"].ablation == "wo-task-state"


def test_without_projection_raw_plan_nodes_reach_the_wam_unchecked(estimator) -> None:
    run = _run("wo-projection", estimator)
    records = run["records"]
    (plan, *_), (projection, *_) = _kinds(records, "plan"), _kinds(records, "projection")
    raw = [(n["id"], n["op"]) for n in plan["plan"]["nodes"]]
    assert [(n["id"], n["op"]) for n in projection["result"]["nodes"]] == raw  # no decomposition, no repair
    prompts = [r["prompt"] for r in _kinds(records, "node_start") if r["node_kind"] == "motor"]
    ids = ("red_cylinder", "purple_cylinder", "yellow_cylinder", "bin", "table")
    assert prompts and all(PROFILE.parse_prompt(p, ids) is None for p in prompts)  # not the WAM's skills
    assert run["result"].status is not ExitStatus.SUCCESS and not any(run["result"].stages.values())


def test_without_progress_events_the_task_manager_is_called_at_a_fixed_interval(estimator) -> None:
    run = _run("wo-progress-events", estimator)
    every = preset("wo-progress-events").periodic_steps
    events = _kinds(run["records"], "event")
    assert events and {e["event"] for e in events} <= {"periodic", "budget_exhausted"}
    assert all(e["node_step"] % every == 0 for e in events if e["event"] == "periodic")
    decides = [c for c in _kinds(run["records"], "call") if c["call"]["kind"] == "decide"]
    assert len(decides) == len(events)  # every tick asks the Task Manager, nothing else does


def test_progress_only_switching_advances_on_the_completion_event_without_asking(estimator) -> None:
    run = _run("progress-only", estimator)
    records = run["records"]
    completions = [i for i, r in enumerate(records) if r["kind"] == "event" and r["event"] == "likely_complete"]
    assert completions
    for i in completions:
        decision = next(r for r in records[i:] if r["kind"] == "decision")
        assert decision["decision"] == "advance" and decision["reason"].startswith("progress-only switching")
        between = records[i : records.index(decision)]
        assert not [r for r in between if r["kind"] == "call"]  # no Task Manager call verified it
    assert not [c for c in _kinds(records, "call") if c["call"]["kind"] == "decide" and c["step"] in
                {records[i]["step"] for i in completions}]  # fmt: skip


def test_without_recovery_the_detected_failure_ends_the_episode(estimator) -> None:
    run = _run("wo-recovery", estimator)
    result, records = run["result"], run["records"]
    assert result.status is ExitStatus.FAILURE and "w/o recovery" in result.reason
    assert result.recoveries == 0 and not _kinds(records, "recovery")
    (last,) = [r for r in _kinds(records, "decision") if r["decision"] == "terminate"]
    first_pick = next(r for r in _kinds(records, "node_start") if r["op"] == "pick")
    assert last["node"] == first_pick["node"]  # the missed grasp of the first pick, where the full method recovers
