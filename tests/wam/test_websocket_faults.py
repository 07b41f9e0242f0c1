"""Faults on 127.0.0.1, each bounded in time: every one ends in a clean WAMConnectionError / WAMProtocolError from
`WebsocketWAM` (or a recovery), never an action and never a hang."""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import ClassVar

import numpy as np
import pytest

from harnesswam.errors import WAMConnectionError, WAMError, WAMProtocolError
from harnesswam.types import ActionChunk, Observation
from harnesswam.wam import codec
from harnesswam.wam.mapping import KeyMapping
from harnesswam.wam.server import WAMServer
from harnesswam.wam.websocket import ServerError, WebsocketWAM
from wam.peers import PeerServer

OBS = Observation(agent_rgb=np.zeros((32, 32, 3), np.uint8), wrist_rgb=np.zeros((32, 32, 3), np.uint8),
                  q=np.zeros(7), u=1.0, step=0)  # fmt: skip
GOOD = {"actions": np.zeros((4, 8))}
FAST = {"timeout": 1.0, "connect_retries": 2, "backoff": 0.05}


@contextmanager
def within(seconds: float) -> Iterator[None]:
    t0 = time.monotonic()
    yield
    assert time.monotonic() - t0 < seconds, f"took {time.monotonic() - t0:.1f} s"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_server_not_up_at_start() -> None:
    with within(3), pytest.raises(WAMConnectionError, match="after 3 attempts"):
        WebsocketWAM(f"ws://127.0.0.1:{_free_port()}", timeout=1.0, connect_retries=3, backoff=0.05)


def test_a_dropped_connection_is_reopened_once_then_a_clear_error() -> None:
    calls = []

    def respond(request):  # every second request hangs up instead of answering
        calls.append(request)
        return None if len(calls) % 2 == 0 else GOOD

    with PeerServer(respond) as peer, WebsocketWAM(peer.url, **FAST) as wam, within(5):
        wam.reset("go")
        assert wam.infer(OBS).horizon == 4  # call 1
        assert wam.infer(OBS).horizon == 4  # call 2 hung up; reconnected, call 3 answered
        assert peer.connections == 2
        with pytest.raises(WAMConnectionError, match="no reconnect left"):
            wam.infer(OBS)  # call 4 hung up, and the one reconnect is spent


def test_server_killed_mid_episode() -> None:
    peer = PeerServer(lambda r: GOOD)
    with WebsocketWAM(peer.url, **FAST) as wam, within(5):
        wam.reset("go")
        wam.infer(OBS)
        peer.close()
        with pytest.raises(WAMConnectionError, match="cannot reach"):
            wam.infer(OBS)


def test_lingbot_reconnect_resends_its_reset() -> None:
    state = {"n": 0}

    def respond(request):
        state["n"] += 1
        if state["n"] == 3:  # the first infer after the reset: hang up
            return None
        return {} if request.get("reset") else {"action": np.zeros((8, 2, 4))}

    with PeerServer(respond) as peer, WebsocketWAM(peer.url, dialect="lingbot-va", **FAST) as wam, within(5):
        wam.reset("pick up the cube")  # request 1 (reset) ...
        assert wam.infer(OBS).horizon == 4  # 2 answered; then feedback is due
        wam.feedback([OBS] * 4)  # 3: dropped -> reconnect, reset again (4), feedback again (5)
        assert [r.get("reset") for r in peer.requests] == [True, None, None, True, None]
        assert peer.requests[3]["prompt"] == "pick up the cube"


def test_a_stall_past_the_timeout() -> None:
    def respond(request):
        peer.stop.wait(10)
        return GOOD

    with PeerServer(respond) as peer, WebsocketWAM(peer.url, timeout=0.3) as wam, within(3):
        wam.reset("go")
        with pytest.raises(WAMConnectionError, match=r"no reply within 0\.3 s"):
            wam.infer(OBS)


@pytest.mark.parametrize(
    ("reply", "match"),
    [
        (b"\xc1\xc1\xc1 garbage", "not a valid msgpack"),
        ({"actions": np.zeros((4, 7))}, r"shape \(H>0, 8\), got \(4, 7\)"),
        ({"actions": np.zeros((0, 8))}, r"shape \(H>0, 8\)"),
        ({"actions": np.zeros(8)}, "numeric 2-D array"),
        ({"actions": np.array([[0.0] * 7 + [np.nan]] * 3)}, "action 0 channel 7 is nan"),
        ({"actions": np.full((2, 8), np.inf)}, "not finite"),
        ({"actions": np.array([["a"] * 8])}, "numeric 2-D array"),
        ({"action": np.zeros((4, 8))}, "no 'actions' key"),
        ([1, 2, 3], "expected a map"),
    ],
)
def test_bad_replies_raise_and_never_return_an_action(reply, match: str) -> None:
    with PeerServer(lambda r: reply) as peer, WebsocketWAM(peer.url, **FAST) as wam, within(3):
        wam.reset("go")
        with pytest.raises(WAMProtocolError, match=match):
            wam.infer(OBS)


def test_a_text_frame_raises_with_the_servers_error() -> None:
    class Failing:
        metadata: ClassVar[dict] = {"name": "failing"}

        def reset(self, prompt: str) -> None:
            pass

        def infer(self, obs: Observation) -> ActionChunk:
            raise ValueError("the checkpoint has no LIBERO norm stats")

    with WAMServer(Failing(), port=0, mapping=KeyMapping.harnesswam()) as server, within(3):
        wam = WebsocketWAM(server.url, mapping=KeyMapping.harnesswam(), **FAST)
        wam.reset("go")
        with pytest.raises(ServerError, match="ValueError: the checkpoint has no LIBERO norm stats") as err:
            wam.infer(OBS)
        assert err.value.text.startswith("Traceback") and isinstance(err.value, WAMError)
    with PeerServer(lambda r: "model not loaded\nsecond line") as peer, WebsocketWAM(peer.url, **FAST) as wam:
        wam.reset("go")
        with pytest.raises(ServerError, match=r"answered with an error: model not loaded$"):
            wam.infer(OBS)


def test_an_oversize_message_is_refused() -> None:
    big = {"actions": np.zeros((4, 8)), "video": np.zeros(200_000, dtype=np.uint8)}
    with PeerServer(lambda r: big) as peer, within(3):
        wam = WebsocketWAM(peer.url, max_message_bytes=100_000, **FAST)
        wam.reset("go")
        with pytest.raises(WAMProtocolError, match="oversize"):
            wam.infer(OBS)
        assert peer.connections == 1  # refused, not retried


def test_our_server_answers_a_malformed_request_with_an_error_frame_and_stays_up() -> None:
    with WAMServer(_Hold(), port=0) as server, within(5):
        with WebsocketWAM(server.url, mapping=KeyMapping.harnesswam(state_key="nope"), **FAST) as wam:
            wam.reset("go")
            with pytest.raises(ServerError, match="'observation/state' must be a float vector"):
                wam.infer(OBS)
        with WebsocketWAM(server.url, mapping=KeyMapping.harnesswam(), **FAST) as wam:
            wam.reset("go")
            assert wam.infer(OBS).horizon == 2  # a new connection is served
        assert codec.unpack(codec.pack({"x": 1})) == {"x": 1}


def test_health_endpoint() -> None:
    import urllib.request

    with (
        WAMServer(_Hold(), port=0) as server,
        within(3),
        urllib.request.urlopen(f"http://127.0.0.1:{server.port}/healthz", timeout=2) as response,
    ):
        assert response.status == 200 and response.read() == b"OK\n"


class _Hold:
    metadata: ClassVar[dict] = {"name": "hold"}

    def reset(self, prompt: str) -> None:
        pass

    def infer(self, obs: Observation) -> ActionChunk:
        return ActionChunk(actions=np.tile(np.r_[obs.q, obs.u], (2, 1)))
