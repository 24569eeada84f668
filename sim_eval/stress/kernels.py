"""Numba kernels of the sensor corruptions that OpenCV cannot do in one
saturating op, or does slowly: value-dependent noise driven by a per-pixel
noise index, computed in vectorised float32 lanes (shot noise: its square
root; low light: its tone curve as a polynomial exact after rounding, the
(value, noise index) table as the fallback), the horizontal box of motion blur (sums
by doubling over a row in cache) and the lens-dirt blend (vectorised over
each row's dirty span). Loops index slices with the loop variable: an
offset index (`a[i + k]`) gets numba's negative-index wrap, which keeps
LLVM from vectorising the loop."""
from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

Z_LEVELS = 64           # noise index q: a standard normal in 1/8 steps, z = (q - 31.5) / 8 (|z| < 4)


def z_of_index() -> np.ndarray:
    """The normal value each noise index stands for."""
    return (np.arange(Z_LEVELS) - (Z_LEVELS / 2 - 0.5)) / 8.0


def index_of_z(z: np.ndarray) -> np.ndarray:
    """Standard normals as noise indices (uint8, 0..Z_LEVELS-1)."""
    return np.clip(np.floor(z * 8.0 + Z_LEVELS / 2), 0, Z_LEVELS - 1).astype(np.uint8)


LONG_BOX_LEVELS = 3     # box_rows_long: sums of 2^3 pixels (3 doublings) ...
LONG_BOX_BLOCK = 1 << LONG_BOX_LEVELS
LONG_BOX_RECUR = 2 * LONG_BOX_BLOCK     # ... in a recurrence 16 pixels long (48 elements: 3 vectors of 16)
PREFETCH_ROWS = 2       # rows ahead the noise kernels touch (a cold frame costs ~0.6 ms more without)


@intrinsic
def _prefetch(typingctx, arr, idx):
    """prefetch(arr, i): LLVM's read prefetch of arr's element i into L1
    (PREFETCHT0); it never faults, whatever i."""
    def codegen(context, builder, signature, args):
        ptr = builder.gep(context.make_array(signature.args[0])(context, builder, args[0]).data, [args[1]])
        i32 = ir.IntType(32)
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.VoidType(), [ptr.type, i32, i32, i32]),
                                            "llvm.prefetch.p0")
        builder.call(fn, [ptr, ir.Constant(i32, 0), ir.Constant(i32, 3), ir.Constant(i32, 1)])
        return context.get_dummy_value()
    return types.void(arr, types.intp), codegen


@njit(cache=True, nogil=True, boundscheck=False, error_model="numpy", inline="always")
def _touch(a, lo, n):
    """Prefetches a[lo:lo + n] (clipped to the array), one per 64-byte line: the
    compute-heavy loops below keep few cache misses in flight, so a frame not
    in cache stalls them; fetching a row ahead lets the misses overlap. A
    prefetch instruction, not a load (session 10 read one byte per line):
    6-8% off motion blur, nothing waits for it. Returns 0 (the callers' byte
    of no meaning)."""
    for j in range(lo, min(lo + n, a.shape[0]), 64):
        _prefetch(a, j)
    return np.uint8(0)


@njit(cache=True, nogil=True, fastmath=True, error_model="numpy", boundscheck=False)
def shot_noise(img, bank, start, bank_row, row, k, out):
    """out = round(v + sqrt(v k) z) (half up; exact halves are rare), saturated: photon noise of std sqrt(v k)
    at the value v, z = (q - 31.5) / 8 from the noise index q. img and out are
    flat frames of `row` bytes a row; bank is flat, the frame's first byte at
    `start`, its rows `bank_row` bytes apart. Returns a byte of no meaning (_touch)."""
    k = np.float32(k)
    acc = np.uint8(0)
    for y in range(out.shape[0] // row):
        acc |= _touch(img, (y + PREFETCH_ROWS) * row, row)
        ir = img[y * row:(y + 1) * row]
        br = bank[start + y * bank_row:start + y * bank_row + row]
        orow = out[y * row:(y + 1) * row]
        for i in range(row):
            v = np.float32(ir[i])
            z = np.float32(br[i]) * np.float32(0.125) - np.float32(31.5 / 8)
            o = min(max(v + np.sqrt(v * k) * z + np.float32(0.5), np.float32(0.0)), np.float32(255.0))
            orow[i] = np.uint8(np.int32(o))
    return acc


@njit(cache=True, nogil=True, fastmath=True, error_model="numpy", boundscheck=False)
def low_light(img, bank, start, bank_row, row, p, a1, a0, out):
    """out = rint(rint(curve(v)) + a1 q + a0), saturated (rint: half to even):
    the tone curve a degree-6 polynomial p (coefficients p[0] + p[1] v + ...)
    whose rounding is the curve's exactly (corruptions checks it on all 256
    values), the noise a1 q + a0 = sigma z(q) exact in float32. All in
    vectorised float32 lanes: no table gather (LLVM emits none here), which
    made the table version scalar. Layout and return as shot_noise."""
    p0, p1, p2, p3, p4, p5, p6 = p[0], p[1], p[2], p[3], p[4], p[5], p[6]
    a1 = np.float32(a1)
    a0 = np.float32(a0)
    acc = np.uint8(0)
    for y in range(out.shape[0] // row):
        acc |= _touch(img, (y + PREFETCH_ROWS) * row, row)
        ir = img[y * row:(y + 1) * row]
        br = bank[start + y * bank_row:start + y * bank_row + row]
        orow = out[y * row:(y + 1) * row]
        for i in range(row):
            x = np.float32(ir[i])
            c = (((((p6 * x + p5) * x + p4) * x + p3) * x + p2) * x + p1) * x + p0
            o = np.rint(np.rint(c) + (np.float32(br[i]) * a1 + a0))
            orow[i] = np.uint8(np.int32(min(max(o, np.float32(0.0)), np.float32(255.0))))
    return acc


@njit(cache=True, nogil=True)
def table_noise(img, bank, oy, ox, table, out):
    """out = table[v, q]: the value v with the noise of index q at that pixel
    (q from `bank` at offset (oy, ox)); table is (256, Z_LEVELS) uint8. Low
    light's fallback (scalar: one gather a byte) if its polynomial misses."""
    h, w, _ = img.shape
    n = w * 3
    tf = table.reshape(-1)
    for y in range(h):
        ir = img[y].reshape(-1)
        br = bank[y + oy].reshape(-1)[ox * 3: ox * 3 + n]
        orow = out[y].reshape(-1)
        for i in range(n):
            orow[i] = tf[(np.int32(ir[i]) << 6) | np.int32(br[i])]


@njit(cache=True, nogil=True, boundscheck=False, inline="always")
def _add_shifted(src, dst, shift, count):
    """dst[:count] = src[:count] + src[shift:shift + count] (slices, not offset
    indices: numba's negative-index wrap on `i + shift` stops vectorisation)."""
    lo = src[:count]
    hi = src[shift:shift + count]
    out = dst[:count]
    for i in range(count):
        out[i] = lo[i] + hi[i]


@njit(cache=True, nogil=True, boundscheck=False, inline="always")
def _accumulate(acc, src, start, count, first):
    part = src[start:start + count]
    if first:
        for i in range(count):
            acc[i] = part[i]
    else:
        for i in range(count):
            acc[i] += part[i]


@njit(cache=True, nogil=True, inline="always")
def _mean_scale(n):
    """(inv, bias) with int(sum * inv + bias) = floor(sum / n + 1/2) exactly in
    float32 for every sum <= 255 n (n <= 257): sum / n + 1/2 is a multiple of
    1 / (2 n), so a non-integer is >= 1 / (2 n) below the next integer and the
    bias's extra 1 / (4 n) (>= 1e-3) lifts exact halves over float32's error
    (< 5e-5) without reaching it. Float lanes: the fixed-point product needs 64
    bits in numba's typing, which LLVM ran in 4 slow lanes."""
    return np.float32(1.0 / n), np.float32(0.5 + 0.25 / n)


@njit(cache=True, nogil=True, boundscheck=False)
def box_rows(img, out, n, a, b, acc):
    """out = the mean of the n pixels [x - n // 2, x + (n - 1) // 2] of each row
    (OpenCV's box anchor; the row's ends reflected as BORDER_REFLECT_101),
    rounded half up (_mean_scale).
    Sums of 2^k pixels are built by doubling and the n-sum from the binary
    digits of n: O(log n) vectorised passes over a row in cache, in uint16
    (n <= 257). img and out are (h, 3 w) uint8; a and b hold a padded row
    (3 (w + n - 1) uint16), acc a row (3 w uint16)."""
    m = img.shape[1]
    w = m // 3
    left = n // 2
    total = 3 * (w + n - 1)
    inv, bias = _mean_scale(n)
    flat = img.reshape(-1)
    ahead = np.uint8(0)
    for y in range(img.shape[0]):
        ahead |= _touch(flat, (y + PREFETCH_ROWS) * m, m)
        _pad_row(img[y], a, w, n, left)
        p, off, rest, flip, first = 1, 0, n, False, True
        while True:                                        # cur[i] = the sum of p pixels from byte i
            cur = b if flip else a
            if rest & 1:
                if rest == 1:
                    break
                _accumulate(acc, cur, 3 * off, m, first)
                first = False
                off += p
            rest >>= 1
            _add_shifted(cur, a if flip else b, 3 * p, total - 3 * (2 * p - 1))
            flip = not flip
            p *= 2
        last = cur[3 * off:3 * off + m]
        orow = out[y]
        if first:
            for i in range(m):
                orow[i] = np.uint8(np.int32(np.float32(last[i]) * inv + bias))
        else:
            for i in range(m):
                orow[i] = np.uint8(np.int32(np.float32(acc[i] + last[i]) * inv + bias))
    return ahead


@njit(cache=True, nogil=True, boundscheck=False)
def _pad_row(row, a, w, n, left):
    """a[3 left:3 (left + w)] = the row, its ends reflected (BORDER_REFLECT_101) out to 3 (w + n - 1) values."""
    m = 3 * w
    body = a[3 * left:3 * left + m]
    for i in range(m):
        body[i] = row[i]
    for j in range(left):                              # x = j - left < 0 reflects to left - j
        x = min(left - j, w - 1)
        for c in range(3):
            a[3 * j + c] = row[3 * x + c]
    for j in range(left + w, w + n - 1):               # x = j - left >= w reflects to 2 (w - 1) - x
        x = max(2 * (w - 1) - (j - left), 0)
        for c in range(3):
            a[3 * j + c] = row[3 * x + c]


@njit(cache=True, nogil=True, boundscheck=False)
def box_rows_long(img, out, n, a, b, s, r):
    """box_rows' output for boxes longer than LONG_BOX_BLOCK at a cost that
    does not grow with n: B the sums of k = LONG_BOX_BLOCK pixels (doublings),
    the window sums by the recurrence s[x] = s[x - 2 k] + B[x + n - 2 k] +
    B[x + n - k] - B[x - 2 k] - B[x - k], one vectorised loop: its distance is
    a constant (LLVM vectorises within it) of 48 elements, a multiple of the
    16-lane vector, so each load is forwarded whole from one earlier store (at
    a distance of 24 the loads straddled two stores and the loop ran at a
    quarter speed); each sum is rounded in the same loop. The first 2 k sums
    are n // k B's plus the n % k pixels left (r, from the doublings' partial
    sums). img, out, a, b as box_rows; s holds a row (3 w uint16), r 3
    LONG_BOX_RECUR."""
    m = img.shape[1]
    w = m // 3
    left = n // 2
    total = 3 * (w + n - 1)
    k = LONG_BOX_BLOCK
    d = LONG_BOX_RECUR
    q = n // k
    rest = n - q * k
    first = min(d, w)
    inv, bias = _mean_scale(n)
    flat = img.reshape(-1)
    ahead = np.uint8(0)
    for y in range(img.shape[0]):
        ahead |= _touch(flat, (y + PREFETCH_ROWS) * m, m)
        _pad_row(img[y], a, w, n, left)
        r[:] = 0
        cur = a
        p = 1
        off = q * k                                    # the first windows' leftover pixels start here
        flip = False
        for j in range(LONG_BOX_LEVELS):               # cur[i] = the sum of p pixels from byte i
            if (rest >> j) & 1:
                part = cur[3 * off:3 * off + 3 * first]
                for i in range(3 * first):
                    r[i] += part[i]
                off += p
            _add_shifted(cur, b if not flip else a, 3 * p, total - 3 * (2 * p - 1))
            flip = not flip
            cur = b if flip else a
            p *= 2
        s0 = s[:3 * first]
        for i in range(3 * first):
            s0[i] = r[i]
        for t in range(q):
            part = cur[3 * t * k:3 * t * k + 3 * first]
            for i in range(3 * first):
                s0[i] += part[i]
        if first < w:
            count = m - 3 * d
            h1 = cur[3 * n:3 * n + count]
            h2 = cur[3 * (n + k):3 * (n + k) + count]
            l1 = cur[3 * k:3 * k + count]
            l0 = cur[:count]
            orest = out[y, 3 * LONG_BOX_RECUR:]
            for i in range(count):
                v = np.uint16(s[i] + h1[i] + h2[i] - l1[i] - l0[i])
                s[i + 3 * LONG_BOX_RECUR] = v
                orest[i] = np.uint8(np.int32(np.float32(v) * inv + bias))
        orow = out[y]
        for i in range(3 * first):
            orow[i] = np.uint8(np.int32(np.float32(s[i]) * inv + bias))
    return ahead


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


@njit(cache=True, nogil=True, boundscheck=False)
def quarter_rows(img, out, u0, u1):
    """out = two rounds of OpenCV's exact 2 x 2 means ((a + b + c + d + 2) >> 2,
    `cv2.resize` INTER_AREA at 1/2) in one pass over the frame: the first round
    for both row pairs of each 4 rows into u0 / u1 (every byte offset, so the
    loop vectorises; the 3-byte shift is the next pixel), the second only at
    the offsets it keeps. img is (h, 3 w) uint8 with h, w multiples of 4, out
    (h / 4, 3 w / 4); u0, u1 hold a row (3 w uint16). Returns a byte of no
    meaning (_touch)."""
    m = img.shape[1]
    w4 = out.shape[1] // 3
    flat = img.reshape(-1)
    two = np.uint16(2)
    ahead = np.uint8(0)
    for y in range(out.shape[0]):
        ahead |= _touch(flat, (4 * y + 4 + PREFETCH_ROWS) * m, 4 * m)
        r0 = img[4 * y]
        r1 = img[4 * y + 1]
        r2 = img[4 * y + 2]
        r3 = img[4 * y + 3]
        r0s = r0[3:]
        r1s = r1[3:]
        r2s = r2[3:]
        r3s = r3[3:]
        a = u0[:m - 3]
        b = u1[:m - 3]
        for j in range(m - 3):
            a[j] = (np.uint16(r0[j]) + np.uint16(r1[j]) + np.uint16(r0s[j]) + np.uint16(r1s[j]) + two) >> two
            b[j] = (np.uint16(r2[j]) + np.uint16(r3[j]) + np.uint16(r2s[j]) + np.uint16(r3s[j]) + two) >> two
        orow = out[y]
        for x in range(w4):
            for c in range(3):
                i = 12 * x + c
                orow[3 * x + c] = np.uint8((u0[i] + u1[i] + u0[i + 6] + u1[i + 6] + two) >> two)
    return ahead
