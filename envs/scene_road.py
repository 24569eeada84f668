"""`Scene.is_road` compiled: the drivable patches flattened once per scene
and tested in one numba call with `scene._inside_convex`'s arithmetic (the
closed loop asks once per step)."""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _inside_any(verts, ptr, x, y):
    for k in range(ptr.shape[0] - 1):
        a0 = ptr[k]
        n = ptr[k + 1] - a0
        sign = 0.0
        inside = True
        for i in range(n):
            ax = verts[a0 + i, 0]
            ay = verts[a0 + i, 1]
            j = a0 + (i + 1) % n
            bx = verts[j, 0]
            by = verts[j, 1]
            cr = (bx - ax) * (y - ay) - (by - ay) * (x - ax)
            if abs(cr) < 1e-12:
                continue
            if sign == 0.0:
                sign = cr
            elif sign * cr < 0:
                inside = False
                break
        if inside:
            return True
    return False


class RoadPatches:
    """The drivable ground polygons of a scene, flattened."""

    def __init__(self, polygons: list[np.ndarray]):
        self.ptr = np.zeros(len(polygons) + 1, np.int64)
        self.ptr[1:] = np.cumsum([len(p) for p in polygons])
        self.verts = (np.ascontiguousarray(np.concatenate(polygons), dtype=np.float64) if polygons
                      else np.zeros((0, 2)))

    def contains(self, xy) -> bool:
        return bool(_inside_any(self.verts, self.ptr, float(xy[0]), float(xy[1])))
