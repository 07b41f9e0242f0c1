"""A stdlib OpenAI-compatible chat-completions server in a thread, for tests of the VLM reasoner driven end to end
(`harnesswam serve --reasoner vlm`, `harnesswam eval --reasoner vlm`): it answers each request by the JSON schema it
asks for with the scene of tabletop/sequence-refill-v0 at seed 10000 cited on the keyframe the prompt names, a
two-node plan, advance, and an unverified goal, and records (authorization header, body) of each request."""

from __future__ import annotations

import json
import re
import threading
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import pytest

VLM_MODEL, VLM_KEY_ENV, VLM_KEY = "fake-vlm", "HARNESSWAM_TEST_VLM_KEY", "sk-test-never-recorded"
VLM_PLAN = {"format": "harnesswam.plan/v1", "nodes": [
    {"id": "n1", "op": "move", "args": {"object": "purple_cube", "target": "bin"}, "deps": [], "kind": "motor"},
    {"id": "n2", "op": "put", "args": {"object": "orange_cube", "target": "plate"}, "deps": ["n1"], "kind": "motor"},
]}  # fmt: skip


def _vlm_reply(request: dict[str, Any]) -> dict[str, Any]:
    """The reply to one chat completion, by the schema it asks for: the scene of sequence-refill (seed SEED) cited
    on the keyframe the prompt names, a two-node plan, advance, and an unverified goal."""
    schema = request["response_format"]["json_schema"]["name"]
    (prompt,) = [p["text"] for p in request["messages"][1]["content"] if p["type"] == "text"]
    cited = re.search(r"keyframe (\w+)", prompt)  # the plan question names none
    keyframe = cited.group(1) if cited else "none"

    def fact(subject: str, predicate: str, value: Any = True, obj: str | None = None) -> dict[str, Any]:
        return {"subject": subject, "predicate": predicate, "object": obj, "value": value, "status": "observed",
                "confidence": 0.9, "evidence": [keyframe]}  # fmt: skip

    types = {"plate": "plate", "bin": "bin", "table": "table", "purple_cube": "object", "orange_cube": "object"}
    reply = {
        "initial_belief": {"facts": [fact(e, "type", t) for e, t in types.items()] + [
            fact("purple_cube", "on", True, "plate"), fact("orange_cube", "on", True, "table"),
            fact("purple_cube", "holding", False), fact("orange_cube", "holding", False)]},
        "plan": VLM_PLAN,
        "decision": {"outcome": "success", "decision": "advance", "reason": "the skill looks done"},
        "verdict": {"satisfied": False, "reason": "cannot confirm the goal yet", "evidence": []},
    }[schema]  # fmt: skip
    message = {"role": "assistant", "content": json.dumps(reply)}
    return {"id": "c", "object": "chat.completion", "created": 0, "model": VLM_MODEL,
            "choices": [{"index": 0, "message": message, "finish_reason": "stop"}],
            "usage": {"prompt_tokens": 300, "completion_tokens": 60, "total_tokens": 360}}  # fmt: skip


@pytest.fixture
def vlm_server() -> Iterator[tuple[str, list[tuple[str, dict[str, Any]]]]]:
    """A stdlib OpenAI-compatible server in a thread (as tests/manager's VLM tests use): it answers each chat
    completion with `_vlm_reply` and records (authorization header, body) of each request."""
    requests: list[tuple[str, dict[str, Any]]] = []

    class Handler(BaseHTTPRequestHandler):
        def do_POST(self) -> None:
            body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
            requests.append((self.headers.get("Authorization", ""), {"path": self.path, **body}))
            data = json.dumps(_vlm_reply(body)).encode()
            self.send_response(200)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)

        def log_message(self, *args: Any) -> None:
            pass

    httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    httpd.daemon_threads = True
    threading.Thread(target=httpd.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True).start()
    yield f"http://127.0.0.1:{httpd.server_address[1]}/v1", requests
    httpd.shutdown()
    httpd.server_close()
