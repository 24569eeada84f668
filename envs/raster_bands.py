"""The renderer's one-pass kernel: background, faces and resolve fused per
band of image rows, writing only the buffers asked for on the rows asked for.

`envs.raster` does the same work in three full-frame passes (background,
every face, resolve) through two full-resolution scratch buffers. Here the
faces are set up once (camera transform, near clip, projection, plane), then
each band of `BAND` rows is initialised, rasterised and resolved while it is
in cache. The per-pixel arithmetic and the order in which faces reach a pixel
are those of `envs.raster`, so every output pixel is identical; rows not
asked for (`rows[r] == 0`) are left as they were. `rows[r] = s > 1` renders
the row's every s-th column from s // 2 only (a sampled grid, e.g. the goal
controller's obstacle points), the other columns left as they were.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from envs.raster import FLAG_GROUND, FLAG_TWO_SIDED, SKY, TERRAIN, _clip_near, _row_span, _span_rows

BAND = 16
_MAXV = 64


@njit(cache=True, nogil=True)
def setup_faces(verts, fptr, fflags, fobj, R, C, fx, fy, cx, cy, near, far, width, height, bbox):
    """Per drawn face: its projected polygon (`uv[fuv[k]:fuv[k+1]]`), face
    index, inverse-depth plane (A, B, K), clamp range and row span; and per
    object (fobj >= 0) the 2D box of its near-clipped projection (all faces,
    drawn or not, as `raster.render_faces`)."""
    nf = fptr.shape[0] - 1
    src = np.empty((_MAXV, 3))
    cam = np.empty((_MAXV, 3))
    uv = np.empty((nf * _MAXV // 2 + 1, 2))
    fuv = np.zeros(nf + 1, np.int64)
    face = np.empty(nf, np.int64)
    plane = np.empty((nf, 3))
    clamp = np.empty((nf, 2), np.float32)
    span = np.empty((nf, 2), np.int64)
    k = 0
    used = 0
    for f in range(nf):
        a = fptr[f]
        n = fptr[f + 1] - a
        if n < 3 or n > _MAXV // 2:
            continue
        zmax = -1e30
        for i in range(n):
            wx = verts[a + i, 0] - C[0]
            wy = verts[a + i, 1] - C[1]
            wz = verts[a + i, 2] - C[2]
            for j in range(3):
                src[i, j] = R[j, 0] * wx + R[j, 1] * wy + R[j, 2] * wz
            if src[i, 2] > zmax:
                zmax = src[i, 2]
        if zmax < near:
            continue
        zmin = 1e30
        for i in range(n):
            if src[i, 2] < zmin:
                zmin = src[i, 2]
        if zmin > far:
            continue
        m = _clip_near(src, n, near, cam)
        if m < 3:
            continue
        umin = 1e30
        umax = -1e30
        vmin = 1e30
        vmax = -1e30
        izmin = 1e30
        izmax = -1e30
        for i in range(m):
            iz = 1.0 / cam[i, 2]
            u = fx * cam[i, 0] * iz + cx
            v = fy * cam[i, 1] * iz + cy
            uv[used + i, 0] = u
            uv[used + i, 1] = v
            umin = min(umin, u)
            umax = max(umax, u)
            vmin = min(vmin, v)
            vmax = max(vmax, v)
            izmin = min(izmin, iz)
            izmax = max(izmax, iz)
        ob = fobj[f]
        if ob >= 0:
            bbox[ob, 0] = min(bbox[ob, 0], umin)
            bbox[ob, 1] = min(bbox[ob, 1], vmin)
            bbox[ob, 2] = max(bbox[ob, 2], umax)
            bbox[ob, 3] = max(bbox[ob, 3], vmax)
        flags = fflags[f]
        ax = cam[1, 0] - cam[0, 0]
        ay = cam[1, 1] - cam[0, 1]
        az = cam[1, 2] - cam[0, 2]
        nx = 0.0
        ny = 0.0
        nz = 0.0
        for j in range(2, m):
            bx = cam[j, 0] - cam[0, 0]
            by = cam[j, 1] - cam[0, 1]
            bz = cam[j, 2] - cam[0, 2]
            nx = ay * bz - az * by
            ny = az * bx - ax * bz
            nz = ax * by - ay * bx
            if nx * nx + ny * ny + nz * nz > 1e-18:
                break
        d = nx * cam[0, 0] + ny * cam[0, 1] + nz * cam[0, 2]
        nn = np.sqrt(nx * nx + ny * ny + nz * nz)
        if nn < 1e-12:
            continue
        if (flags & (FLAG_GROUND | FLAG_TWO_SIDED)) == 0 and d >= 0.0:
            continue
        if abs(d) < 1e-9 * nn:
            continue
        if umax < 0.0 or umin > width or vmax < 0.0 or vmin > height:
            continue
        r0, r1 = _span_rows(uv[used:used + m], m, height)
        if r1 < r0:
            continue
        face[k] = f
        plane[k, 0] = nx / (d * fx)
        plane[k, 1] = ny / (d * fy)
        plane[k, 2] = (nz - nx * cx / fx - ny * cy / fy) / d
        clamp[k, 0] = np.float32(izmin)
        clamp[k, 1] = np.float32(izmax)
        span[k, 0] = r0
        span[k, 1] = r1
        used += m
        k += 1
        fuv[k] = used
    return k, uv, fuv, face, plane, clamp, span


@njit(cache=True, nogil=True)
def _first_column(c0, st):
    """The first column >= c0 of a row rendered every `st`-th column from st // 2."""
    if st == 1:
        return c0
    return c0 + (st // 2 - c0) % st


@njit(cache=True, nogil=True)
def _band(b0, b1, rows, R, C, fx, fy, cx, cy, k, uv, fuv, face, plane, clamp, span, fsurf, fflags, fobj,
          ids, invz, stamp, amodal, want_amodal):
    """Background and faces on rows [b0, b1) that `rows` asks for (on the
    columns their value asks for)."""
    h = -C[2]
    width = ids.shape[1]
    rx = R[0, 2] / fx          # a rolled camera: the ground's inverse depth also varies along the row
    for r in range(b0, b1):
        st = rows[r]
        if st == 0:
            continue
        yb = (r + 0.5 - cy) / fy
        dz = R[1, 2] * yb + R[2, 2]
        if rx == 0.0:
            if dz > 1e-9 and h > 0:
                val = dz / h
                sid0 = TERRAIN
            else:
                val = 0.0
                sid0 = SKY
            for c in range(st // 2, width, st):
                ids[r, c] = sid0
                invz[r, c] = val
                if want_amodal:
                    stamp[r, c] = 0
        else:
            for c in range(st // 2, width, st):
                dzc = dz + rx * (c + 0.5 - cx)
                if dzc > 1e-9 and h > 0:
                    ids[r, c] = TERRAIN
                    invz[r, c] = dzc / h
                else:
                    ids[r, c] = SKY
                    invz[r, c] = 0.0
                if want_amodal:
                    stamp[r, c] = 0
    for j in range(k):
        r0 = max(span[j, 0], b0)
        r1 = min(span[j, 1], b1 - 1)
        if r1 < r0:
            continue
        f = face[j]
        poly = uv[fuv[j]:fuv[j + 1]]
        m = fuv[j + 1] - fuv[j]
        sid = fsurf[f]
        if (fflags[f] & FLAG_GROUND) != 0:
            for r in range(r0, r1 + 1):
                st = rows[r]
                if st == 0:
                    continue
                c0, c1 = _row_span(poly, m, r + 0.5, width)
                for c in range(_first_column(c0, st), c1 + 1, st):
                    ids[r, c] = sid
            continue
        A = plane[j, 0]
        B = plane[j, 1]
        K = plane[j, 2]
        izmin32 = clamp[j, 0]
        izmax32 = clamp[j, 1]
        ob = fobj[f]
        for r in range(r0, r1 + 1):
            st = rows[r]
            if st == 0:
                continue
            y = r + 0.5
            c0, c1 = _row_span(poly, m, y, width)
            row0 = B * y + K
            if want_amodal and ob >= 0:       # whole rows only (the instance buffer is asked for with rows=None)
                for c in range(c0, c1 + 1):
                    if stamp[r, c] != ob + 1:
                        stamp[r, c] = ob + 1
                        amodal[ob] += 1
            for c in range(_first_column(c0, st), c1 + 1, st):
                v = np.float32(A * (c + 0.5) + row0)
                if v < izmin32:
                    v = izmin32
                elif v > izmax32:
                    v = izmax32
                if v > invz[r, c]:
                    invz[r, c] = v
                    ids[r, c] = sid


@njit(cache=True, nogil=True)
def _resolve_rows(b0, b1, rows, read, ids, invz, scolor, sinst, sroad, sky_rows, rgb, depth, road, inst, counts,
                  want_rgb, want_depth, want_road, want_inst):
    """`raster.resolve` on the rows asked for, one buffer at a time, without a
    branch on the surface (the sky's inverse depth is 0, its road and instance
    entries 0, its colour the row's, set in a palette copy): same values."""
    width = ids.shape[1]
    pal = scolor.copy()              # the sky's colour varies per row: entry SKY set per row
    for r in range(b0, b1):
        st = rows[r]
        if st == 0:
            continue
        if want_depth and read[r] != 0:
            for c in range(st // 2, width, st):
                z = invz[r, c]
                depth[r, c] = 1.0 / z if z > 0 else np.inf
        if want_road and read[r] != 0:
            for c in range(st // 2, width, st):
                road[r, c] = sroad[ids[r, c]] != 0
        if want_rgb:
            pal[SKY, 0] = sky_rows[r, 0]
            pal[SKY, 1] = sky_rows[r, 1]
            pal[SKY, 2] = sky_rows[r, 2]
            for c in range(st // 2, width, st):
                s = ids[r, c]
                rgb[r, c, 0] = pal[s, 0]
                rgb[r, c, 1] = pal[s, 1]
                rgb[r, c, 2] = pal[s, 2]
        if want_inst:
            for c in range(st // 2, width, st):
                kk = sinst[ids[r, c]]
                inst[r, c] = kk
                if kk > 0:
                    counts[kk] += 1


@njit(cache=True, nogil=True)
def render_bands(rows, read, R, C, fx, fy, cx, cy, k, uv, fuv, face, plane, clamp, span, fsurf, fflags, fobj,
                 ids, invz, stamp, amodal, scolor, sinst, sroad, sky_rows, rgb, depth, road, inst, counts,
                 want_amodal, want_rgb, want_depth, want_road, want_inst, first=0, step=1):
    """Every `step`-th band of rows from band `first`: background, faces, then
    resolve, while it is in cache (depth and road only on the rows of `read`, a
    subset of `rows`). Bands write disjoint rows; `amodal` and `counts` are
    added to, so threads that split the bands each pass their own."""
    height = ids.shape[0]
    for b0 in range(first * BAND, height, step * BAND):
        b1 = min(b0 + BAND, height)
        any_row = False
        for r in range(b0, b1):
            if rows[r] != 0:
                any_row = True
                break
        if not any_row:
            continue
        _band(b0, b1, rows, R, C, fx, fy, cx, cy, k, uv, fuv, face, plane, clamp, span, fsurf, fflags, fobj,
              ids, invz, stamp, amodal, want_amodal)
        _resolve_rows(b0, b1, rows, read, ids, invz, scolor, sinst, sroad, sky_rows, rgb, depth, road, inst, counts,
                      want_rgb, want_depth, want_road, want_inst)


@njit(cache=True, nogil=True)
def fill_region_crop(uv, road):
    """`raster.fill_region` into a crop: the amodal and visible masks of a
    convex ground polygon over its pixel box plus a 1-pixel margin (clipped to
    the image), the crop's origin (row, col) and the visible pixel count."""
    m = uv.shape[0]
    height, width = road.shape
    r0, r1 = _span_rows(uv, m, height)
    cmin = width
    cmax = -1
    for r in range(r0, r1 + 1):
        c0, c1 = _row_span(uv, m, r + 0.5, width)
        if c1 >= c0:
            cmin = min(cmin, c0)
            cmax = max(cmax, c1)
    if cmax < cmin:
        return 0, 0, np.zeros((0, 0), np.bool_), np.zeros((0, 0), np.bool_), 0
    y0 = max(r0 - 1, 0)
    y1 = min(r1 + 1, height - 1)
    x0 = max(cmin - 1, 0)
    x1 = min(cmax + 1, width - 1)
    amodal = np.zeros((y1 - y0 + 1, x1 - x0 + 1), np.bool_)
    visible = np.zeros((y1 - y0 + 1, x1 - x0 + 1), np.bool_)
    count = 0
    for r in range(r0, r1 + 1):
        c0, c1 = _row_span(uv, m, r + 0.5, width)
        for c in range(c0, c1 + 1):
            amodal[r - y0, c - x0] = True
            if road[r, c]:
                visible[r - y0, c - x0] = True
                count += 1
    return y0, x0, amodal, visible, count


@njit(cache=True, nogil=True)
def polygon_rows(uv, height, rows):
    """Mark the image rows a convex polygon covers (its scanline span)."""
    if uv.shape[0] < 3:
        return
    r0, r1 = _span_rows(uv, uv.shape[0], height)
    for r in range(r0, r1 + 1):
        rows[r] = 1
