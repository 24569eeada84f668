"""A small HTTP client for OpenAI-compatible servers (stdlib urllib, no extra
dependency).

- `chat(payload)` POSTs {base_url}/chat/completions and returns the decoded
  JSON body. HTTP 408/429/5xx, timeouts and connection errors (refused, reset,
  dropped mid-answer) are retried `retries` times with exponential backoff
  (backoff_s * 2**k, capped at backoff_max_s; a numeric Retry-After header is
  honoured up to the same cap). Other 4xx answers are not retried. When every
  attempt fails a `TransportError` is raised with a short `status`
  ("http_429", "http_500", "timeout", "connection_error", ...), a one-line
  `message` and the server's body text (truncated) as `body`.
- `list_models()` GETs {base_url}/models once (no retries: the health check
  must fail fast) and returns the model ids.

The API key is sent as `Authorization: Bearer ...` and never appears in a
message, a body excerpt or the client's repr (it is redacted if a server
echoes it). Loopback URLs bypass any proxy from the environment.
"""
from __future__ import annotations

import http.client
import ipaddress
import json
import socket
import time
import urllib.error
import urllib.parse
import urllib.request
from dataclasses import dataclass
from typing import Callable

RETRY_HTTP = frozenset({408, 429})
BODY_EXCERPT = 2000


class TransportError(Exception):
    """The request failed (after all retries). `str(exc)` is one line."""

    def __init__(self, status: str, message: str, attempts: int = 1, body: str = ""):
        self.status = status
        self.message = message
        self.attempts = attempts
        self.body = body
        super().__init__(message)


@dataclass
class ChatResponse:
    body: object            # decoded JSON (normally a dict), or None if the body was not JSON
    text: str               # the body as text (truncated), for the record
    attempts: int
    latency_ms: float       # wall time of the whole call, retries and waits included


def _one_line(text: str, limit: int = 300) -> str:
    s = " ".join(str(text).split())
    return s if len(s) <= limit else s[:limit - 3] + "..."


def _is_loopback(url: str) -> bool:
    host = urllib.parse.urlsplit(url).hostname or ""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class _Failure(Exception):
    def __init__(self, status: str, message: str, retryable: bool, body: str = "", retry_after: float | None = None):
        self.status, self.message, self.retryable = status, message, retryable
        self.body, self.retry_after = body, retry_after
        super().__init__(message)


class ChatClient:
    def __init__(self, base_url: str, api_key: str | None = None, timeout_s: float = 60.0, retries: int = 3,
                 backoff_s: float = 1.0, backoff_max_s: float = 30.0, api_key_env: str = "OPENAI_API_KEY",
                 sleep: Callable[[float], None] = time.sleep):
        self.base_url = base_url.rstrip("/")
        self._key = api_key or None
        self.timeout_s = float(timeout_s)
        self.retries = int(retries)
        self.backoff_s = float(backoff_s)
        self.backoff_max_s = float(backoff_max_s)
        self.api_key_env = api_key_env
        self._sleep = sleep
        handler = urllib.request.ProxyHandler({} if _is_loopback(self.base_url) else None)
        self._opener = urllib.request.build_opener(handler)

    def __repr__(self) -> str:
        return f"ChatClient({self.base_url!r}, key={'set' if self._key else 'unset'})"

    # -- helpers -------------------------------------------------------------------------------------------
    def redact(self, text: str) -> str:
        if self._key and text:
            text = text.replace(self._key, "***")
        return text

    def _headers(self) -> dict:
        h = {"Content-Type": "application/json", "Accept": "application/json", "User-Agent": "sim-eval-mllm/0.1"}
        if self._key:
            h["Authorization"] = f"Bearer {self._key}"
        return h

    def backoff(self, k: int, retry_after: float | None = None) -> float:
        """Seconds to wait before retry number k+1 (k = 0 for the first retry)."""
        d = min(self.backoff_max_s, self.backoff_s * (2 ** k))
        if retry_after is not None and retry_after > d:
            d = min(self.backoff_max_s, retry_after)
        return d

    def _once(self, method: str, url: str, data: bytes | None, timeout: float) -> tuple[int, bytes]:
        req = urllib.request.Request(url, data=data, method=method, headers=self._headers())
        try:
            with self._opener.open(req, timeout=timeout) as resp:
                return resp.status, resp.read()
        except urllib.error.HTTPError as exc:
            try:
                body = exc.read()
            except Exception:  # noqa: BLE001 - a body we cannot read is just empty
                body = b""
            text = self.redact(body[:BODY_EXCERPT].decode("utf-8", "replace"))
            ra = None
            try:
                ra = float(exc.headers.get("Retry-After")) if exc.headers and exc.headers.get("Retry-After") else None
            except (TypeError, ValueError):
                ra = None
            hint = f" (is ${self.api_key_env} set and valid?)" if exc.code in (401, 403) else ""
            retry = exc.code in RETRY_HTTP or 500 <= exc.code <= 599
            detail = _one_line(text, 200) or exc.reason
            raise _Failure(f"http_{exc.code}", f"HTTP {exc.code} from {url}{hint}: {detail}", retry, text, ra) from None
        except (TimeoutError, socket.timeout):
            raise _Failure("timeout", f"no answer from {url} within {timeout:g} s", True) from None
        except urllib.error.URLError as exc:
            reason = exc.reason
            if isinstance(reason, (TimeoutError, socket.timeout)):
                raise _Failure("timeout", f"no answer from {url} within {timeout:g} s", True) from None
            raise _Failure("connection_error", f"cannot reach {url}: {_one_line(self.redact(str(reason)), 200)}",
                           True) from None
        except (http.client.HTTPException, ConnectionError, OSError) as exc:
            raise _Failure("connection_error",
                           f"connection to {url} failed: {type(exc).__name__}: {_one_line(self.redact(str(exc)), 200)}",
                           True) from None

    # -- API -----------------------------------------------------------------------------------------------
    def chat(self, payload: dict) -> ChatResponse:
        url = self.base_url + "/chat/completions"
        data = json.dumps(payload).encode("utf-8")
        t0 = time.perf_counter()
        attempt = 0
        while True:
            attempt += 1
            try:
                code, raw = self._once("POST", url, data, self.timeout_s)
            except _Failure as f:
                if f.retryable and attempt <= self.retries:
                    self._sleep(self.backoff(attempt - 1, f.retry_after))
                    continue
                raise TransportError(f.status, f"{f.message} (after {attempt} attempt{'s' * (attempt > 1)})",
                                     attempt, f.body) from None
            text = self.redact(raw.decode("utf-8", "replace"))
            try:
                body = json.loads(text)
            except ValueError:
                body = None
            return ChatResponse(body, text[:BODY_EXCERPT * 10], attempt, (time.perf_counter() - t0) * 1000)

    def list_models(self, timeout: float | None = None) -> list[str]:
        url = self.base_url + "/models"
        try:
            _, raw = self._once("GET", url, None, self.timeout_s if timeout is None else timeout)
        except _Failure as f:
            raise TransportError(f.status, f.message, 1, f.body) from None
        try:
            body = json.loads(raw.decode("utf-8", "replace"))
            data = body["data"] if isinstance(body, dict) else body
            return [str(m["id"]) if isinstance(m, dict) else str(m) for m in data]
        except (ValueError, KeyError, TypeError):
            raise TransportError("bad_response", f"GET {url} did not return a model list "
                                 f"(expected {{\"data\": [{{\"id\": ...}}]}})", 1,
                                 self.redact(raw[:BODY_EXCERPT].decode("utf-8", "replace"))) from None
