"""Round-trip overhead of one WAM `infer` over the websocket protocols on loopback, beside the in-process call.

    .venv/bin/python benchmarks/wam_protocol_bench.py [--calls 300] [--size 256]

The same deterministic WAM (a 10 x 8 chunk from the state) answers in process and behind a server on 127.0.0.1;
each request carries two --size² RGB views sent as rendered (no resizing) and the 8-D state. Per dialect it prints
the median and p99 of `WebsocketWAM.infer` (encode, send, server decode + infer + encode, receive, decode,
validate) and the overhead: remote median minus in-process median. `openpi`: our `WAMServer`; `lingbot-va`: a
LingBot-VA-style server on our codec (reset / infer / feedback; the feedback after each chunk is not timed);
`vla-eval`: `VlaEvalWAM` (raw images) against a vla-eval-protocol server on our codec (one thread, like the
lingbot-va one): the dialect's own cost, checked against the target; `vla-eval pkg`: the same client against our
`WAMModelServer` on vla-eval's own server (`serve_background`, whole chunks), whose decode and predict each run on
a worker thread: printed, not checked (skipped with a note when vla-eval is not installed).
A last line times the openpi LIBERO preset's 256 -> 224 area resize of both views, which is preprocessing, not
protocol. Target: overhead <= 3 ms median for each dialect (exit 1 when missed).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import threading
import time

TARGET_MS = 3.0  # median round-trip overhead per infer, each dialect


def main() -> int:
    """Print the figures; return 1 if a dialect misses the target."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=300, help="timed infer calls per dialect (after 20 warm-up)")
    parser.add_argument("--size", type=int, default=256, help="side of the two square RGB views")
    args = parser.parse_args()

    import numpy as np

    from harnesswam.types import ActionChunk, Observation
    from harnesswam.wam.mapping import KeyMapping, resize
    from harnesswam.wam.server import WAMServer
    from harnesswam.wam.websocket import WebsocketWAM

    class StateWAM:
        metadata = {"name": "bench"}  # noqa: RUF012

        def reset(self, prompt: str) -> None:
            pass

        def infer(self, obs: Observation) -> ActionChunk:
            row = np.concatenate([obs.q, [obs.u]])
            return ActionChunk(actions=row + np.arange(10)[:, None] * 1e-3)

    rng = np.random.default_rng(0)
    views = [rng.integers(0, 256, (args.size, args.size, 3), dtype=np.uint8) for _ in range(2)]
    obs = Observation(agent_rgb=views[0], wrist_rgb=views[1], q=np.linspace(-1, 1, 7), u=0.5, step=0)
    wam = StateWAM()
    wam.reset("pick up the red cube")
    local = _times(lambda: wam.infer(obs), args.calls)
    print(f"in-process   infer: median {_ms(local, 50)}  p99 {_ms(local, 99)}")

    missed = []
    with WAMServer(wam, port=0) as server, WebsocketWAM(server.url, mapping=KeyMapping.harnesswam()) as client:
        client.reset("pick up the red cube")
        missed += _report("openpi", _times(lambda: client.infer(obs), args.calls), local)
    lingbot = _LingbotServer(wam, np, threading)
    try:
        with WebsocketWAM(lingbot.url, dialect="lingbot-va", mapping=KeyMapping.lingbot_libero(image_size=None)) as c:
            c.reset("pick up the red cube")

            def infer_and_feed_back() -> float:
                t0 = time.perf_counter()
                c.infer(obs)
                elapsed = time.perf_counter() - t0
                c.feedback([])
                return elapsed

            missed += _report("lingbot-va", _times(infer_and_feed_back, args.calls), local)
    finally:
        lingbot.close()
    missed += _vla_eval(wam, obs, local, args.calls)
    pre = _times(lambda: [resize(v, 224, "area") for v in views], max(20, args.calls // 10))
    print(f"openpi LIBERO preset, 256 -> 224 area resize of both views (preprocessing): median {_ms(pre, 50)}")
    if missed:
        print(f"MISSED: median overhead over {TARGET_MS} ms for {', '.join(missed)}")
    return 1 if missed else 0


def _vla_eval(wam, obs, local: list[float], calls: int) -> list[str]:
    """The vla-eval dialect's figures (raw images): against a server on our codec (checked), then against vla-eval's
    own server (printed only; a note when vla-eval is not installed)."""
    from harnesswam.wam.vla_eval import VlaEvalWAM

    peer = _VlaEvalServer(wam)
    try:
        with VlaEvalWAM(peer.url) as client:
            client.reset("pick up the red cube")
            missed = _report("vla-eval", _times(lambda: client.infer(obs), calls), local)
    finally:
        peer.close()
    try:
        from vla_eval.api import serve_background

        from harnesswam.integrations.vla_eval_server import WAMModelServer
    except ImportError:
        print("vla-eval pkg skipped: vla-eval is not installed (pip install 'harnesswam[vla-eval]')")
        return missed
    with serve_background(WAMModelServer(wam, chunk_size=None)) as handle, VlaEvalWAM(handle.url) as client:
        client.reset("pick up the red cube")
        _report("vla-eval pkg", _times(lambda: client.infer(obs), calls), local, checked=False)
    return missed


def _times(call, n: int) -> list[float]:
    """Sorted wall times of `n` calls after 20 warm-up calls; a call that returns a float timed itself."""
    for _ in range(20):
        call()
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        own = call()
        out.append(own if isinstance(own, float) else time.perf_counter() - t0)
    return sorted(out)


def _pct(times: list[float], q: float) -> float:
    return times[min(len(times) - 1, int(len(times) * q / 100))] * 1e3


def _ms(times: list[float], q: float) -> str:
    return f"{_pct(times, q):.3f} ms"


def _report(dialect: str, times: list[float], local: list[float], checked: bool = True) -> list[str]:
    overhead = statistics.median(times) * 1e3 - statistics.median(local) * 1e3
    ok = overhead <= TARGET_MS
    verdict = f"target <= {TARGET_MS} ms: {'ok' if ok else 'MISSED'}" if checked else "not checked"
    print(f"{dialect:12s} infer: median {_ms(times, 50)}  p99 {_ms(times, 99)}  overhead {overhead:.3f} ms "
          f"({verdict})")  # fmt: skip
    return [] if ok or not checked else [dialect]


class _LingbotServer:
    """LingBot-VA's three messages over our codec: reset -> {}, feedback -> {}, infer -> {"action": (C, F, S)}."""

    def __init__(self, wam, np, threading) -> None:
        import websockets.sync.server

        from harnesswam.wam import codec

        def handle(ws) -> None:
            ws.send(codec.pack({}))
            for message in ws:
                request = codec.unpack(message)
                if request.get("reset") or request.get("compute_kv_cache"):
                    ws.send(codec.pack({}))
                    continue
                body = request["obs"]
                (agent, wrist) = (body[k] for k in sorted(body))
                obs = Observation(agent_rgb=agent, wrist_rgb=wrist, q=np.zeros(7), u=1.0, step=0)
                chunk = wam.infer(obs).actions  # (10, 8) -> (C=8, F=2, S=5)
                ws.send(codec.pack({"action": np.ascontiguousarray(chunk.reshape(2, 5, 8).transpose(2, 0, 1))}))

        from harnesswam.types import Observation

        self._server = websockets.sync.server.serve(handle, "127.0.0.1", 0, compression=None, max_size=None)
        self.url = f"ws://127.0.0.1:{self._server.socket.getsockname()[1]}"
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._server.shutdown()
        self._thread.join(timeout=5)


class _VlaEvalServer:
    """vla-eval's messages over our codec on one thread: hello -> hello, observation -> action (the whole chunk)."""

    def __init__(self, wam) -> None:
        import websockets.sync.server

        from harnesswam.wam.vla_eval import VlaEvalMapping, pack_message, unpack_message

        mapping = VlaEvalMapping()

        def handle(ws) -> None:
            for message in ws:
                kind, payload, seq = unpack_message(message)
                if kind == "hello":
                    ws.send(pack_message("hello", {"model_server": "bench", "protocol_version": 1}, seq))
                elif kind == "observation":
                    chunk = wam.infer(mapping.observation(payload, 0))
                    ws.send(pack_message("action", {"actions": chunk.actions}, seq))

        self._server = websockets.sync.server.serve(handle, "127.0.0.1", 0, compression=None, max_size=None)
        self.url = f"ws://127.0.0.1:{self._server.socket.getsockname()[1]}"
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._server.shutdown()
        self._thread.join(timeout=5)


if __name__ == "__main__":
    sys.exit(main())
