"""`WebsocketWAM` against peer servers built on openpi-client's encoding (openpi and LingBot-VA dialects), and our
`WAMServer` under openpi-client's own `WebsocketClientPolicy`; every server on 127.0.0.1, ephemeral ports."""

from __future__ import annotations

from typing import ClassVar

import numpy as np
import pytest
from openpi_client.websocket_client_policy import WebsocketClientPolicy

from harnesswam.errors import UserError, WAMProtocolError
from harnesswam.types import ActionChunk, Observation
from harnesswam.wam.base import WAM
from harnesswam.wam.mapping import KeyMapping, resize
from harnesswam.wam.server import WAMServer
from harnesswam.wam.websocket import WebsocketWAM
from wam.peers import LingbotPeer, PeerServer

RNG = np.random.default_rng(0)
AGENT = RNG.integers(0, 256, (256, 256, 3), dtype=np.uint8)
WRIST = RNG.integers(0, 256, (256, 256, 3), dtype=np.uint8)


def _obs(step: int = 0, u: float = 1.0) -> Observation:
    return Observation(agent_rgb=AGENT, wrist_rgb=WRIST, q=np.linspace(-0.5, 0.5, 7), u=u, step=step)


class CountingWAM:
    """A deterministic WAM: action k of call n is ``[q + n, u] + k / 100``; records its resets."""

    metadata: ClassVar[dict] = {"name": "counting", "action_horizon": 5}

    def __init__(self) -> None:
        self.resets: list[str] = []
        self.calls = 0

    def reset(self, prompt: str) -> None:
        self.resets.append(prompt)
        self.calls = 0

    def infer(self, obs: Observation) -> ActionChunk:
        self.calls += 1
        row = np.concatenate([obs.q + self.calls, [obs.u]])
        return ActionChunk(actions=row + np.arange(5)[:, None] / 100.0)


@pytest.mark.filterwarnings("ignore:connect\\(\\) must be used as a context manager:DeprecationWarning")  # theirs
def test_openpi_client_gets_correct_actions_from_our_server() -> None:
    wam = CountingWAM()
    with WAMServer(wam, port=0) as server:
        policy = WebsocketClientPolicy(server.url)
        assert policy.get_server_metadata()["name"] == "counting"
        request = {"observation/image": AGENT, "observation/wrist_image": WRIST,
                   "observation/state": np.r_[_obs().q, 0.5], "prompt": "pick up the red cube"}  # fmt: skip
        first, second = policy.infer(request), policy.infer(request)
        assert set(first) == {"actions", "server_timing"} and "infer_ms" in first["server_timing"]
        np.testing.assert_allclose(first["actions"][0], np.r_[_obs().q + 1, 0.5])
        np.testing.assert_allclose(second["actions"][4], np.r_[_obs().q + 2, 0.5] + 0.04)
        assert "prev_total_ms" in second["server_timing"]
        policy.infer({**request, "prompt": "place it"})  # a new prompt resets; the same one with the flag too
        policy.infer({**request, "prompt": "place it", "reset": True})
        assert wam.resets == ["pick up the red cube", "place it", "place it"]
        policy._ws.close()


def test_our_client_in_the_openpi_dialect_against_an_openpi_encoded_server() -> None:
    def respond(request):
        return {"actions": np.tile(request["observation/state"], (6, 1)) * 0.5, "state": np.zeros(8)}

    with PeerServer(respond, metadata={"name": "pi05_libero"}) as peer, WebsocketWAM(peer.url, timeout=5) as wam:
        assert isinstance(wam, WAM) and wam.metadata["server"] == {"name": "pi05_libero"}
        assert wam.metadata["name"] == "websocket:pi05_libero" and wam.metadata["dialect"] == "openpi"
        wam.reset("put the bowl on the plate")
        chunk = wam.infer(_obs(u=0.8))
        np.testing.assert_array_equal(chunk.actions, np.tile(np.r_[_obs().q, 0.8] * 0.5, (6, 1)))
        sent = peer.requests[0]
        assert set(sent) == {"observation/image", "observation/wrist_image", "observation/state", "prompt"}
        assert sent["prompt"] == "put the bowl on the plate" and sent["observation/image"].shape == (224, 224, 3)
        np.testing.assert_array_equal(sent["observation/image"], resize(AGENT, 224, "area"))
        assert chunk.info["round_trip_ms"] > 0 and "reset" not in sent  # openpi has no reset message


def test_channel_subset_and_limits_from_the_mapping() -> None:
    reply = np.arange(30, dtype=np.float32).reshape(3, 10) / 100
    mapping = KeyMapping(channels=(9, 0, 1, 2, 3, 4, 5, 6), action_high=(0.5,) * 8)
    with PeerServer(lambda r: {"actions": reply}) as peer, WebsocketWAM(peer.url, mapping=mapping, timeout=5) as wam:
        wam.reset("go")
        np.testing.assert_allclose(wam.infer(_obs()).actions[1], [0.19, 0.10, 0.11, 0.12, 0.13, 0.14, 0.15, 0.16])
    with (
        PeerServer(lambda r: {"actions": reply * 3}) as peer,
        WebsocketWAM(peer.url, mapping=mapping, timeout=5) as wam,
    ):
        wam.reset("go")
        with pytest.raises(WAMProtocolError, match=r"action 1 channel 0 = 0.57 is outside the limit \[-inf, 0.5\]"):
            wam.infer(_obs())


def test_lingbot_dialect_reset_infer_and_feedback() -> None:
    with LingbotPeer(channels=8, frames=2, steps=4) as peer, WebsocketWAM(peer.url, dialect="lingbot-va") as wam:
        wam.reset("pick up the red cube")
        assert peer.requests[-1] == {"reset": True, "prompt": "pick up the red cube"}
        first = wam.infer(_obs())
        request = peer.requests[-1]
        assert set(request) == {"obs", "prompt"} and set(request["obs"]) == {
            "observation.images.agentview_rgb", "observation.images.eye_in_hand_rgb"}  # fmt: skip
        assert request["obs"]["observation.images.agentview_rgb"].shape == (128, 128, 3)
        # (C, F, S) -> (F*S, C) frame-major; the first chunk after a reset drops frame 0, as LingBot-VA's client
        raw = peer.action()
        np.testing.assert_allclose(first.actions, raw[:, 1:, :].transpose(1, 2, 0).reshape(4, 8))
        with pytest.raises(WAMProtocolError, match="not fed back"):
            wam.infer(_obs())
        with pytest.raises(UserError, match="5 observations for a chunk of 4 actions"):
            wam.feedback([_obs(step=k + 1) for k in range(5)])
        wam.feedback([_obs(step=k + 1) for k in range(4)])
        fed = peer.history[-1]
        assert fed["compute_kv_cache"] is True and fed["state"].shape == (8, 2, 4)
        assert len(fed["obs"]) == 4 and fed["obs"][0]["observation.images.agentview_rgb"].shape == (128, 128, 3)
        second = wam.infer(_obs(step=4))  # not the first chunk: both frames, one fed-back chunk in the model
        assert second.horizon == 8 and second.actions[0, 0] == pytest.approx(1 / 1000)
        wam.feedback([_obs(step=k + 5) for k in range(8)])
        assert len(peer.history[-1]["obs"]) == 8 and len(peer.history) == 2
        wam.reset("place it in the bowl")  # clears the model's history
        assert peer.resets == ["pick up the red cube", "place it in the bowl"] and peer.history == []
        assert wam.infer(_obs()).horizon == 4


def test_bad_mapping_and_dialect_are_user_errors() -> None:
    with pytest.raises(UserError, match="dialect"):
        WebsocketWAM("ws://127.0.0.1:1", dialect="grpc")
    with pytest.raises(UserError, match="ws://"):
        WebsocketWAM("http://127.0.0.1:1")
    with pytest.raises(UserError, match="layout"):
        KeyMapping(layout="frames_first")
    with pytest.raises(UserError, match="channels selects 2"):
        KeyMapping(channels=(0, 1))


def test_resize_area_averages_and_nearest_picks() -> None:
    image = np.zeros((4, 4, 3), dtype=np.uint8)
    image[:2, :2] = 200
    np.testing.assert_array_equal(resize(image, 2, "area")[..., 0], [[200, 0], [0, 0]])
    np.testing.assert_array_equal(resize(image, 1, "area")[..., 0], [[50]])
    np.testing.assert_array_equal(resize(image, 2, "nearest")[..., 0], [[200, 0], [0, 0]])
    assert resize(AGENT, 224).shape == (224, 224, 3) and resize(AGENT, 300, "nearest").shape == (300, 300, 3)
