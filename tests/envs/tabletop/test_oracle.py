"""The oracle upper bound on the real simulator: its percept is simulator truth (what RGB cannot see included), its
plan the reference decomposition, its press checks the true count; whole episodes through the real `Harness`, every
reasoner call labelled as the upper bound."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from harnesswam.envs.tabletop.calibration import tabletop_calibration
from harnesswam.envs.tabletop.env import TabletopEpisode, make_tabletop
from harnesswam.envs.tabletop.executor import FailureConfig, ScriptedExecutor
from harnesswam.envs.tabletop.oracle import OraclePerceiver, OracleReasoner
from harnesswam.envs.tabletop.spec import DRAWERS
from harnesswam.manager.context import DecisionContext, ExecutionState, ProgressSummary
from harnesswam.manager.manager import TaskManager
from harnesswam.manager.perception.perceiver import TabletopPerceiver
from harnesswam.manager.reasoners.base import ORACLE_LABEL, ORACLE_METHOD
from harnesswam.manager.reasoners.embedded import EmbeddedReasoner
from harnesswam.runtime.episode import run_episode
from harnesswam.runtime.harness import Harness
from harnesswam.runtime.trace import Trace, read_trace
from harnesswam.skills.capabilities import CapabilityProfile
from harnesswam.skills.compiler import compile_plan
from harnesswam.skills.results import CompiledPlan, Violation, ViolationCode
from harnesswam.state.facts import EpistemicStatus
from harnesswam.types import DecisionKind, Event, EventKind, ExitStatus, Terminated

from .conftest import SceneTask, run_skill

IMAGE = 128  # the oracle reads no pixels; the progress estimator does, and works at 128


@pytest.fixture(scope="module")
def estimator() -> Iterator[Any]:
    """The shipped progress estimator, on one thread: the suite shares two cores, and torch's own threads would
    contend with the other test process (about 20x slower per step)."""
    torch = pytest.importorskip("torch")
    from harnesswam.progress.estimator import ProgressEstimator

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield ProgressEstimator.load()
    finally:
        torch.set_num_threads(threads)


def _episode(task: Any, image_size: int = IMAGE) -> TabletopEpisode:
    return make_tabletop(task, render=True, image_size=image_size)


def _context(state: Any, obs: Any, node: str, event: EventKind, steps: int, budget: int = 200) -> DecisionContext:
    summary = ProgressSummary((0.95, 0.97), (0.95, 0.97), steps + 2)
    execution = ExecutionState(node, budget, min(steps, budget), 900)
    return DecisionContext.of(state, obs, summary, execution, Event(event, steps, node))


def _adopted(manager: TaskManager, ep: TabletopEpisode, obs: Any) -> Any:
    state = manager.initialize(ep.env.instruction, obs)
    compiled = compile_plan(manager.plan(state), state.scene())
    assert isinstance(compiled, CompiledPlan), compiled
    state.adopt(compiled)
    return state


# -- the percept ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("task", "seed"),
    [
        (SceneTask(), 0),  # a cylinder in the closed middle drawer, a cube in the opaque bin, the button
        ("tabletop/occlusion-search-v0", 11),
        ("tabletop/counting-drawers-v0", 2),
        ("tabletop/occlusion-empty-drawer-v0", 5),
    ],
    ids=["scene-drawer-and-bin", "occlusion-search", "counting-drawers", "occlusion-empty-drawer"],
)
def test_the_oracle_percept_is_the_symbolic_truth_and_rgb_cannot_see_the_hidden_objects(task: Any, seed: int) -> None:
    ep = _episode(task, image_size=256)  # the RGB perceiver is measured at 256
    try:
        obs = ep.env.reset(seed=seed)
        truth, scene = ep.privileged.symbolic_state(), ep.privileged.instance.scene
        percept = OraclePerceiver(ep.privileged)(obs)
        rgb = TabletopPerceiver(tabletop_calibration())(obs)
    finally:
        ep.close()
    assert percept.step == obs.step == truth.step == 0
    assert {o.id: o.location for o in percept.objects} == dict(truth.location)
    assert all(o.confidence == 1.0 and o.position == truth.object_pos[o.id] for o in percept.objects)
    expected = {d: True if truth.is_open(d) else False if truth.is_closed(d) else None for d in DRAWERS}
    assert {d.id: d.open for d in percept.drawers} == expected
    assert {d.id: d.opening for d in percept.drawers} == dict(truth.drawer_opening)
    assert (percept.holding, percept.holding_confidence) == (truth.holding, 1.0)
    assert (percept.button_visible, percept.button_presses) == (scene.button, truth.button_presses)
    for c in scene.containers:
        seen = next(s for s in percept.containers if s.id == c.id)
        assert abs(seen.position[0] - c.xy[0]) < 0.005 and abs(seen.position[1] - c.xy[1]) < 0.005
    hidden = {o: where for o, where in truth.location.items() if where == "bin" or where in DRAWERS}
    assert hidden and all(not truth.is_open(d) for d in set(hidden.values()) & set(DRAWERS))
    facts = {(f.subject, f.predicate, f.object): f for f in percept.facts("kf0")}
    for obj, where in hidden.items():
        fact = facts[(obj, "in", where)]
        assert fact.value is True and fact.status is EpistemicStatus.OBSERVED and fact.evidence == ("kf0",)
        assert rgb.object(obj) is None, f"RGB perception sees {obj} in the closed {where}"


def test_the_oracle_needs_the_privileged_handle_and_perceives_only_the_current_step() -> None:
    ep = _episode(SceneTask())
    try:
        with pytest.raises(TypeError, match="TabletopPrivileged"):
            OraclePerceiver(ep.env)  # type: ignore[arg-type]
        with pytest.raises(TypeError, match="TabletopPrivileged"):
            OracleReasoner(ep.judge)  # type: ignore[arg-type]
        first = ep.env.reset(seed=0)
        perceiver = OraclePerceiver(ep.privileged)
        assert perceiver(first).step == 0
        ep.env.step(ep.privileged.last_command)
        with pytest.raises(ValueError, match=r"current state \(step 1\).*step 0"):
            perceiver(first)
    finally:
        ep.close()


# -- the plan ---------------------------------------------------------------------------------------------------


def test_the_plan_is_the_reference_plan_and_a_replan_the_reference_nodes_not_done() -> None:
    """The first plan is the episode's reference decomposition (a copy); a later one its nodes not yet done, ids as
    the reference's (the loop namespaces a replan's ids, here as it does: ``r<k>_``), dependencies on done nodes
    dropped, so the replan projects and replaces the suffix with the failed node superseded."""
    ep = _episode("tabletop/counting-press-v0")
    try:
        obs = ep.env.reset(seed=4)
        reference = ep.privileged.instance.reference_plan
        manager = TaskManager(OracleReasoner(ep.privileged))
        state = manager.initialize(ep.env.instruction, obs)
        first = manager.plan(state)
        assert first == reference and first is not reference
        first["nodes"].clear()
        assert reference["nodes"], "the plan handed out must be a copy"
        state.adopt(compile_plan(manager.plan(state), state.scene()))
        ids = [n["id"] for n in reference["nodes"]]
        for nid in ids[:2]:
            state.graph.mark_running(nid)
            state.graph.mark_done(nid)
        state.graph.mark_running(ids[2])
        state.graph.mark_failed(ids[2])
        replan = manager.plan(state)
        assert [n["id"] for n in replan["nodes"]] == ids[2:]
        assert replan["nodes"][0]["deps"] == [] and replan["nodes"][1]["deps"] == [ids[2]]
        namespaced = {
            **replan,
            "nodes": [{**n, "id": f"r1_{n['id']}", "deps": [f"r1_{d}" for d in n["deps"]]} for n in replan["nodes"]],
        }
        compiled = compile_plan(namespaced, state.scene())
        assert isinstance(compiled, CompiledPlan), compiled
        state.revise(compiled, "a press failed", obs.step, supersede=(ids[2],))
        state.graph.mark_running(f"r1_{ids[2]}")
        state.graph.mark_done(f"r1_{ids[2]}")
        assert [n["id"] for n in manager.plan(state)["nodes"]] == ids[3:]
        with pytest.raises(Terminated, match="reference plan does not project"):
            manager.plan(state, (Violation(ViolationCode.PRECONDITION_VIOLATED, "n4", "the drawer is closed"),))
        assert {c.reasoner for c in state.memory.calls()} == {ORACLE_LABEL}
    finally:
        ep.close()


# -- perfect verification ---------------------------------------------------------------------------------------


def test_a_press_is_verified_from_the_true_count_where_rgb_rules_would_take_it_on_trust() -> None:
    """At reset nothing was pressed: the RGB rules advance a press (button seen, gripper free), the oracle sends the
    skill on (premature event) or recovers it (the skill is over); after a real press it advances, count 1."""
    ep = _episode("tabletop/counting-press-v0", image_size=256)
    try:
        obs = ep.env.reset(seed=4)
        oracle = TaskManager(OracleReasoner(ep.privileged))
        rgb = TaskManager(EmbeddedReasoner(TabletopPerceiver(tabletop_calibration())))
        state, rgb_state = _adopted(oracle, ep, obs), _adopted(rgb, ep, obs)
        press, rgb_press = state.graph.next_ready(), rgb_state.graph.next_ready()
        assert press is not None and press.op == "press" and press.prompt is not None
        assert rgb_press is not None and rgb_press.prompt == press.prompt
        state.graph.mark_running(press.id)
        rgb_state.graph.mark_running(rgb_press.id)
        unpressed = rgb.decide(rgb_state, _context(rgb_state, obs, rgb_press.id, EventKind.LIKELY_COMPLETE, 90))
        assert unpressed.decision is DecisionKind.ADVANCE  # what a camera cannot tell
        early = oracle.decide(state, _context(state, obs, press.id, EventKind.REGRESSION, 20))
        assert early.decision is DecisionKind.CONTINUE and "not pressed yet" in early.reason
        over = oracle.decide(state, _context(state, obs, press.id, EventKind.LIKELY_COMPLETE, 90))
        assert over.decision is DecisionKind.RECOVER and "button not pressed" in over.reason
        status = run_skill(ep.env, ScriptedExecutor(ep.privileged, failures=FailureConfig.off()), press.prompt)
        assert status.phase == "done" and ep.privileged.symbolic_state().button_presses == 1
        obs = ep.env.observe()
        pressed = oracle.decide(state, _context(state, obs, press.id, EventKind.LIKELY_COMPLETE, status.steps))
        assert pressed.decision is DecisionKind.ADVANCE, pressed.reason
        (count,) = [f for f in pressed.belief_delta if f.predicate == "presses"]
        assert count.value == 1 and count.status is EpistemicStatus.OBSERVED
    finally:
        ep.close()


# -- whole episodes through the real Harness ------------------------------------------------------------------


def _run(estimator: Any, tmp_path: Path, task: str, seed: int, failures: FailureConfig, wam_seed: int) -> Any:
    ep = _episode(task)
    path = tmp_path / "oracle.trace.jsonl"
    try:
        wam = ScriptedExecutor(ep.privileged, failures=failures, seed=wam_seed)
        manager = TaskManager(OracleReasoner(ep.privileged))
        harness = Harness(manager, estimator, CapabilityProfile.scripted_tabletop(), None, Trace(path))
        result = run_episode(ep.env, ep.judge, wam, harness, seed=seed, method=ORACLE_METHOD)
        hidden = dict(ep.privileged.instance.params)
    finally:
        ep.close()
    records = read_trace(path)
    calls = [r["call"] for r in records if r["kind"] == "call"]
    assert calls and all(c["reasoner"] == ORACLE_LABEL for c in calls)  # every call record carries the label
    assert {c["kind"] for c in calls} >= {"perceive", "plan", "decide", "verify"}
    assert result.method == ORACLE_METHOD and records[-1]["result"]["method"] == ORACLE_METHOD
    return result, records, hidden


@pytest.mark.slow
def test_the_oracle_solves_occlusion_search_knowing_the_hidden_drawer_from_the_start(estimator, tmp_path) -> None:
    result, records, hidden = _run(estimator, tmp_path, "tabletop/occlusion-search-v0", 11, FailureConfig.off(), 11)
    assert result.status is ExitStatus.SUCCESS, result.reason
    assert all(result.stages.values()) and result.recoveries == 0 and result.replans == 0
    ((obj, drawer),) = hidden["drawers"].items()
    initial = next(r for r in records if r["kind"] == "belief_delta")  # the initial belief, from initialize
    assert initial["step"] == 0 and any(
        f["subject"] == obj and f["predicate"] == "in" and f["object"] == drawer and f["value"] is True
        for f in initial["facts"]
    ), "the oracle's belief holds the hidden object's drawer before any drawer is opened"
    plan = next(r for r in records if r["kind"] == "plan")["plan"]
    assert [n["op"] for n in plan["nodes"]][:3] == ["open", "observe", "close"]


@pytest.mark.slow
def test_the_oracle_solves_a_counting_task(estimator, tmp_path) -> None:
    result, records, _ = _run(estimator, tmp_path, "tabletop/counting-press-v0", 4, FailureConfig.off(), 4)
    assert result.status is ExitStatus.SUCCESS, result.reason
    assert all(result.stages.values()) and result.recoveries == 0
    presses = [
        r for r in records if r["kind"] == "decision" and r["decision"] == "advance" and "pressed" in r["reason"]
    ]
    assert [p["reason"].split("(")[1].split(" ")[0] for p in presses] == ["1", "2", "3", "4"]


@pytest.mark.slow
def test_with_failures_on_the_oracle_catches_a_missed_grasp_and_the_retry_succeeds(estimator, tmp_path) -> None:
    """Executor seed 34: the first pick of counting-bin misses (the fingers close above the cube); the oracle sees
    the empty gripper when the skill ends, recovers, and the retried pick and the rest of the task succeed."""
    result, records, _ = _run(estimator, tmp_path, "tabletop/counting-bin-v0", 0, FailureConfig(), 34)
    assert result.status is ExitStatus.SUCCESS, result.reason
    assert all(result.stages.values()) and result.recoveries == 1
    (recover,) = [r for r in records if r["kind"] == "decision" and r["decision"] == "recover"]
    first_pick = next(r for r in records if r["kind"] == "node_start" and r["op"] == "pick")
    assert recover["node"] == first_pick["node"] and "the gripper is empty" in recover["reason"]
    retried = [r for r in records if r["kind"] == "node_start" and r["node"] == first_pick["node"]]
    assert [r["attempt"] for r in retried] == [1, 2]
