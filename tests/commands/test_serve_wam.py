"""`harnesswam serve-wam`: the scripted executor (oracle) served over the openpi protocol with a mirror world gives
the same actions as in process; openpi-client's own client drives it; bad options are one-line errors."""

from __future__ import annotations

import os
import subprocess
import sys
import time
import urllib.request

import numpy as np
import pytest
from openpi_client.websocket_client_policy import WebsocketClientPolicy

from cli_checks import one_line_error
from harnesswam.cli import main
from harnesswam.commands.serve_wam import scripted_server
from harnesswam.envs.tabletop.core import TabletopSim
from harnesswam.envs.tabletop.env import TabletopEpisode, TabletopPrivileged, make_tabletop
from harnesswam.envs.tabletop.executor import FailureConfig, ScriptedExecutor
from harnesswam.errors import UserError, WAMProtocolError
from harnesswam.wam import codec
from harnesswam.wam.mapping import KeyMapping, state_vector
from harnesswam.wam.websocket import SIM_STATE_KEY, ServerError, WebsocketWAM

TASK, SEED = "tabletop/transfer-bin-v0", 3
PICK = "pick up the red cylinder"


def _episode() -> TabletopEpisode:
    ep = make_tabletop(TASK, render=False)
    ep.env.reset(SEED)
    return ep


def test_a_remote_scripted_pick_gives_the_same_actions_as_in_process() -> None:
    remote_ep, local_ep = _episode(), _episode()
    local = ScriptedExecutor(local_ep.privileged, failures=FailureConfig.off(), seed=SEED)
    server = scripted_server(TASK, SEED, failures=False).start()
    try:
        remote = WebsocketWAM(server.url, mapping=KeyMapping.harnesswam(), sim_state=remote_ep.privileged.world_state)
        assert remote.metadata["server"]["oracle"] is True and remote.metadata["server"]["task"] == TASK
        for wam in (remote, local):
            wam.reset(PICK)
        obs_r, obs_l = remote_ep.env.observe(), local_ep.env.observe()
        for _ in range(12):  # the pick takes 120 steps on this seed
            a, b = remote.infer(obs_r).actions, local.infer(obs_l).actions
            np.testing.assert_array_equal(a, b)
            for x, y in zip(a, b, strict=True):
                obs_r, obs_l = remote_ep.env.step(x), local_ep.env.step(y)
        assert local.status.phase == "done"
        assert remote_ep.privileged.symbolic_state().holding == "red_cylinder"
        remote.close()
    finally:
        server.close()


def test_world_state_round_trips_through_the_codec_into_a_mirror() -> None:
    ep, sim = _episode(), TabletopSim(TASK, render=False)
    sim.reset(SEED)
    mirror = TabletopPrivileged(sim)
    for _ in range(5):
        ep.env.step(np.r_[np.asarray(ep.env.observe().q) + 0.05, 0.5])
    state = codec.unpack(codec.pack(ep.privileged.world_state()))
    sim.set_world_state(state)
    assert mirror.step_index == 5
    np.testing.assert_array_equal(mirror.last_command, ep.privileged.last_command)
    np.testing.assert_array_equal(mirror.physics.data.xpos, ep.privileged.physics.data.xpos)
    assert mirror.symbolic_state() == ep.privileged.symbolic_state()
    other = TabletopSim("tabletop/occlusion-search-v0", render=False)
    other.reset(0)
    with pytest.raises(UserError, match="does not fit"):
        other.set_world_state(state)


@pytest.mark.filterwarnings("ignore:connect\\(\\) must be used as a context manager:DeprecationWarning")  # theirs
def test_openpi_client_drives_the_served_scripted_executor() -> None:
    ep = _episode()
    server = scripted_server(TASK, SEED, failures=False).start()
    try:
        policy = WebsocketClientPolicy(server.url)
        obs = ep.env.observe()
        request = {"observation/image": obs.agent_rgb, "observation/wrist_image": obs.wrist_rgb,
                   "observation/state": state_vector(obs), "prompt": PICK,
                   SIM_STATE_KEY: ep.privileged.world_state()}  # fmt: skip
        actions = policy.infer(request)["actions"]
        assert actions.shape == (10, 8) and np.all(np.isfinite(actions))
        with pytest.raises(RuntimeError, match="needs the client's simulator state"):
            policy.infer({k: v for k, v in request.items() if k != SIM_STATE_KEY})
    finally:
        server.close()


def test_without_a_state_source_the_served_executor_answers_with_an_error() -> None:
    ep = _episode()
    server = scripted_server(TASK, SEED, failures=False).start()
    try:
        with WebsocketWAM(server.url, mapping=KeyMapping.harnesswam(), timeout=5) as wam:
            wam.reset(PICK)
            with pytest.raises(ServerError, match="harnesswam/sim_state") as err:
                wam.infer(ep.env.observe())
            assert isinstance(err.value, WAMProtocolError)
    finally:
        server.close()


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--protocol", "grpc"], ["--protocol must be one of"]),
        (["--wam", "lingbot"], ["--wam must be 'scripted'"]),
        (["--port", "70000"], ["--port must be in 0..65535"]),
        (["--failures", "lots"], ["--failures"]),
    ],
)
def test_bad_options_are_one_line_errors(capsys: pytest.CaptureFixture[str], args: list[str], words) -> None:
    assert main(["serve-wam", "--task", TASK, "--seed", "0", *args]) == 2
    one_line_error(capsys, *words)


def test_the_command_serves_until_terminated_and_answers_healthz() -> None:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "harnesswam.cli", "serve-wam", "--task", TASK, "--seed", "1", "--port", "0"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        line = proc.stdout.readline()  # printed once the server listens (the process is killed below regardless)
        assert "scripted executor (oracle)" in line, (line, proc.stderr.read() if proc.poll() is not None else "")
        url = line.split(" at ")[-1].strip()
        with urllib.request.urlopen(url.replace("ws://", "http://") + "/healthz", timeout=5) as response:
            assert response.status == 200
    finally:
        proc.terminate()
        t0 = time.monotonic()
        proc.wait(timeout=10)
    assert proc.returncode == 143 and time.monotonic() - t0 < 10
