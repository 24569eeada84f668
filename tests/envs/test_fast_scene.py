import numpy as np

from envs.families import get_family
from envs.fast_scene import fast_scene
from envs.scene_geometry import static_geometry
from envs.samples import SampleGenerator
from envs.spec import CameraSpec


def test_fast_scene_and_geometry_equal_the_validating_path():
    g = SampleGenerator(CameraSpec(width=320, height=180))
    for i in range(8):
        spec = g.sample("val", i).scenario
        ref = get_family(spec.family).build_scene(spec)
        fast = fast_scene(spec)
        assert ref.landmarks == fast.landmarks
        assert len(ref.ground) == len(fast.ground) and ref.props == fast.props
        assert ref.ego_start == fast.ego_start and ref.extent == fast.extent
        assert all(np.array_equal(x.polygon, y.polygon) for x, y in zip(ref.regions, fast.regions))
        g1, g2 = static_geometry(ref), static_geometry(fast)
        for name in ("verts", "fptr", "fflags", "fobj", "colors", "inst", "road"):
            assert np.array_equal(getattr(g1, name), getattr(g2, name)), name
