"""Peer servers for the websocket tests, built on openpi-client's own `msgpack_numpy` and `websockets` (none of
our wire code): an openpi-style server whose replies a test chooses, and one that speaks LingBot-VA's three
messages. Each records what it received and serves on 127.0.0.1 on an ephemeral port."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import numpy as np
import websockets.sync.server
from openpi_client import msgpack_numpy

Reply = dict[str, Any] | bytes | str | None  # a map (packed by openpi), raw bytes or text as sent, None: hang up


class PeerServer:
    """Sends `metadata` on connect, then answers each request with `respond(request)` (see `Reply`)."""

    def __init__(self, respond: Callable[[dict[str, Any]], Reply], metadata: dict[str, Any] | None = None) -> None:
        self.requests: list[dict[str, Any]] = []
        self.connections = 0
        self.stop = threading.Event()  # set at close: a stalling respond waits on it, so shutdown never hangs
        self._respond, self._metadata = respond, metadata or {}
        self._server = websockets.sync.server.serve(self._handle, "127.0.0.1", 0, compression=None, max_size=None)
        self.port = self._server.socket.getsockname()[1]
        self.url = f"ws://127.0.0.1:{self.port}"
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)
        self._thread.start()

    def _handle(self, ws: Any) -> None:
        self.connections += 1
        ws.send(msgpack_numpy.packb(self._metadata))
        for message in ws:
            request = msgpack_numpy.unpackb(message)
            self.requests.append(request)
            reply = self._respond(request)
            if reply is None:
                ws.close()
                return
            ws.send(reply if isinstance(reply, bytes | str) else msgpack_numpy.packb(reply))

    def close(self) -> None:
        self.stop.set()
        self._server.shutdown()
        self._thread.join(timeout=5)

    def __enter__(self) -> PeerServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class LingbotPeer(PeerServer):
    """LingBot-VA's `VA_Server.infer` messages: reset (clears its history), infer (``{"action": (C, F, S)}``, each
    entry ``100 * f + s + c / 100`` plus the number of chunks seen since the reset), and the cache feedback."""

    def __init__(self, channels: int = 8, frames: int = 2, steps: int = 4) -> None:
        self.shape = (channels, frames, steps)
        self.history: list[Any] = []  # feedback calls since the last reset
        self.resets: list[str] = []
        super().__init__(self._answer, metadata={})

    def action(self) -> np.ndarray:
        c, f, s = np.meshgrid(*(np.arange(n) for n in self.shape), indexing="ij")
        return (100.0 * f + s + c / 100.0 + len(self.history)) / 1000.0

    def _answer(self, request: dict[str, Any]) -> dict[str, Any]:
        if request.get("reset"):
            self.history, _ = [], self.resets.append(request["prompt"])
            return {}
        if request.get("compute_kv_cache"):
            self.history.append(request)
            return {}
        return {"action": self.action()}
