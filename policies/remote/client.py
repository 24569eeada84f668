"""`RemotePolicy`: a Policy whose answers come from a protocol-1 server.

Lock-step: each call waits for its answer (the simulator does not advance
meanwhile), so scores never depend on latency. When the server offers the
`shm` extension and runs on this host, the arrays go through a shared-memory
segment per connection and only references cross the socket (`shm=false`
turns this off; any failure to set it up falls back to plain frames). A
dropped connection is re-opened with exponential backoff and the call re-sent
(answers are deterministic in the observation); a call that is not answered
within `timeout_s` fails and the connection is re-opened on the next call. Errors
at construction (server down, refused, another protocol) are `PolicyError`
(one line, CLI exit 2); errors during a call are `RemotePolicyError`, with a
`reason` class, which the harness records as a `policy_error` row.
"""
from __future__ import annotations

import itertools
import time
import urllib.error
import urllib.request
from urllib.parse import urlsplit

from websockets.exceptions import ConnectionClosed, InvalidHandshake, InvalidURI

from policies.base import Observation, Policy, Prediction, Requirements
from policies.errors import PolicyError
from policies.remote import shm
from policies.remote.direct import DirectConnection
from policies.remote.protocol import (InvalidPrediction, ProtocolError, decode_prediction, encode_observation,
                                      make_packer, metadata_extensions, pack, parse_metadata, unpack)

TOO_BIG = 1009   # WebSocket close code: message too big


class RemotePolicyError(RuntimeError):
    """A failed remote call. `reason`: timeout | connection | malformed | invalid_prediction | server_error."""

    def __init__(self, reason: str, message: str):
        super().__init__(f"remote policy {reason}: {message}")
        self.reason = reason


class RemotePolicy(Policy):
    """Talks protocol 1 to `url` (ws://HOST:PORT). Its name and requirements
    are the server's (ground truth is never sent, whatever the server says)."""

    def __init__(self, url: str | None = None, timeout_s: float = 30.0, connect_timeout_s: float = 10.0,
                 retries: int = 3, backoff_s: float = 0.2, max_frame_mb: float = 64.0, batch: bool = True,
                 shm: bool = True):
        if not url:
            raise PolicyError("policy 'remote' needs --policy-opt url=ws://HOST:PORT")
        parts = urlsplit(url)
        if parts.scheme not in ("ws", "wss") or not parts.hostname or parts.port is None:
            raise PolicyError(f"policy 'remote': url {url!r} must look like ws://HOST:PORT")
        self.url, self.timeout_s, self.connect_timeout_s = url, float(timeout_s), float(connect_timeout_s)
        self.retries, self.backoff_s, self.use_batch = int(retries), float(backoff_s), bool(batch)
        self.max_size = int(max_frame_mb * 1024 * 1024)
        self.use_shm = bool(shm)
        self._host = parts.hostname
        self._local: bool | None = None       # is the server on this host (resolved once, when offered shm)
        self._seg: shm.ClientSegment | None = None
        self._shm_usable = False              # this connection may use the segment (offered, local, accepted)
        self._health_url = f"{'https' if parts.scheme == 'wss' else 'http'}://{parts.hostname}:{parts.port}/healthz"
        self._ids = itertools.count(1)
        self._episodes = itertools.count(0)
        self._ws = None
        self._packer = None
        try:
            self._open()
        except RemotePolicyError as exc:
            raise PolicyError(f"policy 'remote' at {url}: {str(exc).split(': ', 1)[-1]}") from None

    # -- connection ---------------------------------------------------------------------------
    def _open(self) -> None:
        """Connect and read the metadata handshake."""
        try:
            ws = DirectConnection(self.url, self.connect_timeout_s, self.max_size, send_timeout=self.timeout_s)
        except (OSError, TimeoutError, InvalidHandshake, InvalidURI) as exc:
            raise RemotePolicyError("connection", f"cannot connect ({type(exc).__name__}: {exc})") from None
        try:
            msg = unpack(ws.recv(timeout=self.connect_timeout_s))
            name, req, batch = parse_metadata(msg)
        except TimeoutError:
            ws.close()
            raise RemotePolicyError("connection", f"no metadata within {self.connect_timeout_s:g} s") from None
        except ProtocolError as exc:
            ws.close()
            raise RemotePolicyError("malformed", f"handshake: {exc}") from None
        except ConnectionClosed as exc:
            raise RemotePolicyError("connection", f"closed during the handshake ({exc})") from None
        self._ws = ws
        self.name, self.server_batch = name, batch
        self._shm_usable = self.use_shm and shm.AVAILABLE and metadata_extensions(msg).get(shm.NAME) == shm.VERSION
        if self._shm_usable and self._local is None:
            self._local = shm.is_local_host(self._host)
        self._shm_usable = self._shm_usable and bool(self._local)
        self.requirements = Requirements(req.rgb, req.depth, req.road, req.resolution, ground_truth=False)

    def _close(self) -> None:
        ws, self._ws = self._ws, None
        seg, self._seg = self._seg, None
        self._shm_usable = False
        if ws is not None:
            try:
                ws.close()
            except Exception:  # noqa: BLE001 - closing a broken socket
                pass
        if seg is not None:
            seg.close()

    def close(self) -> None:
        self._close()

    def __del__(self):  # pragma: no cover - best effort
        try:
            self._close()
        except Exception:  # noqa: BLE001
            pass

    def __getstate__(self):
        d = dict(self.__dict__)
        d["_ws"] = None
        d["_ids"] = None
        d["_episodes"] = None
        d["_packer"] = None
        d["_seg"] = None
        d["_shm_usable"] = False
        return d

    def __setstate__(self, d):
        self.__dict__.update(d)
        self._ids, self._episodes = itertools.count(1), itertools.count(0)

    def health_check(self) -> None:
        """GET /healthz on the server's port: 200 or a one-line PolicyError."""
        try:
            with urllib.request.urlopen(self._health_url, timeout=self.connect_timeout_s) as r:
                ok = r.status == 200
        except urllib.error.HTTPError as exc:
            ok, why = False, f"HTTP {exc.code}"
        except (OSError, ValueError) as exc:
            ok, why = False, f"{type(exc).__name__}: {getattr(exc, 'reason', exc)}"
        else:
            why = "not 200"
        if not ok:
            raise PolicyError(f"policy 'remote': health check {self._health_url} failed ({why})")

    # -- calls ----------------------------------------------------------------------------------
    def _call(self, message: dict, sent: bool = False) -> dict:
        """Send one request (unless `sent`: `submit` sent it) and return the answer with its id
        (reconnecting and sending again on a dropped connection)."""
        attempt = 0
        while True:
            try:
                if self._ws is None:
                    self._open()
                if not sent:
                    self._send(message)
                sent = False                 # a retry sends again, on the new connection
                reply = self._await(message["id"], self.timeout_s)
                if reply.get("type") == "error":
                    raise RemotePolicyError("server_error", str(reply.get("message", ""))[:500])
                return reply
            except shm.ShmError as exc:
                self._close()                # the next call opens a new connection and a new segment
                raise RemotePolicyError("connection", f"shared memory: {exc}") from None
            except TimeoutError:
                self._close()
                raise RemotePolicyError("timeout", f"no answer within {self.timeout_s:g} s") from None
            except ProtocolError as exc:
                self._close()
                raise RemotePolicyError("malformed", str(exc)) from None
            except ConnectionClosed as exc:
                self._close()
                code = getattr(exc.sent, "code", None) or getattr(exc.rcvd, "code", None)
                if code == TOO_BIG:
                    raise RemotePolicyError("malformed", f"oversized: an answer exceeded max_frame_mb "
                                            f"({self.max_size / 2**20:g} MB)") from None
                why = f"connection closed ({exc})"
            except RemotePolicyError as exc:
                if exc.reason != "connection":
                    raise
                why = str(exc)
            except OSError as exc:
                self._close()
                why = f"{type(exc).__name__}: {exc}"
            except BaseException:            # e.g. the harness's own timeout: the socket state is unknown
                self._close()
                raise
            if attempt >= self.retries:
                raise RemotePolicyError("connection", f"{why}; gave up after {attempt} reconnects")
            time.sleep(self.backoff_s * 2 ** attempt)
            attempt += 1

    def _await(self, mid: int, timeout: float) -> dict:
        """The answer to call `mid` (or an error without an id); answers to earlier calls that timed out
        are skipped. TimeoutError when nothing comes in time."""
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError
            reply = unpack(self._ws.recv(timeout=left))
            rid = reply.get("id")
            if rid == mid or (rid is None and reply.get("type") == "error"):
                return reply

    def _attach_segment(self, need: int) -> None:
        """Offer the server a segment of at least `need` bytes; plain frames for this connection if it cannot
        be made or the server cannot map it (another host, another /dev/shm, a refusal)."""
        old, self._seg = self._seg, None
        if old is not None:
            old.close()
        try:
            seg = shm.ClientSegment(max(need, 1 << 20) + (need >> 3))
        except shm.ShmError:
            self._shm_usable = False
            return
        try:
            mid = next(self._ids)
            self._ws.send(pack(seg.attach_message(mid)))
            reply = self._await(mid, self.connect_timeout_s)
        except BaseException:
            seg.close()
            raise
        seg.unlink()                         # mapped by the server (or refused): the name is not needed any more
        if reply.get("type") != "shm_attached":
            seg.close()
            self._shm_usable = False
            return
        self._seg = seg

    def _send(self, message: dict) -> None:
        """Pack into one reused buffer (a fresh 4 MB buffer per 1600x900 frame cost more in page
        faults than the packing itself) and send it; with a segment, the arrays go there first."""
        if self._shm_usable and "obs" in message:
            obs = message["obs"]
            need = shm.needed_bytes(obs if isinstance(obs, list) else [obs])
            if self._seg is None or self._seg.size < need:
                self._attach_segment(need)
            if self._seg is not None:
                message = dict(message, obs=self._seg.place(obs))
        if self._packer is None:
            self._packer = make_packer()
        self._packer.reset()
        self._packer.pack(message)
        view = self._packer.getbuffer()
        try:
            self._ws.send(view)
        finally:
            view.release()

    def reset(self) -> None:
        if self._ws is None:
            return                           # the next call reconnects; a fresh connection has no episode state
        try:
            self._ws.send(pack({"type": "reset", "episode_id": f"episode-{next(self._episodes)}"}))
        except (ConnectionClosed, OSError):
            self._close()

    def _decode(self, p, obs: Observation, server_ms, client_ms: float) -> Prediction:
        try:
            pred = decode_prediction(p, obs.size)
        except ProtocolError as exc:
            raise RemotePolicyError("malformed", str(exc)) from None
        except InvalidPrediction as exc:
            raise RemotePolicyError("invalid_prediction", str(exc)) from None
        if isinstance(server_ms, (int, float)):
            pred.meta["server_ms"] = round(float(server_ms), 3)
        pred.meta["client_ms"] = round(client_ms, 3)
        return pred

    def _predict(self, obs: Observation) -> Prediction:
        t = time.perf_counter()
        return self._answer(obs, {"type": "infer", "id": next(self._ids), "obs": encode_observation(obs)}, t, False)

    def submit(self, obs: Observation):
        """Send the call now and wait for its answer in the returned function, so
        the loop's work in between overlaps the server's. A send that fails here
        is made again (with the usual reconnects) when the answer is asked for."""
        obs = self._visible(obs)
        t = time.perf_counter()
        message = {"type": "infer", "id": next(self._ids), "obs": encode_observation(obs)}
        try:
            if self._ws is None:
                self._open()
            self._send(message)
            sent = True
        except Exception:
            self._close()
            sent = False
        return lambda: self._answer(obs, message, t, sent)

    def _answer(self, obs: Observation, message: dict, t: float, sent: bool) -> Prediction:
        """The prediction for one `infer` call made at `t` (perf_counter)."""
        reply = self._call(message, sent)
        if reply.get("type") != "prediction" or "prediction" not in reply:
            self._close()
            raise RemotePolicyError("malformed", f"expected a prediction, got {reply.get('type')!r}")
        timing = reply.get("server_timing") or {}
        return self._decode(reply["prediction"], obs, timing.get("infer_ms") if isinstance(timing, dict) else None,
                            (time.perf_counter() - t) * 1000)

    def predict_batch(self, batch: list[Observation]) -> list[Prediction]:
        if not self.use_batch or self.server_batch <= 1 or len(batch) <= 1:
            return [self.predict(o) for o in batch]
        out: list[Prediction] = []
        for i in range(0, len(batch), self.server_batch):
            chunk = batch[i:i + self.server_batch]
            t = time.perf_counter()
            reply = self._call({"type": "infer_batch", "id": next(self._ids),
                                "obs": [encode_observation(o) for o in chunk]})
            preds = reply.get("predictions")
            if reply.get("type") not in ("prediction", "predictions") or not isinstance(preds, list) \
                    or len(preds) != len(chunk):
                self._close()
                raise RemotePolicyError("malformed", f"expected {len(chunk)} predictions for a batch")
            timing = reply.get("server_timing") or {}
            ms = (time.perf_counter() - t) * 1000 / len(chunk)
            server_ms = timing.get("infer_ms") if isinstance(timing, dict) else None
            out += [self._decode(p, o, server_ms, ms) for p, o in zip(preds, chunk)]
        return out

    def describe(self) -> dict:
        return {**super().describe(), "url": self.url, "remote": True}
