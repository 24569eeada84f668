"""One-pass numba kernels of the sensor corruptions that OpenCV cannot do in
one saturating op: a per-pixel table lookup driven by a noise index (shot
noise, low light) and the lens-dirt blend."""
from __future__ import annotations

import numpy as np
from numba import njit

Z_LEVELS = 64           # noise index q: a standard normal in 1/8 steps, z = (q - 31.5) / 8 (|z| < 4)


def z_of_index() -> np.ndarray:
    """The normal value each noise index stands for."""
    return (np.arange(Z_LEVELS) - (Z_LEVELS / 2 - 0.5)) / 8.0


def index_of_z(z: np.ndarray) -> np.ndarray:
    """Standard normals as noise indices (uint8, 0..Z_LEVELS-1)."""
    return np.clip(np.floor(z * 8.0 + Z_LEVELS / 2), 0, Z_LEVELS - 1).astype(np.uint8)


@njit(cache=True, nogil=True)
def table_noise(img, bank, oy, ox, table, out):
    """out = table[v, q]: the value v with the noise of index q at that pixel
    (q from `bank` at offset (oy, ox)); table is (256, Z_LEVELS) uint8."""
    h, w, _ = img.shape
    n = w * 3
    tf = table.reshape(-1)
    for y in range(h):
        ir = img[y].reshape(-1)
        br = bank[y + oy].reshape(-1)[ox * 3: ox * 3 + n]
        orow = out[y].reshape(-1)
        for i in range(n):
            orow[i] = tf[(np.int32(ir[i]) << 6) | np.int32(br[i])]


@njit(cache=True, nogil=True)
def blend_dirt(img, y0, x0, keep, dirt, out):
    """out (a copy of img) inside the box at (y0, x0): img keep / 255 + dirt, where keep < 255."""
    bh, bw = keep.shape
    for y in range(bh):
        kr = keep[y]
        for x in range(bw):
            k = np.int32(kr[x])
            if k == 255:
                continue
            for c in range(3):
                v = np.int32(img[y0 + y, x0 + x, c]) * k + 127
                v = ((v + 1 + (v >> 8)) >> 8) + np.int32(dirt[y, x, c])
                out[y0 + y, x0 + x, c] = min(v, 255)
