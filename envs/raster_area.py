"""Area-averaged downscaling, byte for byte OpenCV's `INTER_AREA`, faster for
the closed loop's common case: the 1600x900 frame to a policy's 640x360.

OpenCV's general (non-integer) `INTER_AREA` sums each source row
horizontally with float32 weights, then the weighted rows vertically, in a
fixed order, and rounds half to even. For a factor of exactly 2.5 the weights
repeat every 5 source pixels (0.4, 0.4, 0.2 | 0.2, 0.4, 0.4); `resize_area`
does the same float32 operations in the same order with the table lookups
unrolled (about 2x faster than `cv2.resize` on one core), and falls back to
`cv2.resize` for every other shape.
"""
from __future__ import annotations

import cv2
import numpy as np
from numba import njit

from envs import kernel_threads


@njit(cache=True, nogil=True)
def _area_2_5(src, dst, first=0, step=1):
    """`cv2.resize(src, dst.shape, INTER_AREA)` for 3-channel uint8 and an exact
    2.5 factor, on every `step`-th pair of output rows from pair `first`."""
    H, W, C = src.shape
    DH, DW = dst.shape[0], dst.shape[1]
    A = np.float32(0.4)
    B = np.float32(0.2)
    lo = np.float32(0.0)
    hi = np.float32(255.0)
    n = W * C
    dn = DW * C
    S = src.reshape(H, n)
    D = dst.reshape(DH, dn)
    f = np.empty(n, np.float32)
    h = np.empty((5, dn), np.float32)
    for m in range(first, DH // 2, step):
        for r in range(5):           # source rows 5m..5m+4: row 5m+2 serves both output rows (same sums)
            row = S[5 * m + r]
            for i in range(n):
                f[i] = np.float32(row[i])
            hr = h[r]
            for g in range(DW // 2):  # source pixels 5g..5g+4 -> output pixels 2g, 2g+1
                b = 15 * g
                o = 6 * g
                for c in range(3):
                    s2 = f[b + 6 + c] * B
                    hr[o + c] = (f[b + c] * A + f[b + 3 + c] * A) + s2
                    hr[o + 3 + c] = (s2 + f[b + 9 + c] * A) + f[b + 12 + c] * A
        d0 = D[2 * m]
        d1 = D[2 * m + 1]
        for i in range(dn):
            q = B * h[2, i]
            e = (A * h[0, i] + A * h[1, i]) + q
            od = (q + A * h[3, i]) + A * h[4, i]
            d0[i] = np.uint8(min(max(np.rint(e), lo), hi))
            d1[i] = np.uint8(min(max(np.rint(od), lo), hi))


def resize_area(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """`cv2.resize(img, size, interpolation=cv2.INTER_AREA)` (size is (w, h)), identical output."""
    w, h = int(size[0]), int(size[1])
    if (img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3 and w > 0 and h > 0
            and 2 * img.shape[1] == 5 * w and 2 * img.shape[0] == 5 * h and w % 2 == 0 and h % 2 == 0):
        out = np.empty((h, w, 3), np.uint8)
        src = np.ascontiguousarray(img)
        kernel_threads.split(lambda c, k: _area_2_5(src, out, c, k))
        return out
    return cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
