import numpy as np
import pytest

from envs.families import get_family
from envs.meshes import box_mesh
from envs import raster
from envs.scene_geometry import (concat, flatten, ground_block, landmarks_block, mesh_part, props_block,
                                 static_geometry)
from sim_eval.run import load_episodes
from sim_eval.suites import suite_path

FIELDS = ("verts", "fptr", "fflags", "fobj", "colors", "inst", "road")


def ground_part(poly, color, road: bool):
    """One ground patch as a `flatten` part."""
    v = np.column_stack([poly, np.zeros(len(poly))])
    return (v, np.array([0, len(poly)], np.int32), np.array([color], np.uint8), raster.FLAG_GROUND, -1, 0, road)


def _per_part(scene):
    """The geometry built one part per ground patch, prop and landmark (the
    path the vectorised blocks replace)."""
    parts = [ground_part(g.polygon, g.color, g.road) for g in scene.ground]
    parts += [mesh_part(box_mesh(p.length, p.width, p.height, p.color), p.x, p.y, p.heading, -1, 0)
              for p in scene.props]
    geo = flatten(parts)
    return concat([geo, landmarks_block(scene.landmarks)]), len(scene.ground)


def _assert_same(a, b):
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and np.array_equal(x, y), name


@pytest.mark.parametrize("suite", ["core", "parking-reach"])
def test_static_geometry_equals_the_per_part_build(suite):
    specs = load_episodes(suite_path(suite), 12)
    families = set()
    for spec in specs:
        scene = get_family(spec.family).build_scene(spec)
        families.add(spec.family)
        ref, n_ground = _per_part(scene)
        geo = static_geometry(scene)
        _assert_same(geo, ref)
        assert geo.n_ground == n_ground > 0
        assert static_geometry(scene) is geo  # cached on the scene
    assert families


def test_blocks_of_nothing_are_empty_and_concat_skips_them():
    assert len(ground_block([]).fptr) == 1 and len(props_block([]).fptr) == 1
    spec = load_episodes(suite_path("core"), 1)[0]
    scene = get_family(spec.family).build_scene(spec)
    g = ground_block(scene.ground)
    both = concat([g, props_block([])])
    _assert_same(both, g)
    assert both.n_ground == len(scene.ground)
