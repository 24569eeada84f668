"""Numba kernels of the front-camera renderer.

One pass rasterises convex planar faces into a surface-id buffer with an exact
per-pixel z-test on inverse depth (1/z is affine in pixel coordinates on a
plane), so no painter's ordering is needed. A second fused pass resolves the
id buffer into RGB, z-depth, road mask and instance ids. Faces are clipped
against the near plane in camera space before projection; spans are clamped
to the image, so vertices far off-screen cannot misdraw.

Pixel (c, r) covers [c, c+1) x [r, r+1) and is inside a polygon when its
centre (c + 0.5, r + 0.5) is (top-left fill rule).
"""
from __future__ import annotations

import numpy as np
from numba import njit

SKY = 0
TERRAIN = 1
FLAG_GROUND = 1   # on the ground plane: drawn first, later wins, never culled
FLAG_TWO_SIDED = 2

_MAXV = 64


@njit(cache=True, nogil=True)
def _clip_near(src, n, near, dst):
    """Sutherland-Hodgman clip of polygon src[:n] (camera coords) to z >= near."""
    m = 0
    for i in range(n):
        j = (i + 1) % n
        ai = src[i, 2] >= near
        aj = src[j, 2] >= near
        if ai:
            dst[m, 0] = src[i, 0]
            dst[m, 1] = src[i, 1]
            dst[m, 2] = src[i, 2]
            m += 1
        if ai != aj:
            t = (near - src[i, 2]) / (src[j, 2] - src[i, 2])
            dst[m, 0] = src[i, 0] + t * (src[j, 0] - src[i, 0])
            dst[m, 1] = src[i, 1] + t * (src[j, 1] - src[i, 1])
            dst[m, 2] = near
            m += 1
    return m


@njit(cache=True, nogil=True)
def _span_rows(uv, m, height):
    ymin = 1e30
    ymax = -1e30
    for i in range(m):
        if uv[i, 1] < ymin:
            ymin = uv[i, 1]
        if uv[i, 1] > ymax:
            ymax = uv[i, 1]
    r0 = int(np.ceil(ymin - 0.5))
    r1 = int(np.ceil(ymax - 0.5)) - 1
    if r0 < 0:
        r0 = 0
    if r1 > height - 1:
        r1 = height - 1
    return r0, r1


@njit(cache=True, nogil=True)
def _row_span(uv, m, y, width):
    """Columns [c0, c1] whose centres lie inside the convex polygon on row centre y."""
    xl = 1e30
    xr = -1e30
    for i in range(m):
        j = (i + 1) % m
        yi = uv[i, 1]
        yj = uv[j, 1]
        if (yi <= y < yj) or (yj <= y < yi):
            x = uv[i, 0] + (y - yi) * (uv[j, 0] - uv[i, 0]) / (yj - yi)
            if x < xl:
                xl = x
            if x > xr:
                xr = x
    if xl > xr:
        return 0, -1
    c0 = int(np.ceil(xl - 0.5))
    c1 = int(np.ceil(xr - 0.5)) - 1
    if c0 < 0:
        c0 = 0
    if c1 > width - 1:
        c1 = width - 1
    return c0, c1


@njit(cache=True, nogil=True)
def init_background(R, C, fx, fy, cy, ids, invz):
    """Sky above the horizon, the terrain ground plane below it (depth per row)."""
    h = -C[2]
    height, width = ids.shape
    rx = R[0, 2] / fx       # roll: the ray's world z also varies along the row (principal point: the centre)
    for r in range(height):
        yb = (r + 0.5 - cy) / fy
        dz = R[1, 2] * yb + R[2, 2]      # world z of the ray through this row's centre
        for c in range(width):
            dzc = dz + rx * (c + 0.5 - width / 2.0) if rx != 0.0 else dz
            if dzc > 1e-9 and h > 0:
                ids[r, c] = TERRAIN
                invz[r, c] = dzc / h
            else:
                ids[r, c] = SKY
                invz[r, c] = 0.0


@njit(cache=True, nogil=True)
def render_faces(verts, fptr, fsurf, fflags, fobj, R, C, fx, fy, cx, cy, near, far,
                 ids, invz, stamp, amodal, bbox):
    """Rasterise faces with a z-test. Also, per object (fobj >= 0): amodal pixel
    count (union of its faces, no z-test; faces of one object must be
    contiguous) and the 2D box of its near-clipped projection (all faces)."""
    height, width = ids.shape
    src = np.empty((_MAXV, 3))
    cam = np.empty((_MAXV, 3))
    uv = np.empty((_MAXV, 2))
    nf = fptr.shape[0] - 1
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
            for k in range(3):
                src[i, k] = R[k, 0] * wx + R[k, 1] * wy + R[k, 2] * wz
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
            uv[i, 0] = fx * cam[i, 0] * iz + cx
            uv[i, 1] = fy * cam[i, 1] * iz + cy
            umin = min(umin, uv[i, 0])
            umax = max(umax, uv[i, 0])
            vmin = min(vmin, uv[i, 1])
            vmax = max(vmax, uv[i, 1])
            izmin = min(izmin, iz)
            izmax = max(izmax, iz)
        ob = fobj[f]
        if ob >= 0:
            bbox[ob, 0] = min(bbox[ob, 0], umin)
            bbox[ob, 1] = min(bbox[ob, 1], vmin)
            bbox[ob, 2] = max(bbox[ob, 2], umax)
            bbox[ob, 3] = max(bbox[ob, 3], vmax)
        flags = fflags[f]
        # plane through the face in camera coordinates: n . X = d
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
            continue  # back face (outward normal points away from the camera)
        if abs(d) < 1e-9 * nn:
            continue  # edge-on: projects to a line
        if umax < 0.0 or umin > width or vmax < 0.0 or vmin > height:
            continue
        # inverse depth is affine in pixels: iz = A u + B v + K
        A = nx / (d * fx)
        B = ny / (d * fy)
        K = (nz - nx * cx / fx - ny * cy / fy) / d
        sid = fsurf[f]
        r0, r1 = _span_rows(uv, m, height)
        if (flags & FLAG_GROUND) != 0:
            # coplanar with the terrain already in the buffer and drawn before any
            # object: its inverse depth is the terrain's, so only the id changes
            for r in range(r0, r1 + 1):
                c0, c1 = _row_span(uv, m, r + 0.5, width)
                for c in range(c0, c1 + 1):
                    ids[r, c] = sid
            continue
        izmin32 = np.float32(izmin)
        izmax32 = np.float32(izmax)
        for r in range(r0, r1 + 1):
            y = r + 0.5
            c0, c1 = _row_span(uv, m, y, width)
            row0 = B * y + K
            if ob >= 0:
                for c in range(c0, c1 + 1):
                    if stamp[r, c] != ob + 1:
                        stamp[r, c] = ob + 1
                        amodal[ob] += 1
            for c in range(c0, c1 + 1):
                v = np.float32(A * (c + 0.5) + row0)
                if v < izmin32:
                    v = izmin32
                elif v > izmax32:
                    v = izmax32
                if v > invz[r, c]:
                    invz[r, c] = v
                    ids[r, c] = sid


@njit(cache=True, nogil=True)
def resolve(ids, invz, scolor, sinst, sroad, sky_rows, rgb, depth, road, inst, counts):
    """Surface ids -> RGB, z-depth (inf for sky), road mask, instance ids, and
    the visible pixel count per instance."""
    height, width = ids.shape
    for r in range(height):
        for c in range(width):
            s = ids[r, c]
            if s == SKY:
                rgb[r, c, 0] = sky_rows[r, 0]
                rgb[r, c, 1] = sky_rows[r, 1]
                rgb[r, c, 2] = sky_rows[r, 2]
                depth[r, c] = np.inf
                road[r, c] = False
                inst[r, c] = 0
            else:
                rgb[r, c, 0] = scolor[s, 0]
                rgb[r, c, 1] = scolor[s, 1]
                rgb[r, c, 2] = scolor[s, 2]
                z = invz[r, c]
                depth[r, c] = 1.0 / z if z > 0 else np.inf
                road[r, c] = sroad[s] != 0
                k = sinst[s]
                inst[r, c] = k
                if k > 0:
                    counts[k] += 1


@njit(cache=True, nogil=True)
def clip_project(pts_world, R, C, fx, fy, cx, cy, near):
    """Near-clip a planar world polygon and project it: (m, 2) pixels."""
    n = pts_world.shape[0]
    src = np.empty((max(n, 3), 3))
    dst = np.empty((2 * n + 2, 3))
    for i in range(n):
        wx = pts_world[i, 0] - C[0]
        wy = pts_world[i, 1] - C[1]
        wz = pts_world[i, 2] - C[2]
        for k in range(3):
            src[i, k] = R[k, 0] * wx + R[k, 1] * wy + R[k, 2] * wz
    m = _clip_near(src, n, near, dst)
    out = np.empty((m, 2))
    for i in range(m):
        out[i, 0] = fx * dst[i, 0] / dst[i, 2] + cx
        out[i, 1] = fy * dst[i, 1] / dst[i, 2] + cy
    return out


@njit(cache=True, nogil=True)
def fill_region(uv, road, amodal, visible):
    """Amodal mask of a convex ground polygon and its visible part (on visible
    road) in one pass; returns the visible pixel count."""
    m = uv.shape[0]
    if m < 3:
        return 0
    height, width = road.shape
    r0, r1 = _span_rows(uv, m, height)
    count = 0
    for r in range(r0, r1 + 1):
        c0, c1 = _row_span(uv, m, r + 0.5, width)
        for c in range(c0, c1 + 1):
            amodal[r, c] = True
            if road[r, c]:
                visible[r, c] = True
                count += 1
    return count
