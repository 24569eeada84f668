"""Scene appearance: time of day, fog, rain and low-sun glare, shaded from the
renderer's own buffers (z-depth, road mask, sky = infinite depth), so the
light depends on the geometry; the GT buffers are never changed, only RGB.

Night: a dark ambient that fades with distance, the ego's headlights (a cone
ahead, falling with range squared) and street lamps every LAMP_SPACING_M on
both kerbs (pools of light on what stands near them). Lighting is computed at
1/4 resolution (it is smooth) and scaled up. Other vehicles' own lights are
not modelled yet."""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
from numba import njit

from envs.config import ConfigError

TIMES = ("day", "dusk", "night")
LAMP_SPACING_M = 25.0
LAMP_LATERAL_M = (-7.0, 7.0)       # kerb lines, camera frame (x right)
LAMP_RADIUS_M = 3.0
FOG_BETA = 0.06                    # extinction per metre at fog 1 (visibility ~50 m)
NIGHT_SKY = np.array([8, 12, 28], np.float32)
DUSK_SKY = np.array([214, 140, 96], np.float32)


@dataclass(frozen=True)
class Appearance:
    """The scenario's `appearance:` block (design section 13)."""

    time_of_day: str = "day"
    fog: float = 0.0
    rain: float = 0.0
    sun_glare: float = 0.0
    darkness: float = 0.5           # night/dusk: 0 (moonlit) - 1 (darkest)

    def _validate(self, path: str) -> None:
        if self.time_of_day not in TIMES:
            raise ConfigError(f"{path}.time_of_day", f"{self.time_of_day!r}; allowed: {', '.join(TIMES)}")
        for k in ("fog", "rain", "sun_glare", "darkness"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not 0 <= v <= 1:
                raise ConfigError(f"{path}.{k}", f"{v!r} is out of range; allowed: a number 0-1")
        if self.time_of_day == "night" and self.sun_glare > 0:
            raise ConfigError(f"{path}.sun_glare", "must be 0 at night (there is no sun); allowed with day or dusk")

    @property
    def is_clear_day(self) -> bool:
        return self.time_of_day == "day" and self.fog == 0 and self.rain == 0 and self.sun_glare == 0


@lru_cache(maxsize=8)
def _rays(w: int, h: int, fov_deg: float, step: int):
    f = (w / 2.0) / math.tan(math.radians(fov_deg) / 2.0)
    xn = ((np.arange(0, w, step) + step / 2.0 - w / 2.0) / f).astype(np.float32)[None, :]
    yn = ((np.arange(0, h, step) + step / 2.0 - h / 2.0) / f).astype(np.float32)[:, None]
    return xn, yn


def _small(a: np.ndarray, step: int) -> np.ndarray:
    return a[step // 2::step, step // 2::step]


def _up(a: np.ndarray, w: int, h: int) -> np.ndarray:
    return cv2.resize(a, (w, h), interpolation=cv2.INTER_LINEAR)


def light_map(depth: np.ndarray, fov_deg: float, darkness: float, phase_m: float = 0.0, step: int = 4):
    """(H, W) light level for night: ambient fading with range + headlights + lamps."""
    h, w = depth.shape
    return _up(_small_light(depth, fov_deg, darkness, phase_m, step), w, h)


def apply_appearance(rgb: np.ndarray, depth: np.ndarray, road: np.ndarray | None, app: Appearance,
                     fov_deg: float = 64.0, seed: int = 0, phase_m: float = 0.0) -> np.ndarray:
    """The frame under `app` (rgb is not modified; depth/road only read).
    Saturating uint8 OpenCV ops, one fused pass for fog and one for rain's
    masked adds; the dusk sky
    (infinite depth) as a uint8 mask; the night light map at 1/4 resolution,
    its upscale (OpenCV's INTER_LINEAR, bit for bit), product with the frame
    and the night sky in one fused pass."""
    if app.is_clear_day:
        return rgb.copy()
    h, w = depth.shape
    img = rgb
    sky = None
    if app.time_of_day == "dusk":
        sky = cv2.compare(depth, SKY_DEPTH, cv2.CMP_GT)                      # 255 where depth is infinite
    if app.time_of_day == "night":
        step = 4
        small = _small_light_bytes(depth, fov_deg, app.darkness, phase_m, step)
        if small.shape[0] * step == h and small.shape[1] * step == w and (3 * w) % 64 == 0:
            img = np.empty_like(rgb)
            _night_kernel(np.ascontiguousarray(rgb), small, np.ascontiguousarray(depth, dtype=np.float32),
                          NIGHT_SKY.astype(np.uint8), img)
        else:   # not an exact 4x upscale, or rows OpenCV ends in scalar code (other rounding): OpenCV itself
            img = cv2.multiply(rgb, cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR), scale=1.0 / 200.0)
            img[depth > SKY_DEPTH] = NIGHT_SKY.astype(np.uint8)
    elif app.time_of_day == "dusk":
        g = 0.65 - 0.3 * app.darkness
        img = cv2.transform(img, np.diag([1.05 * g, 0.85 * g, 0.7 * g]).astype(np.float32))   # saturating
        cv2.copyTo(_dusk_sky(h, w), sky, img)
    if app.rain > 0:
        r = app.rain
        img = cv2.transform(img, _rain_matrix(round(r, 4)))                  # darker, washed out (saturating)
        streaks = _streaks(h, w, r, seed)
        if road is not None:                                                 # wet road: a sheen of the sky
            wet = np.ascontiguousarray(road).view(np.uint8)
            v_road = round(60.0 * r * (1.0 if app.time_of_day == "day" else 0.3))
        else:
            wet, v_road = streaks, 0
        _rain_adds(img, wet, streaks, v_road, round(45.0 * r))               # the streaks: brighter lines
    if app.fog > 0:
        col = (205, 208, 212) if app.time_of_day == "day" else (120, 110, 105) if app.time_of_day == "dusk" \
            else (30, 32, 38)
        out = np.empty_like(img)
        _fog_kernel(np.ascontiguousarray(img), np.ascontiguousarray(depth, dtype=np.float32),
                    _fog_table(round(app.fog, 4)), *_fog_colour_rows(col, w), out)
        img = out
    if app.sun_glare > 0:
        img = cv2.add(img, _glare(h, w, round(app.sun_glare, 3)))
    return img if img is not rgb else rgb.copy()


SKY_DEPTH = 3.0e38                   # depth above this is the sky (the renderer writes inf)
SKY_DEPTH_F32 = np.float32(SKY_DEPTH)
SKY_CHUNK = 32                       # _night_kernel tests the sky per chunk of pixels, then per pixel
FOG_TABLE_STEP = 1.0 / 16            # metres per entry of the fog transmission table (the kernel's 16 / m)
FOG_TABLE_SIZE = 16384               # 0 - 1024 m; beyond (and the sky) the last entry


@lru_cache(maxsize=8)
def _fog_table(fog: float) -> np.ndarray:
    """Transmission round(255 exp(-FOG_BETA fog d)) by depth in 1/16 m (within 1 grey
    level of the exact value); the last entry (the far terrain and the sky) the limit 0."""
    d = np.arange(FOG_TABLE_SIZE, dtype=np.float64) * FOG_TABLE_STEP + FOG_TABLE_STEP / 2
    t = np.round(255.0 * np.exp(-FOG_BETA * fog * d)).astype(np.uint8)
    t[-1] = 0
    return t


@lru_cache(maxsize=8)
def _fog_colour_rows(col: tuple, w: int) -> tuple:
    """A row's per-byte fog colour terms, float32 (3 w,): 255 col + 127 and col."""
    return (np.tile(np.array([255 * c + 127 for c in col], np.float32), w), np.tile(np.array(col, np.float32), w))


@njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def _fog_kernel(img, depth, table, colk, colc, out):
    """out = (img t + col (255 - t) + 127) // 255, t from the depth's table entry:
    per row, t for each pixel (a table lookup, scalar) into a row buffer, then
    one vectorised float32 pass, exact (every value is an integer < 2^24;
    floor((v + 1/2) / 255) is v // 255, checked on every byte triple). The
    integer version ran in 64-bit lanes (numba's integer typing): 1.35x slower."""
    h, w = depth.shape
    lim = np.float32((table.shape[0] - 1) / 16.0)           # 1 / FOG_TABLE_STEP entries per metre
    inv = np.float32(1.0 / 255.0)
    trow = np.empty(3 * w, np.float32)
    for y in range(h):
        dr = depth[y]
        for x in range(w):
            t = np.float32(table[int(min(dr[x], lim) * np.float32(16.0))])
            trow[3 * x] = t
            trow[3 * x + 1] = t
            trow[3 * x + 2] = t
        ir = img[y].reshape(-1)
        orow = out[y].reshape(-1)
        for i in range(3 * w):
            t = trow[i]
            v = np.float32(ir[i]) * t + colk[i] - colc[i] * t
            orow[i] = np.uint8(np.int32(np.floor((v + np.float32(0.5)) * inv)))


@njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def _hrow(srow, hb):
    """cv2.resize's INTER_LINEAR horizontal pass for an exact 4x upscale of one
    uint8 row (H, 3): its fixed-point sums / 256 (the taps 768/1280, 256/1792,
    1792/256, 1280/768 of 2048 by x % 4; the edges clamped to the end pixel x 2048)."""
    sw = srow.shape[0]
    for c in range(3):
        v = np.float32(8.0) * np.float32(srow[0, c])
        hb[c] = v
        hb[3 + c] = v
        v = np.float32(8.0) * np.float32(srow[sw - 1, c])
        hb[3 * (4 * sw - 2) + c] = v
        hb[3 * (4 * sw - 1) + c] = v
    for m in range(1, sw):                     # x = 4m - 2 .. 4m + 1 lie between source pixels m - 1 and m
        for c in range(3):
            a = np.float32(srow[m - 1, c])
            b = np.float32(srow[m, c])
            hb[3 * (4 * m - 2) + c] = np.float32(7.0) * a + b
            hb[3 * (4 * m - 1) + c] = np.float32(5.0) * a + np.float32(3.0) * b
            hb[3 * (4 * m) + c] = np.float32(3.0) * a + np.float32(5.0) * b
            hb[3 * (4 * m + 1) + c] = a + np.float32(7.0) * b


@njit(cache=True, nogil=True, boundscheck=False, error_model="numpy", inline="always")
def _lit(ir, h0, h1, k0, k1, orow, lo, hi):
    """orow[lo:hi] = ir x light / 200 (cv2.multiply's arithmetic: (img / 200) x
    light in float32, rounded half to even, saturated), light the vertical pass
    of cv2.resize's INTER_LINEAR on the rows' horizontal sums h0, h1: its SIMD
    path ((a >> 4) b >> 16 per row, summed, (+ 2) >> 2) with every tap a
    multiple of 256, so in float32 exactly: floor(h k / 16), k = tap / 256."""
    scale = np.float32(1.0 / 200.0)
    top = np.float32(255.0)
    for i in range(lo, hi):
        light = np.floor((np.floor(h0[i] * k0) + np.floor(h1[i] * k1) + np.float32(2.0)) * np.float32(0.25))
        orow[i] = np.uint8(np.int32(min(np.rint((np.float32(ir[i]) * scale) * light), top)))


@njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def _night_kernel(img, small, depth, sky, out):
    """out = img x (small scaled up 4x by cv2.resize INTER_LINEAR) / 200 as
    cv2.multiply gives it, the sky colour where the depth is infinite: the
    upscale, multiply, sky mask and its copy in one pass, without the
    full-size light map (written and read again: 1.2 ms of resize at 1600x900).
    The upscale is OpenCV's fixed-point arithmetic (_hrow, _lit), each source
    row's horizontal sums kept for the output rows that use it. The sky is
    counted per chunk of SKY_CHUNK pixels: a chunk all sky is filled, one
    without only lit, a mixed one lit then the sky set per pixel (a per-pixel
    branch over the frame cost ~1 ms)."""
    h, w = depth.shape
    sh = small.shape[0]
    hb = np.empty((2, 3 * w), np.float32)
    tag = np.full(2, -1, np.int64)
    for y in range(h):
        dr = depth[y]
        n = 0
        for x in range(w):                             # a vectorised count (a branch per pixel is not)
            n += dr[x] > SKY_DEPTH_F32
        orow = out[y].reshape(-1)
        if n == w:                                     # sky only
            for x in range(w):
                for c in range(3):
                    orow[3 * x + c] = sky[c]
            continue
        q, r = y // 4, y % 4                           # output y lies between source rows sy, sy + 1 (clamped)
        sy = q - 1 if r < 2 else q
        s0 = min(max(sy, 0), sh - 1)
        s1 = min(max(sy + 1, 0), sh - 1)
        if tag[s0 & 1] != s0:
            _hrow(small[s0], hb[s0 & 1])
            tag[s0 & 1] = s0
        if tag[s1 & 1] != s1:
            _hrow(small[s1], hb[s1 & 1])
            tag[s1 & 1] = s1
        k0 = np.float32((3.0, 1.0, 7.0, 5.0)[r] / 16.0)   # the taps 768, 256, 1792, 1280 / 256, / 16
        k1 = np.float32(0.5) - k0
        h0, h1 = hb[s0 & 1], hb[s1 & 1]
        ir = img[y].reshape(-1)
        _lit(ir, h0, h1, k0, k1, orow, 0, 3 * w)
        if n == 0:
            continue
        for x0 in range(0, w, SKY_CHUNK):              # the sky in runs: chunks all sky or none are common
            x1 = min(x0 + SKY_CHUNK, w)
            k = 0
            for x in range(x0, x1):
                k += dr[x] > SKY_DEPTH_F32
            if k == 0:
                continue
            for x in range(x0, x1):
                if k == x1 - x0 or dr[x] > SKY_DEPTH_F32:
                    for c in range(3):
                        orow[3 * x + c] = sky[c]


@njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def _rain_adds(img, road, streaks, v_road, v_streak):
    """In place: img + v_road where road, + v_streak where streaks (masks, non-zero
    = set), saturated: the two masked cv2.add's in one pass (adds of
    non-negative values saturate the same once or twice). Per row, each
    pixel's sum into a row buffer, then a vectorised float32 pass (exact:
    small integers)."""
    h, w = road.shape
    add = np.empty(3 * w, np.float32)
    a_road = np.float32(v_road)
    a_streak = np.float32(v_streak)
    top = np.float32(255.0)
    for y in range(h):
        rr = road[y]
        sr = streaks[y]
        for x in range(w):
            a = a_road * np.float32(rr[x] != 0) + a_streak * np.float32(sr[x] != 0)
            add[3 * x] = a
            add[3 * x + 1] = a
            add[3 * x + 2] = a
        row = img[y].reshape(-1)
        for i in range(3 * w):
            row[i] = np.uint8(np.int32(min(np.float32(row[i]) + add[i], top)))


@lru_cache(maxsize=8)
def _rain_matrix(r: float) -> np.ndarray:
    """Rain's colour transform: towards the pixel's grey by 0.35 r, then darker by 0.3 r."""
    keep, dark = 1 - 0.35 * r, 1 - 0.3 * r
    return ((np.eye(3) * keep + np.full((3, 3), 0.35 * r / 3.0)) * dark).astype(np.float32)


@lru_cache(maxsize=4)
def _flat(h: int, w: int, colour: tuple) -> np.ndarray:
    return np.full((h, w, 3), colour, np.uint8)


@lru_cache(maxsize=4)
def _dusk_sky(h: int, w: int) -> np.ndarray:
    """The dusk sky: an orange gradient down to the horizon, a full frame (copied where the sky is)."""
    t = np.linspace(0, 1, h, dtype=np.float32)[:, None]
    grad = ((1 - t) * DUSK_SKY * 0.6 + t * DUSK_SKY).astype(np.uint8)            # (h, 3)
    return np.ascontiguousarray(np.broadcast_to(grad[:, None, :], (h, w, 3)))


@lru_cache(maxsize=8)
def _head_columns(w: int, h: int, fov_deg: float, step: int) -> np.ndarray:
    xn, _ = _rays(w, h, fov_deg, step)
    return (1.1 * np.exp(-(xn / 0.3) ** 2)).astype(np.float32)


def _light_args(depth: np.ndarray, fov_deg: float, darkness: float, phase_m: float, step: int):
    """The light map's inputs at 1/step resolution: the depth (a contiguous copy:
    the strided view kept both passes scalar, 0.8 of their 0.9 ms), the ambient
    level and exp of the ambient's and the nearest lamp's arguments, the headlights."""
    h, w = depth.shape
    zs = np.ascontiguousarray(_small(depth, step))
    xn, yn = _rays(w, h, fov_deg, step)
    xn, yn = xn[0, :zs.shape[1]], yn[:zs.shape[0], 0]
    amb_arg, lamp_arg, head = (np.empty(zs.shape, np.float32) for _ in range(3))
    first = -((phase_m % LAMP_SPACING_M))
    _light_terms(zs, xn, yn, _head_columns(w, h, fov_deg, step)[0, :zs.shape[1]], np.float32(first), amb_arg,
                 lamp_arg, head)
    return zs, np.float32(0.16 - 0.11 * darkness), np.exp(amb_arg), np.exp(lamp_arg), head


def _small_light(depth: np.ndarray, fov_deg: float, darkness: float, phase_m: float, step: int) -> np.ndarray:
    """The night light map at 1/step resolution (see light_map). A point is lit
    by its nearest lamp only (the next is 12.5 m further: < 2e-4 of it). Two
    numba passes around numpy's exp (the float32 operations in numpy's order,
    so the map is the all-numpy one's bit for bit, without its temporaries)."""
    args = _light_args(depth, fov_deg, darkness, phase_m, step)
    light = np.empty(args[0].shape, np.float32)
    _light_sum(*args, light)
    return light


NIGHT_TINT = np.array([200.0 * t for t in (1.0, 0.95, 0.8)], np.float32)   # warm lamps; 200: light 1 = grey 200


def _small_light_bytes(depth: np.ndarray, fov_deg: float, darkness: float, phase_m: float, step: int) -> np.ndarray:
    """(h/step, w/step, 3) uint8: the light map capped at 1.2, x 200 x the tint
    per channel, rounded half to even and saturated: what
    `cv2.merge([cv2.convertScaleAbs(min(light, 1.2), alpha=200 t)])` gives, byte
    for byte, in the sum's pass (planes, then merged: interleaved byte stores kept it scalar)."""
    args = _light_args(depth, fov_deg, darkness, phase_m, step)
    planes = np.empty((3,) + args[0].shape, np.uint8)
    _light_sum_bytes(*args, NIGHT_TINT, planes)
    return cv2.merge([planes[0], planes[1], planes[2]])


@njit(cache=True, nogil=True)
def _light_terms(zs, xn, yn, head_cols, first, amb_arg, lamp_arg, head):
    """Per point: the ambient's and the nearest lamp's exp arguments and the headlight term."""
    far = np.float32(400.0)
    one = np.float32(1.0)
    spacing = np.float32(LAMP_SPACING_M)
    kerb = np.float32(LAMP_LATERAL_M[1])
    two_r2 = np.float32(2 * LAMP_RADIUS_M ** 2)
    for i in range(zs.shape[0]):
        below = np.float32(yn[i] > np.float32(-0.02))
        for j in range(zs.shape[1]):
            z = min(zs[i, j], far)
            lat = abs(xn[j] * z)                       # the kerbs are symmetric: the nearer kerb's lamps
            amb_arg[i, j] = -z / np.float32(60.0)
            r = np.float32(9.0) / max(z, one)
            head[i, j] = head_cols[j] * min(one, r * r) * below
            k = min(max(np.rint((z - first) / spacing), one), np.float32(6.0))   # the nearest of the 6 lamps ahead
            dz = z - (first + spacing * k)
            dl = lat - kerb
            lamp_arg[i, j] = -(dz * dz + dl * dl) / two_r2


@njit(cache=True, nogil=True)
def _light_sum(zs, amb, amb_exp, lamp_exp, head, out):
    """ambient + headlights + lamps; 0 where the depth is not finite (the sky)."""
    one = np.float32(1.0)
    for i in range(zs.shape[0]):
        for j in range(zs.shape[1]):
            v = amb * amb_exp[i, j] + head[i, j] + np.float32(0.95) * min(lamp_exp[i, j], one)
            out[i, j] = v if np.isfinite(zs[i, j]) else np.float32(0.0)


@njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def _light_sum_bytes(zs, amb, amb_exp, lamp_exp, head, tint, out):
    """_light_sum's value v, then min(v, 1.2) x tint[c] rounded half to even and
    saturated into out[c] (convertScaleAbs' arithmetic: float32 product, cvRound)."""
    one = np.float32(1.0)
    cap = np.float32(1.2)
    top = np.float32(255.0)
    t0, t1, t2 = tint[0], tint[1], tint[2]
    for i in range(zs.shape[0]):
        for j in range(zs.shape[1]):
            v = amb * amb_exp[i, j] + head[i, j] + np.float32(0.95) * min(lamp_exp[i, j], one)
            v = min(v if np.isfinite(zs[i, j]) else np.float32(0.0), cap)
            out[0, i, j] = np.uint8(np.int32(min(np.rint(abs(v * t0)), top)))
            out[1, i, j] = np.uint8(np.int32(min(np.rint(abs(v * t1)), top)))
            out[2, i, j] = np.uint8(np.int32(min(np.rint(abs(v * t2)), top)))


def _streaks(h: int, w: int, rain: float, seed: int) -> np.ndarray:
    """Rain streaks: short bright slanted lines (seeded per frame), as a uint8 mask drawn in one call."""
    layer = np.zeros((h, w), np.uint8)
    rng = np.random.default_rng(seed)
    n = int(300 * rain * w * h / (1600 * 900)) + 1
    xs, ys = rng.integers(0, w, n), rng.integers(0, h, n)
    ln = (rng.uniform(0.02, 0.05, n) * h).astype(int)
    ends = np.stack([np.column_stack([xs, ys]), np.column_stack([(xs - ln * 0.25).astype(int), ys + ln])], axis=1)
    cv2.polylines(layer, list(ends.astype(np.int32)), False, 255, 1)
    return layer


@lru_cache(maxsize=8)
def _glare(h: int, w: int, g: float) -> np.ndarray:
    """A low sun above the horizon to the right: a bloom and a veil over the frame."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    cx, cy = 0.72 * w, 0.3 * h
    r2 = ((xx - cx) ** 2 + (yy - cy) ** 2) / (0.18 * w) ** 2
    v = g * (230.0 * np.exp(-r2) + 35.0)
    return np.clip(np.round(np.stack([v, v * 0.95, v * 0.8], axis=2)), 0, 255).astype(np.uint8)   # warm
