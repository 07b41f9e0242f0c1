"""Feedback after each executed chunk, in real episodes: a LingBot-VA-dialect WAM whose loopback server (built on
openpi-client's encoding, `wam.peers.PeerServer`) speaks LingBot-VA's three messages and answers with the scripted
executor's actions; it records every feedback. The harness loop and WAM + Whole Task each feed back one chunk at a
time, with the key frames of exactly the actions executed (fewer when an event cut the chunk short)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from harnesswam.envs.tabletop.calibration import tabletop_calibration
from harnesswam.envs.tabletop.env import make_tabletop
from harnesswam.envs.tabletop.executor import FailureConfig, ScriptedExecutor
from harnesswam.manager.manager import TaskManager
from harnesswam.manager.perception.perceiver import TabletopPerceiver
from harnesswam.manager.reasoners.embedded import EmbeddedReasoner
from harnesswam.progress.estimator import ProgressEstimator
from harnesswam.runtime.baselines import make_runner
from harnesswam.runtime.config import preset
from harnesswam.runtime.episode import run_episode
from harnesswam.runtime.trace import Trace
from harnesswam.skills.capabilities import CapabilityProfile
from harnesswam.types import ExitStatus, Observation
from harnesswam.wam.base import feed_back, takes_feedback
from harnesswam.wam.websocket import WebsocketWAM
from wam.peers import PeerServer

TASK, SEED = "tabletop/sequence-refill-v0", 10000
FRAMES, STEPS = 2, 8  # (C, F, S): a 16-action chunk; a key frame every S // 4 = 2 steps
AGENT_KEY = "observation.images.agentview_rgb"


class LingbotScripted:
    """LingBot-VA's server messages over the scripted executor of the test's own episode: reset resets it, infer
    answers its chunk as ``(C, F, S)`` (with a frame 0 to drop on the first chunk after a reset, as LingBot-VA's
    client expects), and each feedback is recorded. An infer while a chunk awaits feedback is refused, as
    LingBot-VA's cache would be missing it."""

    def __init__(self, executor: ScriptedExecutor) -> None:
        self.executor, self.fed, self.chunks = executor, [], 0
        self.awaiting, self.first = False, False

    def __call__(self, request: dict[str, Any]) -> dict[str, Any] | str:
        if request.get("reset"):
            self.executor.reset(request["prompt"])
            self.awaiting, self.first = False, True
            return {}
        if request.get("compute_kv_cache"):
            self.fed.append(request)
            self.awaiting = False
            return {}
        if self.awaiting:
            return "Traceback (most recent call last):\nRuntimeError: the last chunk was not fed back"
        actions = self.executor.infer(None).actions  # it reads the episode's own simulator
        raw = actions.reshape(FRAMES, STEPS, -1).transpose(2, 0, 1)  # raw[c, f, s] = actions[f * S + s, c]
        if self.first:
            raw = np.concatenate([raw[:, :1], raw], axis=1)  # frame 0, the current frame, is dropped by the client
        self.first, self.awaiting = False, True
        self.chunks += 1
        return {"action": raw}


def _keyframes(executed: int) -> int:
    """Key frames LingBot-VA's client takes from `executed` actions of a chunk: after every S // 4 steps."""
    return sum((k % STEPS + 1) % (STEPS // 4) == 0 for k in range(executed))


def _run(method: str, estimator: Any = None):
    ep = make_tabletop(TASK, render=True, image_size=128, defer_views=True)
    executor = ScriptedExecutor(ep.privileged, failures=FailureConfig.off(), seed=SEED, horizon=FRAMES * STEPS)
    server = LingbotScripted(executor)
    with PeerServer(server) as peer, WebsocketWAM(peer.url, dialect="lingbot-va", timeout=10) as wam:
        try:
            manager = None if method == "whole-task" else TaskManager(
                EmbeddedReasoner(TabletopPerceiver(tabletop_calibration())))  # fmt: skip
            trace = Trace(keyframe_size=0)
            runner = make_runner(method, manager, estimator, CapabilityProfile.scripted_tabletop(), preset(), trace)
            result = run_episode(ep.env, ep.judge, wam, runner, seed=SEED, method=method)
        finally:
            ep.close()
    return result, trace.records, server


@pytest.mark.slow
def test_the_harness_feeds_back_each_executed_chunk_with_its_key_frames() -> None:
    result, records, server = _run("harnesswam", ProgressEstimator.load())
    assert result.status is ExitStatus.SUCCESS, result.reason
    executed = [len(r["p"]) for r in records if r["kind"] == "progress"]  # one record per executed chunk
    assert len(server.fed) == server.chunks == len(executed) > 10
    assert [len(f["obs"]) for f in server.fed] == [_keyframes(n) for n in executed]
    assert any(n < FRAMES * STEPS for n in executed), "an event cut a chunk short: fewer key frames"
    assert all(f["obs"][0][AGENT_KEY].shape == (128, 128, 3) for f in server.fed if f["obs"])
    assert sum(executed) == result.steps


@pytest.mark.slow
def test_whole_task_feeds_back_each_chunk_and_its_last_one_cut_at_the_budget() -> None:
    result, records, server = _run("whole-task")
    assert result.status is ExitStatus.BUDGET
    budget = next(r for r in records if r["kind"] == "episode_start")["budget"]
    full, last = divmod(budget, FRAMES * STEPS)
    executed = [FRAMES * STEPS] * full + ([last] if last else [])
    assert len(server.fed) == server.chunks == len(executed)
    assert [len(f["obs"]) for f in server.fed] == [_keyframes(n) for n in executed]


class Recording:
    """A WAM with feedback that records what it was handed."""

    metadata: dict[str, Any] = {}  # noqa: RUF012

    def __init__(self) -> None:
        self.fed: list[list[Observation]] = []

    def feedback(self, observations: list[Observation]) -> None:
        self.fed.append(list(observations))


def test_feed_back_calls_only_a_wam_that_takes_feedback() -> None:
    ep = make_tabletop(TASK, render=False)
    try:
        executor = ScriptedExecutor(ep.privileged, failures=FailureConfig.off())
        assert not takes_feedback(executor)
        feed_back(executor, [])  # nothing to call: the scripted executor needs no feedback
    finally:
        ep.close()
    wam, obs = (
        Recording(),
        Observation(np.zeros((2, 2, 3), np.uint8), np.zeros((2, 2, 3), np.uint8), np.zeros(7), 1.0, 1),
    )
    assert takes_feedback(wam)
    feed_back(wam, [obs])
    assert wam.fed == [[obs]]
