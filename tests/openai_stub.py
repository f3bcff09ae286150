"""A small OpenAI-compatible chat-completions server for tests and the benchmark: the protocol is real
(HTTP/1.1 keep-alive on 127.0.0.1, `POST /v1/chat/completions`, JSON in and out), only the model is not.

    with StubServer(answer=toward_goal, api_key="sk-test") as stub:
        cot.run(cfg, samples, out, endpoint=stub.url)
        assert not stub.problems

Each request is checked as a real server would (Authorization header when `api_key` is set, one user
message holding the text then `images` JPEGs as base64 data URLs); a bad one gets a 401/400 and is listed
in `problems`. Replies come first from `script` (a queue of `Reply`: 429 then success, 500s, malformed
bodies, slow answers), then from `answer(body)`. `down = True` makes every request a 503 (or, with
`down_mode = "close"`, a connection closed without an answer).
"""

from __future__ import annotations

import base64
import hashlib
import json
import re
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

from socnav_data.cog.cot import PROMPT_SLOTS, action_of_displacement, from_template_xy

SCENE = re.compile(r"Scene information \(metres\): (\[\[.*\]\])")


@dataclass
class Reply:
    """One prepared reply: a chat completion with `content`, or `status` with a raw `body`."""

    content: str | None = None
    status: int = 200
    body: bytes | None = None
    headers: dict[str, str] = field(default_factory=dict)
    delay_s: float = 0.0
    finish_reason: str = "stop"


def answer_text(decision: str, cot: str = "The sidewalk ahead is clear; the goal lies that way.") -> str:
    """A well-formed answer."""
    return f"[CoT]{cot}[\\CoT][Decision]{decision}[\\Decision]"


def prompt_text(body: dict[str, Any]) -> str:
    return body["messages"][0]["content"][0]["text"]


def bucket(body: dict[str, Any], n: int) -> int:
    """A request's deterministic bucket in 0..n-1 (by its prompt text and images)."""
    h = hashlib.sha256(json.dumps(body["messages"], sort_keys=True).encode()).digest()
    return int.from_bytes(h[:4], "big") % n


def toward_goal(body: dict[str, Any]) -> Reply:
    """A model that always heads for the goal: the decision from the goal's direction in the prompt."""
    coords = json.loads(SCENE.search(prompt_text(body)).group(1))
    dx, dy = from_template_xy(coords[-1])
    return Reply(answer_text(action_of_displacement(float(dx), float(dy))))


class StubServer:
    """The server, on 127.0.0.1 at a free port, in a background thread (a context manager)."""

    def __init__(self, answer: Callable[[dict[str, Any]], Reply | str] = toward_goal, *, api_key: str | None = None,
                 model: str | None = None, images: int = len(PROMPT_SLOTS)) -> None:
        self.answer, self.api_key, self.model, self.images = answer, api_key, model, images
        self.script: deque[Reply] = deque()
        self.down = False
        self.down_mode = "503"
        self.requests: list[dict[str, Any]] = []  # {"path", "headers", "bytes"} of every request
        self.problems: list[str] = []
        self.in_flight = self.max_in_flight = 0
        self._lock = threading.Lock()
        self._server = ThreadingHTTPServer(("127.0.0.1", 0), self._handler())
        self._server.daemon_threads = True
        self._thread = threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.02},
                                        name="openai-stub", daemon=True)

    @property
    def port(self) -> int:
        return self._server.server_address[1]

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/v1"

    @property
    def chat_requests(self) -> int:
        with self._lock:
            return sum(1 for r in self.requests if r["path"].endswith("/chat/completions"))

    def __enter__(self) -> StubServer:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._server.shutdown()
        self._server.server_close()

    def _check(self, headers: dict[str, str], raw: bytes) -> tuple[int, str] | dict[str, Any]:
        """The request body, or (status, message) for a request a real server would refuse."""
        if self.api_key is not None and headers.get("authorization") != f"Bearer {self.api_key}":
            return 401, "Incorrect API key provided"
        try:
            body = json.loads(raw)
            content = body["messages"][0]["content"]
            assert isinstance(body["model"], str) and body["model"], "model missing"
            assert self.model is None or body["model"] == self.model, f"model '{body['model']}' not served"
            assert len(body["messages"]) == 1 and body["messages"][0]["role"] == "user", "one user message expected"
            assert content[0]["type"] == "text" and content[0]["text"], "text part first"
            urls = [c["image_url"]["url"] for c in content[1:] if c["type"] == "image_url"]
            assert len(urls) == len(content) - 1 == self.images, \
                f"{len(content) - 1} parts after the text, {self.images} images expected"
            for u in urls:
                assert u.startswith("data:image/jpeg;base64,"), "image not a JPEG data URL"
                assert base64.b64decode(u.split(",", 1)[1], validate=True)[:2] == b"\xff\xd8", "data URL not a JPEG"
            assert isinstance(body.get("temperature"), int | float) and isinstance(body.get("max_tokens"), int)
        except (ValueError, KeyError, IndexError, TypeError, AssertionError) as exc:
            return 400, f"bad request: {exc}"
        return body

    def _reply(self, body: dict[str, Any]) -> Reply:
        with self._lock:
            scripted = self.script.popleft() if self.script else None
        if scripted is not None:
            return scripted
        got = self.answer(body)
        return Reply(got) if isinstance(got, str) else got

    def _handler(self) -> type[BaseHTTPRequestHandler]:
        stub = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"
            disable_nagle_algorithm = True  # headers and body are two writes: no 40 ms delayed-ACK stall

            def log_message(self, *args: Any) -> None:  # quiet
                pass

            def _send(self, status: int, payload: bytes, headers: dict[str, str] | None = None) -> None:
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(payload)))
                for k, v in (headers or {}).items():
                    self.send_header(k, v)
                self.end_headers()
                self.wfile.write(payload)

            def _error(self, status: int, message: str, headers: dict[str, str] | None = None) -> None:
                self._send(status, json.dumps({"error": {"message": message, "type": "invalid_request_error"}}).encode(),
                           headers)

            def do_GET(self) -> None:  # noqa: N802
                if self.path.rstrip("/") == "/v1/models":
                    self._send(200, json.dumps({"object": "list", "data": [{"id": stub.model or "stub"}]}).encode())
                else:
                    self._error(404, "not found")

            def do_POST(self) -> None:  # noqa: N802
                raw = self.rfile.read(int(self.headers.get("Content-Length", 0)))
                headers = {k.lower(): v for k, v in self.headers.items()}
                with stub._lock:
                    stub.requests.append({"path": self.path, "headers": headers, "bytes": len(raw)})
                    stub.in_flight += 1
                    stub.max_in_flight = max(stub.max_in_flight, stub.in_flight)
                try:
                    self._post(raw, headers)
                finally:
                    with stub._lock:
                        stub.in_flight -= 1

            def _post(self, raw: bytes, headers: dict[str, str]) -> None:
                if self.path != "/v1/chat/completions":
                    return self._error(404, f"no route {self.path}")
                if stub.down:
                    if stub.down_mode == "close":
                        self.close_connection = True
                        self.connection.shutdown(2)
                        return None
                    return self._error(503, "server is down")
                checked = stub._check(headers, raw)
                if isinstance(checked, tuple):
                    with stub._lock:
                        stub.problems.append(checked[1])
                    return self._error(*checked)
                reply = stub._reply(checked)
                if reply.delay_s:
                    time.sleep(reply.delay_s)
                if reply.body is not None or reply.status != 200:
                    return self._send(reply.status, reply.body if reply.body is not None else b"{}", reply.headers)
                doc = {"id": "chatcmpl-stub", "object": "chat.completion", "created": 0, "model": checked["model"],
                       "choices": [{"index": 0, "message": {"role": "assistant", "content": reply.content},
                                    "finish_reason": reply.finish_reason}],
                       "usage": {"prompt_tokens": 1000, "completion_tokens": 50, "total_tokens": 1050}}
                return self._send(200, json.dumps(doc).encode(), reply.headers)

        return Handler
