"""Fast scene construction for the sample generator: the Scene and render
geometry that `envs.scene.build_scene` and `envs.render.static_geometry` make,
for specs the generator made itself (landmarks known to fit), from cached
ground and vectorised props (tests compare the two paths)."""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from envs.families import curbside, get_family, parking
from envs.meshes import box_mesh, landmark_mesh
from envs.render import _flatten, _Geometry, _ground_part, _mesh_part
from envs.scene import Scene, TargetRegion
from envs.spec import ScenarioSpec


@lru_cache(maxsize=None)
def _ground(family: str):
    return tuple(get_family(family).ground())


@lru_cache(maxsize=None)
def _ground_block(family: str) -> _Geometry:
    geo = _flatten([_ground_part(g.polygon, g.color, g.road) for g in _ground(family)])
    geo.n_ground = len(_ground(family))
    return geo


@lru_cache(maxsize=None)
def _unit_box(color: tuple[int, int, int]):
    m = box_mesh(1.0, 1.0, 1.0, color)
    return m.verts, m.fptr, m.colors


def _props_block(props) -> _Geometry | None:
    """Static boxes (buildings, walls) flattened in one vectorised step; the
    same faces, vertices and shading as `box_mesh` per prop."""
    if not props:
        return None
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
    return _Geometry(verts.reshape(-1, 3), fptr, np.zeros(n, np.uint8), np.full(n, -1, np.int32), colors,
                     np.zeros(n, np.int32), np.zeros(n, np.uint8), 0)


def _concat(blocks: list[_Geometry]) -> _Geometry:
    blocks = [b for b in blocks if b is not None and len(b.fptr) > 1]
    fptrs, base = [], 0
    for b in blocks:
        fptrs.append(b.fptr[:-1] + base)
        base += int(b.fptr[-1])
    return _Geometry(np.ascontiguousarray(np.concatenate([b.verts for b in blocks]), dtype=np.float64),
                     np.concatenate(fptrs + [np.array([base])]).astype(np.int32),
                     np.concatenate([b.fflags for b in blocks]), np.concatenate([b.fobj for b in blocks]),
                     np.concatenate([b.colors for b in blocks]).astype(np.uint8),
                     np.concatenate([b.inst for b in blocks]), np.concatenate([b.road for b in blocks]), 0)


def scene_geometry(scene: Scene) -> _Geometry:
    """What `envs.render.static_geometry` computes, from cached ground and
    vectorised props: several times faster. Stored on the scene."""
    if scene._geometry is None:
        parts = [_mesh_part(landmark_mesh(lm.category, lm.color), lm.x, lm.y, lm.heading, lm.index,
                            lm.instance_id) for lm in scene.landmarks]
        lms = _flatten(parts) if parts else None
        geo = _concat([_ground_block(scene.family), _props_block(scene.props), lms])
        geo.n_ground = _ground_block(scene.family).n_ground
        scene._geometry = geo
    return scene._geometry


def fast_scene(spec: ScenarioSpec, placed=None) -> Scene:
    """The Scene `build_scene(spec)` makes, for specs this generator made
    (landmarks already known to fit; targets known valid): no O(n^2) checks,
    cached ground. `build_scene` stays the validating path (tests compare)."""
    mod = get_family(spec.family)
    if placed is None:
        placed = [mod.place_landmark(i, lm, "") for i, lm in enumerate(spec.landmarks)]
    by_id = {p.id: p for p in placed}
    regions = [TargetRegion(i, t.relation, t.landmark, mod.region_polygon(by_id[t.landmark], t.relation, ""))
               for i, t in enumerate(spec.targets)]
    if spec.family == "curbside":
        props = curbside._buildings(np.random.default_rng([spec.seed, 1]))
        start = (float(spec.ego.s_m), curbside.LANE_W / 2, 0.0)
        extent = (curbside.X_MIN, curbside.X_MAX, -curbside.WALK_OUT, curbside.WALK_OUT)
    else:
        props = parking._props()
        start = (float(spec.ego.s_m), 0.0, 0.0)
        extent = (parking.X_MIN, parking.X_MAX, -parking.LOT_Y, parking.LOT_Y)
    return Scene(spec, spec.family, list(_ground(spec.family)), props, placed, regions, start, 0.0, extent)


def ego_start(family: str, s_m: float) -> tuple[float, float, float]:
    return (float(s_m), curbside.LANE_W / 2 if family == "curbside" else 0.0, 0.0)
