"""`VlaEvalWAM` against model servers built on vla-eval's own `PredictModelServer` and `serve_background`, and
against peers on vla-eval's own message codec for the faults; every server on 127.0.0.1, each fault bounded."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import msgpack
import numpy as np
import pytest
import websockets.sync.server
from vla_eval.api import serve_background
from vla_eval.model_servers.predict import PredictModelServer
from vla_eval.protocol.messages import Message, MessageType, pack_message, unpack_message

from harnesswam.errors import UserError, WAMConnectionError, WAMProtocolError
from harnesswam.types import Observation
from harnesswam.wam import vla_eval
from harnesswam.wam.base import WAM
from harnesswam.wam.mapping import KeyMapping
from harnesswam.wam.vla_eval import VlaEvalMapping, VlaEvalWAM

RNG = np.random.default_rng(0)
AGENT = RNG.integers(0, 256, (64, 64, 3), dtype=np.uint8)
WRIST = RNG.integers(0, 256, (64, 64, 3), dtype=np.uint8)
OBS = Observation(agent_rgb=AGENT, wrist_rgb=WRIST, q=np.linspace(-0.5, 0.5, 7), u=0.75, step=0)
FAST = {"timeout": 2.0, "connect_retries": 2, "backoff": 0.05}


class OffsetModel(PredictModelServer):
    """Deterministic: action k of the reply to observation n of an episode is ``[state] + n + k / 100``; records the
    episode messages and the observations it was given."""

    def __init__(self, chunk_size: int | None = None) -> None:
        super().__init__(chunk_size=chunk_size)
        self.starts: list[dict[str, Any]] = []
        self.ends: list[dict[str, Any]] = []
        self.observations: list[dict[str, Any]] = []

    async def on_episode_start(self, config: dict[str, Any], ctx: Any) -> None:
        await super().on_episode_start(config, ctx)
        self.starts.append(config)

    async def on_episode_end(self, result: dict[str, Any], ctx: Any) -> None:
        await super().on_episode_end(result, ctx)
        self.ends.append(result)

    def predict(self, obs: dict[str, Any], ctx: Any) -> dict[str, Any]:
        if not np.all(np.isfinite(obs["state"])):
            raise ValueError("state is not finite")
        self.observations.append(obs)
        return {"actions": obs["state"] + ctx.step + np.arange(5)[:, None] / 100.0}

    def get_action_spec(self) -> dict[str, Any]:
        return {}

    def get_observation_spec(self) -> dict[str, Any]:
        return {}


@contextmanager
def within(seconds: float) -> Iterator[None]:
    t0 = time.monotonic()
    yield
    assert time.monotonic() - t0 < seconds, f"took {time.monotonic() - t0:.1f} s"


def test_our_client_gets_the_right_actions_from_a_predict_model_server() -> None:
    model = OffsetModel()
    with serve_background(model) as handle, VlaEvalWAM(handle.url, **FAST) as wam:
        assert isinstance(wam, WAM)
        assert wam.metadata["name"] == "vla-eval:OffsetModel" and wam.metadata["protocol_version"] == 1
        wam.reset("pick up the red cube")
        first, second = wam.infer(OBS), wam.infer(OBS)
        state = np.r_[OBS.q, OBS.u]
        np.testing.assert_allclose(first.actions, state + np.arange(5)[:, None] / 100, atol=1e-6)
        np.testing.assert_allclose(second.actions[4], state + 1.04, atol=1e-6)  # the server counts steps
        wam.reset("place the cube in the bin")  # a new subgoal: a new episode, step count from 0
        np.testing.assert_allclose(wam.infer(OBS).actions[0], state, atol=1e-6)
        sent = model.observations[0]
        assert set(sent) == {"images", "state", "task_description"}
        np.testing.assert_array_equal(sent["images"]["agentview"], AGENT)
        np.testing.assert_array_equal(sent["images"]["wrist"], WRIST)
        assert sent["task_description"] == "pick up the red cube"
        assert [s["task"]["name"] for s in model.starts] == ["pick up the red cube", "place the cube in the bin"]
        assert model.ends[0]["steps"] == 2
    assert len(model.ends) == 2  # close ended the second episode


def test_a_chunking_server_gives_one_action_per_call_and_png_images_arrive_intact() -> None:
    model = OffsetModel(chunk_size=3)
    with serve_background(model) as handle, VlaEvalWAM(handle.url, image_format="png", **FAST) as wam:
        wam.reset("push the button")
        rows = [wam.infer(OBS).actions for _ in range(4)]
        assert all(r.shape == (1, 8) for r in rows)
        state = np.r_[OBS.q, OBS.u]
        np.testing.assert_allclose(np.vstack(rows[:3]), state + np.arange(3)[:, None] / 100, atol=1e-6)
        np.testing.assert_allclose(rows[3][0], state + 3, atol=1e-6)  # the 4th observation runs predict again
        np.testing.assert_array_equal(model.observations[0]["images"]["agentview"], AGENT)  # lossless


def test_our_key_mapping_sends_flat_keys() -> None:
    model = OffsetModel()
    mapping = KeyMapping(image_key="agentview", wrist_image_key=None, state_key="state", image_size=32)
    with serve_background(model) as handle, VlaEvalWAM(handle.url, mapping=mapping, **FAST) as wam:
        wam.reset("open the drawer")
        assert wam.infer(OBS).horizon == 5
    sent = model.observations[0]
    assert set(sent) == {"agentview", "state", "prompt"} and sent["agentview"].shape == (32, 32, 3)


def test_a_server_error_is_a_protocol_error_and_the_connection_stays_usable() -> None:
    bad = Observation(agent_rgb=AGENT, wrist_rgb=WRIST, q=np.full(7, np.nan), u=1.0, step=0)
    with serve_background(OffsetModel()) as handle, VlaEvalWAM(handle.url, **FAST) as wam:
        wam.reset("pick up the red cube")
        with within(3), pytest.raises(WAMProtocolError, match=r"answered with an error: .*state is not finite"):
            wam.infer(bad)
        assert wam.infer(OBS).horizon == 5


def test_actions_are_validated_before_they_are_returned() -> None:
    limits = VlaEvalMapping(action_low=(-1.0,) * 8, action_high=(0.5,) * 8)
    with serve_background(OffsetModel()) as handle:
        with VlaEvalWAM(handle.url, mapping=limits, **FAST) as wam:
            wam.reset("pick up the red cube")
            with pytest.raises(WAMProtocolError, match="outside the limit"):
                wam.infer(OBS)  # the gripper channel is 0.75
        with VlaEvalWAM(handle.url, mapping=VlaEvalMapping(action_dim=7), **FAST) as wam:
            wam.reset("pick up the red cube")
            with pytest.raises(WAMProtocolError, match=r"shape \(H>0, 7\)"):
                wam.infer(OBS)


# ----- faults, on peers built on vla-eval's own message codec ------------------------------------------------------
class Peer:
    """Answers hello, records every message, and answers each observation with `respond(payload, connection)`:
    a payload (an action), bytes or str (sent as they are), or None (hang up)."""

    def __init__(self, respond: Callable[[dict[str, Any], int], Any]) -> None:
        self.messages: list[tuple[int, str, dict[str, Any]]] = []  # (connection, type, payload)
        self.connections = 0
        self.stop = threading.Event()
        self._respond = respond
        self._server = websockets.sync.server.serve(self._handle, "127.0.0.1", 0, compression=None, max_size=None)
        self.url = f"ws://127.0.0.1:{self._server.socket.getsockname()[1]}"
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)
        self._thread.start()

    def _handle(self, ws: Any) -> None:
        self.connections += 1
        n = self.connections
        for data in ws:
            msg = unpack_message(data)
            self.messages.append((n, msg.type.value, msg.payload))
            if msg.type == MessageType.HELLO:
                ws.send(pack_message(Message(MessageType.HELLO, {"model_server": "Peer"}, seq=msg.seq)))
            elif msg.type == MessageType.OBSERVATION:
                reply = self._respond(msg.payload, n)
                if reply is None:
                    ws.close()
                    return
                if not isinstance(reply, bytes | str):
                    reply = pack_message(Message(MessageType.ACTION, reply, seq=msg.seq))
                ws.send(reply)

    def close(self) -> None:
        self.stop.set()
        self._server.shutdown()
        self._thread.join(timeout=5)

    def __enter__(self) -> Peer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


GOOD = {"actions": np.zeros((4, 8), np.float32)}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_server_not_up_at_start() -> None:
    with within(3), pytest.raises(WAMConnectionError, match="after 3 attempts"):
        VlaEvalWAM(f"ws://127.0.0.1:{_free_port()}", timeout=1.0, connect_retries=3, backoff=0.05)


def test_a_lost_connection_is_reopened_once_with_the_episode_restarted_then_a_clear_error() -> None:
    with Peer(lambda payload, n: None) as peer, VlaEvalWAM(peer.url, **FAST) as wam:
        wam.reset("pick up the red cube")
        with within(3), pytest.raises(WAMConnectionError, match="no reconnect left"):
            wam.infer(OBS)  # both connections hang up on the observation
    with Peer(lambda payload, n: None if n == 1 else GOOD) as peer, VlaEvalWAM(peer.url, **FAST) as wam:
        wam.reset("pick up the red cube")
        assert wam.infer(OBS).horizon == 4
        second = [(kind, p) for n, kind, p in peer.messages if n == 2]
        assert [kind for kind, _ in second] == ["hello", "episode_start", "observation"]
        assert second[1][1]["task"]["name"] == "pick up the red cube"
        peer.close()
        with within(3), pytest.raises(WAMConnectionError, match="no reconnect left"):
            wam.infer(OBS)


def test_server_killed_mid_episode() -> None:
    handle = serve_background(OffsetModel())
    wam = VlaEvalWAM(handle.url, **FAST)
    wam.reset("pick up the red cube")
    wam.infer(OBS)
    handle.close()
    with within(5), pytest.raises(WAMConnectionError, match="cannot reach"):
        wam.infer(OBS)
    wam.close()


def test_a_server_that_stalls_past_the_timeout() -> None:
    peer = Peer(lambda payload, n: (peer.stop.wait(10), GOOD)[1])
    with peer, VlaEvalWAM(peer.url, timeout=0.5, connect_retries=1) as wam:
        wam.reset("pick up the red cube")
        with within(3), pytest.raises(WAMConnectionError, match=r"no reply within 0\.5 s"):
            wam.infer(OBS)


@pytest.mark.parametrize(
    ("reply", "words"),
    [
        (b"\xc1garbage", "not a valid msgpack message"),
        ("a text frame", "text frame"),
        (msgpack.packb({"type": "action", "payload": {}, "seq": 99, "timestamp": 0.0}), "answered message 99"),
        ({"actions": np.full((4, 8), np.nan, np.float32)}, "not finite"),
        ({"actions": np.zeros((4, 3), np.float32)}, r"shape \(H>0, 8\)"),
        ({"nothing": 1}, "no 'actions' key"),
        (msgpack.packb({"type": "action", "seq": 2, "timestamp": 0.0, "payload": {"actions": {
            "__ndarray__": True, "data": b"\0" * 8, "dtype": "|O", "shape": [1]}}}), "not allowed"),
        (msgpack.packb({"type": "action", "seq": 2, "timestamp": 0.0, "payload": {"actions": {
            "__ndarray__": True, "data": b"\0" * 7, "dtype": "<f8", "shape": [1]}}}), "needs 8 bytes"),
    ],
)  # fmt: skip
def test_bad_replies_are_clean_protocol_errors(reply: Any, words: str) -> None:
    with Peer(lambda payload, n: reply) as peer, VlaEvalWAM(peer.url, **FAST) as wam:
        wam.reset("pick up the red cube")
        with within(3), pytest.raises(WAMProtocolError, match=words):
            wam.infer(OBS)


def test_an_oversize_reply_is_refused_without_a_reconnect() -> None:
    big = {"actions": np.zeros((20_000, 8), np.float32)}  # 640 kB
    with Peer(lambda payload, n: big) as peer, VlaEvalWAM(peer.url, max_message_bytes=100_000, **FAST) as wam:
        wam.reset("pick up the red cube")
        with within(3), pytest.raises(WAMProtocolError, match="oversize"):
            wam.infer(OBS)
        assert peer.connections == 1


def test_an_error_for_episode_start_is_raised_at_the_next_call() -> None:
    class Refuses(OffsetModel):
        async def on_episode_start(self, config: dict[str, Any], ctx: Any) -> None:
            raise RuntimeError("no such task")

    with serve_background(Refuses()) as handle, VlaEvalWAM(handle.url, **FAST) as wam:
        wam.reset("pick up the red cube")
        with within(3), pytest.raises(WAMProtocolError, match="episode_start_failed: RuntimeError: no such task"):
            wam.infer(OBS)
        wam.reset("pick up the red cube")  # a fresh connection (the stale reply is not read as an answer)
        with pytest.raises(WAMProtocolError, match="no such task"):
            wam.infer(OBS)


def test_the_codec_refuses_object_and_complex_arrays_and_bad_options() -> None:
    for array in (np.array([object()]), np.zeros(2, np.complex128)):
        with pytest.raises(WAMProtocolError, match="not allowed"):
            vla_eval.pack_message("observation", {"x": array}, 1)
    with pytest.raises(UserError, match="image_format"):
        vla_eval.pack_message("observation", {}, 1, image_format="webp")
    with pytest.raises(UserError, match="ws://"):
        VlaEvalWAM("http://127.0.0.1:1")
    with pytest.raises(WAMProtocolError, match="over the limit"):
        vla_eval.unpack_message(b"\0" * 100, max_bytes=10)
    kind, payload, seq = vla_eval.unpack_message(pack_message(Message(MessageType.ACTION, GOOD, seq=7)))
    assert (kind, seq) == ("action", 7)
    np.testing.assert_array_equal(payload["actions"], GOOD["actions"])
