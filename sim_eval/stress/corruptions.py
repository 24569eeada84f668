"""Sensor corruptions of an RGB frame (uint8 H x W x 3), five severities each,
after ImageNet-C / nuScenes-C. Pure: the input is never written; the same
(seed, severity) gives the same output.

Per-pixel noise is cut from a per-process noise bank at an offset drawn from
the seed (drawing 4M normals per 1600x900 frame would cost ~40 ms), added
with saturating uint8 OpenCV ops, or (shot noise, low light: the noise depends
on the value) from the value and the bank's noise index in one vectorised
float32 pass (sim_eval.stress.kernels; low light's tone curve as a polynomial
that rounds to it exactly, a (value, noise index) table as the fallback).
The whole-frame corruptions (camera crash, frame lost, rolling latency) live
in sim_eval.stress.apply: they need the frame history."""
from __future__ import annotations

import math
import zlib
from functools import lru_cache

import cv2
import numpy as np
import simplejpeg

from sim_eval.stress import kernels as K
from sim_eval.stress.kernels import Z_LEVELS

# parameters per severity 1..5 (index 0 = severity 1); pixel values are 0-255
GAUSSIAN_SIGMA = (0.08, 0.12, 0.18, 0.26, 0.38)          # ImageNet-C, on [0, 1]
SHOT_PHOTONS = (60.0, 25.0, 12.0, 5.0, 3.0)              # ImageNet-C: poisson(x * c) / c
DEFOCUS_RADIUS = (2, 3, 5, 7, 9)                         # pixels at 640 px wide, scaled with the width
MOTION_EXPOSURE_S = (1 / 60, 1 / 30, 1 / 15, 1 / 8, 1 / 4)
BRIGHTNESS_SHIFT = (0.1, 0.2, 0.3, 0.4, 0.5)             # ImageNet-C, added to every channel
LOW_LIGHT_GAIN = (0.55, 0.4, 0.28, 0.18, 0.1)            # with gamma 1.3 and sensor noise
LOW_LIGHT_SIGMA = (3.0, 4.5, 6.0, 8.0, 10.0)
# low light's tone curve 255 g (x / 255)^1.3, rounded, as a degree-6 polynomial in x / 255 per severity: fitted
# (a linear program) to round to the curve's exact integers with the widest margin, 0.008-0.019 grey from a
# rounding edge (float32 evaluation errs by ~1e-5); checked on all 256 values before use (_low_light_poly)
LOW_LIGHT_POLY = (
    (-0.3863643153, 54.10559241, 234.4230458, -405.847053, 508.2759822, -347.5947871, 97.39233778),
    (-0.2472834634, 37.7617775, 194.2390282, -415.1031674, 631.2621317, -509.1061969, 163.2319771),
    (0.002942231576, 21.49085032, 165.8821541, -358.3343602, 501.9287575, -366.4791066, 106.9796693),
    (-0.1327530907, 18.25212281, 73.42461946, -126.9429285, 166.215117, -121.3706047, 36.52647818),
    (-0.1053590031, 11.07742946, 31.73271771, -34.9272786, 26.0601101, -9.018285663, 0.6979752167))
CONTRAST_FACTOR = (0.4, 0.3, 0.2, 0.1, 0.05)             # ImageNet-C
JPEG_QUALITY = (25, 18, 15, 10, 7)                       # ImageNet-C
QUANT_BITS = (5, 4, 3, 2, 1)
PIXELATE_BLOCK = (6, 8, 10, 13, 16)                      # block side in pixels at 1600 px wide
DIRT_BLOBS = (3, 5, 8, 11, 15)                           # the first N of the lens's blob list ...
DIRT_SCALE = (0.6, 0.75, 0.9, 1.05, 1.2)                 # ... at this radius factor
OPEN_LOOP_MOTION = (8.0, 0.0)                            # (speed m/s, yaw rate rad/s) without a trajectory
FORWARD_FLOW = 0.03     # image speed of forward motion, in focal lengths per (m/s): a point 3 m aside at 10 m

_BANK_PAD = 48
BOX_MAX = 257           # the longest box the row kernels sum in uint16 (257 x 255 < 2^16); longer: cv2.blur
FAST_UPSAMPLE = False     # JPEG decoding: smooth ("fancy") chroma upsampling, as libjpeg by default


def seed_of(*parts) -> int:
    """A stable 32-bit seed from ids and steps (not Python's salted hash)."""
    return zlib.crc32("|".join(str(p) for p in parts).encode())


def _check(img: np.ndarray) -> None:
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"expected an H x W x 3 uint8 image, got {img.dtype} {img.shape}")


def _lut(fn) -> np.ndarray:
    x = np.arange(256, dtype=np.float64)
    return np.clip(np.round(fn(x)), 0, 255).astype(np.uint8)


def _low_light_curve(severity: int) -> np.ndarray:
    """The darkened value of each grey level (uint8, 256): gain and gamma 1.3, rounded."""
    return _lut(lambda x: 255.0 * LOW_LIGHT_GAIN[severity - 1] * (x / 255.0) ** 1.3)


@lru_cache(maxsize=16)
def _low_light_table(severity: int) -> np.ndarray:
    """(256, Z_LEVELS) uint8: the darkened value v with noise z(q), saturated (cached)."""
    curve = _low_light_curve(severity).astype(np.float64)[:, None]
    return np.clip(np.round(curve + LOW_LIGHT_SIGMA[severity - 1] * K.z_of_index()[None, :]), 0, 255).astype(np.uint8)


def _low_light_noise(severity: int) -> tuple[float, float]:
    """(a1, a0): sigma z(q) = a1 q + a0, both exact in float32 (sigma is a multiple of 1/2)."""
    sigma = LOW_LIGHT_SIGMA[severity - 1]
    return sigma / 8.0, -sigma * (Z_LEVELS / 2 - 0.5) / 8.0


@lru_cache(maxsize=16)
def _low_light_poly(severity: int) -> np.ndarray | None:
    """The tone curve's polynomial in v (float32, 7 coefficients) if kernels.low_light
    with it gives the table's every (value, noise index) pair on this machine, else
    None (low light then looks the table up: the same pixels, slower)."""
    p = (np.asarray(LOW_LIGHT_POLY[severity - 1]) / 255.0 ** np.arange(7)).astype(np.float32)
    img = np.repeat(np.arange(256, dtype=np.uint8), Z_LEVELS)                  # every value with every index
    bank = np.tile(np.arange(Z_LEVELS, dtype=np.uint8), 256)
    out = np.empty_like(img)
    K.low_light(img, bank, 0, 0, img.shape[0], p, *_low_light_noise(severity), out)
    return p if np.array_equal(out, _low_light_table(severity).reshape(-1)) else None


class _NoiseBank:
    """Standard normal noise larger than the frame, as saturating uint8 parts
    (positive, negative) per scale; a seed picks the crop offset."""

    def __init__(self):
        self._unit: dict = {}
        self._parts: dict = {}

    def index(self, h: int, w: int) -> np.ndarray:
        """The same normals as noise indices (kernels.table_noise)."""
        key = ("index", h, w)
        if key not in self._unit:
            self._unit[key] = K.index_of_z(self.unit(h, w))
        return self._unit[key]

    def unit(self, h: int, w: int) -> np.ndarray:
        key = (h, w)
        if key not in self._unit:
            rng = np.random.default_rng(seed_of("noise-bank", h, w))
            self._unit[key] = rng.standard_normal((h + _BANK_PAD, w + _BANK_PAD, 3), dtype=np.float32)
        return self._unit[key]

    def parts(self, h: int, w: int, scale: float) -> tuple[np.ndarray, np.ndarray]:
        key = (h, w, round(scale, 4))
        if key not in self._parts:
            z = self.unit(h, w) * scale
            self._parts[key] = (np.clip(np.round(z), 0, 255).astype(np.uint8),
                                np.clip(np.round(-z), 0, 255).astype(np.uint8))
            if len(self._parts) > 24:            # a few resolutions x severities at most
                self._parts.pop(next(iter(self._parts)))
        return self._parts[key]


_BANK = _NoiseBank()


def _offset(seed: int) -> tuple[int, int]:
    return divmod(seed % ((_BANK_PAD + 1) ** 2), _BANK_PAD + 1)


def _crop(bank: np.ndarray, h: int, w: int, seed: int) -> np.ndarray:
    oy, ox = _offset(seed)
    return bank[oy:oy + h, ox:ox + w]


def _shot(img: np.ndarray, seed: int, severity: int) -> np.ndarray:
    """Photon noise in one vectorised float32 pass over the bytes (the noise
    index cut from the bank; sqrt in the lanes, no table gather)."""
    h, w = img.shape[:2]
    bank = _BANK.index(h, w)
    oy, ox = _offset(seed)
    out = np.empty_like(img)
    K.shot_noise(np.ascontiguousarray(img).reshape(-1), bank.reshape(-1), (oy * bank.shape[1] + ox) * 3,
                 bank.shape[1] * 3, w * 3, 255.0 / SHOT_PHOTONS[severity - 1], out.reshape(-1))
    return out


def _low_light(img: np.ndarray, seed: int, severity: int) -> np.ndarray:
    """The curve and the noise in one vectorised float32 pass (the noise index cut from the bank)."""
    p = _low_light_poly(severity)
    if p is None:
        return _table_noise(img, _low_light_table(severity), seed)
    h, w = img.shape[:2]
    bank = _BANK.index(h, w)
    oy, ox = _offset(seed)
    out = np.empty_like(img)
    K.low_light(np.ascontiguousarray(img).reshape(-1), bank.reshape(-1), (oy * bank.shape[1] + ox) * 3,
                bank.shape[1] * 3, w * 3, p, *_low_light_noise(severity), out.reshape(-1))
    return out


def _table_noise(img: np.ndarray, table: np.ndarray, seed: int) -> np.ndarray:
    h, w = img.shape[:2]
    out = np.empty_like(img)
    K.table_noise(np.ascontiguousarray(img), _BANK.index(h, w), *_offset(seed), table, out)
    return out


def _add_noise(img: np.ndarray, sigma: float, seed: int) -> np.ndarray:
    h, w = img.shape[:2]
    pos, neg = _BANK.parts(h, w, sigma)
    return cv2.subtract(cv2.add(img, _crop(pos, h, w, seed)), _crop(neg, h, w, seed))


def gaussian_noise(img: np.ndarray, severity: int, seed: int) -> np.ndarray:
    _check(img)
    return _add_noise(img, GAUSSIAN_SIGMA[severity - 1] * 255.0, seed)


def shot_noise(img: np.ndarray, severity: int, seed: int) -> np.ndarray:
    """Photon noise: standard deviation sqrt(x / c) on [0, 1], brighter pixels noisier."""
    _check(img)
    return _shot(img, seed, severity)


def defocus_blur(img: np.ndarray, severity: int, seed: int = 0) -> np.ndarray:
    """An out-of-focus lens: two box passes (a tent, close to a disk of the
    radius), run at 1/d resolution (d the largest power of two <= radius / 2,
    at least 4 from radius 4 on) and scaled back up: the blur leaves nothing
    the small image cannot hold. The passes' radii add to 2 r / d, so every
    severity blurs more than the one below. The reduction is repeated exact 2 x 2 means (OpenCV's fast path), the
    enlargement one bilinear warp (cheaper than resize's enlargement); both
    keep pixel centres aligned, edges repeated."""
    _check(img)
    h, w = img.shape[:2]
    r = max(1, int(round(DEFOCUS_RADIUS[severity - 1] * w / 640.0)))
    levels = 0 if r < 4 else max(2, (r // 2).bit_length() - 1)
    d = 1 << levels
    both = max(2, int(2.0 * r / d + 0.5))              # the two passes' radii (small pixels) add to 2 r / d
    k1, k2 = (2 * (both // 2) + 1,) * 2, (2 * (both - both // 2) + 1,) * 2
    if d == 1:
        return cv2.blur(cv2.blur(img, k1), k2)
    return _enlarge(cv2.blur(cv2.blur(_halve(img, levels), k1), k2), d, w, h)


def _enlarge(small: np.ndarray, d: int, w: int, h: int) -> np.ndarray:
    """The w x h frame whose pixel centres sample `small` bilinearly, small
    pixel j standing for full pixels [j d, (j + 1) d) (the inverse of `_halve`),
    edges repeated: one warp, cheaper than `resize`'s enlargement."""
    m = np.float32([[1.0 / d, 0.0, 0.5 / d - 0.5], [0.0, 1.0 / d, 0.5 / d - 0.5]])    # output pixel -> small pixel
    return cv2.warpAffine(small, m, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REPLICATE)


def _halve(img: np.ndarray, levels: int) -> np.ndarray:
    """`levels` times the 2 x 2 block means, an odd side first padded by its
    edge row / column: small pixel j covers full pixels [j d, (j + 1) d). The
    first two rounds in one pass (kernels.quarter_rows, the same bytes) when
    both sides are multiples of 4."""
    h, w = img.shape[:2]
    if levels >= 2 and h % 4 == 0 and w % 4 == 0:
        out = np.empty((h // 4, w // 4, 3), np.uint8)
        K.quarter_rows(_rows(img), out.reshape(h // 4, -1), np.empty(3 * w, np.uint16), np.empty(3 * w, np.uint16))
        img, levels = out, levels - 2
    for _ in range(levels):
        h, w = img.shape[:2]
        if h % 2 or w % 2:
            img = cv2.copyMakeBorder(img, 0, h % 2, 0, w % 2, cv2.BORDER_REPLICATE)
        img = cv2.resize(img, (img.shape[1] // 2, img.shape[0] // 2), interpolation=cv2.INTER_AREA)
    return img


def focal_px(width: int, fov_deg: float) -> float:
    return width / (2.0 * math.tan(math.radians(fov_deg) / 2.0))


def motion_blur_length(severity: int, width: int, fov_deg: float, speed_mps: float, yaw_rate: float) -> int:
    """Blur length in pixels: the image motion during the exposure, from the
    yaw rate (every pixel moves f * yaw_rate px/s) and the forward speed (the
    flow of a point 3 m aside at 10 m, FORWARD_FLOW * f * speed)."""
    f = focal_px(width, fov_deg)
    flow = f * (abs(yaw_rate) + FORWARD_FLOW * abs(speed_mps))
    return max(1, int(round(MOTION_EXPOSURE_S[severity - 1] * flow)))


def motion_blur(img: np.ndarray, severity: int, seed: int = 0, speed_mps: float = OPEN_LOOP_MOTION[0],
                yaw_rate: float = OPEN_LOOP_MOTION[1], fov_deg: float = 64.0) -> np.ndarray:
    """A horizontal smear of `motion_blur_length` pixels (the yaw motion is
    horizontal; the forward flow is approximated by a horizontal one too)."""
    _check(img)
    n = motion_blur_length(severity, img.shape[1], fov_deg, speed_mps, yaw_rate)
    if n <= 1:
        return img.copy()
    if n > BOX_MAX or n >= img.shape[1]:
        return cv2.blur(img, (n, 1))
    return box_blur_rows(img, n)


def box_blur_rows(img: np.ndarray, n: int) -> np.ndarray:
    """A horizontal box of n pixels, the row's ends reflected: the exact rounded
    mean, for 2 <= n <= BOX_MAX (`cv2.blur(img, (n, 1))` is within one grey
    level of it and costs 1.3-1.5x as much from n ~ 10 on). Boxes up to 8
    pixels by doubling (kernels.box_rows, at most 4 passes), longer ones by a
    recurrence over sums of 8 pixels (kernels.box_rows_long: its cost does
    not grow with n, box_rows' does)."""
    h, w = img.shape[:2]
    a = np.empty(3 * (w + n - 1), np.uint16)
    out = np.empty_like(img)
    if n <= K.LONG_BOX_BLOCK:
        K.box_rows(_rows(img), out.reshape(h, -1), n, a, np.empty_like(a), np.empty(3 * w, np.uint16))
    else:
        K.box_rows_long(_rows(img), out.reshape(h, -1), n, a, np.empty_like(a), np.empty(3 * w, np.uint16),
                        np.empty(3 * K.LONG_BOX_RECUR, np.uint16))
    return out


def _rows(img: np.ndarray) -> np.ndarray:
    """The frame as (h, 3 w) bytes (a view when it is contiguous)."""
    return np.ascontiguousarray(img).reshape(img.shape[0], -1)


def brightness(img: np.ndarray, severity: int, seed: int = 0) -> np.ndarray:
    _check(img)
    v = round(BRIGHTNESS_SHIFT[severity - 1] * 255.0)
    return cv2.add(img, (v, v, v, 0))                         # saturating, on every channel


def low_light(img: np.ndarray, severity: int, seed: int) -> np.ndarray:
    """Under-exposed: gain and gamma 1.3 darken the frame, then sensor noise (one pass)."""
    _check(img)
    return _low_light(img, seed, severity)


def contrast(img: np.ndarray, severity: int, seed: int = 0) -> np.ndarray:
    _check(img)
    c = CONTRAST_FACTOR[severity - 1]
    mean = float(img[::8, ::8].mean())                     # the frame's mean grey, from a sparse grid
    b = round((1.0 - c) * mean)
    m = np.array([[c, 0, 0, b], [0, c, 0, b], [0, 0, c, b]], np.float32)
    return cv2.transform(img, m)                           # (x - mean) * c + mean, saturated


def jpeg_compression(img: np.ndarray, severity: int, seed: int = 0) -> np.ndarray:
    """A JPEG round trip of the frame as RGB (4:2:0 chroma, libjpeg-turbo
    through simplejpeg, its fast integer DCT both ways; OpenCV's codec would
    read the array as BGR)."""
    _check(img)
    data = simplejpeg.encode_jpeg(np.ascontiguousarray(img), quality=JPEG_QUALITY[severity - 1], colorspace="RGB",
                                  colorsubsampling="420", fastdct=True)
    return simplejpeg.decode_jpeg(data, colorspace="RGB", fastdct=True, fastupsample=FAST_UPSAMPLE)


def color_quantization(img: np.ndarray, severity: int, seed: int = 0) -> np.ndarray:
    """Fewer bits per channel (5 down to 1), each level at its bin's centre."""
    _check(img)
    step = 2 ** (8 - QUANT_BITS[severity - 1])
    keep = 256 - step                                      # the high bits
    return cv2.add(cv2.bitwise_and(img, (keep, keep, keep, 0)), (step // 2, step // 2, step // 2, 0))


def pixelate(img: np.ndarray, severity: int, seed: int = 0) -> np.ndarray:
    """One sample per b x b block (its centre), repeated over the block; the
    last partial block repeats the last full one's edge. The rows of a block
    are equal: one expanded row per block, copied down the block."""
    _check(img)
    h, w = img.shape[:2]
    b = max(2, int(round(PIXELATE_BLOCK[severity - 1] * w / 1600.0)))
    small = img[b // 2::b, b // 2::b]                  # one sample per block (a strided view: no copy)
    rows = cv2.resize(small, (small.shape[1] * b, small.shape[0]), interpolation=cv2.INTER_NEAREST)
    rows = rows[:, :w] if rows.shape[1] >= w else cv2.copyMakeBorder(rows, 0, 0, 0, w - rows.shape[1],
                                                                      cv2.BORDER_REPLICATE)
    out = np.empty_like(img)
    full = min(h // b, rows.shape[0])
    out[:full * b].reshape(full, b, w, 3)[:] = rows[:full, None]
    if full * b < h:                                   # rows past the last whole block
        out[full * b:] = rows[full] if full < rows.shape[0] else out[full * b - 1]
    return out


def dirt_blobs(seed: int, n: int = DIRT_BLOBS[-1]) -> list[tuple[float, float, float, float, tuple]]:
    """The lens's blobs: (cx, cy, radius, opacity, colour) in units of the frame
    width/height; severity k uses the first DIRT_BLOBS[k-1], so they nest."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        cx, cy = rng.uniform(0.05, 0.95), rng.uniform(0.1, 0.95)
        r = rng.uniform(0.03, 0.08)
        a = rng.uniform(0.75, 0.95)
        shade = rng.uniform(25, 70)
        out.append((cx, cy, r, a, (shade * 0.8, shade * 0.9, shade)))   # BGR-ish brown-grey; used as RGB
    return out


@lru_cache(maxsize=8)
def _dirt_layer(seed: int, severity: int, h: int, w: int):
    """A lens's dirt in its blobs' box, cached (it is static): (y0, x0) of the
    box, the frame weight 0-255 and the premultiplied dirt colour per byte of
    each box row, and per box row the byte span [lo, hi) where the weight is
    below 255 (kernels.blend_dirt blends only there)."""
    alpha = np.zeros((h, w), np.float32)
    col = np.zeros((h, w, 3), np.float32)
    k = DIRT_SCALE[severity - 1]
    for cx, cy, r, a, c in dirt_blobs(seed)[:DIRT_BLOBS[severity - 1]]:
        rad = max(2, int(r * k * w))
        x0, x1 = max(0, int(cx * w) - rad), min(w, int(cx * w) + rad + 1)
        y0, y1 = max(0, int(cy * h) - rad), min(h, int(cy * h) + rad + 1)
        if x1 <= x0 or y1 <= y0:
            continue
        yy, xx = np.ogrid[y0:y1, x0:x1]
        d = np.hypot(xx - cx * w, yy - cy * h) / rad
        blob = a * np.clip((1.0 - d) * 3.0, 0.0, 1.0)                  # soft edge
        roi = alpha[y0:y1, x0:x1]
        new = 1.0 - (1.0 - roi) * (1.0 - blob)                          # overlapping blobs: more opaque
        mix = np.where(new > 0, blob / np.maximum(new, 1e-6), 0.0)[..., None]
        col[y0:y1, x0:x1] = col[y0:y1, x0:x1] * (1 - mix) + np.asarray(c, np.float32) * mix
        alpha[y0:y1, x0:x1] = new
    ys, xs = np.nonzero(alpha > 0)
    if len(ys) == 0:
        return None
    y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
    a = alpha[y0:y1, x0:x1, None]
    keep = np.round(255.0 * (1.0 - a))[..., 0].astype(np.uint8)              # frame weight, 0-255
    dirt = np.round(col[y0:y1, x0:x1] * a).astype(np.uint8)                   # premultiplied dirt colour
    keep3 = np.ascontiguousarray(np.repeat(keep, 3, axis=1))                  # one weight per byte
    dirty = keep3 < 255
    any_ = dirty.any(axis=1)
    lo = np.where(any_, dirty.argmax(axis=1), 0).astype(np.int64)
    hi = np.where(any_, keep3.shape[1] - dirty[:, ::-1].argmax(axis=1), 0).astype(np.int64)
    return int(y0), int(x0), keep3, np.ascontiguousarray(dirt.reshape(dirt.shape[0], -1)), lo, hi


def lens_dirt(img: np.ndarray, severity: int, seed: int) -> np.ndarray:
    """Soft dark blobs on the lens (static: seed it per episode, not per step),
    blended only where the dirt is (each row's dirty span)."""
    _check(img)
    h, w = img.shape[:2]
    src = np.ascontiguousarray(img)
    out = src.copy()
    layer = _dirt_layer(int(seed), int(severity), h, w)
    if layer is not None:
        y0, x0, keep, dirt, lo, hi = layer
        K.blend_dirt(src.reshape(-1), out.reshape(-1), w * 3, y0, x0, keep, dirt, lo, hi)
    return out


PIXEL_FUNCTIONS = {
    "gaussian_noise": gaussian_noise, "shot_noise": shot_noise, "motion_blur": motion_blur,
    "defocus_blur": defocus_blur, "brightness": brightness, "low_light": low_light, "contrast": contrast,
    "jpeg_compression": jpeg_compression, "color_quantization": color_quantization, "pixelate": pixelate,
    "lens_dirt": lens_dirt,
}


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """Peak signal-to-noise ratio in dB (inf for identical images)."""
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return float("inf") if mse == 0 else 10.0 * math.log10(255.0 ** 2 / mse)
