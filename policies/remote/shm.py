"""The same-host fast path of protocol 1 (extension `shm`, docs/remote-protocol.md).

A client whose server runs on the same host places the observation's arrays
in one POSIX shared-memory segment per connection and sends only small
msgpack references; the server copies them out (the policy may keep its
arrays), so the big frames never cross the socket. Calls are lock-step, so
one buffer per connection suffices. The client creates the segment, the
server maps it (proved by a nonce written at its start), and the client then
unlinks the name at once: nothing is left in /dev/shm however either side
ends, and the memory goes when both mappings are closed.
"""
from __future__ import annotations

import ipaddress
import math
import mmap
import os
import secrets
import socket
import sys
from multiprocessing import shared_memory

import numpy as np

from policies.remote.protocol import ALLOWED_DTYPES, ProtocolError

NAME = "shm"                 # the metadata extension key; its value is the extension's version
VERSION = 1
PREFIX = "sim-eval-"         # segment names: sim-eval-<pid>-<random>
HEADER = 64                  # bytes before the first array: the nonce (16 bytes), then padding
ALIGN = 64
NONCE_BYTES = 16
try:
    import _posixshmem            # what multiprocessing.shared_memory uses on POSIX
except ImportError:               # pragma: no cover - Windows
    _posixshmem = None
AVAILABLE = os.name == "posix" and _posixshmem is not None


class ShmError(RuntimeError):
    """The client's segment cannot be created or written."""


def is_local_address(ip: str) -> bool:
    """A loopback address, or one this machine can bind (one of its own)."""
    try:
        addr = ipaddress.ip_address(ip.split("%", 1)[0])
    except ValueError:
        return False
    if addr.is_loopback:
        return True
    try:
        with socket.socket(socket.AF_INET6 if addr.version == 6 else socket.AF_INET) as s:
            s.bind((ip, 0))
        return True
    except OSError:
        return False


def is_local_host(host: str) -> bool:
    """Whether `host` (a name or an address) is this machine."""
    try:
        infos = socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)
    except (OSError, UnicodeError):
        return False
    return any(is_local_address(sa[0]) for *_, sa in infos)


def _wire_dtype(arr: np.ndarray) -> np.dtype:
    return arr.dtype.newbyteorder("<") if arr.dtype.byteorder == ">" else arr.dtype


def _aligned(n: int) -> int:
    return (n + ALIGN - 1) // ALIGN * ALIGN


def needed_bytes(obs_maps: list[dict]) -> int:
    """Segment size that holds every array of these OBS maps."""
    return HEADER + sum(_aligned(v.nbytes) for o in obs_maps for v in o.values() if isinstance(v, np.ndarray))


MAX_SPARE_ARRAYS = 16            # copies a server segment keeps for reuse (one per array of a call)


class ClientSegment:
    """The client's segment: created, offered to the server, unlinked once attached, written per call."""

    def __init__(self, size: int):
        name = f"{PREFIX}{os.getpid()}-{secrets.token_hex(6)}"
        try:
            self._shm = shared_memory.SharedMemory(name=name, create=True, size=size)
        except OSError as exc:
            raise ShmError(f"cannot create a {size}-byte segment ({exc})") from None
        try:
            # reserve the pages now: writing to a tmpfs page that does not fit would be SIGBUS later
            os.posix_fallocate(self._shm._fd, 0, size)
        except (OSError, AttributeError) as exc:
            self.unlink()
            self.close()
            raise ShmError(f"/dev/shm has no room for {size} bytes ({exc})") from None
        self.name, self.size = name, self._shm.size
        self.nonce = secrets.token_bytes(NONCE_BYTES)
        self._shm.buf[:NONCE_BYTES] = self.nonce
        self._linked = True

    def attach_message(self, mid: int) -> dict:
        return {"type": "shm_attach", "id": mid, "name": self.name, "size": self.size, "nonce": self.nonce}

    def unlink(self) -> None:
        if getattr(self, "_linked", True):
            self._linked = False
            try:
                self._shm.unlink()
            except FileNotFoundError:
                pass

    def close(self) -> None:
        self.unlink()
        try:
            self._shm.close()
        except BufferError:      # a view is still alive somewhere; the mapping goes with it
            pass

    def place(self, obs):
        """The OBS map (or list of maps) with every array written to the segment and replaced by a reference."""
        buf = self._shm.buf
        if buf is None:
            raise ShmError(f"segment {self.name} is closed")
        offset = HEADER

        def put(o: dict) -> dict:
            nonlocal offset
            out = dict(o)
            for k, v in o.items():
                if not isinstance(v, np.ndarray):
                    continue
                dt = _wire_dtype(v)
                if dt.str not in ALLOWED_DTYPES:
                    raise TypeError(f"cannot send a {v.dtype} array over the remote protocol")
                if offset + v.nbytes > self.size:
                    raise ShmError(f"segment {self.name} of {self.size} bytes is too small for the observation")
                np.copyto(np.ndarray(v.shape, dt, buffer=buf, offset=offset), v, casting="equiv")
                out[k] = {"__shm__": True, "offset": offset, "dtype": dt.str, "shape": list(v.shape)}
                offset += _aligned(v.nbytes)
            return out
        return [put(o) for o in obs] if isinstance(obs, list) else put(obs)


class ServerSegment:
    """The server's read-only view of a client's segment: resolves references to copies."""

    def __init__(self, msg: dict, max_bytes: int):
        name, size, nonce = msg.get("name"), msg.get("size"), msg.get("nonce")
        if not isinstance(name, str) or not name.startswith(PREFIX) or "/" in name:
            raise ProtocolError(f"shm_attach.name {name!r}: a segment name starting with {PREFIX!r}")
        if not isinstance(size, int) or not HEADER <= size <= max_bytes:
            raise ProtocolError(f"shm_attach.size {size!r}: {HEADER} to {max_bytes} bytes (the server's max_frame_mb)")
        if not isinstance(nonce, bytes) or len(nonce) != NONCE_BYTES:
            raise ProtocolError(f"shm_attach.nonce: {NONCE_BYTES} bytes")
        try:
            self._map = _map_read_only(name)
        except (OSError, ValueError) as exc:      # ValueError: an empty file
            raise ProtocolError(f"cannot open shared-memory segment {name} ({type(exc).__name__}); "
                                f"the client is not on this host or /dev/shm is not shared") from None
        if len(self._map) < size or self._map[:NONCE_BYTES] != nonce:
            self.close()
            raise ProtocolError(f"shared-memory segment {name} is not the client's (size or nonce differ)")
        self.name, self.size = name, size
        self._spare: dict = {}                    # (offset, dtype, shape) -> the last copy made there

    def resolve(self, ref: dict) -> np.ndarray:
        dtype, shape, offset = ref.get("dtype"), ref.get("shape"), ref.get("offset")
        if dtype not in ALLOWED_DTYPES:
            raise ProtocolError(f"array dtype {dtype!r} is not allowed; allowed: {', '.join(sorted(ALLOWED_DTYPES))}")
        if not isinstance(shape, (list, tuple)) or not all(isinstance(n, int) and n >= 0 for n in shape):
            raise ProtocolError(f"array shape {shape!r}: a list of non-negative integers is needed")
        dt = np.dtype(dtype)
        nbytes = math.prod(shape) * dt.itemsize
        if not isinstance(offset, int) or offset < HEADER or offset + nbytes > self.size:
            raise ProtocolError(f"shared-memory reference of {nbytes} bytes at offset {offset!r} lies outside "
                                f"segment {self.name} ({self.size} bytes)")
        if nbytes == 0:
            return np.zeros(shape, dt)
        src = np.ndarray(shape, dt, buffer=self._map, offset=offset)
        key = (offset, dtype, tuple(shape))
        spare = self._spare.get(key)
        # the policy may keep its arrays: the last call's copy is refilled only when nothing but this
        # table holds it (it, this local and getrefcount's argument), else a fresh copy is made; a
        # refilled copy saves the page faults of a fresh multi-MB array per call
        if spare is not None and sys.getrefcount(spare) == 3:
            np.copyto(spare, src)
            return spare
        out = src.copy()
        if len(self._spare) >= MAX_SPARE_ARRAYS:     # a client that keeps changing its layout
            self._spare.clear()
        self._spare[key] = out
        return out

    def close(self) -> None:
        try:
            self._map.close()
        except BufferError:      # a view is still alive somewhere; the mapping goes with it
            pass


def _map_read_only(name: str) -> mmap.mmap:
    """Map an existing segment read-only, without multiprocessing's resource tracker (which would
    unlink the client's segment, or warn, when the server exits)."""
    fd = _posixshmem.shm_open("/" + name, os.O_RDONLY, mode=0o600)
    try:
        return mmap.mmap(fd, os.fstat(fd).st_size, prot=mmap.PROT_READ)
    finally:
        os.close(fd)
