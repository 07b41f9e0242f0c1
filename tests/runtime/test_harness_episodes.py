"""Algorithm 1 end to end on the real simulator: the scripted executor as the WAM, the embedded reasoner (RGB
perception) as the Task Manager, the shipped progress estimator; the judge scores each episode after the loop."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from harnesswam.envs.tabletop.calibration import tabletop_calibration
from harnesswam.envs.tabletop.env import TabletopEpisode, make_tabletop
from harnesswam.envs.tabletop.executor import FailureConfig, ScriptedExecutor
from harnesswam.manager.manager import TaskManager
from harnesswam.manager.perception.perceiver import TabletopPerceiver
from harnesswam.manager.reasoners.embedded import EmbeddedReasoner
from harnesswam.progress.estimator import ProgressEstimator
from harnesswam.runtime.config import HarnessConfig
from harnesswam.runtime.episode import run_episode, trace_path
from harnesswam.runtime.harness import Harness
from harnesswam.runtime.trace import Trace, read_trace
from harnesswam.skills.capabilities import CapabilityProfile
from harnesswam.types import ActionChunk, ExitStatus, Observation

IMAGE = 256  # the env default, which perception is measured at (at 128 it misses small glimpses)


@pytest.fixture(scope="module")
def estimator() -> ProgressEstimator:
    return ProgressEstimator.load()


def _harness(estimator: ProgressEstimator, trace: Trace, config: HarnessConfig | None = None) -> Harness:
    manager = TaskManager(EmbeddedReasoner(TabletopPerceiver(tabletop_calibration())))
    return Harness(manager, estimator, CapabilityProfile.scripted_tabletop(), config, trace)


class RaisingWAM:
    """The scripted executor until its `fail_at`-th inference call, which raises (a WAM server dying mid-episode)."""

    def __init__(self, inner: ScriptedExecutor, fail_at: int) -> None:
        self.inner, self.fail_at, self.calls = inner, fail_at, 0

    @property
    def metadata(self) -> dict[str, Any]:
        return self.inner.metadata

    def reset(self, prompt: str) -> None:
        self.inner.reset(prompt)

    def infer(self, obs: Observation) -> ActionChunk:
        self.calls += 1
        if self.calls == self.fail_at:
            raise ConnectionError("the WAM server closed the connection")
        return self.inner.infer(obs)


def test_a_wam_that_raises_mid_episode_ends_in_error_with_one_result_and_a_complete_trace(tmp_path, estimator) -> None:
    ep: TabletopEpisode = make_tabletop("tabletop/occlusion-search-v0", render=True, image_size=IMAGE)
    try:
        wam = RaisingWAM(ScriptedExecutor(ep.privileged, failures=FailureConfig.off(), seed=3), fail_at=6)
        path = trace_path(tmp_path, ep.env.task_id, 3, "harnesswam", "")
        result = run_episode(ep.env, ep.judge, wam, _harness(estimator, Trace(path)), seed=3)
    finally:
        ep.close()
    assert (
        result.status is ExitStatus.ERROR and result.reason == "ConnectionError: the WAM server closed the connection"
    )
    assert result.steps > 0 and result.trace == str(path)
    records = read_trace(path)
    kinds = [r["kind"] for r in records]
    assert kinds[0] == "episode_start" and kinds[-3:] == ["error", "episode_end", "result"]
    assert "node_start" in kinds and kinds.count("result") == 1
    assert records[-1]["result"] == result.to_json()
    assert "ConnectionError" in records[-3]["traceback"]
    time = records[-2]["time"]
    assert set(time) == {"sim", "wam", "progress", "manager", "recovery", "harness", "total"}
    assert np.isclose(sum(v for k, v in time.items() if k != "total"), time["total"], atol=1e-3)


@pytest.fixture(scope="module")
def occlusion(tmp_path_factory, estimator) -> dict[str, Any]:
    """`tabletop/occlusion-search-v0` at seed 11 under the full method, failures off."""
    path = tmp_path_factory.mktemp("occlusion") / "t.jsonl"
    ep = make_tabletop("tabletop/occlusion-search-v0", render=True, image_size=IMAGE)
    try:
        wam = ScriptedExecutor(ep.privileged, failures=FailureConfig.off(), seed=11)
        harness = _harness(estimator, Trace(path))
        result = run_episode(ep.env, ep.judge, wam, harness, seed=11)
        hidden = ep.privileged.instance.params
    finally:
        ep.close()
    return {"result": result, "records": read_trace(path), "hidden": hidden, "state": harness.current.state}


def test_occlusion_search_is_solved_from_evidence_remembered_after_the_drawers_close(occlusion) -> None:
    """Every drawer is opened, looked into and closed; only then is the hidden object's drawer bound, from the
    keyframe taken while it was open. The judge's stages all hold and the loop's own verdict agrees."""
    result, records, hidden = occlusion["result"], occlusion["records"], occlusion["hidden"]
    assert result.status is ExitStatus.SUCCESS, result.reason
    assert all(result.stages.values()) and result.recoveries == 0
    state = next(r for r in records if r["kind"] == "result")
    assert state["result"] == result.to_json()
    ends = [r for r in records if r["kind"] == "node_end"]
    search = next(r for r in records if r["kind"] == "node_start" and r["op"] == "search")
    closes = [r["step"] for r in ends if r["node"] in {e["node"] for e in records if e.get("op") == "close"}]
    explored = [c for c in closes if c <= search["step"]]
    assert len(explored) == 3  # the three drawers were looked into and closed again before the binding was made
    (binding,) = [r["binding"] for r in records if r["kind"] == "binding"]
    assert binding["entity"] == hidden["drawers"]["red_cylinder"] and binding["step"] == search["step"]
    seen = sorted(int(e.removeprefix("kf").split("-")[0]) for e in binding["evidence"])
    assert seen[0] < min(explored)  # the evidence includes a keyframe taken while the drawer was open
    # every evidence keyframe of the binding has its image in the trace
    frames = {r["keyframe"] for r in records if r["kind"] == "keyframe"}
    assert {e.split("-")[0] for e in binding["evidence"]} <= frames


def test_the_binding_revises_only_the_unexecuted_suffix(occlusion) -> None:
    """History invariance: the revision the search's binding causes replaces pending nodes only, and every node
    that had started by then is, in the final graph, exactly as it was first projected."""
    records, graph = occlusion["records"], occlusion["state"].graph
    (binding,) = [i for i, r in enumerate(records) if r["kind"] == "binding"]
    first = {n["id"]: n for n in next(r for r in records if r["kind"] == "projection")["result"]["nodes"]}
    touched: set[str] = set()
    for i, r in enumerate(records):
        if r["kind"] != "revision":
            continue
        started = {s["node"] for s in records[:i] if s["kind"] == "node_start"}
        assert not set(r["revision"]["replaced"]) & started, f"revision {r} replaced a started node"
        touched |= set(r["revision"]["replaced"]) | set(r["revision"]["added"])
    assert any(r["kind"] == "revision" for r in records[binding:]), "the binding did not revise the plan"
    started = {r["node"] for r in records[:binding] if r["kind"] == "node_start"}
    assert len(started) >= 7  # the three looks and closes, and the search itself
    for node in started - touched:
        assert graph.node(node).to_json() == first[node]
    # the suffix now names the bound drawer in its prompts
    drawer = records[binding]["binding"]["entity"]
    pending_then = [n for n in graph.nodes if n.id not in started and n.prompt is not None]
    assert pending_then and any(drawer.replace("_", " ") in n.prompt for n in pending_then)
