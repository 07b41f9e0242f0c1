"""Serve any in-process WAM over the openpi websocket protocol (`WAMServer`; `harnesswam serve-wam`).

On connect the server sends its metadata (the WAM's, plus ``protocol`` and ``action_key``). Each request is an
observation map read through a `KeyMapping` (default `KeyMapping.harnesswam()`: openpi's LIBERO keys); the
prompt travels with every request, and the server calls ``wam.reset(prompt)`` when it differs from the last one
on this connection, on a new connection's first request, and whenever the request carries ``"reset": True`` (the
mapping's `reset_key`), so a retry of the same skill after a recovery starts it afresh. The reply is
``{"actions": (H, D) float64, "server_timing": {"infer_ms", "prev_total_ms"}}``. Any failure sends the traceback
as a text frame and closes with 1011, as openpi's server does. ``GET /healthz`` answers 200 ``OK``.

One WAM serves every connection, one call at a time (a lock): the policy's state is not per client.
"""

from __future__ import annotations

import http
import threading
import time
import traceback
from collections.abc import Callable
from typing import Any

from harnesswam._optional import require
from harnesswam.errors import WAMProtocolError
from harnesswam.wam import codec
from harnesswam.wam.base import WAM
from harnesswam.wam.mapping import KeyMapping

INTERNAL_ERROR = 1011  # websocket close code after an error frame


class WAMServer:
    """`wam` over the openpi protocol on host:port (port 0: an ephemeral port, read `port`); `before_infer(request)`
    runs under the lock before the reset and infer of each request (the served scripted WAM syncs its world)."""

    def __init__(
        self,
        wam: WAM,
        host: str = "127.0.0.1",
        port: int = 8000,
        mapping: KeyMapping | None = None,
        metadata: dict[str, Any] | None = None,
        before_infer: Callable[[dict[str, Any]], None] | None = None,
        max_message_bytes: int = codec.MAX_MESSAGE_BYTES,
    ) -> None:
        self.wam, self.mapping = wam, mapping or KeyMapping.harnesswam()
        self._metadata = {**wam.metadata, **(metadata or {}), "protocol": "openpi",
                          "action_key": self.mapping.action_key}  # fmt: skip
        self._before, self._max_bytes, self._lock = before_infer, max_message_bytes, threading.Lock()
        server = require("websockets.sync.server", "wam")
        self._server = server.serve(self._handle, host, port, compression=None, max_size=max_message_bytes,
                                    process_request=_health_check)  # fmt: skip
        self.host, self.port = host, int(self._server.socket.getsockname()[1])
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def serve_forever(self) -> None:
        """Serve until `close` (or Ctrl-C)."""
        self._server.serve_forever()

    def start(self) -> WAMServer:
        """Serve on a daemon thread; returns self."""
        self._thread = threading.Thread(target=self._server.serve_forever, name="wam-server", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop serving and close every connection."""
        self._server.shutdown()
        if self._thread is not None:
            self._thread.join(timeout=5)

    def __enter__(self) -> WAMServer:
        return self.start() if self._thread is None else self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----- one connection --------------------------------------------------------------------------------------
    def _handle(self, ws: Any) -> None:
        exceptions = require("websockets.exceptions", "wam")
        ws.send(codec.pack(self._metadata))
        prompt: str | None = None
        step, prev_total = 0, None
        while True:
            try:
                message = ws.recv()
            except exceptions.ConnectionClosed:
                return
            start = time.monotonic()
            try:
                request = self._request(message)
                with self._lock:
                    if self._before is not None:
                        self._before(request)
                    asked = request.get(self.mapping.prompt_key) if self.mapping.prompt_key else None
                    if not isinstance(asked, str):
                        raise WAMProtocolError(f"request: {self.mapping.prompt_key!r} must be a prompt string")
                    if asked != prompt or (self.mapping.reset_key and request.get(self.mapping.reset_key) is True):
                        self.wam.reset(asked)
                        prompt, step = asked, 0
                    obs = self.mapping.observation(request, step)
                    t0 = time.monotonic()
                    chunk = self.wam.infer(obs)
                    infer_ms = (time.monotonic() - t0) * 1e3
                step += chunk.horizon
                timing = {"infer_ms": infer_ms} | ({} if prev_total is None else {"prev_total_ms": prev_total})
                ws.send(codec.pack({self.mapping.action_key: chunk.actions, "server_timing": timing}))
                prev_total = (time.monotonic() - start) * 1e3
            except exceptions.ConnectionClosed:
                return
            except Exception:
                try:
                    ws.send(traceback.format_exc())
                    ws.close(INTERNAL_ERROR, "Internal server error. Traceback included in previous frame.")
                except exceptions.ConnectionClosed:
                    pass
                return

    def _request(self, message: Any) -> dict[str, Any]:
        if isinstance(message, str):
            raise WAMProtocolError("request: expected a binary msgpack message, got a text frame")
        request = codec.unpack(message, self._max_bytes)
        if not isinstance(request, dict):
            raise WAMProtocolError(f"request: expected a map, got {type(request).__name__}")
        return request


def _health_check(connection: Any, request: Any) -> Any:
    """``GET /healthz`` answers 200 without opening a websocket."""
    if request.path == "/healthz":
        return connection.respond(http.HTTPStatus.OK, "OK\n")
    return None
