"""Turn an MLLM's text answer into a `Prediction`, by documented rules.

`parse_completion(body, ...)` reads a chat-completion body; `parse_answer(text,
...)` reads the message text. Both return `(Prediction, status, raw_text)`;
the prediction's `meta` holds `mllm_status`, `raw` and `mllm_notes` (what was
repaired or dropped). Nothing here raises on bad input.

Statuses:
- ok               usable: has_target false, or true with >= 1 usable region
- no_usable_region has_target true but the regions are null/empty or every
                   region was dropped (see below)
- not_json         no JSON object in the text
- bad_schema       a JSON object, but not {"has_target": bool, "<key>": list|null}
                   (has_target missing/not boolean, or true with the key missing,
                   or the key neither a list nor null)
- empty_choices    HTTP 200 with an empty `choices` list
- empty_content    a choice with no text (null/empty content, e.g. a refusal)
- bad_response     HTTP 200 whose body is not a chat completion
(the policy adds the transport statuses: http_<code>, timeout, connection_error)

Every status but ok gives a no-target answer (exist_prob 0, no polygons): the
paper's rule for baselines that produce no mask. has_target false is a
no-target answer whatever regions come with it (note "regions ignored").

Extraction: the whole text as JSON; else the first ``` fenced block (```json
or bare) that is JSON; else the first {...} in the text that decodes (one with
"has_target" preferred); else a Python-literal dict (True/None, single
quotes). has_target may also be the strings "true"/"false". The key is the
prompt's ("bbox" or "polygon"); a single region given without the outer list
is accepted (note "unwrapped").

Regions (key `bbox`): [[x1, y1], [x2, y2]] or [x1, y1, x2, y2]; (key
`polygon`): a list of >= 3 [x, y] points (the prompt asks 6; other counts are
accepted) or a flat [x1, y1, x2, y2, ...] list. Coordinates are numbers (not booleans or strings) in the `coords`
space (pixel, norm1000, norm1), mapped to pixels of the image that was sent.
A region is dropped when: its shape is wrong; any coordinate is NaN/inf; a box
has x2 < x1 or y2 < y1 (not swapped: the prompt asks top-left then
bottom-right); it has zero area; it lies wholly outside the image. A region
partly outside the image is clipped to [0, W] x [0, H] (note "clipped").
A box becomes the 4-vertex polygon (x1,y1), (x2,y1), (x2,y2), (x1,y2):
clockwise on screen from the top-left.
"""
from __future__ import annotations

import ast
import json
import re

import numpy as np

from policies.base import Prediction

MAX_RAW = 20000
_FENCE = re.compile(r"```[ \t]*([A-Za-z0-9_-]*)[ \t]*\r?\n?(.*?)```", re.S)
COORD_SCALE = {"pixel": None, "norm1000": 1000.0, "norm1": 1.0}


def _no_target(status: str, raw: str, notes: list[str]) -> tuple[Prediction, str, str]:
    return (Prediction(0.0, [], np.array([1.0, 0.0, 0.0]),
                       meta={"mllm_status": status, "raw": raw, "mllm_notes": notes}), status, raw)


def extract_json(text: str) -> tuple[object | None, str]:
    """(object, how) with how in plain|fenced|prose|python_literal; (None, '') if none."""
    t = text.strip()
    try:
        return json.loads(t), "plain"
    except ValueError:
        pass
    for m in _FENCE.finditer(t):
        try:
            return json.loads(m.group(2).strip()), "fenced"
        except ValueError:
            continue
    dec = json.JSONDecoder()
    first = None
    for tries, m in enumerate(re.finditer(r"\{", t)):
        if tries >= 200:
            break
        try:
            obj, _ = dec.raw_decode(t, m.start())
        except ValueError:
            continue
        if isinstance(obj, dict):
            if "has_target" in obj:
                return obj, "prose"
            first = first if first is not None else obj
    if first is not None:
        return first, "prose"
    start, end = t.find("{"), t.rfind("}")
    if 0 <= start < end:
        try:
            obj = ast.literal_eval(t[start:end + 1])
            if isinstance(obj, dict):
                return obj, "python_literal"
        except (ValueError, SyntaxError, MemoryError, RecursionError, TypeError):
            pass
    return None, ""


def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _is_point(v) -> bool:
    return isinstance(v, (list, tuple)) and len(v) == 2 and all(_is_num(c) for c in v)


def _regions(value, fmt: str) -> tuple[list, bool]:
    """The list of regions, and whether a single bare region was unwrapped."""
    if value and all(_is_num(c) for c in value):
        return [value], True                       # [x1, y1, x2, y2] or a flat polygon
    if value and all(_is_point(p) for p in value) and (fmt == "polygon" or len(value) == 2):
        return [value], True                       # [[x1, y1], [x2, y2]] or [[x, y], ...]
    return list(value), False


def _points(region, fmt: str) -> np.ndarray | None:
    if not isinstance(region, (list, tuple)):
        return None
    if fmt == "bbox":
        if len(region) == 4 and all(_is_num(c) for c in region):
            return np.array(region, dtype=np.float64).reshape(2, 2)
        if len(region) == 2 and all(_is_point(p) for p in region):
            return np.array(region, dtype=np.float64)
        return None
    if len(region) >= 3 and all(_is_point(p) for p in region):
        return np.array(region, dtype=np.float64)
    if len(region) >= 6 and len(region) % 2 == 0 and all(_is_num(c) for c in region):
        return np.array(region, dtype=np.float64).reshape(-1, 2)   # [x1, y1, x2, y2, ...]
    return None


def _area(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def clip_polygon(poly: np.ndarray, width: float, height: float) -> np.ndarray:
    """Sutherland-Hodgman clip of a polygon to the rectangle [0, W] x [0, H]."""
    pts = [tuple(p) for p in np.asarray(poly, dtype=np.float64)]
    for axis, bound, keep_lt in ((0, 0.0, False), (0, float(width), True), (1, 0.0, False), (1, float(height), True)):
        if not pts:
            break
        inside = (lambda p: p[axis] <= bound) if keep_lt else (lambda p: p[axis] >= bound)
        out = []
        for i, cur in enumerate(pts):
            prev = pts[i - 1]
            if inside(cur):
                if not inside(prev):
                    out.append(_cross(prev, cur, axis, bound))
                out.append(cur)
            elif inside(prev):
                out.append(_cross(prev, cur, axis, bound))
        pts = out
    return np.array(pts, dtype=np.float64).reshape(-1, 2)


def _cross(a, b, axis, bound):
    t = (bound - a[axis]) / (b[axis] - a[axis])
    p = [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])]
    p[axis] = bound
    return tuple(p)


def _region_polygon(region, i: int, fmt: str, width: int, height: int, coords: str,
                    notes: list[str]) -> np.ndarray | None:
    pts = _points(region, fmt)
    if pts is None:
        notes.append(f"region {i}: bad shape, dropped")
        return None
    if not np.isfinite(pts).all():
        notes.append(f"region {i}: NaN/inf coordinate, dropped")
        return None
    scale = COORD_SCALE[coords]
    if scale is not None:
        pts = pts * np.array([width / scale, height / scale])
    if fmt == "bbox":
        (x1, y1), (x2, y2) = pts
        if x2 < x1 or y2 < y1:
            notes.append(f"region {i}: x2 < x1 or y2 < y1, dropped")
            return None
        poly = np.array([[x1, y1], [x2, y1], [x2, y2], [x1, y2]], dtype=np.float64)
    else:
        poly = pts
    if _area(poly) <= 0.0:
        notes.append(f"region {i}: zero area, dropped")
        return None
    outside = (poly[:, 0] < 0) | (poly[:, 0] > width) | (poly[:, 1] < 0) | (poly[:, 1] > height)
    if outside.any():
        poly = clip_polygon(poly, width, height)
        if len(poly) < 3 or _area(poly) <= 0.0:
            notes.append(f"region {i}: outside the image, dropped")
            return None
        notes.append(f"region {i}: clipped to the image")
    return poly


def _has_target(v) -> bool | None:
    if isinstance(v, bool):
        return v
    if isinstance(v, str) and v.strip().lower() in ("true", "false"):
        return v.strip().lower() == "true"
    return None


def parse_answer(text: str | None, fmt: str, width: int, height: int,
                 coords: str = "pixel") -> tuple[Prediction, str, str]:
    """Parse the model's text; polygons in pixels of the (width x height) image sent."""
    raw = "" if text is None else str(text)
    notes: list[str] = []
    if len(raw) > MAX_RAW:
        notes.append(f"raw text truncated from {len(raw)} chars")
        raw = raw[:MAX_RAW]
    if not raw.strip():
        return _no_target("empty_content", raw, notes)
    obj, how = extract_json(raw)
    if obj is None:
        return _no_target("not_json", raw, notes)
    if how != "plain":
        notes.append(f"JSON taken from {how} text")
    if not isinstance(obj, dict):
        notes.append(f"top level is {type(obj).__name__}, not an object")
        return _no_target("bad_schema", raw, notes)
    key = "bbox" if fmt == "bbox" else "polygon"
    has = _has_target(obj.get("has_target"))
    if has is None:
        notes.append(f"has_target is {obj.get('has_target')!r}, not a boolean" if "has_target" in obj
                     else "has_target missing")
        return _no_target("bad_schema", raw, notes)
    if isinstance(obj.get("has_target"), str):
        notes.append("has_target given as a string")
    value = obj.get(key)
    if not has:
        if value:
            notes.append("has_target false: regions ignored")
        return _no_target("ok", raw, notes)
    if key not in obj:
        notes.append(f"has_target true but {key!r} missing")
        return _no_target("bad_schema", raw, notes)
    if value is None or (isinstance(value, (list, tuple)) and len(value) == 0):
        notes.append(f"has_target true but {key!r} is {json.dumps(value)}")
        return _no_target("no_usable_region", raw, notes)
    if not isinstance(value, (list, tuple)):
        notes.append(f"{key!r} is {type(value).__name__}, not a list")
        return _no_target("bad_schema", raw, notes)
    regions, unwrapped = _regions(value, fmt)
    if unwrapped:
        notes.append("single region given without the outer list (unwrapped)")
    polys = [p for i, r in enumerate(regions)
             if (p := _region_polygon(r, i, fmt, width, height, coords, notes)) is not None]
    if not polys:
        return _no_target("no_usable_region", raw, notes)
    probs = np.array([0.0, 1.0, 0.0]) if len(polys) == 1 else np.array([0.0, 0.0, 1.0])
    return Prediction(1.0, polys, probs, meta={"mllm_status": "ok", "raw": raw, "mllm_notes": notes}), "ok", raw


def completion_text(body) -> tuple[str | None, str | None, list[str]]:
    """(text, failure status or None, notes) from a chat-completion body."""
    if not isinstance(body, dict) or "choices" not in body:
        return None, "bad_response", []
    choices = body["choices"]
    if not isinstance(choices, list):
        return None, "bad_response", []
    if not choices:
        return None, "empty_choices", []
    ch = choices[0]
    if not isinstance(ch, dict):
        return None, "bad_response", []
    notes = []
    if ch.get("finish_reason") == "length":
        notes.append("finish_reason length: the answer was cut at max_tokens")
    msg = ch.get("message")
    if not isinstance(msg, dict):
        text = ch.get("text") if isinstance(ch.get("text"), str) else None   # legacy completions shape
        if text is None:
            return None, "bad_response", notes
        return text, None, notes
    content = msg.get("content")
    if isinstance(content, list):   # content parts
        content = "".join(p.get("text", "") for p in content if isinstance(p, dict) and isinstance(p.get("text"), str))
    if not isinstance(content, str) or not content.strip():
        if isinstance(msg.get("refusal"), str) and msg["refusal"].strip():
            notes.append("refusal")
            return msg["refusal"], "empty_content", notes
        return None, "empty_content", notes
    return content, None, notes


def parse_completion(body, text: str, fmt: str, width: int, height: int,
                     coords: str = "pixel") -> tuple[Prediction, str, str]:
    """Parse a chat-completion body (`text` is the body as text, for the record)."""
    content, failure, notes = completion_text(body)
    if failure is not None:
        raw = content if content is not None else (text or "")[:MAX_RAW]
        pred, status, raw = _no_target(failure, raw, notes)
        return pred, status, raw
    pred, status, raw = parse_answer(content, fmt, width, height, coords)
    pred.meta["mllm_notes"] = notes + pred.meta["mllm_notes"]
    return pred, status, raw
