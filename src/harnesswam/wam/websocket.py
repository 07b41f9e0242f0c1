"""`WebsocketWAM`: a WAM served over a websocket with msgpack-numpy messages, in two dialects.

- ``openpi`` (openpi's `WebsocketPolicyServer`, our `harnesswam serve-wam`): the server sends its metadata on
  connect; each request is one observation map carrying the prompt (openpi has no reset message), each reply a
  map with the action chunk ``(H, D)`` and ``server_timing``; an error comes back as a text frame, then a close.
- ``lingbot-va`` (LingBot-VA's `VA_Server`, same framing): `reset(prompt)` sends ``{"reset": True, "prompt": p}``,
  which clears the model's caches; `infer` sends ``{"obs": {camera: image}, "prompt": p}`` and gets
  ``{"action": (C, F, S)}``, flattened frame-major to ``(F*S, C)`` (the first chunk after a reset drops frame 0,
  as LingBot-VA's own client does); after the chunk has run, `feedback(observations)` sends the key frames and the
  chunk's actions back (``{"obs": [frames], "compute_kv_cache": True, "state": actions}``). The WAM sees one
  observation per chunk and the key frames fall between two of them, so only the loop that steps the env has
  them: it must call `feedback` before the next `infer`, which otherwise raises instead of running on a model
  whose memory silently lacks a chunk.

For the served scripted executor only (`harnesswam serve-wam`, the oracle served remotely to test the wire path),
a client given `sim_state` sends ``"harnesswam/sim_state"`` and a client given `episode` sends
``"harnesswam/episode"`` with every request: ``{"task", "seed", "id" (this client's), "start" (True on its first
request), "resets" (the prompts of every reset since the last infer)}``, so one server mirrors many episodes.

Every reply is validated (`KeyMapping.chunk`: shape, dtype, finite, limits) before an action is returned.
Connection: `connect_retries` attempts at start with doubling backoff (bounded in total by their sum); a reply
must arrive within `timeout` seconds; a connection lost mid-episode is re-opened once (the lingbot-va dialect
re-sends its reset, so its history is lost), then `WAMConnectionError`. Pings are off, as in LingBot-VA's client:
a server that infers on its event loop cannot answer them during a long call.
"""

from __future__ import annotations

import math
import time
import urllib.parse
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from harnesswam._optional import require
from harnesswam.errors import UserError, WAMConnectionError, WAMProtocolError
from harnesswam.types import ActionChunk, Observation
from harnesswam.wam import codec
from harnesswam.wam.mapping import KeyMapping

DIALECTS = ("openpi", "lingbot-va")
PROTOCOLS = (*DIALECTS, "vla-eval")  # what a RemoteWAM speaks: this module's dialects, or vla-eval (wam/vla_eval.py)
SIM_STATE_KEY = "harnesswam/sim_state"  # request key of the simulator state sent when `sim_state` is given
EPISODE_KEY = "harnesswam/episode"  # request key of the episode announcement sent when `episode` is given
DEFAULT_TIMEOUT = 30.0  # seconds a reply may take (a pi0.5 call on a GPU is ~0.1 s; LingBot-VA's ~1 s)
MESSAGE_TOO_BIG = 1009  # the close code websockets sends when a message is over max_size
KEYFRAMES_PER_FRAME = 4  # LingBot-VA's VAE compresses 4 frames into one latent: a key frame every S // 4 steps
KEY_PRESETS = {"openpi-libero": KeyMapping.openpi_libero, "lingbot-libero": KeyMapping.lingbot_libero,
               "harnesswam": KeyMapping.harnesswam}  # fmt: skip
DEFAULT_KEYS = {"openpi": "openpi-libero", "lingbot-va": "lingbot-libero", "vla-eval": "vla-eval"}  # per protocol
ORACLE_KEYS = "harnesswam"  # the preset of `harnesswam serve-wam`: the one that sends sim state and the episode
# the presets each protocol takes (vla-eval: `VlaEvalMapping`, with the oracle's sim state and episode for harnesswam)
PROTOCOL_KEYS = {"openpi": tuple(KEY_PRESETS), "lingbot-va": tuple(KEY_PRESETS), "vla-eval": ("vla-eval", ORACLE_KEYS)}


def check_url(url: str) -> str:
    """`url` if it is a ws:// or wss:// address with a host and a port in 1..65535 (or none) and no credentials."""
    try:
        parts = urllib.parse.urlsplit(url)
        port = parts.port
    except ValueError as exc:
        raise UserError(f"bad WAM server url {url!r}: {exc}") from None
    if parts.scheme not in ("ws", "wss"):
        raise UserError(f"a WAM server url starts with ws:// or wss://, got {url!r}")
    if not parts.hostname:
        raise UserError(f"a WAM server url names a host, e.g. ws://127.0.0.1:8000, got {url!r}")
    if port == 0:
        raise UserError(f"bad WAM server url {url!r}: port 0 (give the port the server listens on, 1..65535)")
    if parts.username is not None or parts.password is not None:
        raise UserError(f"a WAM server url must not carry credentials (user:password@), got a url for {parts.hostname}")
    return url


def open_connection(url: str, what: str, retries: int, backoff: float, timeout: float, max_bytes: int) -> Any:
    """A managed websocket connection to `url` (websockets 17 warns about unmanaged ones; the caller's close exits
    it), tried `retries` times with exponential `backoff`; then one WAMConnectionError naming the `what` and the
    last failure."""
    client = require("websockets.sync.client", "wam")
    exceptions = require("websockets.exceptions", "wam")
    delay, last = backoff, None
    for attempt in range(retries):
        try:
            ws = client.connect(url, compression=None, max_size=max_bytes, open_timeout=timeout, ping_interval=None,
                                close_timeout=1.0)  # fmt: skip
        except (OSError, TimeoutError, exceptions.InvalidHandshake) as exc:
            last = exc
            if attempt + 1 < retries:
                time.sleep(delay)
                delay *= 2
            continue
        return ws.__enter__()
    failure = f"{type(last).__name__}: {last}"
    raise WAMConnectionError(f"cannot reach the {what} at {url} after {retries} attempts: {failure}")


@dataclass(frozen=True)
class RemoteWAM:
    """A WAM server each episode connects to (`--wam ws://...`): settings only, picklable, no secrets; an
    evaluation's manifest records every field."""

    url: str  # ws://HOST:PORT (check_url)
    protocol: str = "openpi"  # one of PROTOCOLS
    keys: str | None = None  # one of PROTOCOL_KEYS[protocol] (None: DEFAULT_KEYS[protocol], resolved here)
    timeout: float = DEFAULT_TIMEOUT  # seconds a reply may take

    def __post_init__(self) -> None:
        check_url(self.url)
        if self.protocol not in PROTOCOLS:
            raise UserError(f"unknown WAM protocol {self.protocol!r}; choose one of {', '.join(PROTOCOLS)}")
        if self.keys is None:
            object.__setattr__(self, "keys", DEFAULT_KEYS[self.protocol])
        fits = PROTOCOL_KEYS[self.protocol]
        if self.keys not in fits:
            known = {*KEY_PRESETS, *PROTOCOL_KEYS["vla-eval"]}
            what = "unknown WAM key preset" if self.keys not in known else f"the {self.protocol} protocol takes no"
            raise UserError(f"{what} {self.keys!r}; choose one of {', '.join(fits)}")
        if not (isinstance(self.timeout, int | float) and math.isfinite(self.timeout) and self.timeout > 0):
            raise UserError(f"the WAM timeout must be a positive number of seconds, got {self.timeout!r}")

    @property
    def oracle(self) -> bool:
        """Whether these are the keys of the served scripted executor (which reads the client's sim state)."""
        return self.keys == ORACLE_KEYS

    def client(self, sim_state: Callable[[], Any] | None = None, episode: Mapping[str, Any] | None = None,
               connect: bool = True, connect_retries: int = 5) -> Any:  # fmt: skip
        """A `WebsocketWAM` with these settings (one per episode), or for vla-eval a `wam.vla_eval.VlaEvalWAM` with
        vla-eval's conventional keys (`VlaEvalMapping`), asking for whole chunks; `sim_state` and `episode` as in
        their docs (the ``harnesswam`` keys: the served scripted executor's, the same keys plus both)."""
        if self.protocol == "vla-eval":
            from harnesswam.wam.vla_eval import VlaEvalMapping, VlaEvalWAM

            return VlaEvalWAM(self.url, VlaEvalMapping(), timeout=self.timeout, connect_retries=connect_retries,
                              sim_state=sim_state, episode=episode, whole_chunks=True, connect=connect)  # fmt: skip
        mapping = KEY_PRESETS[self.keys]()
        return WebsocketWAM(self.url, self.protocol, mapping, timeout=self.timeout, connect_retries=connect_retries,
                            sim_state=sim_state, episode=episode, connect=connect)  # fmt: skip


class WebsocketWAM:
    """A remote WAM behind the `WAM` protocol (see the module docstring); use it as a context manager or `close`."""

    def __init__(
        self,
        url: str,
        dialect: str = "openpi",
        mapping: KeyMapping | None = None,
        timeout: float = DEFAULT_TIMEOUT,
        connect_retries: int = 5,
        backoff: float = 0.2,
        reconnects: int = 1,
        max_message_bytes: int = codec.MAX_MESSAGE_BYTES,
        sim_state: Callable[[], Any] | None = None,
        episode: Mapping[str, Any] | None = None,
        connect: bool = True,
    ) -> None:
        """`episode` (``{"task": ..., "seed": ...}``) is announced with every request (module docstring); with
        `connect` False the connection opens at the first message, so an unreachable server fails that call."""
        if dialect not in DIALECTS:
            raise UserError(f"unknown WAM dialect {dialect!r}; expected one of {DIALECTS}")
        check_url(url)
        if not (timeout > 0 and backoff >= 0 and connect_retries >= 1 and reconnects >= 0):
            raise UserError(
                f"timeout must be > 0, backoff >= 0, connect_retries >= 1 and reconnects >= 0; got {timeout}, "
                f"{backoff}, {connect_retries}, {reconnects}"
            )
        self.url, self.dialect, self.timeout = url, dialect, float(timeout)
        self.mapping = mapping or (KeyMapping.lingbot_libero() if dialect == "lingbot-va" else KeyMapping())
        self._retries, self._backoff, self._reconnects_left = connect_retries, backoff, reconnects
        self._max_bytes, self._sim_state = max_message_bytes, sim_state
        self._episode = None if episode is None else {**episode, "id": uuid.uuid4().hex}
        self._announced = False  # the episode's first request was answered
        self._resets: list[str] = []  # prompts reset since the last infer (announced with the episode)
        self._opened = False  # a connection was opened once (after that a lost one counts against `reconnects`)
        self._ws: Any = None
        self._server_metadata: dict[str, Any] = {}
        self._prompt: str | None = None
        self._fresh = False  # a reset happened and no infer since (the reset flag, LingBot-VA's frame skip)
        self._pending: np.ndarray | None = None  # lingbot-va: the raw actions of the chunk awaiting feedback
        self._executable = 0  # lingbot-va: actions in that chunk (after the first-frame skip)
        if connect:
            self._connect()

    # ----- protocol ------------------------------------------------------------------------------------------------
    @property
    def metadata(self) -> dict[str, Any]:
        """The server's metadata (also whole under `server`), with our `name`, `dialect` and `url`."""
        meta = self._server_metadata
        name = f"websocket:{meta.get('name', 'unnamed')}"
        return {**meta, "name": name, "dialect": self.dialect, "url": self.url, "server": meta}

    def reset(self, prompt: str) -> None:
        """Condition on `prompt`: LingBot-VA gets its reset message; openpi gets the prompt with each request."""
        if not isinstance(prompt, str):
            raise UserError(f"reset: the prompt must be a string, got {prompt!r}")
        self._prompt, self._fresh, self._pending = prompt, True, None
        if self._episode is not None:
            self._resets.append(prompt)
        if self.dialect == "lingbot-va":
            self._call({"reset": True, "prompt": prompt})

    def infer(self, obs: Observation) -> ActionChunk:
        """The next validated action chunk for `obs`."""
        if self._prompt is None:
            raise UserError("infer before reset: call reset(prompt) first")
        if self._pending is not None:
            raise WAMProtocolError(
                "lingbot-va: the last chunk was not fed back; call feedback(observations) after executing a chunk"
            )
        request = self.mapping.request(obs, self._prompt)
        if self.mapping.reset_key is not None and self._fresh:
            request[self.mapping.reset_key] = True
        if self._sim_state is not None:
            request[SIM_STATE_KEY] = self._sim_state()
        if self._episode is not None:
            request[EPISODE_KEY] = {**self._episode, "start": not self._announced, "resets": list(self._resets)}
        t0 = time.perf_counter()
        reply = self._call(request)
        self._announced, self._resets = True, []
        raw = self.mapping.raw_actions(reply)
        skip = 1 if self.mapping.skip_first_frame and self._fresh and self.mapping.layout != "horizon_dim" else 0
        info = {"round_trip_ms": (time.perf_counter() - t0) * 1e3, "server_timing": reply.get("server_timing")}
        chunk = self.mapping.chunk(raw, info, self._server_metadata, skip=skip)
        self._fresh = False
        if self.dialect == "lingbot-va":
            self._pending, self._executable = raw, chunk.horizon
        return chunk

    def feedback(self, observations: Sequence[Observation]) -> None:
        """lingbot-va: send the key frames of the chunk just executed and its actions into the model's cache.
        `observations[k]` is the observation after the chunk's action k (fewer when the chunk was cut short); a
        key frame is taken after every S // 4 steps of each frame, as in LingBot-VA's client. No-op for openpi."""
        if self.dialect != "lingbot-va":
            return
        if self._pending is None:
            raise UserError("feedback: no chunk is awaiting feedback (call infer first)")
        steps = self._pending.shape[2]
        if len(observations) > self._executable:
            raise UserError(f"feedback: {len(observations)} observations for a chunk of {self._executable} actions")
        every = max(1, steps // KEYFRAMES_PER_FRAME)
        frames = []
        for k, obs in enumerate(observations):
            if (k % steps + 1) % every == 0:  # step k of the chunk is step k % S of its frame
                frames.append(self.mapping.request(obs, None)[self.mapping.obs_key or "obs"])
        self._call({"obs": frames, "compute_kv_cache": True, "state": self._pending})
        self._pending = None

    def close(self) -> None:
        """Close the connection (idempotent)."""
        ws, self._ws = self._ws, None
        if ws is not None:
            ws.__exit__(None, None, None)

    def __enter__(self) -> WebsocketWAM:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----- wire ----------------------------------------------------------------------------------------------------
    def _connect(self) -> None:
        self._ws = open_connection(self.url, "WAM server", self._retries, self._backoff, self.timeout, self._max_bytes)
        meta = self._receive()
        if not isinstance(meta, dict):
            self.close()
            raise WAMProtocolError(f"the WAM server at {self.url} sent metadata that is not a map: {meta!r:.80}")
        self._server_metadata, self._opened = meta, True

    def _receive(self) -> Any:
        try:
            message = self._ws.recv(timeout=self.timeout)
        except TimeoutError:
            self.close()  # a late reply would answer the next request
            raise WAMConnectionError(f"the WAM server at {self.url} sent no reply within {self.timeout:g} s") from None
        if isinstance(message, str):
            self.close()
            raise ServerError(self.url, message)
        try:
            return codec.unpack(message, self._max_bytes)
        except WAMProtocolError:
            self.close()
            raise

    def _call(self, request: dict[str, Any]) -> Any:
        """Send `request`, return the decoded reply; reconnect once when the connection was lost."""
        exceptions = require("websockets.exceptions", "wam")
        data = codec.pack(request)
        if not self._opened:  # `connect=False`: the first message opens the connection
            self._connect()
        while True:
            try:
                if self._ws is None:
                    raise exceptions.ConnectionClosedError(None, None)
                self._ws.send(data)
                return self._receive()
            except (exceptions.ConnectionClosed, OSError) as exc:
                self.close()
                sent = getattr(exc, "sent", None)
                if sent is not None and sent.code == MESSAGE_TOO_BIG:  # we hung up on an oversize reply
                    raise WAMProtocolError(f"the WAM server at {self.url} sent an oversize message: {exc}") from None
                if self._reconnects_left <= 0:
                    raise WAMConnectionError(f"lost the WAM server at {self.url} ({exc}); no reconnect left") from None
                self._reconnects_left -= 1
                self._connect()
                self._restore()

    def _restore(self) -> None:
        """After a reconnect the lingbot-va dialect re-sends its reset (the server's history is gone); an openpi
        server gets the prompt with the request anyway (ours resets on a new connection's first request)."""
        if self.dialect == "lingbot-va" and self._prompt is not None:
            self._ws.send(codec.pack({"reset": True, "prompt": self._prompt}))
            self._receive()
            self._fresh = True


class ServerError(WAMProtocolError):
    """The server answered with a text frame (openpi's error path: its traceback, then a close)."""

    def __init__(self, url: str, text: str) -> None:
        lines = [line for line in text.strip().splitlines() if line.strip()] or ["(empty)"]
        line = lines[-1] if lines[0].startswith("Traceback") else lines[0]  # a traceback's last line is the error
        super().__init__(f"the WAM server at {url} answered with an error: {line.strip()}")
        self.text = text  # the whole frame
