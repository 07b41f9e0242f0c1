"""HarnessWAM itself as a vla-eval model server (`harnesswam serve --protocol vla-eval`): vla-eval's own orchestrator
runs our `TabletopBenchmark` against it (the harness sends skill prompts to the mirrored scripted executor, an
oracle) with the in-process episode's decisions; a benchmark that disconnects mid-episode stops the harness in
bounded time with one error result written, as does a harness slower than the action timeout; a finished harness
holds the arm; a served WAM inside the harness acts as the mirrored executor; with ``--reasoner vlm`` the Task
Manager asks a real (stdlib) OpenAI-compatible HTTP server and executes its plan; the command answers vla-eval's
health probe and refuses bad input."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import anyio
import numpy as np
import pytest
import vla_eval
from vla_eval.api import serve_background
from vla_eval.connection import Connection

from cli_checks import one_line_error
from harnesswam.cli import main
from harnesswam.envs.tabletop.env import make_tabletop
from harnesswam.eval.episodes import EpisodeOptions, EpisodeSpec, run_one
from harnesswam.integrations.harness_server import HarnessModelServer, ServerOptions
from harnesswam.types import EpisodeResult, ExitStatus
from harnesswam.wam.mapping import state_vector
from harnesswam.wam.vla_eval import EPISODE_KEY
from harnesswam.wam.websocket import SIM_STATE_KEY
from vlm_fake import VLM_KEY, VLM_KEY_ENV, VLM_MODEL, VLM_PLAN

TASK, SEED = "tabletop/sequence-refill-v0", 10000
BENCH = "harnesswam.integrations.vla_eval_bench:TabletopBenchmark"


def _records(path: str) -> list[dict]:
    return [json.loads(line) for line in Path(path).read_text().splitlines()]


def _decisions(records: list[dict], until: int) -> list[tuple]:
    """The loop's story up to step `until`: every node start, decision, recovery and plan, with its step."""
    kinds = ("node_start", "node_end", "decision", "recovery", "plan")
    return [(r["kind"], r["step"], r.get("node"), r.get("decision")) for r in records
            if r["kind"] in kinds and r["step"] <= until]  # fmt: skip


@pytest.mark.slow
def test_vla_evals_orchestrator_runs_the_tabletop_benchmark_against_harnesswam(tmp_path: Path) -> None:
    server = HarnessModelServer(ServerOptions(failures=False, out=tmp_path / "harness"))
    config = {
        "output_dir": str(tmp_path / "bench"),
        "server": {"timeout": 60},
        "benchmarks": [{"benchmark": BENCH, "name": "tabletop", "episodes_per_task": 1, "tasks": [TASK],
                        "params": {"seed": SEED, "image_size": 256}}],
    }  # fmt: skip
    vla_eval.evaluate(server, config, docker=False)  # send_sim_state comes from the server's hello
    aggregate = json.loads((tmp_path / "bench" / "tabletop_aggregate.json").read_text())
    (task,) = aggregate["tasks"]
    (episode,) = task["episodes"]
    assert episode.get("failure_reason") is None and aggregate["mean_success"] == 1.0
    assert episode["metrics"]["seed"] == SEED and all(episode["metrics"]["stages"].values())
    # the one result: the benchmark's verdict, the harness's own counters, written beside its trace
    (result,) = server.results
    (line,) = (tmp_path / "harness" / "results.jsonl").read_text().splitlines()
    assert EpisodeResult.from_json(json.loads(line)) == result
    assert result.task == TASK and result.seed == SEED and all(result.stages.values()) and result.manager_calls > 0
    assert result.steps == episode["steps"]  # every action the benchmark applied came from the harness
    # the benchmark stops once its stages hold; the harness in process goes on to verify its goal. Up to that
    # step, the same frames (256 px, as the benchmark renders) give the same decisions at the same steps.
    assert result.status is ExitStatus.BUDGET and "the benchmark ended the episode" in result.reason
    (tmp_path / "in-process").mkdir()
    options = EpisodeOptions(image_size=256, view_size=256, failures=False, trace_dir=tmp_path / "in-process")
    local = run_one(EpisodeSpec(TASK, SEED), options)
    assert local.status is ExitStatus.SUCCESS and local.steps >= result.steps
    served = _records(result.trace)
    assert SIM_STATE_KEY not in Path(result.trace).read_text()  # what the Task Manager was given holds no sim state
    story = _decisions(served, result.steps - 1)
    assert len(story) > 10 and sum(kind == "node_end" for kind, *_ in story) >= 3
    assert story == _decisions(_records(local.trace), result.steps - 1)


def _observation(ep, obs) -> dict:
    return {"images": {"agentview": obs.agent_rgb, "wrist": obs.wrist_rgb}, "state": state_vector(obs),
            "task_description": ep.env.instruction, SIM_STATE_KEY: ep.privileged.world_state(),
            EPISODE_KEY: {"task": TASK, "seed": SEED, "run": 1}}  # fmt: skip


def test_a_benchmark_that_disconnects_mid_episode_ends_the_harness_with_an_error_result(tmp_path: Path) -> None:
    server = HarnessModelServer(ServerOptions(failures=False, out=tmp_path))
    ep = make_tabletop(TASK, render=True, image_size=256)

    async def drive(url: str) -> list[np.ndarray]:
        conn = Connection(url, timeout=60)
        await conn.connect()
        assert conn.server_info["observation_params"] == {"send_sim_state": True}
        await conn.start_episode({"task": {"name": TASK, "task_id": TASK}})
        obs, actions = ep.env.reset(SEED), []
        for _ in range(5):
            reply = await conn.act(_observation(ep, obs))
            actions.append(reply["actions"])
            obs = ep.env.step(reply["actions"])
        await conn.close()  # no episode_end: the benchmark is gone
        return actions

    try:
        with serve_background(server) as handle:
            actions = anyio.run(drive, handle.url)
            t0 = time.monotonic()
            while not server.results and time.monotonic() - t0 < 30:
                time.sleep(0.05)
    finally:
        ep.close()
    assert len(actions) == 5 and all(a.shape == (8,) and np.all(np.isfinite(a)) for a in actions)
    (result,) = server.results
    assert result.status is ExitStatus.ERROR and "the benchmark disconnected at step 5" in result.reason
    assert result.steps == 5 and result.stages == {}  # no verdict came: none is made up
    assert (tmp_path / "results.jsonl").read_text().count("\n") == 1
    records = _records(result.trace)
    assert records[-1]["kind"] == "result" and any(r["kind"] == "episode_end" for r in records)
    assert records[-2]["kind"] == "server" and (records[-2]["reasoner"], records[-2]["vlm"]) == ("embedded", None)


def test_an_observation_without_the_oracles_sim_state_is_an_error_reply() -> None:
    async def drive(url: str) -> None:
        conn = Connection(url, timeout=30)
        await conn.connect()
        await conn.start_episode({"task": {"name": TASK}})
        image = np.zeros((8, 8, 3), np.uint8)
        with pytest.raises(RuntimeError, match="harnesswam/sim_state"):
            await conn.act({"images": {"agentview": image, "wrist": image}, "state": np.zeros(8),
                            "task_description": "put the cube in the bin"})  # fmt: skip
        await conn.end_episode({"metrics": {"success": False}, "steps": 0})
        await conn.close()

    server = HarnessModelServer(ServerOptions())
    with serve_background(server) as handle:
        anyio.run(drive, handle.url)
        t0 = time.monotonic()
        while not server.results and time.monotonic() - t0 < 10:
            time.sleep(0.05)
    (result,) = server.results
    assert result.status is ExitStatus.ERROR and "before its first observation" in result.reason
    assert result.stages == {"success": False}


def test_the_command_serves_and_answers_health(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "harnesswam.cli", "serve", "--protocol", "vla-eval", "--port", "0",
           "--out", str(tmp_path / "out")]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        line = proc.stdout.readline()
        assert "over vla-eval" in line and "oracle" in line, (line, proc.stderr.read() if proc.poll() else "")
        url = line.split(" at ")[-1].strip()
        with urllib.request.urlopen(url.replace("ws://", "http://") + "/health", timeout=5) as response:
            assert response.status == 200 and json.loads(response.read()) == {"status": "ok"}
    finally:
        proc.terminate()
        proc.wait(timeout=20)
    assert proc.returncode == 143


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--protocol", "openpi"], ("--protocol", "vla-eval")),
        (["--port", "70000"], ("--port",)),
        (["--step-budget", "0"], ("--step-budget",)),
        (["--failures", "many"], ("--failures",)),
        (["--wam", "http://x"], ("--wam",)),
        (["--wam-keys", "harnesswam"], ("--wam-keys", "ws://")),
        (["--reasoner", "gpt"], ("Invalid value for '--reasoner'",)),
        (["--reasoner", "vlm"], ("--reasoner vlm needs --vlm-base-url and --vlm-model",)),
        (["--reasoner", "vlm", "--vlm-model", "m"], ("--reasoner vlm needs --vlm-base-url and --vlm-model",)),
        (["--vlm-base-url", "http://127.0.0.1:9/v1"], ("--vlm-base-url and --vlm-model are for --reasoner vlm",)),
        (["--reasoner", "embedded", "--vlm-model", "m"], ("--vlm-base-url and --vlm-model are for --reasoner vlm",)),
        (["--reasoner", "vlm", "--vlm-base-url", "ftp://x", "--vlm-model", "m"], ("base_url must start with http",)),
    ],
)
def test_bad_input_is_one_line(args: list[str], words: tuple[str, ...], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["serve", *args]) == 2
    one_line_error(capsys, *words)


def _drive(url: str, ep, steps: int, episode: bool = True, end: bool = True) -> list[np.ndarray | str]:
    """Our benchmark's side by hand: `steps` observations of `ep` (seed SEED), each action applied; an error reply
    is kept as its message."""

    async def go() -> list[np.ndarray | str]:
        conn = Connection(url, timeout=60)
        await conn.connect()
        await conn.start_episode({"task": {"name": TASK, "task_id": TASK}})
        obs, replies = ep.env.reset(SEED), []
        for _ in range(steps):
            payload = _observation(ep, obs)
            if not episode:
                del payload[EPISODE_KEY]
            try:
                action = (await conn.act(payload))["actions"]
            except RuntimeError as exc:
                replies.append(str(exc))
                continue
            replies.append(action)
            obs = ep.env.step(action)
        if end:
            await conn.end_episode({"metrics": {"success": False, "stages": {"a": True, "b": False}}, "steps": steps})
        await conn.close()
        return replies

    return anyio.run(go)


def _wait(server: HarnessModelServer, timeout: float = 30) -> EpisodeResult:
    t0 = time.monotonic()
    while not server.results and time.monotonic() - t0 < timeout:
        time.sleep(0.05)
    (result,) = server.results
    return result


def test_once_the_harness_has_finished_every_observation_gets_a_hold_action() -> None:
    server, ep = HarnessModelServer(ServerOptions(failures=False)), make_tabletop(TASK, render=True, image_size=64)
    try:
        with serve_background(server) as handle:
            replies = _drive(handle.url, ep, 3, episode=False)  # the oracle cannot mirror an unnamed episode
            result = _wait(server)
        q0 = np.r_[ep.env.reset(SEED).q, ep.env.observe().u]
    finally:
        ep.close()
    assert all(isinstance(r, np.ndarray) for r in replies)
    np.testing.assert_allclose(replies[0], q0)  # the arm is held where it is
    assert result.status is ExitStatus.ERROR and "harnesswam/episode" in result.reason and result.steps == 0
    assert result.stages == {"a": True, "b": False}  # the benchmark's verdict, from its episode_end


def test_a_harness_slower_than_the_action_timeout_is_an_error_reply_and_an_error_result() -> None:
    server = HarnessModelServer(ServerOptions(failures=False, act_timeout=0.001))
    ep = make_tabletop(TASK, render=True, image_size=64)
    try:
        with serve_background(server) as handle:
            t0 = time.monotonic()
            replies = _drive(handle.url, ep, 2)
            result = _wait(server)
    finally:
        ep.close()
    assert "no action within 0.001 s" in replies[0] and "the episode is over" in replies[1]
    assert result.status is ExitStatus.ERROR and "no action within" in result.reason
    assert time.monotonic() - t0 < 30


def test_a_served_wam_inside_the_served_harness_acts_as_the_mirrored_executor(tmp_path: Path) -> None:
    from harnesswam.commands.serve_wam import scripted_server
    from harnesswam.wam.websocket import RemoteWAM

    def story(options: ServerOptions, name: str) -> tuple[EpisodeResult, list]:
        server = HarnessModelServer(options)
        config = {"output_dir": str(tmp_path / name), "server": {"timeout": 60},
                  "benchmarks": [{"benchmark": BENCH, "name": "tabletop", "episodes_per_task": 1, "tasks": [TASK],
                                  "max_steps": 60, "params": {"seed": SEED, "image_size": 128}}]}  # fmt: skip
        vla_eval.evaluate(server, config, docker=False)
        (result,) = server.results
        records = _records(result.trace)
        return result, _decisions(records, 60) + [r["p"] for r in records if r["kind"] == "progress"]

    inner = scripted_server(TASK, 0).start()  # the served scripted executor (oracle): it mirrors announced episodes
    try:
        remote = RemoteWAM(inner.url, "openpi", "harnesswam", timeout=30)
        served, served_story = story(ServerOptions(wam=remote, failures=False, out=tmp_path / "ws"), "ws")
    finally:
        inner.close()
    mirrored, mirrored_story = story(ServerOptions(failures=False, out=tmp_path / "mirror"), "mirror")
    assert served.steps == mirrored.steps == 60 and served.status is ExitStatus.BUDGET
    assert len(served_story) > 3 and served_story == mirrored_story


def test_the_served_harness_with_the_vlm_reasoner_executes_the_plan_the_vlm_server_gives(
    tmp_path: Path, vlm_server: tuple[str, list]
) -> None:
    pytest.importorskip("openai", reason="the VLM reasoner needs the 'vlm' extra: pip install 'harnesswam[vlm]'")
    base_url, requests = vlm_server
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONUNBUFFERED": "1", VLM_KEY_ENV: VLM_KEY}
    cmd = [sys.executable, "-m", "harnesswam.cli", "serve", "--protocol", "vla-eval", "--port", "0", "--failures",
           "off", "--reasoner", "vlm", "--vlm-base-url", base_url, "--vlm-model", VLM_MODEL, "--vlm-api-key-env",
           VLM_KEY_ENV, "--vlm-max-retries", "0", "--out", str(out)]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    ep = make_tabletop(TASK, render=True, image_size=64)
    try:
        line = proc.stdout.readline()
        assert f"reasoner: vlm {VLM_MODEL} ({base_url})" in line, (line, proc.stderr.read() if proc.poll() else "")
        replies = _drive(line.split(" at ")[-1].strip(), ep, 30)
        t0 = time.monotonic()
        while not (out / "results.jsonl").exists() and time.monotonic() - t0 < 30:
            time.sleep(0.05)
        (result,) = [EpisodeResult.from_json(json.loads(x)) for x in (out / "results.jsonl").read_text().splitlines()]
    finally:
        ep.close()
        proc.terminate()
        proc.wait(timeout=20)
    assert all(isinstance(r, np.ndarray) for r in replies) and result.steps == 30, result.reason
    assert result.status is ExitStatus.BUDGET and "the benchmark ended the episode at step 30" in result.reason
    records = _records(result.trace)
    calls = [r["call"] for r in records if r["kind"] == "call"]
    assert result.manager_calls == len(calls) >= 2 and {c["reasoner"] for c in calls} == {f"vlm:{VLM_MODEL}"}
    assert [c["kind"] for c in calls[:2]] == ["perceive", "plan"] and not any(c["fallback"] for c in calls)
    (plan,) = [r["plan"] for r in records if r["kind"] == "plan"]
    assert plan["nodes"] == VLM_PLAN["nodes"]  # the VLM's plan, compiled (move = pick, place) and run:
    assert [(r["node"], r["op"]) for r in records if r["kind"] == "node_start"] == [("n1.pick", "pick")]
    # every attempt was one chat completion to the server, vision on (the two views as PNG data URLs), with the key
    assert len(requests) == sum(c["attempts"] for c in calls)
    for auth, body in requests:
        assert body["path"] == "/v1/chat/completions" and body["model"] == VLM_MODEL and auth == f"Bearer {VLM_KEY}"
        parts = body["messages"][1]["content"]
        assert sum(p["type"] == "image_url" and p["image_url"]["url"].startswith("data:image/png") for p in parts) >= 2
    (server,) = [r for r in records if r["kind"] == "server"]
    assert server["reasoner"] == "vlm" and server["vlm"] == {"model": VLM_MODEL, "base_url": base_url, "vision": True}
    assert VLM_KEY not in Path(result.trace).read_text() and VLM_KEY not in (out / "results.jsonl").read_text()


def test_server_options_refuse_a_reasoner_without_its_server_and_a_server_without_its_reasoner() -> None:
    from harnesswam.errors import UserError
    from harnesswam.manager.reasoners.vlm import VLMConfig

    config = VLMConfig(base_url="http://127.0.0.1:9/v1", model="m")
    with pytest.raises(UserError, match="unknown reasoner 'gpt'"):
        ServerOptions(reasoner="gpt")
    with pytest.raises(UserError, match="the vlm reasoner needs a server"):
        ServerOptions(reasoner="vlm")
    with pytest.raises(UserError, match="for the vlm reasoner, not the 'embedded' one"):
        ServerOptions(vlm=config)
    with pytest.raises(UserError, match="must be a VLMConfig or None, got dict"):
        ServerOptions(reasoner="vlm", vlm={"base_url": "http://127.0.0.1:9/v1", "model": "m"})
    assert ServerOptions(reasoner="vlm", vlm=config).manager_options().vlm is config
    secret = VLMConfig(base_url="https://me:hunter2@vlm.example:8443/v1", model="m")
    assert ServerOptions(reasoner="vlm", vlm=secret).settings()["vlm"]["base_url"] == "https://vlm.example:8443/v1"
