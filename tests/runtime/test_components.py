"""The ablation switches: each selects exactly one component, and each component does what its ablation names."""

from __future__ import annotations

import dataclasses
import json

import pytest

from harnesswam.errors import UserError
from harnesswam.progress.base import ProgressEstimate
from harnesswam.runtime.components import (
    CheckedProjection,
    CurrentViewOnly,
    EmbodimentRecovery,
    FullState,
    NoRecovery,
    PeriodicEvents,
    ProgressEvents,
    ProgressOnlySwitching,
    SemanticSwitching,
    UncheckedProjection,
    components_for,
)
from harnesswam.runtime.config import ABLATIONS, PRESETS, HarnessConfig, preset
from harnesswam.runtime.planning import Replanning
from harnesswam.runtime.trace import Trace, TraceError, read_trace
from harnesswam.skills.capabilities import CapabilityProfile
from harnesswam.skills.example_data import load_example
from harnesswam.skills.results import CompiledPlan, Infeasible
from harnesswam.skills.scene import SceneState
from harnesswam.state.belief import SceneFact
from harnesswam.state.task import TaskState
from harnesswam.types import Decision, DecisionKind, Event, EventKind, Outcome

PROFILE = CapabilityProfile.scripted_tabletop()
FULL = {
    "projector": CheckedProjection,
    "events": ProgressEvents,
    "switching": SemanticSwitching,
    "restorer": EmbodimentRecovery,
    "view": FullState,
    "planning": Replanning,
}
ABLATED = {  # ablation -> (the component it changes, what it becomes)
    "wo-task-state": ("view", CurrentViewOnly),
    "wo-projection": ("projector", UncheckedProjection),
    "wo-progress-events": ("events", PeriodicEvents),
    "progress-only": ("switching", ProgressOnlySwitching),
    "wo-recovery": ("restorer", NoRecovery),
}


def _types(config: HarnessConfig) -> dict[str, type]:
    parts = components_for(config, PROFILE)
    chosen = {f.name: getattr(parts, f.name) for f in dataclasses.fields(parts)}
    return {name: part if isinstance(part, type) else type(part) for name, part in chosen.items()}


def test_the_full_method_uses_every_full_component() -> None:
    assert _types(preset("harnesswam")) == FULL and preset().ablation == ""


@pytest.mark.parametrize("name", sorted(ABLATIONS))
def test_each_ablation_switch_changes_exactly_one_component(name: str) -> None:
    part, becomes = ABLATED[name]
    assert _types(preset(name)) == {**FULL, part: becomes}
    assert preset(name).ablation == name


def test_presets_and_bad_configs() -> None:
    assert set(PRESETS) == {"harnesswam", *ABLATIONS}
    with pytest.raises(UserError, match="unknown harness preset 'wo-memory'"):
        preset("wo-memory")
    with pytest.raises(UserError, match="max_attempts must be a positive integer"):
        HarnessConfig(max_attempts=0)
    with pytest.raises(UserError, match="recovery must be true or false"):
        HarnessConfig(recovery=1)  # type: ignore[arg-type]
    both = HarnessConfig(recovery=False, projection=False)
    assert both.ablation == "wo-projection+wo-recovery"


RAW = {  # places a cube nobody picked: the compiler repairs it (inserts the pick); unchecked, it goes as written
    "format": "harnesswam.plan/v1",
    "instruction": "put the red cube on the plate",
    "nodes": [
        {"id": "a", "op": "place", "args": {"object": "red_cube", "target": "plate"}, "deps": [], "kind": "motor"},
        {"id": "b", "op": "wiggle about", "args": {"target": "red_cube"}, "deps": ["a"], "kind": "motor"},
    ],
}


def test_unchecked_projection_sends_raw_nodes_as_prompts_and_the_checked_one_does_not() -> None:
    scene = SceneState.from_json(load_example("drawer_to_plate", "scene"))
    checked = CheckedProjection(PROFILE).project(RAW, scene)
    assert isinstance(checked, Infeasible) and "unknown_operator" in checked.codes()
    unchecked = UncheckedProjection(PROFILE).project(RAW, scene)
    assert isinstance(unchecked, CompiledPlan)
    assert [(n.id, n.prompt) for n in unchecked.nodes] == [
        ("a", "place the red cube on the plate"),
        ("b", "wiggle about red cube"),
    ]
    broken = UncheckedProjection(PROFILE).project({"format": "harnesswam.plan/v1", "nodes": [{"id": 3}]}, scene)
    assert isinstance(broken, Infeasible) and broken.codes() == ("invalid_structure",)


def _estimate(p: float, c: float, step: int) -> ProgressEstimate:
    return ProgressEstimate(progress=p, completion=c, bins=(), step=step)


def test_periodic_events_fire_every_k_steps_and_at_the_budget_whatever_the_progress() -> None:
    events = PeriodicEvents(every=4)
    events.reset("n1", budget=10, bindings={})
    fired = [(i, e.kind) for i in range(1, 11) for e in events.update(_estimate(1.0, 1.0, i), {})]
    assert fired == [(4, EventKind.PERIODIC), (8, EventKind.PERIODIC), (10, EventKind.BUDGET_EXHAUSTED)]


def test_progress_events_fire_on_completion_not_on_a_timer() -> None:
    events = ProgressEvents(HarnessConfig())
    events.reset("n1", budget=500, bindings={})
    kinds = [e.kind for i in range(1, 60) for e in events.update(_estimate(min(1.0, i / 20), 0.9, i), {})]
    assert kinds == [EventKind.LIKELY_COMPLETE]


def _event(kind: EventKind) -> Event:
    return Event(kind, 30, "n1", 0.9, 0.9, "")


def test_progress_only_switching_advances_on_completion_and_asks_otherwise() -> None:
    advance = ProgressOnlySwitching().settle(_event(EventKind.LIKELY_COMPLETE))
    assert advance is not None and advance.decision is DecisionKind.ADVANCE and not advance.belief_delta
    assert ProgressOnlySwitching().settle(_event(EventKind.STALL)) is None
    assert SemanticSwitching().settle(_event(EventKind.LIKELY_COMPLETE)) is None


def test_without_recovery_a_failure_or_a_spent_budget_terminates() -> None:
    recover = Decision(Outcome.FAILURE, DecisionKind.RECOVER, reason="dropped")
    cont = Decision(Outcome.UNCERTAIN, DecisionKind.CONTINUE, reason="slow")
    advance = Decision(Outcome.SUCCESS, DecisionKind.ADVANCE, reason="seen")
    ended = NoRecovery().review(_event(EventKind.STALL), recover)
    assert ended.decision is DecisionKind.TERMINATE and "w/o recovery: failure detected: dropped" in ended.reason
    assert NoRecovery().review(_event(EventKind.BUDGET_EXHAUSTED), cont).decision is DecisionKind.TERMINATE
    assert NoRecovery().review(_event(EventKind.BUDGET_EXHAUSTED), advance) is advance
    assert NoRecovery().review(_event(EventKind.STALL), cont) is cont
    assert EmbodimentRecovery(100).review(_event(EventKind.STALL), recover) is recover


def test_without_task_state_a_decision_sees_no_belief_and_no_memory() -> None:
    state = TaskState("put the red cube on the plate")
    state.belief.update(SceneFact("red_cube", "type", None, "object", "observed", 0.9, ("k0",), 0))
    state.memory.record_call("perceive", "embedded", 0, 0.01)
    view = CurrentViewOnly().for_decision(state)
    assert len(view.belief) == 0 and not view.memory.calls() and view.instruction == state.instruction
    assert view.graph == state.graph and view.graph is not state.graph
    assert FullState().for_decision(state) is state


def test_trace_lines_are_json_and_a_damaged_trace_names_its_line(tmp_path) -> None:
    path = tmp_path / "t.jsonl"
    trace = Trace(path)
    trace.write("episode_start", 0, format="harnesswam.trace/v1", task="x")
    trace.write("event", 5, progress=float("nan"))  # not JSON: written as null
    trace.close()
    records = read_trace(path)
    assert [r["kind"] for r in records] == ["episode_start", "event"] and records[1]["progress"] is None
    with pytest.raises(FileExistsError):
        Trace(path)  # a trace is never overwritten
    path.write_text(path.read_text() + "{not json\n")
    with pytest.raises(TraceError, match=r"t.jsonl:3: not a JSON object"):
        read_trace(path)
    (tmp_path / "u.jsonl").write_text(json.dumps({"kind": "event", "step": 0, "t": 0}) + "\n")
    with pytest.raises(TraceError, match="no episode_start record first"):
        read_trace(tmp_path / "u.jsonl")
