import cv2
import numpy as np
import pytest

from sim_eval import png


def _decode(b: bytes, flag=cv2.IMREAD_UNCHANGED) -> np.ndarray:
    out = cv2.imdecode(np.frombuffer(b, np.uint8), flag)
    assert out is not None, "not a decodable PNG"
    return out


@pytest.mark.parametrize("h, w", [(1, 1), (7, 13), (360, 640)])
def test_png_round_trips_exactly(h, w):
    rng = np.random.default_rng(h * w)
    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    np.testing.assert_array_equal(cv2.cvtColor(_decode(png.encode_rgb(rgb), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB), rgb)
    g16 = rng.integers(0, 65536, (h, w), dtype=np.uint16)
    out = _decode(png.encode_gray16(g16))
    assert out.dtype == np.uint16
    np.testing.assert_array_equal(out, g16)
    mask = rng.random((h, w)) > 0.5
    np.testing.assert_array_equal(_decode(png.encode_mask(mask)) > 0, mask)


def test_png_rejects_wrong_arrays():
    with pytest.raises(ValueError, match="RGB image"):
        png.encode_rgb(np.zeros((4, 4), np.uint8))
    with pytest.raises(ValueError, match="16-bit"):
        png.encode_gray16(np.zeros((4, 4), np.float32))
    with pytest.raises(ValueError, match="mask"):
        png.encode_mask(np.zeros((0, 4), bool))
