"""`harnesswam run` and `eval` with `--wam ws://... --wam-protocol vla-eval` against the served scripted executor
over vla-eval (`serve-wam --protocol vla-eval`'s model server, on vla-eval's own server code, 127.0.0.1, an
ephemeral port): the in-process result, whole chunks and the episode's announcement, and a server killed
mid-episode ending it in error with its result written, in bounded time."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest
from vla_eval.api import serve_background

from harnesswam.cli import main
from harnesswam.envs.tabletop.env import make_tabletop
from harnesswam.envs.tabletop.executor import FailureConfig, ScriptedExecutor
from harnesswam.eval.episodes import EpisodeOptions, EpisodeSpec, run_one
from harnesswam.eval.store import ResultsLog
from harnesswam.integrations.vla_eval_server import WAMModelServer, scripted_model_server
from harnesswam.runtime.trace import read_trace
from harnesswam.types import ActionChunk, EpisodeResult, ExitStatus, Observation
from harnesswam.wam.vla_eval import VlaEvalWAM
from harnesswam.wam.websocket import RemoteWAM

TASK, SEEDS = "tabletop/sequence-refill-v0", (10000, 10001)
SEED = SEEDS[0]
OTHER = "tabletop/transfer-bin-v0"  # the served default episode: a client that did not announce its own would fail
PICK, PICK_SEED = "pick up the red cylinder", 3
REMOTE = ["--wam-protocol", "vla-eval", "--wam-keys", "harnesswam"]


def _same(result: EpisodeResult) -> tuple:
    """What must not change between in process and remote: everything but wall time and the trace's path."""
    return (result.status, result.reason, result.stages, result.steps, result.manager_calls, result.recoveries,
            result.replans)  # fmt: skip


@pytest.fixture(scope="module")
def server():
    with serve_background(scripted_model_server(OTHER, 0)) as handle:
        yield handle


def test_a_harnesswam_keyed_client_announces_its_episode_and_gets_the_in_process_whole_chunk(server) -> None:
    remote = RemoteWAM(server.url, protocol="vla-eval", keys="harnesswam", timeout=10.0)
    ep, here = make_tabletop(OTHER, render=True, image_size=64), make_tabletop(OTHER, render=False)
    try:
        obs = ep.env.reset(PICK_SEED)  # not the served default seed 0: the executor's failures follow the seed
        here.env.reset(PICK_SEED)
        local = ScriptedExecutor(here.privileged, failures=FailureConfig.scaled(1.0), seed=PICK_SEED)
        episode = {"task": OTHER, "seed": PICK_SEED}
        with remote.client(sim_state=ep.privileged.world_state, episode=episode) as wam:
            assert isinstance(wam, VlaEvalWAM) and wam.metadata["dialect"] == "vla-eval"
            wam.reset(PICK)
            local.reset(PICK)
            chunk, expected = wam.infer(obs), local.infer(obs)
        assert chunk.horizon == expected.horizon > 1, "a whole chunk, not one action of a buffered chunk"
        np.testing.assert_array_equal(chunk.actions, expected.actions)
    finally:
        ep.close()
        here.close()


class CountingWAM:
    """Deterministic: action k of call n since the last reset is ``[q, u] + n + k / 100``; records its resets."""

    metadata: ClassVar[dict[str, Any]] = {"name": "counting", "action_horizon": 4}

    def __init__(self) -> None:
        self.resets: list[str] = []
        self.calls = 0

    def reset(self, prompt: str) -> None:
        self.resets.append(prompt)
        self.calls = 0

    def infer(self, obs: Observation) -> ActionChunk:
        self.calls += 1
        return ActionChunk(actions=np.r_[obs.q, obs.u] + self.calls + np.arange(4)[:, None] / 100)


def _observation() -> Observation:
    image = np.zeros((8, 8, 3), np.uint8)
    return Observation(agent_rgb=image, wrist_rgb=image, q=np.linspace(0, 0.6, 7), u=0.5, step=0)


@pytest.mark.parametrize(("prompts", "horizon"), [(["a", "a"], 4), (["a", "b"], 4), (["a"], 1)])
def test_our_model_server_replays_resets_with_no_observation_between_and_gives_whole_chunks_when_asked(
    prompts: list[str], horizon: int
) -> None:
    wam, obs = CountingWAM(), _observation()
    whole = horizon > 1  # without the ask: one action of the buffered chunk per observation, as benchmarks expect
    with serve_background(WAMModelServer(wam)) as handle, VlaEvalWAM(handle.url, whole_chunks=whole) as client:
        for prompt in prompts:  # e.g. a recovery resets the WAM, then its retry resets it again
            client.reset(prompt)
        chunks = [client.infer(obs), client.infer(obs)]
    assert wam.resets == prompts, "each episode started is one reset of the WAM, as in process"
    assert [c.horizon for c in chunks] == [horizon, horizon]
    first, second = (np.r_[obs.q, obs.u] + n + np.arange(4)[:, None] / 100 for n in (1, 2))
    np.testing.assert_array_equal(chunks[0].actions, first[:horizon])
    np.testing.assert_array_equal(chunks[1].actions, (second if whole else first[1:])[:horizon])


@pytest.fixture(scope="module")
def in_process() -> dict[int, tuple]:
    options = EpisodeOptions(keyframe_size=0)
    return {seed: _same(run_one(EpisodeSpec(TASK, seed), options)) for seed in SEEDS}


@pytest.mark.slow
def test_run_against_serve_wam_over_vla_eval_gives_the_in_process_result(tmp_path: Path, server, in_process, capsys):
    args = ["run", "--task", TASK, "--seed", str(SEED), "--out", str(tmp_path), "--no-video"]
    assert main([*args, "--wam", server.url, *REMOTE]) == 0
    lines = capsys.readouterr().out.splitlines()
    trace = Path(lines[1].removeprefix("trace: "))
    records = [json.loads(line) for line in trace.read_text().splitlines()]
    assert _same(EpisodeResult.from_json(records[-1]["result"])) == in_process[SEED]


@pytest.mark.slow
def test_eval_of_two_episodes_at_once_against_one_server_over_vla_eval_gives_the_in_process_results(
    tmp_path: Path, server, in_process
) -> None:
    out = tmp_path / "eval"
    args = ["eval", "--out", str(out), "--tasks", TASK, "--rollouts", "2", "--methods", "harnesswam"]
    assert main([*args, "--executor", "process", "--workers", "2", "--wam", server.url, *REMOTE]) == 0
    assert {r.seed: _same(r) for r in ResultsLog(out / "results.jsonl").read()} == in_process
    manifest = json.loads((out / "evaluation.json").read_text())
    assert manifest["config"]["episode"]["wam"] == {"url": server.url, "protocol": "vla-eval", "keys": "harnesswam",
                                                    "timeout": 30.0}  # fmt: skip


class KillAt:
    """A monitor that kills the server process at a step (the episode's own loop is mid-chunk then)."""

    def __init__(self, proc: subprocess.Popen, step: int) -> None:
        self.proc, self.step, self.killed_at = proc, step, None

    def record(self, record: dict[str, Any]) -> None:
        pass

    def frame(self, obs: Any, estimate: Any, node: str | None) -> None:
        if self.killed_at is None and obs.step >= self.step:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(timeout=10)
            self.killed_at = obs.step


def test_serve_wam_over_vla_eval_killed_mid_episode_ends_it_in_error_with_its_result(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "harnesswam.cli", "serve-wam", "--task", OTHER, "--seed", "0", "--port", "0",
           "--protocol", "vla-eval"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
    try:
        line = proc.stdout.readline()
        assert "over vla-eval" in line, line
        url = line.split(" at ")[-1].strip()
        killer = KillAt(proc, 40)
        remote = RemoteWAM(url, protocol="vla-eval", keys="harnesswam", timeout=5.0)
        t0 = time.monotonic()
        result = run_one(EpisodeSpec(TASK, SEED), EpisodeOptions(wam=remote, trace_dir=tmp_path, monitors=(killer,)))
        elapsed = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert result.status is ExitStatus.ERROR, result.reason
    assert killer.killed_at is not None and result.steps >= killer.killed_at
    assert "WAMConnectionError" in result.reason and f"cannot reach the vla-eval server at {url}" in result.reason
    records = read_trace(result.trace)
    assert records[-1]["kind"] == "result" and records[-1]["result"]["status"] == "error"
    assert elapsed < 60
