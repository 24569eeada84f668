"""A misbehaving protocol-1 server for the remote client's tests: each mode
breaks one rule (another protocol, malformed msgpack, a wrong schema, NaN
coordinates, an oversized frame, silence, an error, a dropped connection)."""
from __future__ import annotations

import asyncio
import threading
from http import HTTPStatus

import msgpack
import numpy as np
from websockets.asyncio.server import serve

from policies.remote.protocol import pack, unpack

REQ = {"rgb": True, "depth": False, "road": False, "resolution": None, "ground_truth": False}
GOOD = {"exist_prob": 0.9, "polygons": [np.array([[10.0, 10.0], [50.0, 10.0], [50.0, 40.0]])],
        "class_probs": [0.1, 0.8, 0.1]}


class BackgroundServer:
    """A websockets server on 127.0.0.1 in a daemon thread: a subclass's `_main`
    sets `self.port` and `self._ready` once it listens."""

    def _start(self) -> None:
        self.port = None
        self._ready = threading.Event()
        threading.Thread(target=lambda: asyncio.run(self._main()), daemon=True).start()
        assert self._ready.wait(10)

    async def _main(self):
        raise NotImplementedError

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}"


class FakeServer(BackgroundServer):
    def __init__(self, mode: str = "ok"):
        self.mode = mode
        self.infers = 0
        self.resets = 0
        self._loop = None
        self._stop = None
        self._start()

    async def _main(self):
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()

        def health(connection, request):
            if request.path == "/healthz":
                return connection.respond(HTTPStatus.SERVICE_UNAVAILABLE if self.mode == "unhealthy" else
                                          HTTPStatus.OK, "x\n")
            return None
        async with serve(self._handler, "127.0.0.1", 0, process_request=health, compression=None,
                         max_size=2**26) as srv:
            self.port = srv.sockets[0].getsockname()[1]
            self._ready.set()
            await self._stop.wait()

    async def _handler(self, ws):
        m = self.mode
        if m == "garbage_handshake":
            await ws.send(b"\xc1\xc1")
            await asyncio.sleep(1)
            return
        await ws.send(pack({"type": "metadata", "protocol": 2 if m == "protocol2" else 1, "policy": "fake",
                            "requirements": REQ, "batch": 4}))
        async for frame in ws:
            msg = unpack(frame)
            if msg["type"] == "reset":
                self.resets += 1
                continue
            self.infers += 1
            mid = msg["id"]
            if m == "silent":
                continue
            if m == "drop_once" and self.infers == 1:
                await ws.close()
                return
            if m == "malformed":
                await ws.send(b"\xc1")
            elif m == "schema":
                await ws.send(pack({"type": "prediction", "id": mid, "prediction": {"exist_prob": "high"}}))
            elif m == "nan":
                bad = dict(GOOD, polygons=[np.array([[np.nan, 1.0], [2.0, 3.0], [4.0, 5.0]])])
                await ws.send(pack({"type": "prediction", "id": mid, "prediction": bad}))
            elif m == "oversized":
                await ws.send(pack({"type": "prediction", "id": mid,
                                    "prediction": dict(GOOD, mask=np.zeros((1500, 1500), bool))}))
            elif m == "error":
                await ws.send(pack({"type": "error", "id": mid, "message": "CUDA out of memory"}))
            elif m == "stale_then_ok":
                await ws.send(pack({"type": "prediction", "id": mid - 1000, "prediction": dict(GOOD, exist_prob=0.0)}))
                await ws.send(pack({"type": "prediction", "id": mid, "prediction": GOOD}))
            else:
                await ws.send(msgpack.packb({"type": "prediction", "id": mid, "prediction": GOOD,
                                             "server_timing": {"infer_ms": 1.5}},
                                            default=lambda o: {"__ndarray__": True, "data": o.tobytes(),
                                                               "dtype": o.dtype.str, "shape": list(o.shape)}))

    def stop(self):
        if self._loop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
