"""`VlaEvalWAM`: a WAM behind vla-eval's model-server protocol (PyPI `vla-eval`, protocol version 1).

Every message is one binary websocket frame holding the msgpack map ``{type, payload, seq, timestamp}``. The client
sends ``hello`` on connect and reads the server's ``hello`` (its name, capabilities, specs: our `metadata`); each
`reset(prompt)` ends the open episode (``episode_end``) and starts one carrying the prompt (``episode_start``
``{task: {name: prompt, ...}}``), so a vla-eval server that keeps per-episode state clears it on each subgoal
change; `infer` sends ``observation`` ``{images: {camera: HxWx3 uint8}, state, task_description}`` and reads the
``action`` with the same ``seq`` (``{actions: (D,) or (H, D)}``); an ``error`` reply is a `WAMProtocolError` (the
connection stays open, as in vla-eval, unless the error answers an earlier message). Arrays travel inline as
``{"__ndarray__": True, data, dtype, shape}`` (str keys; numpy scalars as plain numbers, as vla-eval sends them);
only bool, int, uint and float dtypes pass, in both directions.
Images go out ``raw`` by default (vla-eval's own default, PNG, costs tens of ms a call to encode two 256² views);
``png`` and ``jpeg`` (Pillow) are accepted too. Replies are decoded from ``__ndarray__`` only: nothing is unpickled
or image-decoded, and no message over `max_message_bytes` is decoded.

Every reply is validated (`KeyMapping.chunk`: shape, finite, limits) before an action is returned. Connection:
`connect_retries` attempts at start with doubling backoff; a reply must arrive within `timeout` seconds; a
connection lost mid-episode is re-opened once (hello again, then the episode is re-started with the prompt: the
server's per-episode state is gone), then `WAMConnectionError`. With `connect` False the connection opens at the
first message (the first reset), so a server that is not up fails that call.

For the served scripted executor only (`harnesswam serve-wam --protocol vla-eval`, an oracle): a client given
`sim_state` sends ``"harnesswam/sim_state"`` with every observation, and a client given `episode` (``{task, seed}``)
sends ``"harnesswam/episode"`` ``{task, seed, run}`` with every observation (``run``: this client's id, so the
server's mirror tells one episode from the next) and names the episode in each ``episode_start`` task (``task_id``,
``seed``). With `whole_chunks` each ``episode_start`` task asks for whole chunks (``"harnesswam/chunks": "whole"``):
our model server then answers each observation with the whole ``(H, D)`` chunk instead of one action of a buffered
chunk, which is what an in-process WAM gives the loop (a chunk cut short by an event is inferred afresh); a vla-eval
server of another kind ignores the key.
"""

from __future__ import annotations

import contextlib
import io
import time
import uuid
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from harnesswam import __version__
from harnesswam._optional import require
from harnesswam.errors import UserError, WAMConnectionError, WAMProtocolError
from harnesswam.types import ActionChunk, Observation
from harnesswam.wam.codec import MAX_MESSAGE_BYTES
from harnesswam.wam.mapping import KeyMapping, _describe, resize, state_vector
from harnesswam.wam.websocket import SIM_STATE_KEY, open_connection

PROTOCOL_VERSION = 1  # vla-eval's wire protocol version
MESSAGE_TYPES = ("hello", "observation", "action", "episode_start", "episode_end", "error")
IMAGE_FORMATS = ("raw", "png", "jpeg")  # how HxWxC uint8 images go out (raw: plain arrays)
ALLOWED_KINDS = "biuf"  # the dtype kinds vla-eval accepts: bool, int, uint, float
EPISODE_KEY = "harnesswam/episode"  # {task, seed, run}: the episode a mirror state belongs to (our benchmark's)
CHUNKS_KEY = "harnesswam/chunks"  # episode_start task key: "whole" asks our model server for whole (H, D) chunks


# ----- wire format -------------------------------------------------------------------------------------------------
def _encoder(image_format: str) -> Callable[[Any], Any]:
    def encode(obj: Any) -> Any:
        if isinstance(obj, np.ndarray):
            if obj.dtype.kind not in ALLOWED_KINDS:
                raise WAMProtocolError(f"pack: dtype {obj.dtype} is not allowed (vla-eval takes bool/int/uint/float)")
            if image_format != "raw" and obj.ndim == 3 and obj.dtype == np.uint8 and obj.shape[2] in (1, 3, 4):
                return _encode_image(obj, image_format)
            return {"__ndarray__": True, "data": np.ascontiguousarray(obj).tobytes(), "dtype": obj.dtype.str,
                    "shape": list(obj.shape)}  # fmt: skip
        if isinstance(obj, np.generic):
            if obj.dtype.kind not in ALLOWED_KINDS:
                raise WAMProtocolError(f"pack: dtype {obj.dtype} is not allowed (vla-eval takes bool/int/uint/float)")
            return obj.item()
        raise TypeError(f"pack: cannot encode {type(obj).__name__} {obj!r:.80}")

    return encode


def _encode_image(image: np.ndarray, fmt: str) -> dict[str, Any]:
    pil = require("PIL.Image", "sim")
    buffer = io.BytesIO()
    picture = pil.fromarray(image[..., 0] if image.shape[2] == 1 else image)
    if fmt == "jpeg":
        if image.shape[2] != 3:
            raise WAMProtocolError(f"pack: jpeg needs an RGB image, got {image.shape[2]} channels")
        picture.save(buffer, format="JPEG", quality=95)
    else:
        picture.save(buffer, format="PNG")
    return {"__image__": True, "format": fmt, "data": buffer.getvalue(), "shape": list(image.shape)}


def _decode(obj: dict[Any, Any]) -> Any:
    if "__image__" in obj:
        raise WAMProtocolError("unpack: an encoded image in a reply is refused (replies carry arrays only)")
    if "__ndarray__" not in obj:
        return obj
    text, shape, data = obj.get("dtype"), obj.get("shape"), obj.get("data")
    try:
        dtype = np.dtype(text) if isinstance(text, str) else None
    except (TypeError, ValueError):
        dtype = None
    if dtype is None or dtype.kind not in ALLOWED_KINDS:
        raise WAMProtocolError(f"unpack: dtype {text!r:.40} is not allowed (vla-eval takes bool/int/uint/float)")
    if not isinstance(shape, list) or not all(type(n) is int and n >= 0 for n in shape):
        raise WAMProtocolError(f"unpack: an array's shape must be a list of non-negative ints, got {shape!r:.80}")
    if not isinstance(data, bytes):
        raise WAMProtocolError(f"unpack: an array's data must be bytes, got {type(data).__name__}")
    need = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if len(data) != need:
        raise WAMProtocolError(f"unpack: an array of shape {tuple(shape)} {dtype} needs {need} bytes, got {len(data)}")
    return np.ndarray(buffer=data, dtype=dtype, shape=tuple(shape))


def pack_message(kind: str, payload: Mapping[str, Any], seq: int, image_format: str = "raw") -> bytes:
    """One vla-eval message as bytes."""
    if kind not in MESSAGE_TYPES:
        raise UserError(f"vla-eval message type must be one of {MESSAGE_TYPES}, got {kind!r}")
    if image_format not in IMAGE_FORMATS:
        raise UserError(f"image_format must be one of {IMAGE_FORMATS}, got {image_format!r}")
    msgpack = require("msgpack", "wam")
    message = {"type": kind, "payload": dict(payload), "seq": seq, "timestamp": time.time()}
    return msgpack.packb(message, default=_encoder(image_format), use_bin_type=True)


def unpack_message(data: Any, max_bytes: int = MAX_MESSAGE_BYTES) -> tuple[str, dict[str, Any], int]:
    """(type, payload, seq) of one message; WAMProtocolError for an oversize, malformed or refused one."""
    msgpack = require("msgpack", "wam")
    if isinstance(data, str):
        raise WAMProtocolError(f"unpack: expected a binary message, got a text frame: {data[:200]!r}")
    if len(data) > max_bytes:
        raise WAMProtocolError(f"unpack: message of {len(data)} bytes is over the limit of {max_bytes} bytes")
    try:
        message = msgpack.unpackb(bytes(data), object_hook=_decode, raw=False)
    except WAMProtocolError:
        raise
    except (ValueError, TypeError, msgpack.ExtraData, msgpack.FormatError, msgpack.StackError) as exc:
        raise WAMProtocolError(f"unpack: not a valid msgpack message ({type(exc).__name__}: {exc})") from None
    if not isinstance(message, dict) or not {"type", "payload", "seq"} <= message.keys():
        raise WAMProtocolError(f"unpack: a vla-eval message is a map with type, payload and seq, got {message!r:.80}")
    kind, payload, seq = message["type"], message["payload"], message["seq"]
    if kind not in MESSAGE_TYPES or not isinstance(payload, dict) or type(seq) is not int:
        raise WAMProtocolError(
            f"unpack: bad message header type={kind!r:.40} seq={seq!r:.20} payload={_describe(payload)}"
        )
    return kind, payload, seq


# ----- keys --------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class VlaEvalMapping:
    """Observation -> vla-eval's conventional keys and its ``action`` reply -> ActionChunk. The state sent is
    ``[q (7 joints), u (gripper opening)]``, float64."""

    agent_camera: str | None = "agentview"  # images[...] key of the agent view (None: not sent)
    wrist_camera: str | None = "wrist"  # images[...] key of the wrist view (None: not sent)
    images_key: str = "images"  # the map of camera name -> image
    state_key: str | None = "state"  # [q, u] (None: not sent; built-in LIBERO sends "states")
    prompt_key: str | None = "task_description"  # the prompt in every observation (None: only in episode_start)
    image_size: int | None = None  # square side the views are resized to; None: sent as rendered
    resize: str = "area"  # "area" or "nearest" (see `mapping.resize`)
    action_key: str = "actions"  # reply key of the action array, (D,) or (H, D)
    channels: tuple[int, ...] | None = None  # reply channels used, in order (None: all)
    action_dim: int = 8  # channels after selection: 7 joint targets + gripper for tabletop
    action_low: tuple[float, ...] | None = None  # per-channel lower limit (None: unchecked)
    action_high: tuple[float, ...] | None = None  # per-channel upper limit (None: unchecked)

    def __post_init__(self) -> None:
        if self.agent_camera is None and self.wrist_camera is None and self.state_key is None:
            raise UserError("VlaEvalMapping sends nothing: set a camera or the state key")
        self.reply_mapping()  # checks the action fields

    def reply_mapping(self) -> KeyMapping:
        """The `KeyMapping` that validates a reply."""
        return KeyMapping(image_size=self.image_size, resize=self.resize, action_key=self.action_key,
                          channels=self.channels, action_dim=self.action_dim, action_low=self.action_low,
                          action_high=self.action_high)  # fmt: skip

    def request(self, obs: Observation, prompt: str | None) -> dict[str, Any]:
        """The observation payload for `obs`."""
        images: dict[str, np.ndarray] = {}
        if self.agent_camera or self.wrist_camera:
            for key, image in zip((self.agent_camera, self.wrist_camera), obs.views(), strict=True):
                if key is not None:
                    images[key] = resize(image, self.image_size, self.resize) if self.image_size else image
        out: dict[str, Any] = {self.images_key: images} if images else {}
        if self.state_key is not None:
            out[self.state_key] = state_vector(obs)
        if self.prompt_key is not None and prompt is not None:
            out[self.prompt_key] = prompt
        return out

    def observation(self, payload: Mapping[str, Any], step: int) -> Observation:
        """The Observation a server reads from an observation payload (both views and the state are needed)."""
        images = payload.get(self.images_key)
        if not isinstance(images, Mapping):
            raise WAMProtocolError(f"observation: {self.images_key!r} must be a map of camera -> image")
        views = []
        for key in (self.agent_camera, self.wrist_camera):
            if key is None:
                raise UserError("a served WAM reads both views: the VlaEvalMapping needs agent_camera and wrist_camera")
            image = images.get(key)
            if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
                raise WAMProtocolError(
                    f"observation: images[{key!r}] must be an HxWx3 uint8 image, got {_describe(image)}"
                )
            views.append(image)
        state = payload.get(self.state_key) if self.state_key else None
        if not isinstance(state, np.ndarray) or state.ndim != 1 or state.shape[0] < 2 or state.dtype.kind != "f":
            raise WAMProtocolError(
                f"observation: {self.state_key!r} must be a float vector [q, u], got {_describe(state)}"
            )
        return Observation(agent_rgb=views[0], wrist_rgb=views[1], q=np.array(state[:-1], dtype=np.float64),
                           u=float(state[-1]), step=step)  # fmt: skip


def reply_chunk(mapping: KeyMapping, reply: Any, info: dict[str, Any], metadata: Mapping[str, Any]) -> ActionChunk:
    """The validated ActionChunk of an ``action`` payload: one action ``(D,)`` is a chunk of one."""
    if isinstance(reply, Mapping) and isinstance(reply.get(mapping.action_key), np.ndarray):
        raw = reply[mapping.action_key]
        if raw.ndim == 1:
            reply = {**reply, mapping.action_key: raw[None, :]}
    return mapping.chunk(mapping.raw_actions(reply), info, metadata)


# ----- the client --------------------------------------------------------------------------------------------------
class VlaEvalWAM:
    """A WAM served by any vla-eval model server at `url` (see the module docstring). `mapping` is a
    `VlaEvalMapping` (the default: vla-eval's conventional keys) or our `KeyMapping` (flat keys, ``(H, D)``
    layout); `task` is extra task info sent in each ``episode_start``; `sim_state`, `episode`, `whole_chunks` and
    `connect` as in the module docstring."""

    def __init__(
        self,
        url: str,
        mapping: VlaEvalMapping | KeyMapping | None = None,
        timeout: float = 30.0,
        connect_retries: int = 5,
        backoff: float = 0.2,
        reconnects: int = 1,
        image_format: str = "raw",
        max_message_bytes: int = MAX_MESSAGE_BYTES,
        task: Mapping[str, Any] | None = None,
        sim_state: Callable[[], dict[str, Any]] | None = None,
        episode: Mapping[str, Any] | None = None,
        whole_chunks: bool = False,
        connect: bool = True,
    ) -> None:
        if not url.startswith(("ws://", "wss://")):
            raise UserError(f"a vla-eval server url starts with ws:// or wss://, got {url!r}")
        if not (timeout > 0 and backoff >= 0 and connect_retries >= 1 and reconnects >= 0):
            raise UserError(
                f"timeout must be > 0, backoff >= 0, connect_retries >= 1 and reconnects >= 0; got {timeout}, "
                f"{backoff}, {connect_retries}, {reconnects}"
            )
        if image_format not in IMAGE_FORMATS:
            raise UserError(f"image_format must be one of {IMAGE_FORMATS}, got {image_format!r}")
        self.mapping = mapping or VlaEvalMapping()
        if isinstance(self.mapping, KeyMapping) and self.mapping.layout != "horizon_dim":
            raise UserError(
                "a vla-eval server replies (D,) or (H, D) actions: use a KeyMapping with layout horizon_dim"
            )
        self._reply = self.mapping.reply_mapping() if isinstance(self.mapping, VlaEvalMapping) else self.mapping
        self.url, self.timeout, self.image_format = url, float(timeout), image_format
        self._retries, self._backoff, self._reconnects_left = connect_retries, backoff, reconnects
        self._max_bytes, self._task, self._sim_state = max_message_bytes, dict(task or {}), sim_state
        self._episode = None if episode is None else {**episode, "run": uuid.uuid4().hex}
        if self._episode is not None:
            self._task |= {"task_id": self._episode.get("task"), "seed": self._episode.get("seed")}
        if whole_chunks:
            self._task[CHUNKS_KEY] = "whole"
        self._opened = False  # a connection was opened once (after that a lost one counts against `reconnects`)
        self._ws: Any = None
        self._seq = 0
        self._server_info: dict[str, Any] = {}
        self._prompt: str | None = None
        self._episode_open, self._steps, self._t0 = False, 0, 0.0
        if connect:
            self._connect()

    # ----- protocol ------------------------------------------------------------------------------------------------
    @property
    def metadata(self) -> dict[str, Any]:
        """The server's hello payload (also whole under `server`), with our `name`, `dialect` and `url`."""
        info = self._server_info
        name = f"vla-eval:{info.get('model_server', 'unnamed')}"
        return {**info, "name": name, "dialect": "vla-eval", "url": self.url, "server": info}

    def reset(self, prompt: str) -> None:
        """End the open episode and start one carrying `prompt` (the server clears its per-episode state)."""
        if not isinstance(prompt, str):
            raise UserError(f"reset: the prompt must be a string, got {prompt!r}")
        self._end_episode()
        self._prompt = prompt
        self._start_episode()

    def infer(self, obs: Observation) -> ActionChunk:
        """The next validated action chunk for `obs`."""
        if self._prompt is None:
            raise UserError("infer before reset: call reset(prompt) first")
        payload = self.mapping.request(obs, self._prompt)
        if self._sim_state is not None:
            payload[SIM_STATE_KEY] = self._sim_state()
        if self._episode is not None:
            payload[EPISODE_KEY] = self._episode
        t0 = time.perf_counter()
        reply = self._call(payload)
        self._steps += 1
        info = {"round_trip_ms": (time.perf_counter() - t0) * 1e3}
        return reply_chunk(self._reply, reply, info, self._server_info)

    def close(self) -> None:
        """End the open episode (best effort, no reconnect) and close the connection (idempotent)."""
        if self._ws is not None and self._episode_open:
            self._episode_open = False
            with contextlib.suppress(Exception):  # a connection already gone has no episode to end
                self._ws.send(pack_message("episode_end", self._result(), self._next_seq()))
        self._drop()

    def _drop(self) -> None:
        ws, self._ws = self._ws, None
        if ws is not None:
            ws.__exit__(None, None, None)

    def __enter__(self) -> VlaEvalWAM:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----- episodes ------------------------------------------------------------------------------------------------
    def _start_episode(self) -> None:
        self._send("episode_start", {"task": {**self._task, "name": self._prompt, "prompt": self._prompt}})
        self._episode_open, self._steps, self._t0 = True, 0, time.monotonic()

    def _end_episode(self) -> None:
        if not self._episode_open:
            return
        self._episode_open = False
        if self._ws is not None:  # a connection that is gone took its episode with it
            self._send("episode_end", self._result())

    def _result(self) -> dict[str, Any]:
        return {"metrics": {}, "steps": self._steps, "elapsed_sec": round(time.monotonic() - self._t0, 3)}

    # ----- wire ----------------------------------------------------------------------------------------------------
    def _connect(self) -> None:
        self._ws = open_connection(self.url, "vla-eval server", self._retries, self._backoff, self.timeout,
                                   self._max_bytes)  # fmt: skip
        seq = self._next_seq()
        self._ws.send(pack_message("hello", {"harness_version": f"harnesswam-{__version__}",
                                             "protocol_version": PROTOCOL_VERSION}, seq))  # fmt: skip
        kind, payload = self._receive(seq)
        if kind != "hello":
            self._drop()
            raise WAMProtocolError(f"the vla-eval server at {self.url} answered hello with {kind!r}")
        self._server_info, self._opened = payload, True

    def _next_seq(self) -> int:
        self._seq += 1
        return self._seq

    def _receive(self, seq: int) -> tuple[str, dict[str, Any]]:
        """The reply to message `seq`; an error message (for it or an earlier one) raises."""
        try:
            data = self._ws.recv(timeout=self.timeout)
        except TimeoutError:
            self._drop()  # a late reply would answer the next request
            raise WAMConnectionError(
                f"the vla-eval server at {self.url} sent no reply within {self.timeout:g} s"
            ) from None
        try:
            kind, payload, got = unpack_message(data, self._max_bytes)
        except WAMProtocolError:
            self._drop()
            raise
        if kind == "error":
            if got != seq:  # the error of a message without a reply (episode_start): the reply to `seq` may follow
                self._drop()
            raise WAMProtocolError(
                f"the vla-eval server at {self.url} answered with an error: {payload.get('error')!r:.300}"
            )
        if got != seq:
            self._drop()
            raise WAMProtocolError(f"the vla-eval server at {self.url} answered message {got}, expected {seq}")
        return kind, payload

    def _send(self, kind: str, payload: dict[str, Any]) -> int:
        """Send one message that has no reply (episode_start, episode_end); reconnect once when the link is gone."""
        return self._exchange(kind, payload, reply=False)[0]

    def _call(self, payload: dict[str, Any]) -> dict[str, Any]:
        """Send an observation and return the action payload; reconnect once when the connection was lost."""
        return self._exchange("observation", payload, reply=True)[1]

    def _exchange(self, kind: str, payload: dict[str, Any], reply: bool) -> tuple[int, dict[str, Any]]:
        exceptions = require("websockets.exceptions", "wam")
        if not self._opened:  # `connect=False`: the first message opens the connection
            self._connect()
        while True:
            seq = self._next_seq()
            data = pack_message(kind, payload, seq, self.image_format)
            try:
                if self._ws is None:
                    raise exceptions.ConnectionClosedError(None, None)
                self._ws.send(data)
                if not reply:
                    return seq, {}
                answer, body = self._receive(seq)
                if answer != "action":
                    raise WAMProtocolError(f"the vla-eval server at {self.url} answered an observation with {answer!r}")
                return seq, body
            except (exceptions.ConnectionClosed, OSError) as exc:
                self._drop()
                sent = getattr(exc, "sent", None)
                if sent is not None and sent.code == 1009:  # we hung up on an oversize reply
                    raise WAMProtocolError(
                        f"the vla-eval server at {self.url} sent an oversize message: {exc}"
                    ) from None
                if self._reconnects_left <= 0:
                    raise WAMConnectionError(
                        f"lost the vla-eval server at {self.url} ({exc}); no reconnect left"
                    ) from None
                self._reconnects_left -= 1
                self._connect()
                if kind == "observation" and self._prompt is not None:  # the new session has no episode yet
                    self._start_episode()
