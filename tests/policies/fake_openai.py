"""A scripted fake OpenAI-compatible server on 127.0.0.1 (tests only).

    with FakeOpenAI(models=["fake"]) as srv:
        srv.script([reply(content='{"has_target": false, "bbox": null}'), status(429), ...])
        srv.base_url  # http://127.0.0.1:<port>/v1

POST /v1/chat/completions consumes the next scripted action (then `default`);
an action is a dict: {"status": int, "body": str|dict, "headers": {...},
"delay": seconds before answering, "drop": True (close without answering),
"stop": True (drop, then shut the whole server down)}. GET /v1/models lists
`models`. Every request is recorded in `requests` (path, headers, json);
`max_in_flight` is the most chat requests handled at once.
Delays wait on an event that `stop()` sets, so shutdown never hangs.
"""
from __future__ import annotations

import json
import socket
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer


def completion(content, finish_reason="stop") -> dict:
    return {"id": "chatcmpl-fake", "object": "chat.completion", "model": "fake",
            "choices": [{"index": 0, "message": {"role": "assistant", "content": content},
                         "finish_reason": finish_reason}],
            "usage": {"prompt_tokens": 1, "completion_tokens": 1, "total_tokens": 2}}


def reply(content=None, **kw) -> dict:
    """A 200 chat completion whose message content is `content`."""
    return {"status": 200, "body": completion(content), **kw}


def status(code: int, body="", **kw) -> dict:
    return {"status": code, "body": body or {"error": {"message": f"fake error {code}"}}, **kw}


class FakeOpenAI:
    def __init__(self, models=("fake",), default: dict | None = None, require_key: str | None = None):
        self.models = list(models)
        self.default = default or reply('{"has_target": false, "bbox": null}')
        self.require_key = require_key
        self.requests: list[dict] = []
        self.in_flight = 0
        self.max_in_flight = 0          # most chat requests being handled at once
        self._script: list[dict] = []
        self._lock = threading.Lock()
        self._stopping = threading.Event()
        self._server: ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None

    # -- control --------------------------------------------------------------------------------------------
    def script(self, actions) -> "FakeOpenAI":
        with self._lock:
            self._script.extend(actions)
        return self

    @property
    def chat_requests(self) -> list[dict]:
        return [r for r in self.requests if r["path"].endswith("/chat/completions")]

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.port}/v1"

    def start(self) -> "FakeOpenAI":
        fake = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, *a):  # quiet
                pass

            def _send(self, code, body, headers=None):
                data = body if isinstance(body, (bytes, str)) else json.dumps(body)
                data = data.encode() if isinstance(data, str) else data
                self.send_response(code)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.send_header("Connection", "close")
                for k, v in (headers or {}).items():
                    self.send_header(k, str(v))
                self.end_headers()
                self.wfile.write(data)
                self.close_connection = True

            def _authorized(self) -> bool:
                if fake.require_key is None:
                    return True
                if self.headers.get("Authorization") == f"Bearer {fake.require_key}":
                    return True
                self._send(401, {"error": {"message": "invalid api key"}})
                return False

            def do_GET(self):
                fake.requests.append({"path": self.path, "headers": dict(self.headers), "json": None})
                if not self._authorized():
                    return
                if self.path.rstrip("/").endswith("/models"):
                    self._send(200, {"object": "list", "data": [{"id": m, "object": "model"} for m in fake.models]})
                else:
                    self._send(404, {"error": {"message": "not found"}})

            def do_POST(self):
                n = int(self.headers.get("Content-Length") or 0)
                raw = self.rfile.read(n)
                try:
                    payload = json.loads(raw)
                except ValueError:
                    payload = None
                fake.requests.append({"path": self.path, "headers": dict(self.headers), "json": payload})
                if not self._authorized():
                    return
                if not self.path.rstrip("/").endswith("/chat/completions"):
                    self._send(404, {"error": {"message": "not found"}})
                    return
                with fake._lock:
                    action = fake._script.pop(0) if fake._script else fake.default
                    fake.in_flight += 1
                    fake.max_in_flight = max(fake.max_in_flight, fake.in_flight)
                try:
                    self._act(action)
                finally:
                    with fake._lock:
                        fake.in_flight -= 1

            def _act(self, action):
                if action.get("delay"):
                    if fake._stopping.wait(action["delay"]):
                        return
                if action.get("drop") or action.get("stop"):
                    if action.get("stop"):      # close the listener first: later requests are refused
                        fake.stop()
                    try:
                        self.connection.shutdown(socket.SHUT_RDWR)
                    except OSError:
                        pass
                    self.close_connection = True
                    return
                try:
                    self._send(action.get("status", 200), action.get("body", ""), action.get("headers"))
                except OSError:   # the client gave up (timeout) and closed
                    pass

        self._server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._server.daemon_threads = True
        self.port = self._server.server_address[1]
        self._thread = threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.05},
                                        daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stopping.set()
        srv, self._server = self._server, None
        if srv is not None:
            srv.shutdown()
            srv.server_close()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()


def free_port() -> int:
    """A port nothing listens on (bound then released)."""
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port
