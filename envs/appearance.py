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
    Saturating uint8 OpenCV ops where it can (rain works in float32)."""
    if app.is_clear_day:
        return rgb.copy()
    h, w = depth.shape
    img = rgb
    sky = None
    if app.time_of_day != "day":
        sky = ~np.isfinite(depth)
    if app.time_of_day == "night":
        step = 4
        light = np.minimum(_small_light(depth, fov_deg, app.darkness, phase_m, step), 1.2)
        tint = (1.0, 0.95, 0.8)                                              # warm lamps
        small = cv2.merge([np.clip(light * (200.0 * t), 0, 255).astype(np.uint8) for t in tint])
        img = cv2.multiply(img, cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR), scale=1.0 / 200.0)
        img[sky] = NIGHT_SKY.astype(np.uint8)
    elif app.time_of_day == "dusk":
        g = 0.65 - 0.3 * app.darkness
        img = cv2.multiply(img, (1.05 * g, 0.85 * g, 0.7 * g, 0))
        rows = np.nonzero(sky.any(axis=1))[0]
        if len(rows):
            t = np.linspace(0, 1, h, dtype=np.float32)[:, None]
            grad = ((1 - t) * DUSK_SKY * 0.6 + t * DUSK_SKY).astype(np.uint8)        # (h, 3)
            ys, xs = np.nonzero(sky[:rows.max() + 1])
            img[ys, xs] = grad[ys]
    if app.rain > 0:
        r = app.rain
        f = img.astype(np.float32)
        grey = f.mean(axis=2, keepdims=True)
        f = (f * (1 - 0.35 * r) + grey * 0.35 * r) * (1 - 0.3 * r)             # darker, washed out
        if road is not None:                                                   # wet road: a sheen of the sky
            f[road] += 60.0 * r * (1.0 if app.time_of_day == "day" else 0.3)
        f += _streaks(h, w, r, seed)[..., None]
        img = np.clip(f, 0, 255).astype(np.uint8)
    if app.fog > 0:
        t = cv2.exp((-FOG_BETA * app.fog) * np.minimum(depth, 1e4).astype(np.float32))
        t8 = cv2.convertScaleAbs(t, alpha=255.0)
        t3 = cv2.merge([t8, t8, t8])
        col = (205, 208, 212) if app.time_of_day == "day" else (120, 110, 105) if app.time_of_day == "dusk" \
            else (30, 32, 38)
        img = cv2.add(cv2.multiply(img, t3, scale=1.0 / 255.0),
                      cv2.multiply(cv2.bitwise_not(t3), (*col, 0), scale=1.0 / 255.0))
    if app.sun_glare > 0:
        img = cv2.add(img, _glare(h, w, round(app.sun_glare, 3)))
    return img if img is not rgb else rgb.copy()


def _small_light(depth: np.ndarray, fov_deg: float, darkness: float, phase_m: float, step: int) -> np.ndarray:
    """The night light map at 1/step resolution (see light_map)."""
    h, w = depth.shape
    zs = _small(depth, step)
    z = np.minimum(zs, 400.0).astype(np.float32)
    xn, yn = _rays(w, h, fov_deg, step)
    xn, yn = xn[:, :z.shape[1]], yn[:z.shape[0]]
    lat = xn * z
    ambient = (0.16 - 0.11 * darkness) * np.exp(-z / 60.0)
    head = 1.1 * np.exp(-(xn / 0.3) ** 2) * np.minimum(1.0, (9.0 / np.maximum(z, 1.0)) ** 2) * (yn > -0.02)
    lamps = np.zeros_like(z)
    first = -((phase_m % LAMP_SPACING_M))
    for k in range(6):
        lx = first + LAMP_SPACING_M * (k + 1)
        for ly in LAMP_LATERAL_M:
            lamps += np.exp(-((z - lx) ** 2 + (lat - ly) ** 2) / (2 * LAMP_RADIUS_M ** 2))
    light = ambient + head + 0.95 * np.minimum(lamps, 1.0)
    light[~np.isfinite(zs)] = 0.0
    return light.astype(np.float32)


def _streaks(h: int, w: int, rain: float, seed: int) -> np.ndarray:
    """Rain streaks: short bright slanted lines (seeded per frame)."""
    layer = np.zeros((h, w), np.float32)
    rng = np.random.default_rng(seed)
    n = int(300 * rain * w * h / (1600 * 900)) + 1
    xs, ys = rng.integers(0, w, n), rng.integers(0, h, n)
    ln = (rng.uniform(0.02, 0.05, n) * h).astype(int)
    for x, y, L in zip(xs, ys, ln):
        cv2.line(layer, (int(x), int(y)), (int(x - L * 0.25), int(y + L)), 45.0 * rain, 1)
    return layer


@lru_cache(maxsize=8)
def _glare(h: int, w: int, g: float) -> np.ndarray:
    """A low sun above the horizon to the right: a bloom and a veil over the frame."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    cx, cy = 0.72 * w, 0.3 * h
    r2 = ((xx - cx) ** 2 + (yy - cy) ** 2) / (0.18 * w) ** 2
    v = g * (230.0 * np.exp(-r2) + 35.0)
    return np.clip(np.round(np.stack([v, v * 0.95, v * 0.8], axis=2)), 0, 255).astype(np.uint8)   # warm
