"""A WebSocket client connection that reads the socket in the caller's thread.

websockets' sync client reads every connection in a thread of its own and
hands each message to the caller: two thread wake-ups per answer, and the
two threads contend for the GIL. A lock-step client never receives a message
it did not ask for, so the caller can read the socket itself while it waits
for its answer. websockets' sans-I/O `ClientProtocol` does the handshake and
the framing (masking, fragments, pings, close codes, the size limit); this
class only moves bytes. Its surface is what `RemotePolicy` uses of the sync
client: `send`, `recv(timeout)`, `close`, and the same exceptions
(`OSError` / `TimeoutError` / `InvalidHandshake` / `InvalidURI` when opening,
`ConnectionClosed` with the close frames once the connection is gone).
"""
from __future__ import annotations

import socket
import ssl
import time
from collections import deque

from websockets.client import ClientProtocol
from websockets.frames import Frame, Opcode
from websockets.http11 import Response
from websockets.protocol import State
from websockets.uri import parse_uri

READ_BYTES = 1 << 20          # one recv() call's most (a 1600x900 frame is ~4 MB without shm)


class DirectConnection:
    """An open protocol connection to `url` (ws:// or wss://)."""

    def __init__(self, url: str, open_timeout: float, max_size: int | None, send_timeout: float = 30.0):
        uri = parse_uri(url)                               # InvalidURI
        deadline = time.monotonic() + open_timeout
        sock = socket.create_connection((uri.host, uri.port), timeout=open_timeout)
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            if uri.secure:
                sock = ssl.create_default_context().wrap_socket(sock, server_hostname=uri.host)
            self._sock = sock
            self._send_timeout = float(send_timeout)
            self._protocol = ClientProtocol(uri, max_size=max_size)
            self._messages: deque = deque()                # whole messages read, not yet returned
            self._parts: list[bytes] = []                  # fragments of the message being read
            self._text = False
            self._protocol.send_request(self._protocol.connect())
            self._flush()
            while self._protocol.state is State.CONNECTING and self._protocol.handshake_exc is None:
                self._read(deadline)
            if self._protocol.handshake_exc is not None:
                raise self._protocol.handshake_exc
        except BaseException:
            sock.close()
            raise

    # -- bytes in and out ---------------------------------------------------------------------
    def _flush(self) -> None:
        """Write what the protocol has queued (frames, pongs, a close); an empty chunk is a half-close."""
        for chunk in self._protocol.data_to_send():
            if chunk:
                self._sock.settimeout(self._send_timeout)
                self._sock.sendall(chunk)
            else:
                try:
                    self._sock.shutdown(socket.SHUT_WR)
                except OSError:
                    pass

    def _read(self, deadline: float) -> None:
        """One socket read into the protocol; whole messages go to the queue. TimeoutError past `deadline`."""
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError("timed out")
        self._sock.settimeout(left)
        try:
            data = self._sock.recv(READ_BYTES)
        except ConnectionResetError:
            data = b""
        if data:
            self._protocol.receive_data(data)
        else:
            self._protocol.receive_eof()
        self._flush()
        for event in self._protocol.events_received():
            if isinstance(event, Response):
                continue
            if isinstance(event, Frame) and event.opcode in (Opcode.TEXT, Opcode.BINARY, Opcode.CONT):
                if event.opcode is not Opcode.CONT:
                    self._parts, self._text = [], event.opcode is Opcode.TEXT
                self._parts.append(event.data)
                if event.fin:
                    data = b"".join(self._parts)
                    self._messages.append(data.decode("utf-8", "replace") if self._text else data)
                    self._parts = []
        if self._protocol.close_expected() or self._protocol.state is State.CLOSED:
            self._closed_socket()

    def _closed_socket(self) -> None:
        """The protocol is done with the connection (a close was exchanged, failed or the peer vanished)."""
        if self._protocol.state is not State.CLOSED:
            self._protocol.receive_eof()                   # the close handshake will not complete: end it here
            self._protocol.data_to_send()
        self._sock.close()

    def _gone(self):
        """The ConnectionClosed that says how it ended (only once the protocol is CLOSED)."""
        if self._protocol.state is not State.CLOSED:
            self._closed_socket()
        return self._protocol.close_exc

    # -- what RemotePolicy uses -----------------------------------------------------------------
    def send(self, data) -> None:
        """Send one binary message (bytes or a buffer)."""
        if self._protocol.state is not State.OPEN:
            raise self._gone()
        self._protocol.send_binary(data)
        self._flush()

    def recv(self, timeout: float | None = None):
        """The next message (bytes, or str for a text frame); TimeoutError after `timeout` seconds."""
        deadline = time.monotonic() + (1e9 if timeout is None else float(timeout))
        while not self._messages:
            if self._protocol.state is State.CLOSED or self._sock.fileno() < 0:
                raise self._gone()
            self._read(deadline)
        return self._messages.popleft()

    def close(self) -> None:
        """Best effort: say goodbye and drop the socket (never waits for the peer's close)."""
        try:
            if self._protocol.state is State.OPEN:
                self._protocol.send_close()
                self._flush()
        except OSError:
            pass
        finally:
            self._sock.close()
