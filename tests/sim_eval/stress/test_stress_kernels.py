"""The fast corruption paths against their plain numpy / OpenCV definitions, on
a frame whose sides are no multiple of any block (the partial edge blocks)."""
import io

import cv2
import numpy as np
import pytest
from PIL import Image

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


@pytest.mark.parametrize("severity", [1, 2, 3, 4, 5])
def test_low_light_polynomial_rounds_to_the_curve(img, severity):
    """The vectorised path (tone curve as a polynomial) is taken and gives the
    table's value for every (grey level, noise index) pair; the table path
    (its fallback) gives the same frame."""
    assert C._low_light_poly(severity) is not None
    assert np.array_equal(C.low_light(img, severity, 4), C._table_noise(img, C._low_light_table(severity), 4))


@pytest.mark.parametrize("severity", [1, 3, 5])
def test_pixelate_repeats_the_block_sample(img, severity):
    h, w = img.shape[:2]
    b = max(2, int(round(C.PIXELATE_BLOCK[severity - 1] * w / 1600.0)))
    ys = np.minimum(np.arange(h) // b * b + b // 2, (h - 1 - b // 2) // b * b + b // 2)
    xs = np.minimum(np.arange(w) // b * b + b // 2, (w - 1 - b // 2) // b * b + b // 2)
    assert np.array_equal(C.pixelate(img, severity), img[ys][:, xs])


@pytest.mark.parametrize("levels", [1, 2, 3])
def test_defocus_reduction_is_the_padded_block_mean(img, levels):
    """Repeated 2 x 2 means equal the d x d block means of the edge-padded frame
    (d = 2^levels), up to one grey level of rounding per halving."""
    h, w = img.shape[:2]
    d = 2 ** levels
    padded = cv2.copyMakeBorder(img, 0, (-h) % d, 0, (-w) % d, cv2.BORDER_REPLICATE).astype(np.float64)
    want = padded.reshape(padded.shape[0] // d, d, padded.shape[1] // d, d, 3).mean(axis=(1, 3))
    got = C._halve(img, levels).astype(np.float64)
    assert got.shape == want.shape
    inner = np.abs(got - want)[:-1, :-1]               # the last block row / column: padding at a coarser level
    assert inner.max() <= levels and np.abs(got - want).max() <= 8


def _rounded_halvings(img, levels):
    """The plain reference: `levels` times (a + b + c + d + 2) // 4 over 2 x 2 blocks, odd sides edge-padded."""
    out = img.astype(np.int64)
    for _ in range(levels):
        out = np.pad(out, ((0, out.shape[0] % 2), (0, out.shape[1] % 2), (0, 0)), mode="edge")
        out = (out[0::2, 0::2] + out[1::2, 0::2] + out[0::2, 1::2] + out[1::2, 1::2] + 2) // 4
    return out.astype(np.uint8)


@pytest.mark.parametrize("shape", [(360, 640), (364, 644), (900, 1600), (8, 12), (12, 4)])
def test_defocus_reduction_is_the_rounded_halvings(shape):
    """kernels.quarter_rows (sides multiples of 4) gives the bytes of two rounded
    2 x 2 means, as cv2.resize's INTER_AREA halving does, then the odd levels."""
    rng = np.random.default_rng(shape[0])
    img = rng.integers(0, 256, shape + (3,), dtype=np.uint8)
    half = cv2.resize(img, (shape[1] // 2, shape[0] // 2), interpolation=cv2.INTER_AREA)
    assert np.array_equal(half, _rounded_halvings(img, 1))                   # OpenCV's own rounding
    for levels in (2, 3, 4):
        assert np.array_equal(C._halve(img, levels), _rounded_halvings(img, levels)), levels


def test_defocus_upscale_keeps_pixel_centres(img):
    """The warp back to full size puts each small pixel's value at its block's
    centre: a frame constant per d x d block comes back unchanged inside the blocks."""
    d = 4
    small = img[::7, ::7][:20, :30].copy()
    big = np.repeat(np.repeat(small, d, axis=0), d, axis=1)
    back = C._enlarge(small, d, big.shape[1], big.shape[0])
    assert np.array_equal(C._halve(big, 2), small)
    centres = (slice(d // 2 - 1, None, d), slice(d // 2 - 1, None, d))
    assert np.abs(back[centres].astype(int) - big[centres].astype(int)).max() <= 40    # a quarter pixel off centre
    assert np.abs(back.astype(int) - big.astype(int)).mean() < np.abs(np.roll(back, d, 1).astype(int) - big).mean()


def _pil_jpeg(img, quality):
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, "JPEG", quality=quality, subsampling=2)       # Pillow: RGB, 4:2:0
    return np.asarray(Image.open(buf).convert("RGB"))


@pytest.mark.parametrize("severity", [1, 3, 5])
def test_jpeg_compresses_the_frame_as_rgb(img, severity):
    """The round trip treats the frame as RGB (as Pillow does): an encoder fed
    the channels as BGR puts the luma and chroma errors in the wrong channels."""
    q = C.JPEG_QUALITY[severity - 1]
    ref = _pil_jpeg(img, q)
    got = C.jpeg_compression(img, severity)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, q])          # OpenCV reads the array as BGR
    as_bgr = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    assert got.shape == img.shape and got.dtype == np.uint8
    assert C.psnr(got, ref) >= 38.0
    assert C.psnr(got, ref) > C.psnr(as_bgr, ref) + 3.0


def _box_kernels(img, n):
    """The row kernels' outputs for a box of n: box_rows (exact for every n <= BOX_MAX)
    and, for n > LONG_BOX_BLOCK, box_rows_long."""
    h, w = img.shape[:2]
    a = np.empty(3 * (w + n - 1), np.uint16)
    rows = np.empty_like(img)
    K.box_rows(C._rows(img), rows.reshape(h, -1), n, a, np.empty_like(a), np.empty(3 * w, np.uint16))
    if n <= K.LONG_BOX_BLOCK:
        return rows, rows
    long_ = np.empty_like(img)
    K.box_rows_long(C._rows(img), long_.reshape(h, -1), n, a, np.empty_like(a), np.empty(3 * w, np.uint16),
                    np.empty(3 * K.LONG_BOX_RECUR, np.uint16))
    return rows, long_


def _reflected_box_mean(img, n):
    w = img.shape[1]
    left = n // 2
    idx = np.arange(w)[:, None] + np.arange(-left, n - left)[None, :]
    idx = np.abs(idx)
    idx = np.where(idx >= w, 2 * (w - 1) - idx, idx)
    return np.floor(img[:, idx, :].astype(np.int64).sum(axis=2) / n + 0.5)


@pytest.mark.parametrize("n", [2, 3, 7, 8, 9, 10, 17, 37, 77, 118, 255, 257])
def test_box_rows_is_the_reflected_box_mean(img, n):
    """The horizontal box of n pixels (motion blur) equals the rounded mean of
    the window [x - n // 2, x + (n - 1) // 2], row ends reflected (BORDER_REFLECT_101)."""
    img = np.ascontiguousarray(np.concatenate([img, img[:, ::-1]], axis=1)[:, :300])   # a row longer than n
    want = _reflected_box_mean(img, n)
    rows, long_ = _box_kernels(img, n)
    assert np.array_equal(rows, want) and np.array_equal(long_, want)
    assert np.array_equal(C.box_blur_rows(img, n), want)
    assert np.abs(C.box_blur_rows(img, n).astype(int) - cv2.blur(img, (n, 1))).max() <= 1


@pytest.mark.parametrize("w", [10, 16, 17, 30])
def test_box_rows_long_on_rows_about_one_recurrence(img, w):
    """Rows not longer than the recurrence's first 16 sums (those only) and just longer."""
    img = np.ascontiguousarray(img[:5, :w])
    for n in (9, 12, w - 1):
        if 9 <= n < w:
            assert np.array_equal(_box_kernels(img, n)[1], _reflected_box_mean(img, n)), (w, n)


def test_mean_scale_rounds_every_sum():
    """int(sum * inv + bias) in float32 = floor(sum / n + 1/2) for every window sum of every n."""
    for n in range(2, C.BOX_MAX + 1):
        inv, bias = K._mean_scale(n)
        total = np.arange(255 * n + 1)
        got = (total.astype(np.float32) * np.float32(inv) + np.float32(bias)).astype(np.int64)
        assert np.array_equal(got, (2 * total + n) // (2 * n)), n


@pytest.mark.parametrize("severity", [1, 5])
def test_lens_dirt_is_the_blend(img, severity):
    h, w = img.shape[:2]
    y0, x0, keep, dirt, lo, hi = C._dirt_layer(5, severity, h, w)
    out = img.copy().reshape(h, -1).astype(np.int64)
    box = out[y0:y0 + keep.shape[0], x0 * 3:x0 * 3 + keep.shape[1]]
    box[:] = np.minimum(np.round(box * keep / 255.0) + dirt, 255)
    got = C.lens_dirt(img, severity, 5)
    assert np.array_equal(got.reshape(h, -1), out) and not np.array_equal(got, img)
