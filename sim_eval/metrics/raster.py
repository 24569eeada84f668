"""Rasterise predicted polygons into a boolean mask, sampled exactly at pixel centres.

Conventions (docs/conventions.md): a polygon is a float (N, 2) array of pixel
coordinates, x = column, y = row, origin top-left.  Pixel (c, r) covers
[c, c+1) x [r, r+1) and is inside a polygon when its centre (c + 0.5, r + 0.5) is,
using the half-open rule (a centre exactly on a left/top edge is inside, on a
right/bottom edge outside), so adjacent polygons never share or lose pixels.

Why not ``cv2.fillPoly``: with ``shift`` it still draws the polygon outline
inclusively, so the integer square [0, 2]^2 paints 3 x 3 pixels instead of 2 x 2.
The scanline fill below is exact, vectorised, and needs no guard-band clipping:
crossings are computed in float64 only for rows inside the image and columns are
clipped afterwards, so vertices far outside the image cannot misdraw.

Validation rule (what ``validate_polygon`` returns):

* invalid, contributes no mask, reported by ``rasterize_polygons``:
  ``bad_shape`` (not an (N, 2) numeric array), ``non_finite`` (NaN or inf),
  ``out_of_range`` (any |coordinate| > 1e6), ``too_few_vertices`` (fewer than 3
  distinct vertices after dropping consecutive duplicates, including a repeated
  closing vertex), ``zero_area`` (all vertices collinear).
* valid with a warning: ``self_intersecting`` (two edges cross or touch, or an
  edge folds back on the previous one).  It is filled with the even-odd rule
  (regions enclosed an odd number of times are inside, like cv2.fillPoly on one
  contour) and is NOT listed in ``rasterize_polygons``' ``invalid``.
* a polygon lying outside the image is valid and simply yields no pixels.

Several polygons are rasterised one at a time and OR-ed (their union); even-odd
applies within a single polygon only.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from numpy.typing import ArrayLike

MAX_ABS_COORD = 1e6
INVALID_REASONS = ("bad_shape", "non_finite", "out_of_range", "too_few_vertices", "zero_area")
WARNING_REASONS = ("self_intersecting",)


def _clean(polygon: ArrayLike) -> tuple[np.ndarray | None, str | None]:
    """Return (vertices as float64 (M, 2) without consecutive duplicates, None),
    or (None, reason) when the polygon is invalid."""
    try:
        pts = np.asarray(polygon, dtype=np.float64)
    except (TypeError, ValueError):
        return None, "bad_shape"
    if pts.size == 0:
        return None, "too_few_vertices"
    if pts.ndim != 2 or pts.shape[1] != 2:
        return None, "bad_shape"
    if not np.all(np.isfinite(pts)):
        return None, "non_finite"
    if np.any(np.abs(pts) > MAX_ABS_COORD):
        return None, "out_of_range"
    keep = np.any(pts != np.roll(pts, -1, axis=0), axis=1)  # drop p_i == p_{i+1} (cyclic)
    pts = pts[keep]
    if len(pts) < 3:
        return None, "too_few_vertices"
    s = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
    if s[1] <= 1e-9 * s[0]:
        return None, "zero_area"
    return pts, None


def _cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a[..., 0] - o[..., 0]) * (b[..., 1] - o[..., 1]) - (a[..., 1] - o[..., 1]) * (b[..., 0] - o[..., 0])


def _on_segment(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> np.ndarray:
    """p (already known collinear with a-b) lies within the segment's bounding box."""
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    return np.all((p >= lo) & (p <= hi), axis=-1)


def _self_intersects(pts: np.ndarray, chunk_pairs: int = 200_000) -> bool:
    """Any two non-adjacent edges cross or touch, or adjacent edges fold back."""
    n = len(pts)
    a, b = pts, np.roll(pts, -1, axis=0)
    e, e_next = b - a, np.roll(b - a, -1, axis=0)
    fold = (e[:, 0] * e_next[:, 1] - e[:, 1] * e_next[:, 0] == 0) & (np.sum(e * e_next, axis=1) < 0)
    if np.any(fold):
        return True
    step = max(1, chunk_pairs // n)
    j = np.arange(n)[None, :]
    for start in range(0, n, step):
        i = np.arange(start, min(start + step, n))[:, None]
        ii, jj = np.nonzero((j > i + 1) & ~((i == 0) & (j == n - 1)))
        ii += start
        p1, p2, p3, p4 = a[ii], b[ii], a[jj], b[jj]
        d1, d2 = _cross(p3, p4, p1), _cross(p3, p4, p2)
        d3, d4 = _cross(p1, p2, p3), _cross(p1, p2, p4)
        hit = ((d1 * d2 < 0) & (d3 * d4 < 0)) | (
            ((d1 == 0) & _on_segment(p3, p4, p1))
            | ((d2 == 0) & _on_segment(p3, p4, p2))
            | ((d3 == 0) & _on_segment(p1, p2, p3))
            | ((d4 == 0) & _on_segment(p1, p2, p4))
        )
        if np.any(hit):
            return True
    return False


def validate_polygon(polygon: ArrayLike) -> str | None:
    """None for a clean polygon, else a reason from INVALID_REASONS or WARNING_REASONS."""
    pts, reason = _clean(polygon)
    if pts is None:
        return reason
    return "self_intersecting" if _self_intersects(pts) else None


def _fill_even_odd(pts: np.ndarray, height: int, width: int, out: np.ndarray | None = None) -> np.ndarray:
    """Even-odd scanline fill of one polygon, sampled at pixel centres (half-open);
    with `out` (bool, height x width) the fill is OR-ed into it (no full-frame
    mask of its own) and `out` returned."""
    mask = np.zeros((height, width), dtype=bool) if out is None else out
    p0, p1 = pts, np.roll(pts, -1, axis=0)
    y0, y1 = p0[:, 1], p1[:, 1]
    # Rows r whose centre r + 0.5 lies in [min(y0, y1), max(y0, y1)).
    r_start = np.clip(np.ceil(np.minimum(y0, y1) - 0.5), 0, height).astype(np.int64)
    r_stop = np.clip(np.ceil(np.maximum(y0, y1) - 0.5), 0, height).astype(np.int64)
    counts = r_stop - r_start
    edge = np.repeat(np.arange(len(pts)), counts)
    if edge.size == 0:
        return mask
    offsets = np.arange(edge.size) - np.repeat(np.cumsum(counts) - counts, counts)
    rows = r_start[edge] + offsets
    t = (rows + 0.5 - y0[edge]) / (y1[edge] - y0[edge])  # y0 != y1 for any spanning edge
    xs = p0[edge, 0] + t * (p1[edge, 0] - p0[edge, 0])
    order = np.lexsort((xs, rows))
    rows, xs = rows[order], xs[order]
    # Each row holds an even number of crossings; consecutive pairs bound inside spans.
    r = rows[0::2]
    c0 = np.clip(np.ceil(xs[0::2] - 0.5), 0, width).astype(np.int64)
    c1 = np.clip(np.ceil(xs[1::2] - 0.5), 0, width).astype(np.int64)
    r_lo, r_hi = int(r.min()), int(r.max()) + 1
    diff = np.zeros((r_hi - r_lo, width + 1), dtype=np.int32)
    np.add.at(diff, (r - r_lo, c0), 1)
    np.add.at(diff, (r - r_lo, c1), -1)
    inside = np.cumsum(diff[:, :width], axis=1) > 0
    if out is None:
        mask[r_lo:r_hi] = inside
    else:
        mask[r_lo:r_hi] |= inside
    return mask


def rasterize_polygons(
    polygons: Iterable[ArrayLike] | None, height: int, width: int
) -> tuple[np.ndarray, list[str]]:
    """Union mask (bool, height x width) of the polygons, and the rejected ones.

    ``invalid`` holds one ``"<index>:<reason>"`` entry per rejected polygon (reasons
    in INVALID_REASONS); such polygons contribute nothing.  Self-intersecting
    polygons are drawn (even-odd) and not listed; see ``validate_polygon``.
    """
    if height < 0 or width < 0:
        raise ValueError(f"image size must be non-negative, got {height}x{width}")
    if isinstance(polygons, np.ndarray) and polygons.ndim == 2:
        raise TypeError("pass a sequence of (N, 2) polygons, not a single polygon array")
    mask = np.zeros((height, width), dtype=bool)
    invalid: list[str] = []
    for i, polygon in enumerate(() if polygons is None else polygons):
        pts, reason = _clean(polygon)
        if pts is None:
            invalid.append(f"{i}:{reason}")
        elif height and width:
            _fill_even_odd(pts, height, width, out=mask)
    return mask, invalid
