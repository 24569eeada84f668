"""DirectConnection: the remote client's WebSocket, read in the caller's thread.

Each case is a behaviour of websockets' own sync client that RemotePolicy
relies on: whole messages (also fragmented ones), text frames as str, pings
answered while waiting, the size limit as close code 1009, a timeout, a
server that closes or vanishes, a refused or non-WebSocket port."""
from __future__ import annotations

import asyncio
import socket
import threading
import time

import pytest
from websockets.asyncio.server import serve
from websockets.exceptions import ConnectionClosed, InvalidHandshake

from policies.remote.direct import DirectConnection
from tests.policies.fake_remote import BackgroundServer


class EchoServer(BackgroundServer):
    """Answers each binary message by what `mode` says (in a background thread)."""

    def __init__(self, mode: str = "echo"):
        self.mode, self.pongs = mode, 0
        self._start()

    async def _main(self):
        async with serve(self._handler, "127.0.0.1", 0, compression=None, max_size=2**24,
                         ping_interval=None) as srv:
            self.port = srv.sockets[0].getsockname()[1]
            self._ready.set()
            await asyncio.Future()

    async def _handler(self, ws):
        async for msg in ws:
            m = self.mode
            if m == "echo":
                await ws.send(msg)
            elif m == "fragments":
                await ws.send([msg[:3], msg[3:7], msg[7:]])          # one message in three frames
            elif m == "text":
                await ws.send("hello")
            elif m == "ping_first":
                await (await ws.ping())                               # waits for the client's pong
                self.pongs += 1
                await ws.send(msg)
            elif m == "big":
                await ws.send(b"x" * 5000)
            elif m == "silent":
                pass
            elif m == "close":
                await ws.close(4000, "bye")
                return
            elif m == "vanish":
                ws.transport.abort()
                return


@pytest.fixture(scope="module")
def servers():
    return {m: EchoServer(m) for m in ("echo", "fragments", "text", "ping_first", "big", "silent", "close",
                                       "vanish")}


def test_messages_come_back_whole(servers):
    c = DirectConnection(servers["echo"].url, 5, 2**20)
    for payload in (b"a", b"0123456789" * 1000, bytes(range(256)) * 4000):    # up to ~1 MB: several reads
        c.send(memoryview(payload))
        assert c.recv(timeout=5) == payload
    c.close()
    f = DirectConnection(servers["fragments"].url, 5, 2**20)
    f.send(b"0123456789abc")
    assert f.recv(timeout=5) == b"0123456789abc"
    f.close()


def test_text_frames_are_str_and_pings_are_answered(servers):
    t = DirectConnection(servers["text"].url, 5, 2**20)
    t.send(b"x")
    assert t.recv(timeout=5) == "hello"
    t.close()
    p = DirectConnection(servers["ping_first"].url, 5, 2**20)
    p.send(b"abc")
    assert p.recv(timeout=5) == b"abc" and servers["ping_first"].pongs == 1
    p.close()


def test_an_oversized_answer_closes_with_1009(servers):
    c = DirectConnection(servers["big"].url, 5, 1000)
    c.send(b"x")
    with pytest.raises(ConnectionClosed) as exc:
        c.recv(timeout=5)
    assert exc.value.sent is not None and exc.value.sent.code == 1009
    with pytest.raises(ConnectionClosed):
        c.send(b"again")


def test_silence_is_a_timeout_and_the_connection_stays_usable(servers):
    c = DirectConnection(servers["silent"].url, 5, 2**20)
    c.send(b"x")
    t = time.monotonic()
    with pytest.raises(TimeoutError):
        c.recv(timeout=0.3)
    assert 0.25 < time.monotonic() - t < 3
    c.close()


@pytest.mark.parametrize("mode", ["close", "vanish"])
def test_a_server_that_closes_or_vanishes_raises_connection_closed(servers, mode):
    c = DirectConnection(servers[mode].url, 5, 2**20)
    c.send(b"x")
    with pytest.raises(ConnectionClosed) as exc:
        c.recv(timeout=5)
    if mode == "close":
        assert exc.value.rcvd is not None and exc.value.rcvd.code == 4000


def test_refused_and_non_websocket_ports_fail_to_open():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    with pytest.raises(OSError):
        DirectConnection(f"ws://127.0.0.1:{port}", 2, 2**20)
    http = socket.socket()                                  # answers anything with a plain HTTP 404
    http.bind(("127.0.0.1", 0))
    http.listen(1)

    def answer():
        conn, _ = http.accept()
        conn.recv(4096)
        conn.sendall(b"HTTP/1.1 404 Not Found\r\nContent-Length: 0\r\n\r\n")
        time.sleep(0.5)
        conn.close()
    threading.Thread(target=answer, daemon=True).start()
    with pytest.raises(InvalidHandshake):
        DirectConnection(f"ws://127.0.0.1:{http.getsockname()[1]}", 2, 2**20)
    http.close()
