"""The wire format of the remote policy protocol, version 1.

Every WebSocket message is one binary frame holding one msgpack map. A numpy
array travels as ``{"__ndarray__": True, "data": bytes, "dtype": "<f4",
"shape": [...]}`` (C order, little-endian), the convention of openpi's policy
server, so its clients and servers adapt easily. Decoding accepts only plain
numeric and bool dtypes: nothing on the wire can make the reader run code.
"""
from __future__ import annotations

import math
from typing import Any

import msgpack
import numpy as np

from envs.spec import CameraSpec
from policies.base import Observation, Prediction, Requirements

PROTOCOL = 1
ALLOWED_DTYPES = {"|b1", "|u1", "<u1", "|i1", "<i1", "<u2", "<i2", "<u4", "<i4", "<u8", "<i8", "<f2", "<f4", "<f8"}
CAMERA_FIELDS = ("width", "height", "fov_deg", "mount_height_m", "pitch_deg")
OPTIONAL_CAMERA_FIELDS = ("forward_offset_m", "roll_deg", "yaw_deg")   # a drawn mount (camera_mount) has roll and yaw


class ProtocolError(ValueError):
    """A message that does not follow protocol 1 (malformed msgpack, wrong schema, bad array)."""


# ---------------------------------------------------------------------------
# arrays and frames
# ---------------------------------------------------------------------------

def _pack_default(obj):
    if isinstance(obj, np.ndarray):
        arr = obj if obj.flags.c_contiguous else np.ascontiguousarray(obj)
        if arr.dtype.byteorder == ">":
            arr = arr.astype(arr.dtype.newbyteorder("<"))
        data = memoryview(arr.reshape(-1).view(np.uint8)) if arr.size else b""   # no copy before msgpack's own
        return {"__ndarray__": True, "data": data, "dtype": arr.dtype.str, "shape": list(arr.shape)}
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot send {type(obj).__name__} over the remote protocol")


def _unpack_hook(obj: dict, segment=None):
    if obj.get("__shm__") is True:            # extension shm: an array in the connection's segment
        if segment is None:
            raise ProtocolError("a shared-memory array reference arrived, but no segment is attached "
                                "(send shm_attach first)")
        return segment.resolve(obj)
    if obj.get("__ndarray__") is True:
        dtype, shape, data = obj.get("dtype"), obj.get("shape"), obj.get("data")
        if dtype not in ALLOWED_DTYPES:
            raise ProtocolError(f"array dtype {dtype!r} is not allowed; allowed: {', '.join(sorted(ALLOWED_DTYPES))}")
        if not isinstance(shape, (list, tuple)) or not all(isinstance(n, int) and n >= 0 for n in shape):
            raise ProtocolError(f"array shape {shape!r}: a list of non-negative integers is needed")
        if not isinstance(data, (bytes, bytearray)):
            raise ProtocolError("array data must be bytes")
        dt = np.dtype(dtype)
        if math.prod(shape) * dt.itemsize != len(data):
            raise ProtocolError(f"array of shape {list(shape)} and dtype {dtype} needs "
                                f"{math.prod(shape) * dt.itemsize} bytes, got {len(data)}")
        return np.frombuffer(data, dtype=dt).reshape(shape)
    return obj


def make_packer() -> msgpack.Packer:
    """A reusable packer (`reset()`, `pack(msg)`, `getbuffer()`): one buffer for every message."""
    return msgpack.Packer(default=_pack_default, use_bin_type=True, autoreset=False)


def pack(message: dict) -> bytes:
    return msgpack.packb(message, default=_pack_default, use_bin_type=True)


def unpack(frame, segment=None) -> dict:
    """One frame as a message map; ProtocolError if it is not one. `segment` (a
    `shm.ServerSegment`) resolves the shm extension's array references."""
    if isinstance(frame, str):
        raise ProtocolError("a text frame arrived; protocol 1 uses binary msgpack frames")
    hook = _unpack_hook if segment is None else (lambda obj: _unpack_hook(obj, segment))
    try:
        msg = msgpack.unpackb(frame, raw=False, object_hook=hook, strict_map_key=True)
    except ProtocolError:
        raise
    except Exception as exc:  # noqa: BLE001 - msgpack raises several kinds
        raise ProtocolError(f"malformed msgpack ({type(exc).__name__})") from None
    if not isinstance(msg, dict) or not isinstance(msg.get("type"), str):
        raise ProtocolError("a message must be a map with a string 'type'")
    return msg


# ---------------------------------------------------------------------------
# observations
# ---------------------------------------------------------------------------

def encode_observation(obs: Observation) -> dict:
    """OBS of protocol 1. Ground truth is never sent."""
    cam = obs.camera
    out: dict[str, Any] = {"instruction": obs.instruction, "sample_id": obs.sample_id,
                           "camera": {f: getattr(cam, f) for f in CAMERA_FIELDS}}
    for extra in OPTIONAL_CAMERA_FIELDS:      # optional extras; servers may ignore them
        out["camera"][extra] = getattr(cam, extra)
    if obs.rgb is not None:
        out["rgb"] = obs.rgb
    if obs.depth is not None:
        out["depth"] = obs.depth
    if obs.road is not None:
        out["road"] = obs.road
    return out


def decode_observation(obs) -> Observation:
    if not isinstance(obs, dict):
        raise ProtocolError("obs must be a map")
    if not isinstance(obs.get("instruction"), str):
        raise ProtocolError("obs.instruction must be a string")
    cam = obs.get("camera")
    if not isinstance(cam, dict) or not all(isinstance(cam.get(f), (int, float)) for f in CAMERA_FIELDS):
        raise ProtocolError(f"obs.camera must hold numbers {', '.join(CAMERA_FIELDS)}")
    extras = {f: cam[f] for f in OPTIONAL_CAMERA_FIELDS if f in cam}
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in extras.values()):
        raise ProtocolError(f"obs.camera's optional {', '.join(OPTIONAL_CAMERA_FIELDS)} must be numbers")
    spec = CameraSpec(int(cam["width"]), int(cam["height"]), float(cam["fov_deg"]), float(cam["mount_height_m"]),
                      float(cam["pitch_deg"]), **{f: float(v) for f, v in extras.items()})
    W, H = spec.width, spec.height
    rgb, depth, road = obs.get("rgb"), obs.get("depth"), obs.get("road")
    if rgb is not None and (not isinstance(rgb, np.ndarray) or rgb.shape != (H, W, 3) or rgb.dtype != np.uint8):
        raise ProtocolError(f"obs.rgb must be a {H}x{W}x3 uint8 array")
    if depth is not None and (not isinstance(depth, np.ndarray) or depth.shape != (H, W)):
        raise ProtocolError(f"obs.depth must be a {H}x{W} float array")
    if road is not None and (not isinstance(road, np.ndarray) or road.shape != (H, W)):
        raise ProtocolError(f"obs.road must be a {H}x{W} bool array")
    return Observation(obs["instruction"], rgb, spec,
                       None if depth is None else depth.astype(np.float32, copy=False),
                       None if road is None else road.astype(bool, copy=False),
                       None, str(obs.get("sample_id", "")))


# ---------------------------------------------------------------------------
# predictions
# ---------------------------------------------------------------------------

def encode_prediction(pred: Prediction) -> dict:
    out: dict[str, Any] = {"exist_prob": float(pred.exist_prob),
                           "polygons": [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in pred.polygons or []]}
    if pred.class_probs is not None:
        out["class_probs"] = [float(x) for x in np.asarray(pred.class_probs, dtype=np.float64).ravel()]
    if pred.mask is not None:
        out["mask"] = np.asarray(pred.mask, dtype=bool)
    return out


class InvalidPrediction(ValueError):
    """A well-formed answer whose values are not allowed (NaN, out of range)."""


def decode_prediction(p, size: tuple[int, int] | None = None) -> Prediction:
    """PRED of protocol 1 as a Prediction. ProtocolError for a wrong schema,
    InvalidPrediction for values that break the rules (NaN/inf coordinates,
    exist_prob outside [0, 1], class_probs not summing to 1)."""
    if not isinstance(p, dict):
        raise ProtocolError("prediction must be a map")
    ep = p.get("exist_prob")
    if isinstance(ep, bool) or not isinstance(ep, (int, float)):
        raise ProtocolError("prediction.exist_prob must be a number")
    if not math.isfinite(ep) or not 0.0 <= ep <= 1.0:
        raise InvalidPrediction(f"exist_prob {ep!r} is not in [0, 1]")
    polys = p.get("polygons", [])
    if not isinstance(polys, list):
        raise ProtocolError("prediction.polygons must be a list of N x 2 arrays")
    out = []
    for i, poly in enumerate(polys):
        arr = np.asarray(poly, dtype=np.float64) if isinstance(poly, (list, np.ndarray)) else None
        if arr is None or arr.ndim != 2 or arr.shape[1] != 2:
            raise ProtocolError(f"prediction.polygons[{i}] must be an N x 2 array")
        if not np.isfinite(arr).all():
            raise InvalidPrediction(f"polygons[{i}] has NaN or infinite coordinates")
        out.append(arr)
    cp = p.get("class_probs")
    if cp is not None:
        cp = np.asarray(cp, dtype=np.float64) if isinstance(cp, (list, np.ndarray)) else None
        if cp is None or cp.shape != (3,):
            raise ProtocolError("prediction.class_probs must be 3 numbers")
        if not np.isfinite(cp).all() or abs(cp.sum() - 1.0) > 1e-3 or (cp < 0).any():
            raise InvalidPrediction(f"class_probs {cp.tolist()} do not sum to 1")
    mask = p.get("mask")
    if mask is not None:
        if not isinstance(mask, np.ndarray) or mask.ndim != 2 or (size and mask.shape != (size[1], size[0])):
            raise ProtocolError(f"prediction.mask must be an H x W bool array{f' ({size[1]}x{size[0]})' if size else ''}")
        mask = mask.astype(bool)
    return Prediction(float(ep), out, cp, mask)


# ---------------------------------------------------------------------------
# metadata
# ---------------------------------------------------------------------------

def metadata(policy_name: str, req: Requirements, max_batch: int, extensions: dict | None = None) -> dict:
    msg = {"type": "metadata", "protocol": PROTOCOL, "policy": policy_name,
           "requirements": {"rgb": bool(req.rgb), "depth": bool(req.depth), "road": bool(req.road),
                            "resolution": None if req.resolution is None else [int(v) for v in req.resolution],
                            "ground_truth": False},
           "batch": int(max_batch)}
    if extensions:
        msg["extensions"] = dict(extensions)       # optional; clients that do not know a key ignore it
    return msg


def metadata_extensions(msg: dict) -> dict:
    """The optional extensions a server offers ({name: version}); {} when absent or not a map."""
    ext = msg.get("extensions")
    return {k: v for k, v in ext.items() if isinstance(k, str)} if isinstance(ext, dict) else {}


def parse_metadata(msg: dict) -> tuple[str, Requirements, int]:
    """(policy name, requirements, max batch) of a metadata message; ProtocolError otherwise."""
    if msg.get("type") != "metadata":
        raise ProtocolError(f"expected a metadata message first, got {msg.get('type')!r}")
    if msg.get("protocol") != PROTOCOL:
        raise ProtocolError(f"server speaks protocol {msg.get('protocol')!r}; this client speaks {PROTOCOL}")
    name, req, batch = msg.get("policy"), msg.get("requirements"), msg.get("batch", 1)
    if not isinstance(name, str) or not name:
        raise ProtocolError("metadata.policy must be a non-empty string")
    if not isinstance(req, dict):
        raise ProtocolError("metadata.requirements must be a map")
    res = req.get("resolution")
    if res is not None and not (isinstance(res, list) and len(res) == 2 and all(isinstance(v, int) and v > 0 for v in res)):
        raise ProtocolError(f"metadata.requirements.resolution {res!r}: [W, H] or null")
    if not isinstance(batch, int) or batch < 1:
        raise ProtocolError(f"metadata.batch {batch!r}: a positive integer")
    return name, Requirements(rgb=bool(req.get("rgb", True)), depth=bool(req.get("depth", False)),
                              road=bool(req.get("road", False)), resolution=None if res is None else tuple(res),
                              ground_truth=False), batch
