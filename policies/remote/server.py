"""`serve_policy`: serve any Policy over protocol 1 (WebSocket + msgpack).

One policy per server process. Calls that arrive together (from several
clients, e.g. local or Ray simulation workers) are batched: the batcher
waits up to `max_wait_ms` after the first call for up to `max_batch` calls
and answers them with one `predict_batch`, so many workers share one model
(one GPU in a user's setup). The model runs in the event loop's own thread
(the caller's thread with `serve_forever`): an answer is computed and sent
without a hand-off between threads, which in lock-step is the whole cost of a
call beyond the model. While a batch computes, the server reads nothing: other
clients' frames and health checks wait in their sockets for the batch, and
the next batch takes every call that came in meanwhile. An error in one call is answered as an `error`
message and the server keeps serving. `GET /healthz` answers 200 once the
policy is loaded. Policies that read ground truth cannot be served: the
protocol never sends it. Clients on the same host may send the arrays
through shared memory (extension `shm`, offered unless `shm=False`).
"""
from __future__ import annotations

import asyncio
import sys
import threading
import time
from dataclasses import dataclass
from http import HTTPStatus

from websockets.asyncio.server import serve
from websockets.exceptions import ConnectionClosed

from policies.base import Policy
from policies.errors import PolicyError
from policies.remote import shm
from policies.remote.protocol import (ProtocolError, decode_observation, encode_prediction, metadata, pack,
                                      unpack)


@dataclass(frozen=True)
class ServerConfig:
    host: str = "127.0.0.1"
    port: int = 8765              # 0: any free port
    max_batch: int = 8            # most calls answered by one predict_batch
    max_wait_ms: float = 2.0      # how long the first call of a batch waits for company
    max_frame_mb: float = 64.0    # largest message (and shared-memory segment) accepted from a client
    shm: bool = True              # offer the same-host shared-memory extension (docs/remote-protocol.md)
    threads: int | None = None    # torch CPU threads of the served model (None: torch's default, one per core)

    def __post_init__(self):
        if not 0 <= int(self.port) <= 65535:
            raise PolicyError(f"--port {self.port}: must be 0-65535")
        if not 1 <= int(self.max_batch) <= 1024:
            raise PolicyError(f"--max-batch {self.max_batch}: must be 1-1024")
        if not 0.0 <= float(self.max_wait_ms) <= 10_000.0:
            raise PolicyError(f"--max-wait-ms {self.max_wait_ms}: must be 0-10000")
        if not 0.001 <= float(self.max_frame_mb) <= 4096.0:
            raise PolicyError(f"max_frame_mb {self.max_frame_mb}: must be 0.001-4096")
        if self.threads is not None and not 1 <= int(self.threads) <= 1024:
            raise PolicyError(f"--threads {self.threads}: must be 1-1024")


class PolicyServer:
    """A running server (in a background thread: `start()` / `stop()`), or
    blocking in the caller's thread (`serve_forever()`)."""

    def __init__(self, policy: Policy, cfg: ServerConfig = ServerConfig()):
        if not isinstance(policy, Policy):
            raise PolicyError(f"serve: {type(policy).__name__} is not a sim_eval Policy")
        if policy.requirements.ground_truth:
            raise PolicyError(f"serve: policy {policy.name!r} reads ground truth, which the remote protocol "
                              f"never sends; serve a policy that looks at the frame")
        self.policy, self.cfg = policy, cfg
        _set_torch_threads(cfg.threads)
        self.port: int | None = None
        self.calls = 0
        self.batches = 0
        self.clients = 0
        self.segments_attached = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None

    # -- HTTP health and the protocol ---------------------------------------------------------
    def _process_request(self, connection, request):
        if request.path.split("?")[0] == "/healthz":
            return connection.respond(HTTPStatus.OK, "ok\n")
        return None

    async def _handler(self, ws) -> None:
        offer = {shm.NAME: shm.VERSION} if self.cfg.shm and shm.AVAILABLE else None
        await ws.send(pack(metadata(self.policy.name, self.policy.requirements, self.cfg.max_batch, offer)))
        self.clients += 1
        segment = None                       # this connection's shared-memory segment (extension shm)
        try:
            async for frame in ws:
                try:
                    msg = unpack(frame, segment)
                except ProtocolError as exc:
                    await ws.send(pack({"type": "error", "id": None, "message": str(exc)}))
                    continue
                if msg["type"] == "shm_attach":   # in order: the calls after it refer to the new segment
                    if segment is not None:
                        segment.close()
                    segment, reply = self._attach(ws, msg, offer is not None)
                    await ws.send(pack(reply))
                    continue
                if self.clients == 1:            # a lone client is lock-step: answer before reading on
                    await self._answer(ws, msg)
                else:
                    asyncio.ensure_future(self._answer(ws, msg))   # answers may overlap: ids pair them
        except ConnectionClosed:
            pass
        finally:
            self.clients -= 1
            if segment is not None:
                segment.close()

    def _attach(self, ws, msg: dict, offered: bool):
        """(segment or None, the answer) for a client's shm_attach."""
        mid = msg.get("id") if isinstance(msg.get("id"), int) else None
        try:
            if not offered:
                raise ProtocolError("this server does not offer the shm extension")
            peer = ws.remote_address[0] if ws.remote_address else ""
            if not shm.is_local_address(peer):
                raise ProtocolError(f"shm needs a client on this host (the client is at {peer})")
            segment = shm.ServerSegment(msg, int(self.cfg.max_frame_mb * 2**20))
        except ProtocolError as exc:
            return None, {"type": "error", "id": mid, "message": str(exc)}
        self.segments_attached += 1
        return segment, {"type": "shm_attached", "id": mid}

    async def _answer(self, ws, msg: dict) -> None:
        kind, mid = msg.get("type"), msg.get("id")
        try:
            if kind == "reset":
                await self._run(self.policy.reset)
                return
            if kind not in ("infer", "infer_batch"):
                raise ProtocolError(f"unknown message type {kind!r}; allowed: reset, infer, infer_batch")
            if not isinstance(mid, int):
                raise ProtocolError("a call needs an integer 'id'")
            if kind == "infer":
                obs = [decode_observation(msg.get("obs"))]
            else:
                raw = msg.get("obs")
                if not isinstance(raw, list) or not raw:
                    raise ProtocolError("infer_batch.obs must be a non-empty list")
                obs = [decode_observation(o) for o in raw]
            t = time.perf_counter()
            if self.clients == 1 and self._queue.empty() and len(obs) <= self.cfg.max_batch:   # no one to batch with
                preds = self._predict_many(obs)
            else:
                preds = await asyncio.gather(*(self._queue_call(o) for o in obs))
            timing = {"infer_ms": (time.perf_counter() - t) * 1000 / len(obs)}
            if kind == "infer":
                reply = {"type": "prediction", "id": mid, "prediction": encode_prediction(preds[0]),
                         "server_timing": timing}
            else:
                reply = {"type": "prediction", "id": mid, "predictions": [encode_prediction(p) for p in preds],
                         "server_timing": timing}
        except Exception as exc:  # noqa: BLE001 - one bad call never stops the server
            reply = {"type": "error", "id": mid if isinstance(mid, int) else None,
                     "message": f"{type(exc).__name__}: {exc}"[:1000]}
        try:
            await ws.send(pack(reply))
        except ConnectionClosed:
            pass

    # -- batching -----------------------------------------------------------------------------
    async def _run(self, fn, *args):
        """The model's work, in the loop's thread (it blocks the loop: see the module's docstring)."""
        return fn(*args)

    async def _queue_call(self, obs):
        fut = asyncio.get_running_loop().create_future()
        await self._queue.put((obs, fut))
        return await fut

    async def _batcher(self) -> None:
        while True:
            items = [await self._queue.get()]
            # wait for company only when another client could send some (a lone client is lock-step)
            wait = self.cfg.max_wait_ms / 1000.0 if self.clients > 1 else 0.0
            deadline = time.monotonic() + wait
            while len(items) < self.cfg.max_batch:
                left = deadline - time.monotonic()
                try:
                    items.append(self._queue.get_nowait() if left <= 0 else
                                 await asyncio.wait_for(self._queue.get(), left))
                except (asyncio.QueueEmpty, asyncio.TimeoutError):
                    break
            obs = [o for o, _ in items]
            try:
                preds = await self._run(self._predict_many, obs)
            except Exception as exc:  # noqa: BLE001 - the batch's calls each get the error
                for _, fut in items:
                    if not fut.done():
                        fut.set_exception(exc)
                continue
            for (_, fut), p in zip(items, preds):
                if not fut.done():
                    fut.set_result(p)

    def _predict_many(self, obs):
        preds = self.policy.predict_batch(obs) if len(obs) > 1 else [self.policy.predict(obs[0])]
        if len(preds) != len(obs):
            raise RuntimeError(f"predict_batch returned {len(preds)} answers for {len(obs)} observations")
        self.calls += len(obs)
        self.batches += 1
        return preds

    # -- running --------------------------------------------------------------------------------
    async def _main(self) -> None:
        self._queue: asyncio.Queue = asyncio.Queue()
        self._stop = asyncio.Event()
        batcher = asyncio.ensure_future(self._batcher())
        async with serve(self._handler, self.cfg.host, self.cfg.port, process_request=self._process_request,
                         compression=None, max_size=int(self.cfg.max_frame_mb * 2**20), ping_interval=None) as srv:
            self.port = srv.sockets[0].getsockname()[1]
            self._ready.set()
            await self._stop.wait()
        batcher.cancel()

    def _run_loop(self) -> None:
        self._loop = asyncio.new_event_loop()
        try:
            self._loop.run_until_complete(self._main())
        except OSError as exc:
            self._error = exc
            self._ready.set()
        finally:
            self._loop.close()

    def _listen_error(self) -> PolicyError:
        exc = self._error
        return PolicyError(f"serve: cannot listen on {self.cfg.host}:{self.cfg.port} "
                           f"({getattr(exc, 'strerror', None) or exc})")

    def serve_forever(self) -> None:
        """Serve in the caller's thread until stopped (the model runs in it too:
        torch's CPU kernels ran slower in a helper thread than in the main
        thread, figures in docs/performance.md)."""
        try:
            self._run_loop()
        except KeyboardInterrupt:
            pass
        if self._error is not None:
            raise self._listen_error()

    def start(self, timeout: float = 30.0) -> "PolicyServer":
        """Serve in a daemon thread; returns once listening (self.port is set)."""
        self._thread = threading.Thread(target=self._run_loop, name="sim-eval-serve", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout) or self._error is not None:
            raise PolicyError(f"serve: did not start on {self.cfg.host}:{self.cfg.port}"
                              f"{f' ({self._error})' if self._error else ''}")
        return self

    @property
    def url(self) -> str:
        return f"ws://{self.cfg.host}:{self.port}"

    def stop(self) -> None:
        if self._loop is not None and self._stop is not None and not self._loop.is_closed():
            try:
                self._loop.call_soon_threadsafe(self._stop.set)
            except RuntimeError:      # closed in the meantime
                pass
        if self._thread is not None:
            self._thread.join(timeout=5)

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()


def _set_torch_threads(threads: int | None) -> None:
    """Limit the served model's torch CPU threads (a server beside its simulator
    on one host leaves it cores). Only if the policy loaded torch."""
    torch = sys.modules.get("torch")
    if threads is not None and torch is not None:
        torch.set_num_threads(int(threads))


def serve_policy(policy: Policy, host: str = "127.0.0.1", port: int = 8765, max_batch: int = 8,
                 max_wait_ms: float = 2.0, background: bool = False) -> PolicyServer:
    """Serve `policy` on ws://host:port. Blocks unless `background` (then returns the started server)."""
    server = PolicyServer(policy, ServerConfig(host, port, max_batch, max_wait_ms))
    if background:
        return server.start()
    server.serve_forever()
    return server
