"""One-pass numba kernels of the sensor corruptions that OpenCV cannot do in
one saturating op: value-dependent noise driven by a per-pixel noise index
(shot noise, low light), computed in float32 lanes (vectorised; no table
gather), and the lens-dirt blend (vectorised over each row's dirty span)."""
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


@njit(cache=True, nogil=True, fastmath=True, error_model="numpy", boundscheck=False)
def shot_noise(img, bank, start, bank_row, row, k, out):
    """out = round(v + sqrt(v k) z) (half up; exact halves are rare), saturated: photon noise of std sqrt(v k)
    at the value v, z = (q - 31.5) / 8 from the noise index q. img and out are
    flat frames of `row` bytes a row; bank is flat, the frame's first byte at
    `start`, its rows `bank_row` bytes apart."""
    k = np.float32(k)
    for y in range(out.shape[0] // row):
        ir = img[y * row:(y + 1) * row]
        br = bank[start + y * bank_row:start + y * bank_row + row]
        orow = out[y * row:(y + 1) * row]
        for i in range(row):
            v = np.float32(ir[i])
            z = np.float32(br[i]) * np.float32(0.125) - np.float32(31.5 / 8)
            o = min(max(v + np.sqrt(v * k) * z + np.float32(0.5), np.float32(0.0)), np.float32(255.0))
            orow[i] = np.uint8(np.int32(o))


@njit(cache=True, nogil=True, fastmath=True, error_model="numpy", boundscheck=False)
def curve_noise(img, bank, start, bank_row, row, coef, gain, sigma, out):
    """out = round(round(gain p(2 v / 255 - 1)) + sigma z), saturated: a tone
    curve given as a degree-8 polynomial (coef, highest power first; no sqrt
    or table gather, so every step is a vector op), rounded to a grey level,
    then additive sensor noise, rounded half to even (at sigma 8 every value
    is a half: half up would brighten); z, the layout as in shot_noise."""
    gain = np.float32(gain)
    sigma = np.float32(sigma)
    c8, c7, c6, c5, c4 = (np.float32(coef[0]), np.float32(coef[1]), np.float32(coef[2]), np.float32(coef[3]),
                          np.float32(coef[4]))
    c3, c2, c1, c0 = np.float32(coef[5]), np.float32(coef[6]), np.float32(coef[7]), np.float32(coef[8])
    for y in range(out.shape[0] // row):
        ir = img[y * row:(y + 1) * row]
        br = bank[start + y * bank_row:start + y * bank_row + row]
        orow = out[y * row:(y + 1) * row]
        for i in range(row):
            u = np.float32(ir[i]) * np.float32(2.0 / 255.0) - np.float32(1.0)
            p = (((((((c8 * u + c7) * u + c6) * u + c5) * u + c4) * u + c3) * u + c2) * u + c1) * u + c0
            lv = np.float32(np.int32(max(gain * p, np.float32(0.0)) + np.float32(0.5)))
            z = np.float32(br[i]) * np.float32(0.125) - np.float32(31.5 / 8)
            o = min(max(np.rint(lv + sigma * z), np.float32(0.0)), np.float32(255.0))
            orow[i] = np.uint8(np.int32(o))


@njit(cache=True, nogil=True, error_model="numpy", boundscheck=False)
def blend_dirt(img, out, row, y0, x0, keep, dirt, lo, hi):
    """out (a copy of img; both flat, `row` bytes a row) inside the dirt's box at
    (y0, x0): img keep / 255 + dirt, per byte. keep and dirt are the box's
    rows, one value per byte; only bytes lo[y]:hi[y] of box row y (the span
    where keep < 255) are blended, branch-free (keep 255 gives img back)."""
    for y in range(keep.shape[0]):
        a = lo[y]
        b = hi[y]
        if b <= a:
            continue
        base = (y0 + y) * row + x0 * 3
        src = img[base + a:base + b]
        dst = out[base + a:base + b]
        kr = keep[y, a:b]
        dr = dirt[y, a:b]
        for i in range(b - a):
            v = np.int32(src[i]) * np.int32(kr[i]) + np.int32(127)
            v = ((v + np.int32(1) + (v >> 8)) >> 8) + np.int32(dr[i])
            dst[i] = np.uint8(min(v, np.int32(255)))
