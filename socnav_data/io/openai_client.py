"""The one adapter for the OpenAI-compatible chat-completions protocol (what vLLM, SGLang, TGI, llama.cpp's
server and Ollama serve): `POST {base}/chat/completions`, images as base64 `data:` URLs.

    client = ChatClient("http://127.0.0.1:8000/v1", api_key=os.environ.get("OPENAI_API_KEY"))
    answer = client.complete(chat_body("Qwen/Qwen2.5-VL-72B-Instruct", prompt, jpegs))

Standard library only (`http.client`): one keep-alive connection per calling thread, a timeout on every
socket operation (connect, send, each read), retries with exponential backoff and seeded jitter on
connection failures, timeouts, 408/409/425/429 and 5xx, honouring `Retry-After` (seconds or an HTTP
date, capped). Other 4xx answers and 200 answers that are not a chat completion fail at once. The API key
travels only in the `Authorization` header: it is never logged, never put in an error message, and a
`repr` of the client does not show it.
"""

from __future__ import annotations

import base64
import email.utils
import hashlib
import http.client
import json
import logging
import os
import random
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any
from urllib.parse import urlsplit, urlunsplit

from ..errors import ConfigError, SocnavError

log = logging.getLogger(__name__)

RETRY_STATUS = frozenset({408, 409, 425, 429, 500, 502, 503, 504})
MAX_ERROR_TEXT = 300  # characters of a server's error body kept in a message


class EndpointError(SocnavError):
    """A chat-completions request failed (after its retries). `kind` names the last failure for counting:
    `unreachable`, `timeout`, `http_<status>` or `bad_response`."""

    code = "endpoint_error"
    kind = "error"
    retryable = False


class EndpointUnreachableError(EndpointError):
    """No connection: refused, reset, name not resolved, closed before answering."""

    code = "endpoint_unreachable"
    kind = "unreachable"
    retryable = True


class EndpointTimeoutError(EndpointError):
    """The server took longer than the timeout to accept, or to send the next bytes of its answer."""

    code = "endpoint_timeout"
    kind = "timeout"
    retryable = True


class EndpointHTTPError(EndpointError):
    """The server answered with an HTTP error status (`status`); 408/409/425/429/5xx are retried."""

    code = "endpoint_http_error"

    def __init__(self, path, field, reason, hint=None, status: int = 0, retry_after_s: float | None = None) -> None:  # noqa: D107
        self.status, self.retry_after_s = status, retry_after_s
        self.kind = f"http_{status}"
        self.retryable = status in RETRY_STATUS
        super().__init__(path, field, reason, hint)

    def __reduce__(self):
        return (_http_error, (self.path, self.field, self.reason, self.hint, self.status, self.retry_after_s))


def _http_error(path, field, reason, hint, status, retry_after_s) -> EndpointHTTPError:
    return EndpointHTTPError(path, field, reason, hint, status=status, retry_after_s=retry_after_s)


class BadResponseError(EndpointError):
    """A 200 answer that is not a chat completion (not JSON, no `choices[0].message.content`)."""

    code = "bad_response"
    kind = "bad_response"


class EndpointDownError(EndpointError):
    """Every request of a run failed: the message counts the failures by kind and says what to check."""

    code = "endpoint_down"
    kind = "down"


@dataclass(frozen=True)
class ClientOptions:
    """How requests are sent; none of it changes an answer, so none of it is in a stage's config hash.

    `retries` is the number of re-sends after the first attempt; the k-th retry waits
    `min(backoff_max_s, backoff_s * 2**k)` times a jitter in [0.5, 1) drawn from a generator seeded by
    (`seed`, the request's key, k), unless the server's `Retry-After` says how long (capped at
    `retry_after_max_s`).
    """

    timeout_s: float = 120.0
    retries: int = 4
    backoff_s: float = 1.0
    backoff_max_s: float = 30.0
    retry_after_max_s: float = 120.0
    concurrency: int = 4
    api_key_env: str = "OPENAI_API_KEY"
    seed: int = 0
    max_consecutive_failures: int = 16  # a stage stops sending after this many failed requests in a row

    def __post_init__(self) -> None:
        problems = [(name, why) for ok, name, why in (
            (self.timeout_s > 0, "timeout_s", "must be > 0"),
            (self.retries >= 0, "retries", "must be >= 0"),
            (self.backoff_s >= 0 and self.backoff_max_s >= 0, "backoff_s/backoff_max_s", "must be >= 0"),
            (self.retry_after_max_s >= 0, "retry_after_max_s", "must be >= 0"),
            (self.concurrency >= 1, "concurrency", "must be >= 1"),
            (self.max_consecutive_failures >= 1, "max_consecutive_failures", "must be >= 1"),
            (bool(self.api_key_env), "api_key_env", "must name an environment variable"),
        ) if not ok]
        if problems:
            raise ConfigError(None, ", ".join(n for n, _ in problems), "; ".join(f"{n} {w}" for n, w in problems))


@dataclass(frozen=True)
class Completion:
    """One answer: the message text, why the server stopped (`stop`, `length`, ...), the model it names,
    its token usage (as sent) and how many attempts it took."""

    content: str
    finish_reason: str | None
    model: str | None
    usage: dict[str, Any]
    attempts: int


class DataURL(str):
    """A base64 `data:` URL made here: only JSON-safe characters, so `encode_body` splices it unscanned."""

    __slots__ = ()


def image_data_url(jpeg: bytes) -> DataURL:
    """A JPEG as a `data:image/jpeg;base64,...` URL (the protocol's inline image)."""
    return DataURL("data:image/jpeg;base64," + base64.b64encode(jpeg).decode("ascii"))


def chat_body(model: str, text: str, jpegs: Sequence[bytes], *, temperature: float = 0.0, max_tokens: int = 1024,
              seed: int | None = None) -> dict[str, Any]:
    """The request body: one user message, the text first, then each image in order."""
    content: list[dict[str, Any]] = [{"type": "text", "text": text}]
    content += [{"type": "image_url", "image_url": {"url": image_data_url(j)}} for j in jpegs]
    body: dict[str, Any] = {"model": model, "messages": [{"role": "user", "content": content}],
                            "temperature": temperature, "max_tokens": max_tokens}
    if seed is not None:
        body["seed"] = seed
    return body


def encode_body(body: dict[str, Any]) -> bytes:
    """The request body as compact JSON bytes, as `json.dumps` writes it. Inline images made by
    `image_data_url` (base64: nothing in them for JSON to escape) are spliced in as they are rather than
    scanned by the JSON encoder, which is most of the cost of encoding a request."""
    token = "\x00img:" + os.urandom(8).hex() + ":"
    urls: list[str] = []
    messages = []
    for msg in body.get("messages", []):
        content = msg.get("content")
        if isinstance(content, list):
            parts = []
            for part in content:
                url = part.get("image_url", {}).get("url") if isinstance(part, dict) else None
                if isinstance(url, DataURL):
                    part = {**part, "image_url": {**part["image_url"], "url": f"{token}{len(urls)}"}}
                    urls.append(url)
                parts.append(part)
            msg = {**msg, "content": parts}
        messages.append(msg)
    data = json.dumps({**body, "messages": messages} if urls else body, separators=(",", ":"))
    if not urls:
        return data.encode()
    marker = json.dumps(token)[1:-1]  # the token as the encoder wrote it
    pieces = data.split(marker)
    out = [pieces[0]]
    for piece in pieces[1:]:
        k, rest = piece.split('"', 1)
        out += [urls[int(k)], '"', rest]
    return "".join(out).encode()


def public_url(url: str) -> str:
    """A URL without user:password (what may be logged or recorded)."""
    parts = urlsplit(url)
    host = parts.hostname or ""
    if ":" in host:  # IPv6
        host = f"[{host}]"
    try:
        port = parts.port
    except ValueError:  # not a number: keep what was written after the host, never the user:password before it
        port = parts.netloc.rpartition("@")[2].rpartition(":")[2]
    netloc = host + (f":{port}" if port else "")
    return urlunsplit((parts.scheme, netloc, parts.path, "", ""))


def retry_after_s(value: str | None, now: float | None = None) -> float | None:
    """A `Retry-After` header as seconds from now (delta-seconds or an HTTP date); None if absent or unreadable."""
    if not value:
        return None
    value = value.strip()
    try:
        return max(0.0, float(value))
    except ValueError:
        pass
    try:
        when = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    return max(0.0, when.timestamp() - (time.time() if now is None else now))


class ChatClient:
    """Chat-completions requests to one endpoint, thread-safe (a connection per thread).

    Args:
        base_url: the API base, e.g. `http://127.0.0.1:8000/v1` (requests go to `{base_url}/chat/completions`).
        api_key: sent as `Authorization: Bearer ...` when given; nowhere else.
        options: timeouts, retries and backoff (`ClientOptions`).
        sleep: the wait between attempts (tests pass a recorder).

    Raises `ConfigError` for a URL that is not http(s)://host[:port]/path.
    """

    def __init__(self, base_url: str, *, api_key: str | None = None, options: ClientOptions | None = None,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        parts = urlsplit(base_url.strip())
        if parts.scheme not in ("http", "https") or not parts.hostname:
            raise ConfigError(None, "endpoint", f"'{public_url(base_url)}' is not an http(s) URL",
                              "give the API base, e.g. http://127.0.0.1:8000/v1")
        try:
            self._port = parts.port or (443 if parts.scheme == "https" else 80)
        except ValueError as exc:
            raise ConfigError(None, "endpoint", f"bad port in '{public_url(base_url)}'",
                              "give the API base, e.g. http://127.0.0.1:8000/v1") from exc
        self.url = public_url(base_url.strip()).rstrip("/")
        self._https, self._host = parts.scheme == "https", parts.hostname
        self._path = (parts.path.rstrip("/") or "") + "/chat/completions"
        self.options = options or ClientOptions()
        self._headers = {"Content-Type": "application/json", "Accept": "application/json"}
        api_key = (api_key or "").strip()  # a key read from a file often ends in a newline
        if api_key and not (api_key.isascii() and api_key.isprintable() and " " not in api_key):
            raise ConfigError(None, "api_key", "the API key holds characters an HTTP header cannot carry (its value "
                              "is not shown)", "check the environment variable holding it")
        if api_key:
            self._headers["Authorization"] = f"Bearer {api_key}"
        self._sleep = sleep
        self._local = threading.local()
        self._lock = threading.Lock()
        self._all: list[http.client.HTTPConnection] = []
        self.attempts = 0  # HTTP requests sent, retries included
        self.failures: Counter[str] = Counter()  # failed attempts by kind (retried or not)

    def __repr__(self) -> str:
        return f"ChatClient({self.url!r})"

    @property
    def endpoint(self) -> str:
        return self.url + "/chat/completions"

    def complete(self, body: dict[str, Any], key: str = "") -> Completion:
        """Send one request (retrying as `ClientOptions` says); the answer, or the last `EndpointError`.

        `key` seeds the backoff jitter (use the cache key: reruns then wait the same).
        """
        data = encode_body(body)
        opts = self.options
        attempt = 0
        while True:
            attempt += 1
            try:
                status, headers, raw = self._post(data)
                if status == 200:
                    return self._completion(raw, attempt)
                raise self._status_error(status, headers, raw)
            except EndpointError as exc:
                with self._lock:
                    self.failures[exc.kind] += 1
                if not exc.retryable or attempt > opts.retries:
                    log.debug("%s: giving up after %d attempt(s): %s", self.endpoint, attempt, exc.kind)
                    raise
                wait = self._backoff(exc, key, attempt - 1)
                log.debug("%s: %s, retry %d/%d in %.2f s", self.endpoint, exc.kind, attempt, opts.retries, wait)
                self._sleep(wait)

    def _backoff(self, exc: EndpointError, key: str, k: int) -> float:
        opts = self.options
        after = getattr(exc, "retry_after_s", None)
        if after is not None:
            return min(after, opts.retry_after_max_s)
        seed = int.from_bytes(hashlib.sha256(f"{opts.seed}:{key}:{k}".encode()).digest()[:8], "big")
        return min(opts.backoff_max_s, opts.backoff_s * 2.0 ** k) * (0.5 + 0.5 * random.Random(seed).random())

    def _connection(self, fresh: bool = False) -> tuple[http.client.HTTPConnection, bool]:
        """This thread's connection (reused: True) or a new one."""
        conn = getattr(self._local, "conn", None)
        if conn is not None and not fresh:
            return conn, True
        if conn is not None:
            conn.close()
        cls = http.client.HTTPSConnection if self._https else http.client.HTTPConnection
        conn = cls(self._host, self._port, timeout=self.options.timeout_s)
        self._local.conn = conn
        with self._lock:
            self._all.append(conn)
        return conn, False

    def _post(self, data: bytes) -> tuple[int, http.client.HTTPMessage, bytes]:
        conn, reused = self._connection()
        with self._lock:
            self.attempts += 1
        try:
            try:
                return self._exchange(conn, data)
            except (http.client.RemoteDisconnected, ConnectionResetError, BrokenPipeError):
                if not reused:
                    raise
                # A kept-alive connection the server closed while idle: resend once on a new one.
                conn, _ = self._connection(fresh=True)
                return self._exchange(conn, data)
        except TimeoutError as exc:  # socket.timeout is TimeoutError
            self._drop()
            raise EndpointTimeoutError(self.endpoint, None, f"no answer within {self.options.timeout_s:g} s",
                                       "a slow model or a long queue: raise --timeout, or lower --concurrency") from exc
        except (OSError, http.client.HTTPException) as exc:
            self._drop()
            why = exc.strerror if isinstance(exc, OSError) and exc.strerror else type(exc).__name__
            if isinstance(exc, socket.gaierror):
                why = f"host '{self._host}' not found"
            raise EndpointUnreachableError(self.endpoint, None, f"cannot reach the server: {why}",
                                           "is the server running and listening there? (vLLM: `vllm serve MODEL`; "
                                           f"GET {self.url}/models answers once it is up)") from exc

    def _exchange(self, conn: http.client.HTTPConnection, data: bytes) -> tuple[int, http.client.HTTPMessage, bytes]:
        conn.request("POST", self._path, body=data, headers=self._headers)
        resp = conn.getresponse()
        raw = resp.read()
        if resp.will_close:
            conn.close()
        return resp.status, resp.headers, raw

    def _drop(self) -> None:
        conn = getattr(self._local, "conn", None)
        if conn is not None:
            conn.close()
            self._local.conn = None

    def _status_error(self, status: int, headers: http.client.HTTPMessage, raw: bytes) -> EndpointHTTPError:
        text = raw[:MAX_ERROR_TEXT * 4].decode("utf-8", "replace")
        try:
            err = json.loads(raw).get("error")
            text = (err.get("message") if isinstance(err, dict) else str(err)) or text
        except (ValueError, AttributeError):
            pass
        text = " ".join(text.split())[:MAX_ERROR_TEXT]
        hint = {401: "check the API key: the environment variable named by --api-key-env",
                403: "check the API key's permissions",
                404: f"check the URL (the API base, often ending in /v1) and the model name (GET {self.url}/models)",
                400: "the server refused the request: does the model take images (a VLM)?",
                413: "the request is too large for the server: fewer or smaller images"}.get(status)
        return EndpointHTTPError(self.endpoint, None, f"HTTP {status}" + (f": {text}" if text else ""), hint,
                                 status=status, retry_after_s=retry_after_s(headers.get("Retry-After")))

    def _completion(self, raw: bytes, attempts: int) -> Completion:
        try:
            doc = json.loads(raw)
            choice = doc["choices"][0]
            content = choice["message"]["content"]
            if content is None:
                content = ""
            if not isinstance(content, str):
                raise TypeError("content is not a string")
        except (ValueError, KeyError, IndexError, TypeError) as exc:
            snippet = " ".join(raw[:200].decode("utf-8", "replace").split())
            raise BadResponseError(self.endpoint, None, f"not a chat completion ({type(exc).__name__}): {snippet!r}",
                                   "is this an OpenAI-compatible server? the URL should be the API base (.../v1)") from exc
        usage = doc.get("usage") if isinstance(doc.get("usage"), dict) else {}
        return Completion(content, choice.get("finish_reason"), doc.get("model"), usage, attempts)

    def close(self) -> None:
        """Close every connection this client opened."""
        with self._lock:
            conns, self._all = self._all, []
        for conn in conns:
            conn.close()

    def __enter__(self) -> ChatClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
