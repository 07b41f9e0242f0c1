"""Failure injection: none with failures off; at a configured rate, measured within 3 binomial sigma, each physical."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from envs.tabletop.conftest import SceneTask, standard_scene
from harnesswam.envs.tabletop.env import TabletopEpisode, make_tabletop
from harnesswam.envs.tabletop.executor import STALL_STEPS, FailureConfig, ScriptedExecutor, SkillStatus

RATE = 0.3
TRIALS = 80
SIGMAS = 3.0
OFF_TRIALS = 16
TOLERANCE = SIGMAS * math.sqrt(RATE * (1 - RATE) / TRIALS)  # 0.154 at p = 0.3, n = 80


class Recorder:
    """Runs skills to their end and keeps the actions sent and the joint positions measured after each."""

    def __init__(self, ep: TabletopEpisode, ex: ScriptedExecutor) -> None:
        self.env, self.ex = ep.env, ex
        self.actions: list[np.ndarray] = []
        self.q: list[np.ndarray] = []

    def run(self, prompt: str, max_chunks: int = 40) -> SkillStatus:
        self.actions, self.q = [], []
        self.ex.reset(prompt)
        obs = self.env.observe()
        for _ in range(max_chunks):
            if self.ex.status.phase != "running":
                break
            for a in self.ex.infer(obs).actions:
                obs = self.env.step(a)
                self.actions.append(np.asarray(a))
                self.q.append(np.asarray(obs.q))
        return self.ex.status


def _episode() -> TabletopEpisode:
    return make_tabletop(
        SceneTask(scene_fn=lambda r: standard_scene(r, "middle_drawer"), stages_fn=tuple), render=False
    )


def _only(kind: str) -> FailureConfig:
    rates = dict.fromkeys(("missed_grasp", "drop", "partial_open", "stall"), 0.0)
    return FailureConfig(**(rates | {kind: RATE}))


# ---- skills, each returning the status of the skill under test --------------------------------------------
def _pick(r: Recorder) -> SkillStatus:
    return r.run("pick up the red cube")


def _place(r: Recorder) -> SkillStatus:
    assert r.run("pick up the red cube").phase == "done"
    return r.run("place the red cube in the bowl")


def _open(r: Recorder) -> SkillStatus:
    return r.run("open the top drawer")


def _close(r: Recorder) -> SkillStatus:
    assert r.run("open the top drawer").phase == "done"
    return r.run("close the top drawer")


def _press(r: Recorder) -> SkillStatus:
    return r.run("press the button")


def _home(r: Recorder) -> SkillStatus:
    assert r.run("pick up the red cube").phase == "done"
    return r.run("go to the home pose")


SKILLS: dict[str, Callable[[Recorder], SkillStatus]] = {
    "pick": _pick, "place": _place, "open": _open, "close": _close, "press": _press, "go_home": _home,
}  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize("skill", sorted(SKILLS))
def test_with_failures_off_no_skill_ever_fails(skill: str) -> None:
    ep = _episode()
    rec = Recorder(ep, ScriptedExecutor(ep.privileged, failures=FailureConfig.off(), seed=3))
    for trial in range(OFF_TRIALS):
        ep.env.reset(trial)
        status = SKILLS[skill](rec)
        assert status.phase == "done" and status.failure is None and not status.injected, (skill, trial, status)


def _check_physical(kind: str, rec: Recorder, sym) -> None:
    match kind:
        case "missed_grasp":
            assert sym.holding is None and sym.location["red_cube"] == "table", "a missed grasp holds nothing"
        case "drop":
            assert sym.holding is None and sym.location["red_cube"] not in ("bowl", "gripper"), "dropped in transit"
        case "partial_open":
            assert 0.3 < sym.drawer_opening["top_drawer"] < 0.5, "the pull stops at 40 % of the travel"
        case "stall":
            assert sym.holding is None and sym.drawer_opening["top_drawer"] < 0.05, "stalled before the pull"
            tail = np.array(rec.actions[-STALL_STEPS:])
            assert np.all(tail == tail[0]), "the commands hold still for the whole stall"
            q_tail = np.array(rec.q[-STALL_STEPS // 2 :])
            assert np.ptp(q_tail, axis=0).max() < 0.005, "the arm itself is still"


@pytest.mark.slow
@pytest.mark.parametrize(
    ("kind", "skill"), [("missed_grasp", _pick), ("drop", _place), ("partial_open", _open), ("stall", _open)]
)
def test_measured_injected_failure_rate_is_within_three_sigma_and_every_failure_is_physical(kind: str, skill) -> None:
    ep = _episode()
    rec = Recorder(ep, ScriptedExecutor(ep.privileged, failures=_only(kind), seed=11))
    injected = 0
    for trial in range(TRIALS):
        ep.env.reset(trial)
        status = skill(rec)
        assert status.phase in ("done", "failed"), (trial, status)
        if status.phase == "done":
            assert status.failure is None and not status.injected
            continue
        assert status.injected and status.failure == kind, f"trial {trial}: only {kind} is configured, got {status}"
        injected += 1
        _check_physical(kind, rec, ep.privileged.symbolic_state())
    rate = injected / TRIALS
    assert abs(rate - RATE) <= TOLERANCE, (
        f"{kind}: {injected}/{TRIALS} = {rate:.3f}, configured {RATE} ± {TOLERANCE:.3f}"
    )


def test_spontaneous_failures_keep_their_label_and_are_not_marked_injected() -> None:
    ep = _episode()
    ep.env.reset(0)
    rec = Recorder(
        ep, ScriptedExecutor(ep.privileged, failures=FailureConfig(missed_grasp=0, drop=0, partial_open=0, stall=0))
    )
    status = rec.run("pick up the blue cylinder")  # inside the closed middle drawer: the grasp closes on nothing
    assert status.phase == "failed" and status.failure == "precondition" and status.injected is False
    status = rec.run("place the red cube on the plate")  # holding nothing
    assert status.failure == "precondition" and status.injected is False


def test_an_injected_failure_is_marked_injected() -> None:
    ep = _episode()
    ep.env.reset(0)
    rec = Recorder(
        ep, ScriptedExecutor(ep.privileged, failures=FailureConfig(missed_grasp=1.0, drop=0, partial_open=0, stall=0))
    )
    status = rec.run("pick up the red cube")
    assert status == SkillStatus("failed", "missed_grasp", status.steps, injected=True)
    assert ep.privileged.symbolic_state().holding is None
