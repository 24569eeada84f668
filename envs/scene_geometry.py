"""The flattened faces a renderer draws: a scene's static geometry (ground,
props, landmarks; built once and cached on the scene) and the moving
vehicles appended per frame.

Faces live in flat arrays (vertices, a face pointer, and per-face colour,
flags, landmark index, instance id and road bit). The ground and the props
are built in a few vectorised steps rather than one small mesh per patch or
box: a scene has hundreds of ground patches and dozens of buildings, and the
per-part path cost ~7 ms per closed-loop episode. Tests compare the two.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from envs import raster
from envs.meshes import Mesh, box_mesh, landmark_mesh
from envs.scene import Scene

TERRAIN_RGB = (98, 108, 84)


@dataclass
class Geometry:
    """Faces as flat arrays; face f has vertices verts[fptr[f]:fptr[f+1]]."""

    verts: np.ndarray    # (V, 3) float64 world
    fptr: np.ndarray     # (F + 1,) int32
    fflags: np.ndarray   # (F,) uint8 raster flags
    fobj: np.ndarray     # (F,) int32 landmark index, -1 none
    colors: np.ndarray   # (F, 3) uint8
    inst: np.ndarray     # (F,) int32 instance id, 0 none
    road: np.ndarray     # (F,) uint8 drivable
    n_ground: int
    _surf: tuple | None = None

    def surfaces(self):
        """The surface table of these faces (cached): see `surfaces`."""
        if self._surf is None:
            self._surf = surfaces(self.colors, self.inst, self.road)
        return self._surf


def surfaces(colors, inst, road):
    """Surface table: 0 sky, 1 terrain, 2 + f for face f."""
    nf = len(colors)
    scolor = np.empty((nf + 2, 3), np.uint8)
    scolor[0] = 0
    scolor[1] = TERRAIN_RGB
    scolor[2:] = colors
    sinst = np.zeros(nf + 2, np.int32)
    sinst[2:] = inst
    sroad = np.zeros(nf + 2, np.uint8)
    sroad[2:] = road
    return scolor, sinst, sroad, np.arange(2, nf + 2, dtype=np.int32)


def _empty() -> Geometry:
    return Geometry(np.zeros((0, 3)), np.zeros(1, np.int32), np.zeros(0, np.uint8), np.zeros(0, np.int32),
                    np.zeros((0, 3), np.uint8), np.zeros(0, np.int32), np.zeros(0, np.uint8), 0)


def flatten(parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, int, int, int, bool]]) -> Geometry:
    """parts: (verts, fptr, colors, flags, obj, inst, road) per mesh instance
    (the per-face columns repeated per part in one call each)."""
    if not parts:
        return _empty()
    nfs = np.array([len(p[1]) - 1 for p in parts], np.int64)
    nverts = np.array([p[1][-1] for p in parts], np.int64)
    base = np.concatenate([[0], np.cumsum(nverts)])
    fptr = np.concatenate([np.concatenate([p[1][:-1] for p in parts]).astype(np.int64) + np.repeat(base[:-1], nfs),
                           base[-1:]]).astype(np.int32)
    col = list(zip(*[p[3:] for p in parts]))
    return Geometry(np.ascontiguousarray(np.concatenate([p[0] for p in parts]), dtype=np.float64), fptr,
                    np.repeat(np.array(col[0], np.uint8), nfs), np.repeat(np.array(col[1], np.int32), nfs),
                    np.concatenate([p[2] for p in parts]).astype(np.uint8),
                    np.repeat(np.array(col[2], np.int32), nfs), np.repeat(np.array(col[3], np.uint8), nfs), 0)


def mesh_part(mesh: Mesh, x, y, heading, obj: int, inst: int):
    """A mesh placed at (x, y, heading) as a `flatten` part."""
    return (mesh.transformed(x, y, heading), mesh.fptr, mesh.colors, 0, obj, inst, False)


def ground_block(ground) -> Geometry:
    """Every ground patch in one step: the faces `flatten` makes of one part
    per patch (tests compare the two)."""
    if not ground:
        return _empty()
    polys = [np.asarray(g.polygon, dtype=np.float64) for g in ground]
    counts = np.array([len(p) for p in polys], np.int64)
    xy = np.concatenate(polys)
    verts = np.zeros((len(xy), 3))
    verts[:, :2] = xy
    fptr = np.zeros(len(counts) + 1, np.int32)
    fptr[1:] = np.cumsum(counts)
    n = len(counts)
    return Geometry(verts, fptr, np.full(n, raster.FLAG_GROUND, np.uint8), np.full(n, -1, np.int32),
                    np.array([g.color for g in ground], np.uint8).reshape(n, 3), np.zeros(n, np.int32),
                    np.array([bool(g.road) for g in ground], np.uint8), n)


@lru_cache(maxsize=None)
def _unit_box(color: tuple[int, int, int]):
    m = box_mesh(1.0, 1.0, 1.0, color)
    return m.verts, m.fptr, m.colors


def props_block(props) -> Geometry:
    """Static boxes (buildings, walls) in one vectorised step: the faces,
    vertices and shading `box_mesh` gives each prop (scaling a unit box keeps
    its faces' normals, hence their shading and winding)."""
    if not props:
        return _empty()
    uv, ufp, _ = _unit_box(tuple(props[0].color))
    nv, nf = len(uv), len(ufp) - 1
    dims = np.array([[p.length, p.width, p.height] for p in props])
    pose = np.array([[p.x, p.y, p.heading] for p in props])
    local = uv[None, :, :] * dims[:, None, :]
    c, s = np.cos(pose[:, 2])[:, None], np.sin(pose[:, 2])[:, None]
    verts = np.empty_like(local)
    verts[:, :, 0] = pose[:, 0:1] + c * local[:, :, 0] - s * local[:, :, 1]
    verts[:, :, 1] = pose[:, 1:2] + s * local[:, :, 0] + c * local[:, :, 1]
    verts[:, :, 2] = local[:, :, 2]
    colors = np.concatenate([_unit_box(tuple(p.color))[2] for p in props])
    fptr = (ufp[None, :-1] + nv * np.arange(len(props))[:, None]).reshape(-1)
    fptr = np.concatenate([fptr, [nv * len(props)]]).astype(np.int32)
    n = nf * len(props)
    return Geometry(verts.reshape(-1, 3), fptr, np.zeros(n, np.uint8), np.full(n, -1, np.int32), colors,
                    np.zeros(n, np.int32), np.zeros(n, np.uint8), 0)


def concat(blocks: list[Geometry]) -> Geometry:
    """The blocks' faces one after the other (n_ground: the first block's)."""
    n_ground = blocks[0].n_ground if blocks else 0
    blocks = [b for b in blocks if len(b.fptr) > 1]
    if not blocks:
        return _empty()
    fptrs, base = [], 0
    for b in blocks:
        fptrs.append(b.fptr[:-1] + base)
        base += int(b.fptr[-1])

    def cat(name, dtype):
        return np.concatenate([getattr(b, name) for b in blocks]).astype(dtype, copy=False)
    return Geometry(np.ascontiguousarray(cat("verts", np.float64)),
                    np.concatenate(fptrs + [np.array([base])]).astype(np.int32),
                    cat("fflags", np.uint8), cat("fobj", np.int32), cat("colors", np.uint8), cat("inst", np.int32),
                    cat("road", np.uint8), n_ground)


def landmarks_block(landmarks) -> Geometry:
    """The scene's landmarks, each its category's mesh at its pose."""
    return flatten([mesh_part(landmark_mesh(lm.category, lm.color), lm.x, lm.y, lm.heading, lm.index,
                              lm.instance_id) for lm in landmarks])


def static_geometry(scene: Scene) -> Geometry:
    """Flattened static faces of a scene, cached on it: ground first, then
    props, then landmarks."""
    if scene._geometry is None:
        scene._geometry = concat([ground_block(scene.ground), props_block(scene.props),
                                  landmarks_block(scene.landmarks)])
    return scene._geometry
