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
    Saturating uint8 OpenCV ops and one fused pass for fog; the sky (infinite
    depth) as a uint8 mask; the night light map at 1/4 resolution."""
    if app.is_clear_day:
        return rgb.copy()
    h, w = depth.shape
    img = rgb
    sky = None
    if app.time_of_day != "day":
        sky = cv2.compare(depth, SKY_DEPTH, cv2.CMP_GT)                      # 255 where depth is infinite
    if app.time_of_day == "night":
        step = 4
        light = np.minimum(_small_light(depth, fov_deg, app.darkness, phase_m, step), 1.2)
        tint = (1.0, 0.95, 0.8)                                              # warm lamps
        small = cv2.merge([cv2.convertScaleAbs(light, alpha=200.0 * t) for t in tint])
        img = cv2.multiply(img, cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR), scale=1.0 / 200.0)
        cv2.copyTo(_flat(h, w, tuple(int(v) for v in NIGHT_SKY)), sky, img)
    elif app.time_of_day == "dusk":
        g = 0.65 - 0.3 * app.darkness
        img = cv2.transform(img, np.diag([1.05 * g, 0.85 * g, 0.7 * g]).astype(np.float32))   # saturating
        cv2.copyTo(_dusk_sky(h, w), sky, img)
    if app.rain > 0:
        r = app.rain
        img = cv2.transform(img, _rain_matrix(round(r, 4)))                  # darker, washed out (saturating)
        if road is not None:                                                 # wet road: a sheen of the sky
            v = round(60.0 * r * (1.0 if app.time_of_day == "day" else 0.3))
            img = cv2.add(img, (v, v, v, 0), mask=np.ascontiguousarray(road).view(np.uint8), dst=img)
        v = round(45.0 * r)
        img = cv2.add(img, (v, v, v, 0), mask=_streaks(h, w, r, seed), dst=img)
    if app.fog > 0:
        col = (205, 208, 212) if app.time_of_day == "day" else (120, 110, 105) if app.time_of_day == "dusk" \
            else (30, 32, 38)
        out = np.empty_like(img)
        _fog_kernel(np.ascontiguousarray(img), np.ascontiguousarray(depth, dtype=np.float32),
                    _fog_table(round(app.fog, 4)), _fog_colour_terms(col), out)
        img = out
    if app.sun_glare > 0:
        img = cv2.add(img, _glare(h, w, round(app.sun_glare, 3)))
    return img if img is not rgb else rgb.copy()


SKY_DEPTH = 3.0e38                   # depth above this is the sky (the renderer writes inf)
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
def _fog_colour_terms(col: tuple) -> np.ndarray:
    """(3, 256): col (255 - t) + 127 per channel and transmission t."""
    t = np.arange(256)
    return np.array([c * (255 - t) + 127 for c in col], np.int32)


@njit(cache=True, nogil=True)
def _fog_kernel(img, depth, table, terms, out):
    """out = (img t + col (255 - t)) / 255, t from the depth's table entry (one integer pass)."""
    h, w = depth.shape
    lim = np.float32((table.shape[0] - 1) / 16.0)           # 1 / FOG_TABLE_STEP entries per metre
    for y in range(h):
        dr = depth[y]
        ir = img[y].reshape(-1)
        orow = out[y].reshape(-1)
        for x in range(w):
            t = np.int32(table[int(min(dr[x], lim) * np.float32(16.0))])
            for c in range(3):
                v = np.int32(ir[3 * x + c]) * t + terms[c, t]
                orow[3 * x + c] = (v + 1 + (v >> 8)) >> 8      # v / 255 for v < 65536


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


def _small_light(depth: np.ndarray, fov_deg: float, darkness: float, phase_m: float, step: int) -> np.ndarray:
    """The night light map at 1/step resolution (see light_map). A point is lit
    by its nearest lamp only (the next is 12.5 m further: < 2e-4 of it)."""
    h, w = depth.shape
    zs = _small(depth, step)
    z = np.minimum(zs, 400.0).astype(np.float32)
    xn, yn = _rays(w, h, fov_deg, step)
    xn, yn = xn[:, :z.shape[1]], yn[:z.shape[0]]
    lat = np.abs(xn * z)                                   # the kerbs are symmetric: the nearer kerb's lamps
    ambient = (0.16 - 0.11 * darkness) * np.exp(-z / 60.0)
    head = _head_columns(w, h, fov_deg, step)[:, :z.shape[1]] * np.minimum(1.0, (9.0 / np.maximum(z, 1.0)) ** 2) \
        * (yn > -0.02)
    first = -((phase_m % LAMP_SPACING_M))
    k = np.clip(np.round((z - first) / LAMP_SPACING_M), 1, 6)          # the nearest of the 6 lamps ahead
    dz = z - (first + LAMP_SPACING_M * k)
    dl = lat - LAMP_LATERAL_M[1]
    lamps = np.exp(-(dz * dz + dl * dl) / (2 * LAMP_RADIUS_M ** 2))
    light = ambient + head + 0.95 * np.minimum(lamps, 1.0)
    light[~np.isfinite(zs)] = 0.0
    return light.astype(np.float32)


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
