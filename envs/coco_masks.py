"""Pixel masks <-> COCO `segmentation`, as pure numpy functions.

The export must mean to the field's COCO tools (pycocotools, and loaders
built on it) exactly the pixel set sim-eval means, so:

- a mask without holes is written as COCO polygons traced along pixel
  *boundaries*: one closed outline per 4-connected piece, integer corners
  (pixel (col c, row r) is the square [c, c+1] x [r, r+1]), clockwise on
  screen from the top-left corner. pycocotools fills the pixels whose centres
  lie inside, which for such outlines is exactly the pixel set (the tests
  check it against pycocotools on hand-made and random sets);
- a mask with a hole is written as compressed COCO RLE
  ({"size": [H, W], "counts": "..."}), since a COCO annotation's polygons are
  unioned and cannot cut a hole.

The encoder and decoder here need numpy only (pycocotools is a dev
dependency): the export checks itself with them.
"""
from __future__ import annotations

import numpy as np

# directions of boundary edges: 0 right (+x), 1 down (+y), 2 left, 3 up; interior on the right
_STEP = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]], dtype=np.int64)


def mask_box(mask: np.ndarray) -> list[int]:
    """COCO bbox [x, y, w, h] of a pixel set (w, h in pixels); [0, 0, 0, 0] if empty."""
    cols = np.flatnonzero(mask.any(axis=0))
    if not len(cols):
        return [0, 0, 0, 0]
    rows = np.flatnonzero(mask.any(axis=1))
    return [int(cols[0]), int(rows[0]), int(cols[-1] - cols[0] + 1), int(rows[-1] - rows[0] + 1)]


# ---------------------------------------------------------------------------
# boundary outlines
# ---------------------------------------------------------------------------

def _edges(m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every boundary edge of the pixel set `m` (h x w bool) as (start x, start y,
    direction), directed so that the set lies on the edge's right (y down)."""
    h, w = m.shape
    p = np.zeros((h + 2, w + 2), dtype=bool)
    p[1:-1, 1:-1] = m
    above, below = p[:-1, 1:-1], p[1:, 1:-1]            # (h+1, w): across lattice row y, column x
    left, right = p[1:-1, :-1], p[1:-1, 1:]             # (h, w+1): across lattice column x, row y
    parts = []
    y, x = np.nonzero(below & ~above)                   # top edges: (x, y) -> (x+1, y)
    parts.append((x, y, 0))
    y, x = np.nonzero(~right & left)                    # right edges: (x, y) -> (x, y+1)
    parts.append((x, y, 1))
    y, x = np.nonzero(above & ~below)                   # bottom edges: (x+1, y) -> (x, y)
    parts.append((x + 1, y, 2))
    y, x = np.nonzero(right & ~left)                    # left edges: (x, y+1) -> (x, y)
    parts.append((x, y + 1, 3))
    sx = np.concatenate([q[0] for q in parts]).astype(np.int64)
    sy = np.concatenate([q[1] for q in parts]).astype(np.int64)
    d = np.concatenate([np.full(len(q[0]), q[2], np.int64) for q in parts])
    return sx, sy, d


def _successors(sx: np.ndarray, sy: np.ndarray, d: np.ndarray, w: int, h: int) -> np.ndarray:
    """The edge following each edge on its outline. Where two outlines touch at
    a corner (diagonal pixels), turn right: pieces stay 4-connected."""
    nv = (w + 1) * (h + 1)
    out = np.full((nv, 4), -1, dtype=np.int64)
    out[sy * (w + 1) + sx, d] = np.arange(len(d))
    end = (sy + _STEP[d, 1]) * (w + 1) + (sx + _STEP[d, 0])
    nxt = out[end, (d + 1) % 4]                         # right turn
    for turn in (0, 3):                                 # straight on, left turn
        miss = nxt < 0
        nxt[miss] = out[end[miss], (d[miss] + turn) % 4]
    return nxt


def boundary_loops(mask: np.ndarray) -> list[np.ndarray]:
    """Closed outlines of a pixel set along pixel boundaries: (K, 2) int arrays of
    corners (x, y), collinear points dropped, each starting at its top-left corner
    (smallest x + y, then smallest y). Outer outlines run clockwise on screen
    (positive `signed_area`), holes anticlockwise. Sorted by area, largest first."""
    mask = np.asarray(mask, dtype=bool)
    x0, y0, bw, bh = mask_box(mask)
    if bw == 0:
        return []
    crop = mask[y0:y0 + bh, x0:x0 + bw]
    sx, sy, d = _edges(crop)
    nxt = _successors(sx, sy, d, bw, bh).tolist()
    corner = (d != d[np.asarray(_predecessors(nxt))])
    seen = np.zeros(len(d), dtype=bool)
    loops = []
    for e0 in np.flatnonzero(corner).tolist():
        if seen[e0]:
            continue
        order = [e0]
        e = nxt[e0]
        while e != e0:
            order.append(e)
            e = nxt[e]
        idx = np.asarray(order)
        seen[idx] = True
        idx = idx[corner[idx]]
        pts = np.stack([sx[idx] + x0, sy[idx] + y0], axis=1)
        k = min(range(len(pts)), key=lambda i: (pts[i, 0] + pts[i, 1], pts[i, 1]))
        loops.append(np.roll(pts, -k, axis=0))
    loops.sort(key=lambda p: (-abs(signed_area(p)), int(p[0, 1]), int(p[0, 0])))
    return loops


def _predecessors(nxt: list[int]) -> list[int]:
    prev = [0] * len(nxt)
    for i, j in enumerate(nxt):
        prev[j] = i
    return prev


def signed_area(poly: np.ndarray) -> float:
    """Shoelace area of a closed polygon (x, y), positive when clockwise on screen (y down)."""
    p = np.asarray(poly, dtype=np.float64).reshape(-1, 2)
    x, y = p[:, 0], p[:, 1]
    return float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y)) / 2.0


# ---------------------------------------------------------------------------
# RLE (COCO: column-major runs, starting with a run of zeros)
# ---------------------------------------------------------------------------

def rle_counts(mask: np.ndarray) -> list[int]:
    """Uncompressed COCO RLE counts of a mask (column-major, zeros first)."""
    v = np.asarray(mask, dtype=bool).T.ravel()
    if not len(v):
        return []
    cuts = np.flatnonzero(v[1:] != v[:-1]) + 1
    counts = np.diff(np.concatenate([[0], cuts, [len(v)]])).tolist()
    return [0] + counts if v[0] else counts


def counts_to_string(counts: list[int]) -> str:
    """COCO's compressed counts: each count (from the third on, minus the count two
    before) in 5-bit groups, low first, as characters 48 + group (+32 if more follow)."""
    out = []
    for i, c in enumerate(counts):
        x = int(c) - (int(counts[i - 2]) if i > 2 else 0)
        while True:
            g = x & 0x1F
            x >>= 5
            more = x != -1 if g & 0x10 else x != 0
            out.append(chr(48 + (g | 0x20 if more else g)))
            if not more:
                break
    return "".join(out)


def string_to_counts(s: str) -> list[int]:
    """Inverse of `counts_to_string`."""
    counts: list[int] = []
    p = 0
    while p < len(s):
        x, k = 0, 0
        while True:
            c = ord(s[p]) - 48
            if not 0 <= c < 64:
                raise ValueError(f"RLE counts: character {s[p]!r} at {p} is outside '0'..'o'")
            p += 1
            x |= (c & 0x1F) << (5 * k)
            k += 1
            if not c & 0x20:
                if c & 0x10:
                    x |= -1 << (5 * k)
                break
            if p >= len(s):
                raise ValueError("RLE counts: string ends inside a count")
        if len(counts) > 2:
            x += counts[-2]
        counts.append(x)
    return counts


def encode_rle(mask: np.ndarray) -> dict:
    """Compressed COCO RLE {"size": [H, W], "counts": str} of a mask."""
    h, w = np.shape(mask)
    return {"size": [int(h), int(w)], "counts": counts_to_string(rle_counts(mask))}


def decode_rle(rle: dict) -> np.ndarray:
    """H x W bool mask of a COCO RLE, compressed (str counts) or not (list)."""
    h, w = (int(v) for v in rle["size"])
    counts = rle["counts"]
    if isinstance(counts, bytes):
        counts = counts.decode("ascii")
    counts = string_to_counts(counts) if isinstance(counts, str) else [int(c) for c in counts]
    if any(c < 0 for c in counts) or sum(counts) != h * w:
        raise ValueError(f"RLE counts sum to {sum(counts)} (with negatives: {any(c < 0 for c in counts)}), "
                         f"expected {h} x {w} = {h * w}")
    vals = np.zeros(len(counts), dtype=bool)
    vals[1::2] = True
    return np.repeat(vals, counts).reshape(w, h).T.copy()


# ---------------------------------------------------------------------------
# polygons
# ---------------------------------------------------------------------------

def decode_polygons(polys: list[list[float]], h: int, w: int) -> np.ndarray:
    """H x W bool union of COCO polygons ([x1, y1, x2, y2, ...] each), filling the
    pixels whose centres (c + 0.5, r + 0.5) lie inside (even-odd). Exact for the
    pixel-boundary outlines this module writes; other polygons come out as a
    pixel-centre rasteriser draws them (pycocotools differs near edges)."""
    out = np.zeros((h, w), dtype=bool)
    for flat in polys:
        p = np.asarray(flat, dtype=np.float64).reshape(-1, 2)
        if len(p) < 3 or not np.isfinite(p).all():
            continue
        lo = np.clip(np.floor(p.min(axis=0)).astype(np.int64), 0, [w, h])     # the polygon's window
        hi = np.clip(np.ceil(p.max(axis=0)).astype(np.int64), 0, [w, h])
        if (hi > lo).all():
            out[lo[1]:hi[1], lo[0]:hi[0]] |= _fill_even_odd(p - lo, hi[1] - lo[1], hi[0] - lo[0])
    return out


def _fill_even_odd(p: np.ndarray, h: int, w: int) -> np.ndarray:
    """Pixels of an h x w grid whose centres are inside polygon p (even-odd)."""
    a, b = p, np.roll(p, -1, axis=0)
    ya, yb = a[:, 1], b[:, 1]
    lo, hi = np.minimum(ya, yb), np.maximum(ya, yb)
    r0 = np.clip(np.ceil(lo - 0.5), 0, h).astype(np.int64)     # rows whose centre is in [lo, hi)
    r1 = np.clip(np.ceil(hi - 0.5), 0, h).astype(np.int64)
    n = np.maximum(r1 - r0, 0)
    toggles = np.zeros((h, w + 1), dtype=np.int64)
    if n.sum():
        e = np.repeat(np.arange(len(a)), n)
        rows = np.concatenate([np.arange(s, t) for s, t in zip(r0[n > 0], r1[n > 0])])
        yc = rows + 0.5
        t = (yc - ya[e]) / (yb[e] - ya[e])
        xc = a[e, 0] + t * (b[e, 0] - a[e, 0])
        cols = np.clip(np.floor(xc - 0.5).astype(np.int64) + 1, 0, w)   # first column whose centre is right of xc
        np.add.at(toggles, (rows, cols), 1)
    return (np.cumsum(toggles, axis=1)[:, :w] % 2).astype(bool)


# ---------------------------------------------------------------------------
# segmentation
# ---------------------------------------------------------------------------

def encode_segmentation(mask: np.ndarray) -> list[list[int]] | dict:
    """The COCO `segmentation` that reproduces `mask` exactly: pixel-boundary
    polygons (one per piece) when it has no hole, else compressed RLE (also
    for an empty mask)."""
    loops = boundary_loops(mask)
    if not loops or any(signed_area(p) < 0 for p in loops):    # empty: RLE, as COCO has no empty polygon
        return encode_rle(mask)
    return [[int(v) for v in p.ravel()] for p in loops]


def decode_segmentation(segm, h: int, w: int) -> np.ndarray:
    """H x W bool mask of a COCO `segmentation` (polygons or RLE)."""
    if isinstance(segm, dict):
        if [int(v) for v in segm.get("size", [])] != [h, w]:
            raise ValueError(f"RLE size {segm.get('size')} is not the image's [{h}, {w}]")
        return decode_rle(segm)
    if not isinstance(segm, list):
        raise ValueError(f"segmentation is a {type(segm).__name__}, not polygons or RLE")
    return decode_polygons(segm, h, w)
