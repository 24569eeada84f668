"""The fast corruption paths against their plain numpy / OpenCV definitions, on
a frame whose sides are no multiple of any block (the partial edge blocks)."""
import cv2
import numpy as np
import pytest

from sim_eval.stress import corruptions as C
from sim_eval.stress import kernels as K


@pytest.fixture(scope="module")
def img():
    rng = np.random.default_rng(3)
    base = cv2.resize(rng.integers(0, 256, (12, 17, 3), dtype=np.uint8), (331, 187), interpolation=cv2.INTER_CUBIC)
    return np.ascontiguousarray(base)


def _z(img, seed):
    h, w = img.shape[:2]
    oy, ox = C._offset(seed)
    return K.z_of_index()[C._BANK.index(h, w)[oy:oy + h, ox:ox + w]]


@pytest.mark.parametrize("severity", [1, 3, 5])
def test_shot_noise_is_the_formula(img, severity):
    v = img.astype(np.float64)
    want = np.clip(np.round(v + np.sqrt(v * 255.0 / C.SHOT_PHOTONS[severity - 1]) * _z(img, 9)), 0, 255)
    got = C.shot_noise(img, severity, 9).astype(np.float64)
    assert np.abs(got - want).max() <= 1 and np.mean(got != want) < 1e-3      # float32 lanes: rare last-bit ties


@pytest.mark.parametrize("severity", [1, 2, 3, 4, 5])
def test_low_light_is_the_formula(img, severity):
    i = severity - 1
    curve = np.round(255.0 * C.LOW_LIGHT_GAIN[i] * (img.astype(np.float64) / 255.0) ** 1.3)
    want = np.clip(np.round(curve + C.LOW_LIGHT_SIGMA[i] * _z(img, 4)), 0, 255)   # half to even (numpy's)
    got = C.low_light(img, severity, 4).astype(np.float64)
    assert np.array_equal(got, want)


@pytest.mark.parametrize("severity", [1, 3, 5])
def test_pixelate_repeats_the_block_sample(img, severity):
    h, w = img.shape[:2]
    b = max(2, int(round(C.PIXELATE_BLOCK[severity - 1] * w / 1600.0)))
    ys = np.minimum(np.arange(h) // b * b + b // 2, (h - 1 - b // 2) // b * b + b // 2)
    xs = np.minimum(np.arange(w) // b * b + b // 2, (w - 1 - b // 2) // b * b + b // 2)
    assert np.array_equal(C.pixelate(img, severity), img[ys][:, xs])


@pytest.mark.parametrize("d", [2, 3, 6, 11])
def test_defocus_reduction_is_the_padded_block_mean(img, d):
    h, w = img.shape[:2]
    padded = cv2.copyMakeBorder(img, 0, (-h) % d, 0, (-w) % d, cv2.BORDER_REPLICATE)
    want = cv2.resize(padded, (padded.shape[1] // d, padded.shape[0] // d), interpolation=cv2.INTER_AREA)
    assert np.array_equal(C._reduce(img, d), want)


@pytest.mark.parametrize("severity", [1, 5])
def test_lens_dirt_is_the_blend(img, severity):
    h, w = img.shape[:2]
    y0, x0, keep, dirt, lo, hi = C._dirt_layer(5, severity, h, w)
    out = img.copy().reshape(h, -1).astype(np.int64)
    box = out[y0:y0 + keep.shape[0], x0 * 3:x0 * 3 + keep.shape[1]]
    box[:] = np.minimum(np.round(box * keep / 255.0) + dirt, 255)
    got = C.lens_dirt(img, severity, 5)
    assert np.array_equal(got.reshape(h, -1), out) and not np.array_equal(got, img)
