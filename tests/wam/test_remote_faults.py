"""Faults of a remote WAM with the runtime in place: each ends the episode with status error, a reason naming the
fault, its trace (error record, traceback, result) and EpisodeResult written, and no hang. Servers on 127.0.0.1,
ephemeral ports: `serve-wam` as a real process killed mid-episode, and openpi-style peers (openpi-client's
encoding, `wam.peers.PeerServer`) that answer holds, then stall or send a NaN or wrong-shaped chunk."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from harnesswam.eval.episodes import EpisodeOptions, EpisodeSpec, run_one
from harnesswam.runtime.trace import read_trace
from harnesswam.types import ExitStatus
from harnesswam.wam.websocket import EPISODE_KEY, SIM_STATE_KEY, RemoteWAM
from wam.peers import PeerServer

TASK, SEED = "tabletop/sequence-refill-v0", 10000
GOOD = 2  # requests a peer answers with a hold before its fault


def _episode(remote: RemoteWAM, out: Path, monitors: tuple[Any, ...] = ()) -> tuple[Any, float]:
    """Run the episode against `remote`; check it ended in error with its trace and result written."""
    t0 = time.monotonic()
    result = run_one(EpisodeSpec(TASK, SEED), EpisodeOptions(wam=remote, trace_dir=out, monitors=monitors))
    elapsed = time.monotonic() - t0
    assert result.status is ExitStatus.ERROR, result.reason
    records = read_trace(result.trace)
    (error,) = [r for r in records if r["kind"] == "error"]
    assert error["traceback"] and records[-1]["kind"] == "result"
    assert records[-1]["result"]["status"] == "error" and records[-1]["result"]["reason"] == result.reason
    return result, elapsed


def _faulty(fault: Any) -> PeerServer:
    """A peer that holds the arm (each chunk: the request's own state, 10 times) for `GOOD` requests, then answers
    `fault(request)`."""

    def respond(request: dict[str, Any]) -> Any:
        if len(peer.requests) <= GOOD:
            return {"actions": np.tile(request["observation/state"], (10, 1))}
        return fault(request)

    peer = PeerServer(respond)
    return peer


def test_a_stall_past_the_timeout_ends_the_episode_in_error(tmp_path: Path) -> None:
    with _faulty(lambda request: peer.stop.wait(60) and None) as peer:
        result, elapsed = _episode(RemoteWAM(peer.url, timeout=1.0), tmp_path)
    assert "WAMConnectionError" in result.reason and "no reply within 1 s" in result.reason
    assert len(peer.requests) == GOOD + 1 and elapsed < 30
    sent = peer.requests[0]
    assert SIM_STATE_KEY not in sent and EPISODE_KEY not in sent, "only the harnesswam keys send privileged state"
    assert sent["observation/image"].shape == (224, 224, 3)  # the openpi LIBERO keys, the default for openpi


@pytest.mark.parametrize(
    ("actions", "words"),
    [
        (np.full((10, 8), np.nan), "action 0 channel 0 is nan (not finite)"),
        (np.zeros((10, 5)), "actions must have shape (H>0, 8), got (10, 5)"),
    ],
)
def test_a_nan_or_wrong_shaped_chunk_is_an_error_never_an_action(tmp_path: Path, actions, words) -> None:
    with _faulty(lambda request: {"actions": actions}) as peer:
        result, elapsed = _episode(RemoteWAM(peer.url, timeout=5.0), tmp_path)
    assert "WAMProtocolError" in result.reason and words in result.reason
    assert 0 < result.steps <= 2 * 10, "the held chunks ran, nothing of the bad one"
    assert elapsed < 30


def test_a_server_gone_before_the_episode_ends_it_in_error_after_the_bounded_retry(tmp_path: Path) -> None:
    with socket.socket() as sock:  # a port nothing listens on
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    result, elapsed = _episode(RemoteWAM(f"ws://127.0.0.1:{port}", timeout=1.0), tmp_path)
    assert f"cannot reach the WAM server at ws://127.0.0.1:{port} after 5 attempts" in result.reason
    assert result.steps == 0 and elapsed < 30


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


def test_serve_wam_killed_mid_episode_ends_it_in_error_after_one_reconnect(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "harnesswam.cli", "serve-wam", "--task", TASK, "--seed", "0", "--port", "0"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
    try:
        line = proc.stdout.readline()
        assert "scripted executor (oracle)" in line, line
        url = line.split(" at ")[-1].strip()
        killer = KillAt(proc, 40)
        result, elapsed = _episode(RemoteWAM(url, keys="harnesswam", timeout=5.0), tmp_path, (killer,))
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert killer.killed_at is not None and result.steps >= killer.killed_at
    assert "WAMConnectionError" in result.reason and f"cannot reach the WAM server at {url}" in result.reason
    assert elapsed < 60
