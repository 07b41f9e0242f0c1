"""Our WAMs as vla-eval model servers (`harnesswam serve-wam --protocol vla-eval`) and our tabletop suite as a
vla-eval benchmark: vla-eval's own client gets the scripted executor's actions, vla-eval's own orchestrator runs
`TabletopBenchmark` against the served executor, and the command answers vla-eval's health probe."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from typing import Any, ClassVar

import anyio
import numpy as np
import pytest
import vla_eval
from vla_eval.api import serve_background
from vla_eval.connection import Connection

from cli_checks import one_line_error
from harnesswam.cli import main
from harnesswam.envs.tabletop.env import TabletopEpisode, make_tabletop
from harnesswam.envs.tabletop.executor import FailureConfig, ScriptedExecutor
from harnesswam.errors import UserError, WAMProtocolError
from harnesswam.integrations.vla_eval_bench import TabletopBenchmark
from harnesswam.integrations.vla_eval_server import WAMModelServer, scripted_model_server
from harnesswam.types import ActionChunk, Observation
from harnesswam.wam.mapping import state_vector
from harnesswam.wam.vla_eval import VlaEvalWAM
from harnesswam.wam.websocket import SIM_STATE_KEY

TASK, SEED = "tabletop/transfer-bin-v0", 3
PICK = "pick up the red cylinder"
BENCH = "harnesswam.integrations.vla_eval_bench:TabletopBenchmark"


def _episode(seed: int = SEED) -> TabletopEpisode:
    ep = make_tabletop(TASK, render=False)
    ep.env.reset(seed)
    return ep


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


def test_any_wam_of_ours_served_to_vla_evals_client() -> None:
    wam, images = CountingWAM(), {"agentview": np.zeros((8, 8, 3), np.uint8), "wrist": np.ones((8, 8, 3), np.uint8)}
    state = np.linspace(0, 0.7, 8)

    async def drive(url: str) -> list[Any]:
        conn = Connection(url, timeout=10)
        await conn.connect()
        await conn.start_episode({"task": {"name": "a"}})
        replies = [await conn.act({"images": images, "state": state, "task_description": p}) for p in "aab"]
        with pytest.raises(RuntimeError, match=r"observation_failed: WAMProtocolError: .*'images'"):
            await conn.act({"state": state, "task_description": "b"})
        await conn.close()
        return replies

    with serve_background(WAMModelServer(wam, chunk_size=None)) as handle:
        first, second, third = (r["actions"] for r in anyio.run(drive, handle.url))
    assert first.shape == (4, 8) and wam.resets == ["a", "b"]  # a new prompt resets the WAM mid-episode
    np.testing.assert_array_equal(first, state + 1 + np.arange(4)[:, None] / 100)
    np.testing.assert_array_equal(second[0], state + 2)
    np.testing.assert_array_equal(third[0], state + 1)


def test_vla_evals_client_gets_the_scripted_executors_actions() -> None:
    remote_ep, local_ep = _episode(), _episode()
    local = ScriptedExecutor(local_ep.privileged, failures=FailureConfig.off(), seed=SEED)
    local.reset(PICK)

    async def drive(url: str) -> list[np.ndarray]:
        conn = Connection(url, timeout=10)
        await conn.connect()
        assert conn.server_info["observation_params"] == {"send_sim_state": True}
        await conn.start_episode({"task": {"name": TASK}})
        got = []
        for _ in range(3):  # three chunks of 10, one action per observation
            expected = local.infer(local_ep.env.observe()).actions
            for row in expected:
                obs = remote_ep.env.observe()
                reply = await conn.act({"images": {"agentview": obs.agent_rgb, "wrist": obs.wrist_rgb},
                                        "state": state_vector(obs), "task_description": PICK,
                                        SIM_STATE_KEY: remote_ep.privileged.world_state()})  # fmt: skip
                assert reply["actions"].dtype == np.float64  # not vla-eval's float32: the same actions as in process
                np.testing.assert_array_equal(reply["actions"], row)
                got.append(reply["actions"])
                remote_ep.env.step(reply["actions"])
                local_ep.env.step(row)
        await conn.end_episode({"metrics": {}, "steps": len(got)})
        await conn.close()
        return got

    with serve_background(scripted_model_server(TASK, SEED, failures=False)) as handle:
        actions = anyio.run(drive, handle.url)
    assert len(actions) == 30 and np.ptp(np.array(actions)[:, :7], axis=0).max() > 0.05  # the arm moves


def test_our_client_drives_the_served_executor_as_in_process_and_a_missing_state_is_an_error() -> None:
    remote_ep, local_ep = _episode(), _episode()
    local = ScriptedExecutor(local_ep.privileged, failures=FailureConfig.off(), seed=SEED)
    local.reset(PICK)
    with serve_background(scripted_model_server(TASK, SEED, failures=False)) as handle:
        with VlaEvalWAM(handle.url, timeout=10, sim_state=remote_ep.privileged.world_state) as wam:
            assert wam.metadata["observation_params"] == {"send_sim_state": True}
            wam.reset(PICK)
            for _ in range(2):  # two chunks of 10: one action per infer
                for row in local.infer(local_ep.env.observe()).actions:
                    chunk = wam.infer(remote_ep.env.observe())
                    assert chunk.actions.shape == (1, 8)
                    np.testing.assert_array_equal(chunk.actions[0], row)
                    remote_ep.env.step(chunk.actions[0])
                    local_ep.env.step(row)
        with VlaEvalWAM(handle.url, timeout=10) as wam:
            wam.reset(PICK)
            with pytest.raises(WAMProtocolError, match="harnesswam/sim_state"):
                wam.infer(remote_ep.env.observe())


def test_vla_evals_orchestrator_runs_the_tabletop_benchmark_against_the_served_executor(tmp_path: Path) -> None:
    config = {
        "output_dir": str(tmp_path),
        "server": {"timeout": 30},
        "benchmarks": [{"benchmark": BENCH, "name": "tabletop", "episodes_per_task": 2, "max_steps": 6,
                        "tasks": [TASK], "params": {"seed": 40, "image_size": 64}}],
    }  # fmt: skip
    server = scripted_model_server(TASK, SEED, failures=False)
    results = vla_eval.evaluate(server, config, docker=False)
    aggregate = json.loads((tmp_path / "tabletop_aggregate.json").read_text())
    assert results and aggregate["benchmark"] == "tabletop" and aggregate["num_episodes_total"] == 2
    assert aggregate["mean_success"] == 0.0 and "mean_sr_sub" in aggregate  # SR_task and SR_sub
    (task,) = aggregate["tasks"]
    assert task["task"] == TASK
    episodes = task["episodes"]
    assert len(episodes) == 2
    for k, episode in enumerate(episodes):
        assert episode.get("failure_reason") is None, episode
        assert episode["steps"] == 6
        metrics = episode["metrics"]
        assert metrics["seed"] == 40 + k and metrics["success"] is False and metrics["sr_sub"] < 1.0
        assert set(metrics["stages"]) and not all(metrics["stages"].values())
    # the server asked for the sim state in its hello; the mirror followed the benchmark's episodes; the executor
    # got the whole instruction, which is no skill prompt of its profile, so it held still (success 0 is expected)
    assert server.wam.episode == {"task": TASK, "seed": 41, "run": 2}
    assert server.wam.executor.prompt.startswith("Move the") and server.wam.executor.status.phase == "unknown_prompt"


def test_the_benchmark_sends_what_it_is_asked_and_refuses_bad_actions() -> None:
    bench = TabletopBenchmark(task_ids=[TASK], seed=5, image_size=32, send_sim_state=True)
    try:
        (task,) = bench.get_tasks()
        anyio.run(bench.start_episode, {**task, "episode_idx": 2})  # vla-eval's bridge: reset at seed 5 + 2
        obs = anyio.run(bench.get_observation)
        assert set(obs) == {"images", "state", "task_description", SIM_STATE_KEY, "harnesswam/episode"}
        assert obs["harnesswam/episode"] == {"task": TASK, "seed": 7, "run": 1}
        assert obs["images"]["wrist"].shape == (32, 32, 3) and "into the bin" in obs["task_description"]
        with pytest.raises(UserError, match="8 finite values"):
            bench.step({"actions": np.zeros((10, 8))})
        result = bench.step({"actions": np.r_[obs["state"][:7], 1.0]})
        assert not result.done and bench.get_step_result(result)["seed"] == 7
    finally:
        bench.cleanup()
    with pytest.raises(UserError, match="unknown task ids"):
        TabletopBenchmark(task_ids=["tabletop/nothing-v0"])
    plain = TabletopBenchmark(task_ids=[TASK], image_size=32, send_wrist_image=False)
    try:
        anyio.run(plain.start_episode, {**task, "episode_idx": 0})
        assert set(anyio.run(plain.get_observation)) == {"images", "state", "task_description"}
    finally:
        plain.cleanup()


def test_the_command_serves_vla_eval_and_answers_health() -> None:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "harnesswam.cli", "serve-wam", "--task", TASK, "--seed", "1", "--port", "0",
           "--protocol", "vla-eval"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        line = proc.stdout.readline()
        assert "over vla-eval" in line, (line, proc.stderr.read() if proc.poll() is not None else "")
        url = line.split(" at ")[-1].strip()
        with urllib.request.urlopen(url.replace("ws://", "http://") + "/health", timeout=5) as response:
            body: Any = json.loads(response.read())
            assert response.status == 200 and body == {"status": "ok"}
    finally:
        proc.terminate()
        t0 = time.monotonic()
        proc.wait(timeout=10)
    assert proc.returncode == 143 and time.monotonic() - t0 < 10


def test_without_vla_eval_the_command_names_the_extra(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.delitem(sys.modules, "harnesswam.integrations.vla_eval_server")
    monkeypatch.setitem(sys.modules, "vla_eval.model_servers.predict", None)  # an import of it now fails
    assert main(["serve-wam", "--task", TASK, "--seed", "0", "--protocol", "vla-eval", "--port", "0"]) == 2
    one_line_error(capsys, "pip install 'harnesswam[vla-eval]'")
