"""A complete sim-eval remote policy server in one file (protocol 1).

Copy it next to your model, in your own environment (your torch, your CUDA,
your 7B VLM): it imports only websockets, msgpack and numpy, not sim-eval.
Replace `predict` with a call to your model, then

    pip install websockets msgpack numpy
    python remote_policy_server.py --port 8765
    # where sim-eval lives:
    sim-eval check-policy remote --policy-opt url=ws://127.0.0.1:8765
    sim-eval run --suite smoke --policy remote --policy-opt url=ws://127.0.0.1:8765 --out runs/mine

Protocol (one binary msgpack map per WebSocket message; arrays as
{"__ndarray__": True, "data": bytes, "dtype": "<u1", "shape": [...]}):
  server -> client on connect: {"type": "metadata", "protocol": 1, "policy": NAME,
      "requirements": {"rgb", "depth", "road", "resolution": [W, H] | None, "ground_truth": False}, "batch": N}
  client -> server: {"type": "reset", "episode_id": STR}            (no answer)
                    {"type": "infer", "id": INT, "obs": OBS}
                    {"type": "infer_batch", "id": INT, "obs": [OBS, ...]}
  server -> client: {"type": "prediction", "id": INT, "prediction": PRED, "server_timing": {"infer_ms": F}}
                    (for a batch: "predictions": [PRED, ...])
                    {"type": "error", "id": INT | None, "message": STR}
  OBS: instruction, rgb (H x W x 3 uint8), depth (H x W float32 m, if asked), road (H x W bool, if asked),
       camera {width, height, fov_deg, mount_height_m, pitch_deg}, sample_id
  PRED: exist_prob (0-1), polygons (list of N x 2 float arrays, pixels of the image sent),
        class_probs (3 floats: no / single / multi target, optional), mask (H x W bool, optional)
  GET /healthz on the same port answers 200 once the model is loaded.
"""
from __future__ import annotations

import argparse
import asyncio
import time
from http import HTTPStatus

import msgpack
import numpy as np
from websockets.asyncio.server import serve

POLICY_NAME = "example-remote"
REQUIREMENTS = {"rgb": True, "depth": True, "road": False, "resolution": [640, 360], "ground_truth": False}


# --- your model goes here ------------------------------------------------------------------------------------
def load_model():
    """Load weights once, before the server accepts connections."""
    return None


def predict(model, obs: dict) -> dict:
    """One observation -> one prediction. This stand-in answers a box at the bottom centre of the image
    when the instruction mentions a colour; replace it with your model."""
    h, w = obs["rgb"].shape[:2]
    colours = ("red", "blue", "white", "black", "silver", "yellow", "green")
    if not any(c in obs["instruction"].lower() for c in colours):
        return {"exist_prob": 0.1, "polygons": [], "class_probs": [0.9, 0.1, 0.0]}
    box = np.array([[0.40 * w, 0.62 * h], [0.60 * w, 0.62 * h], [0.70 * w, 0.80 * h], [0.30 * w, 0.80 * h]])
    return {"exist_prob": 0.8, "polygons": [box], "class_probs": [0.2, 0.7, 0.1]}
# -------------------------------------------------------------------------------------------------------------


def encode(obj):
    if isinstance(obj, np.ndarray):
        arr = np.ascontiguousarray(obj, dtype=obj.dtype.newbyteorder("<") if obj.dtype.byteorder == ">" else None)
        return {"__ndarray__": True, "data": arr.tobytes(), "dtype": arr.dtype.str, "shape": list(arr.shape)}
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot encode {type(obj).__name__}")


def decode(obj):
    if obj.get("__ndarray__") is True:
        if obj["dtype"] in ("|O", "<O") or "V" in obj["dtype"]:
            raise ValueError("object arrays are not accepted")
        return np.frombuffer(obj["data"], dtype=np.dtype(obj["dtype"])).reshape(obj["shape"])
    return obj


def pack(msg: dict) -> bytes:
    return msgpack.packb(msg, default=encode, use_bin_type=True)


def unpack(frame) -> dict:
    return msgpack.unpackb(frame, object_hook=decode, raw=False)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=8765)
    args = ap.parse_args()
    model = load_model()
    lock = asyncio.Lock()            # one call at a time through the model

    def health(connection, request):
        if request.path == "/healthz":
            return connection.respond(HTTPStatus.OK, "ok\n")
        return None

    async def handler(ws):
        await ws.send(pack({"type": "metadata", "protocol": 1, "policy": POLICY_NAME,
                            "requirements": REQUIREMENTS, "batch": 8}))
        async for frame in ws:
            mid = None
            try:
                msg = unpack(frame)
                kind, mid = msg.get("type"), msg.get("id")
                if kind == "reset":
                    continue
                if kind not in ("infer", "infer_batch"):
                    raise ValueError(f"unknown message type {kind!r}")
                batch = msg["obs"] if kind == "infer_batch" else [msg["obs"]]
                t = time.perf_counter()
                async with lock:
                    preds = [await asyncio.to_thread(predict, model, o) for o in batch]
                timing = {"infer_ms": (time.perf_counter() - t) * 1000 / len(batch)}
                reply = ({"type": "prediction", "id": mid, "prediction": preds[0], "server_timing": timing}
                         if kind == "infer" else
                         {"type": "prediction", "id": mid, "predictions": preds, "server_timing": timing})
            except Exception as exc:  # one bad call never stops the server
                reply = {"type": "error", "id": mid if isinstance(mid, int) else None,
                         "message": f"{type(exc).__name__}: {exc}"}
            await ws.send(pack(reply))

    async def run():
        async with serve(handler, args.host, args.port, process_request=health, compression=None,
                         max_size=64 * 2**20, ping_interval=None):
            print(f"serving {POLICY_NAME} on ws://{args.host}:{args.port}", flush=True)
            await asyncio.Future()

    try:
        asyncio.run(run())
    except KeyboardInterrupt:
        pass


if __name__ == "__main__":
    main()
