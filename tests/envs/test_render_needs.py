"""The fused band renderer against the three-pass kernels of envs.raster:
identical buffers; a partial render (`Needs`) identical where it is read."""
import numpy as np

from envs import raster
from envs.appearance import Appearance
from envs.camera import NEAR_M
from envs.config import from_dict
from envs.families import get_family
from envs.render import FAR_M, MOVER_INSTANCE_BASE, Mover, Needs, Renderer, static_geometry
from envs.spec import CameraSpec, ScenarioSpec
from sim_eval.bench import STANDARD_CURBSIDE


def _three_pass(r: Renderer, scene, ego):
    """The renderer's buffers as the three full-frame kernels make them (no movers)."""
    cam, K = r.camera, r.camera.K
    pose = cam.pose(*ego)
    geo = static_geometry(scene)
    scolor, sinst, sroad, fsurf = geo.surfaces()
    H, W = cam.height, cam.width
    ids, invz, stamp = np.empty((H, W), np.int32), np.empty((H, W), np.float32), np.zeros((H, W), np.int16)
    n = len(scene.landmarks)
    amodal, bbox = np.zeros(n, np.int64), np.empty((n, 4))
    bbox[:, :2], bbox[:, 2:] = np.inf, -np.inf
    R, C = np.ascontiguousarray(pose.R), np.ascontiguousarray(pose.C)
    raster.init_background(R, C, K.fx, K.fy, K.cy, ids, invz)
    raster.render_faces(geo.verts, geo.fptr, fsurf, geo.fflags, geo.fobj, R, C, K.fx, K.fy, K.cx, K.cy, NEAR_M,
                        FAR_M, ids, invz, stamp, amodal, bbox)
    rgb, depth = np.empty((H, W, 3), np.uint8), np.empty((H, W), np.float32)
    road, inst = np.empty((H, W), bool), np.empty((H, W), np.int16)
    counts = np.zeros(MOVER_INSTANCE_BASE + 1, np.int64)
    raster.resolve(ids, invz, scolor, sinst, sroad, r._sky, rgb, depth, road, inst, counts)
    return rgb, depth, road, inst, amodal, bbox, counts


def _scene():
    spec = from_dict(ScenarioSpec, STANDARD_CURBSIDE)
    return get_family("curbside").build_scene(spec)


def test_band_renderer_equals_three_passes():
    scene = _scene()
    r = Renderer(from_dict(CameraSpec, {"width": 400, "height": 226}))
    for ego in ((0.0, 1.75, 0.0), (22.0, 1.2, 0.08), (40.0, 2.5, -0.1)):
        f = r.render(scene, ego)
        rgb, depth, road, inst, amodal, bbox, counts = _three_pass(r, scene, ego)
        assert np.array_equal(f.rgb, rgb) and np.array_equal(f.depth, depth)
        assert np.array_equal(f.road, road) and np.array_equal(f.instance, inst)
        for lm, v in zip(scene.landmarks, f.landmarks):
            assert v.visible_px == counts[lm.instance_id]
            assert v.box2d == (None if not np.isfinite(bbox[lm.index]).all() else [float(x) for x in bbox[lm.index]])


def test_partial_render_is_exact_where_read():
    scene = _scene()
    cam = from_dict(CameraSpec, {"width": 400, "height": 226})
    full, part = Renderer(cam), Renderer(cam, reuse_buffers=True)
    rows = np.zeros(cam.height, np.uint8)
    rows[3::6] = 1
    movers = [Mover(30.0, -1.75, np.pi)]
    for ego in ((0.0, 1.75, 0.0), (22.0, 1.2, 0.08)):
        a = full.render(scene, ego, movers)
        b = part.render(scene, ego, movers, needs=Needs(rgb=False, instance=False, rows=rows))
        assert np.array_equal(a.depth[3::6], b.depth[3::6])
        assert np.array_equal(a.gt_mask, b.gt_mask) and a.frame_type == b.frame_type
        for ra, rb in zip(a.regions, b.regions):
            assert np.array_equal(ra.mask_visible, rb.mask_visible)
            assert np.array_equal(ra.mask_amodal, rb.mask_amodal)
            assert ra.visible_px == rb.visible_px and ra.present == rb.present
            assert [p.tolist() for p in ra.visible_polygons()] == [p.tolist() for p in rb.visible_polygons()]


def test_read_rows_are_exact_where_read():
    """RGB on every row, depth and road only on `read_rows` (and the regions' rows)."""
    scene = _scene()
    cam = from_dict(CameraSpec, {"width": 400, "height": 226})
    full, part = Renderer(cam), Renderer(cam, reuse_buffers=True)
    read = np.zeros(cam.height, np.uint8)
    read[::5] = 1
    movers = [Mover(30.0, -1.75, np.pi)]
    for ego in ((0.0, 1.75, 0.0), (22.0, 1.2, 0.08)):
        a = full.render(scene, ego, movers)
        part.render(scene, ego, movers)                          # all rows written once
        part._out[1][:] = -1.0                                   # then stale where not read
        part._out[2][:] = True
        b = part.render(scene, ego, movers, needs=Needs(instance=False, read_rows=read))
        assert np.array_equal(a.rgb, b.rgb)
        assert np.array_equal(a.depth[::5], b.depth[::5]) and np.array_equal(a.road[::5], b.road[::5])
        assert (b.depth[1::5] == -1.0).any()                     # the rest was not resolved
        assert np.array_equal(a.gt_mask, b.gt_mask) and a.frame_type == b.frame_type
        for ra, rb in zip(a.regions, b.regions):
            assert np.array_equal(ra.mask_visible, rb.mask_visible) and ra.present == rb.present


def test_read_rows_ignored_when_the_appearance_shades_from_depth():
    scene = _scene()
    cam = from_dict(CameraSpec, {"width": 400, "height": 226})
    fog = Appearance("day", fog=0.6)
    full, part = Renderer(cam, appearance=fog), Renderer(cam, appearance=fog)
    read = np.zeros(cam.height, np.uint8)
    read[::5] = 1
    a = full.render(scene, (0.0, 1.75, 0.0))
    b = part.render(scene, (0.0, 1.75, 0.0), needs=Needs(instance=False, read_rows=read))
    assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth) and np.array_equal(a.road, b.road)


def test_a_frame_without_views_has_the_same_pixels_and_no_landmark_or_region_views():
    scene = _scene()
    r = Renderer(CameraSpec(width=320, height=180))
    ego = (scene.ego_start[0] + 4.0, scene.ego_start[1], 0.03)
    movers = [Mover(scene.ego_start[0] + 15.0, scene.ego_start[1], 0.0)]
    full = r.render(scene, ego, movers, needs=Needs(instance=False))
    bare = r.render(scene, ego, movers, needs=Needs(instance=False, views=False))
    assert full.landmarks and full.regions and not bare.landmarks and not bare.regions
    for name in ("rgb", "depth", "road"):
        assert np.array_equal(getattr(full, name), getattr(bare, name)), name


def test_rows_sampled_every_sth_column_are_exact_there_and_region_rows_whole():
    from envs.render import merge_rows
    scene = _scene()
    cam = CameraSpec(width=320, height=180)
    ego = (scene.ego_start[0] + 3.0, scene.ego_start[1], 0.02)
    movers = [Mover(scene.ego_start[0] + 12.0, scene.ego_start[1], 0.0)]
    full = Renderer(cam).render(scene, ego, movers, needs=Needs(instance=False))
    rows = np.zeros(180, np.uint8)
    rows[3::6] = 6
    r = Renderer(cam)
    bare = r.render(scene, ego, movers, needs=Needs(rgb=False, instance=False, rows=rows, views=False))
    assert np.array_equal(bare.depth[3::6, 3::6], full.depth[3::6, 3::6])
    assert np.array_equal(bare.road[3::6, 3::6], full.road[3::6, 3::6])
    assert not np.array_equal(bare.depth[3::6], full.depth[3::6])      # the other columns were not rendered
    # with the region views: the regions' rows are whole, their masks exact
    got = r.render(scene, ego, movers, needs=Needs(rgb=False, instance=False, rows=rows))
    for a, b in zip(got.regions, full.regions):
        assert np.array_equal(a.mask_visible, b.mask_visible) and a.present == b.present
    assert any(reg.visible_px > 0 for reg in got.regions)
    a, b = np.array([0, 6, 6, 0, 1, 6, 4]), np.array([0, 0, 6, 6, 6, 1, 6])
    assert merge_rows(a, b).tolist() == [0, 6, 6, 6, 1, 1, 1]
