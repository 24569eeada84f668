"""A minimal, fast PNG writer for the dataset export.

The export writes four PNGs per sample (RGB, 16-bit depth, two 1-bit masks).
libpng's zlib deflate was about a third of the export's CPU time; ISA-L's
deflate (the `isal` package) is 5-8x faster at a smaller size. The files are
ordinary PNGs (no filtering, one IDAT chunk) that any decoder reads; without
`isal` the standard zlib is used, so only the speed changes.

    encode_rgb(uint8 (H, W, 3)) / encode_gray16(uint16 (H, W)) / encode_mask(bool (H, W)) -> bytes
"""
from __future__ import annotations

import struct
import zlib

import numpy as np

try:  # optional accelerator, same zlib stream format
    from isal import isal_zlib as _z
    _LEVEL = 1
except ImportError:  # pragma: no cover - exercised where isal is missing
    _z, _LEVEL = zlib, 1

SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(data, zlib.crc32(kind)))


def _png(rows: np.ndarray, width: int, height: int, bit_depth: int, color_type: int) -> bytes:
    """`rows`: (H, rowbytes) uint8 scanlines without the filter byte."""
    raw = np.empty((height, rows.shape[1] + 1), np.uint8)
    raw[:, 0] = 0                              # filter type None
    raw[:, 1:] = rows
    ihdr = struct.pack(">IIBBBBB", width, height, bit_depth, color_type, 0, 0, 0)
    return (SIGNATURE + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", _z.compress(raw.data, _LEVEL))
            + _chunk(b"IEND", b""))


def _check(arr: np.ndarray, ndim: int, dtype, what: str) -> np.ndarray:
    arr = np.asarray(arr)
    if arr.ndim != ndim or arr.dtype != dtype or arr.shape[0] < 1 or arr.shape[1] < 1:
        raise ValueError(f"{what}: expected a non-empty {ndim}-D {np.dtype(dtype).name} array, "
                         f"got shape {arr.shape} {arr.dtype}")
    return arr


def encode_rgb(rgb: np.ndarray) -> bytes:
    """8-bit RGB (channel order R, G, B as PNG stores it)."""
    rgb = _check(rgb, 3, np.uint8, "RGB image")
    if rgb.shape[2] != 3:
        raise ValueError(f"RGB image: expected 3 channels, got {rgb.shape[2]}")
    h, w, _ = rgb.shape
    return _png(rgb.reshape(h, w * 3), w, h, 8, 2)


def encode_gray16(img: np.ndarray) -> bytes:
    """16-bit greyscale (PNG stores big-endian samples)."""
    img = _check(img, 2, np.uint16, "16-bit image")
    h, w = img.shape
    return _png(img.astype(">u2").view(np.uint8).reshape(h, w * 2), w, h, 16, 0)


def encode_mask(mask: np.ndarray) -> bytes:
    """1-bit greyscale: True = white (decoders read 255)."""
    mask = _check(mask, 2, np.bool_, "mask")
    h, w = mask.shape
    return _png(np.packbits(mask, axis=1), w, h, 1, 0)
