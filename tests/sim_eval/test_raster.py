"""Rasteriser: exact pixel-centre semantics, validation rule, agreement with shapely."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from shapely.geometry import MultiPoint, Polygon, box

from sim_eval.metrics import INVALID_REASONS, mask_iou, rasterize_polygons, validate_polygon

H, W = 48, 64
ROWS, COLS = np.mgrid[0:H, 0:W]
CENTRES_X, CENTRES_Y = COLS + 0.5, ROWS + 0.5


def rect(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def centre_mask(geom) -> np.ndarray:
    """Reference: pixels whose centre lies inside a shapely geometry."""
    return shapely.contains_xy(geom, CENTRES_X, CENTRES_Y)


def random_convex(rng: np.random.Generator, lo: float, hi: float, n: int = 12) -> np.ndarray:
    hull = MultiPoint(rng.uniform(lo, hi, size=(n, 2))).convex_hull
    return np.asarray(hull.exterior.coords)[:-1]


def test_integer_rectangle_is_exact_block() -> None:
    mask, invalid = rasterize_polygons([rect(2, 3, 7, 5)], H, W)
    expected = np.zeros((H, W), bool)
    expected[3:5, 2:7] = True
    assert invalid == [] and mask.dtype == bool and mask.shape == (H, W)
    np.testing.assert_array_equal(mask, expected)


def test_integer_rectangles_match_shapely_area_intersection_union() -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        a = np.sort(rng.integers(-5, W + 5, 2)), np.sort(rng.integers(-5, H + 5, 2))
        b = np.sort(rng.integers(-5, W + 5, 2)), np.sort(rng.integers(-5, H + 5, 2))
        ra, rb = rect(a[0][0], a[1][0], a[0][1], a[1][1]), rect(b[0][0], b[1][0], b[0][1], b[1][1])
        ma, _ = rasterize_polygons([ra], H, W)
        mb, _ = rasterize_polygons([rb], H, W)
        img = box(0, 0, W, H)
        sa, sb = Polygon(ra).intersection(img), Polygon(rb).intersection(img)
        assert ma.sum() == sa.area
        _, inter, union = mask_iou(ma, mb)
        assert inter == sa.intersection(sb).area
        assert union == sa.union(sb).area
        both, _ = rasterize_polygons([ra, rb], H, W)  # union, not XOR
        np.testing.assert_array_equal(both, ma | mb)


def test_random_convex_polygons_equal_centre_sampling_and_area() -> None:
    rng = np.random.default_rng(1)
    for _ in range(40):
        pts = random_convex(rng, -10, W + 10)
        mask, invalid = rasterize_polygons([pts], H, W)
        poly = Polygon(pts)
        assert invalid == []
        np.testing.assert_array_equal(mask, centre_mask(poly))
        clipped = poly.intersection(box(0, 0, W, H))
        assert abs(mask.sum() - clipped.area) <= 0.75 * clipped.length + 1.0


def test_random_simple_nonconvex_polygons_equal_centre_sampling() -> None:
    rng = np.random.default_rng(2)
    for _ in range(20):
        n = int(rng.integers(5, 20))
        ang = np.sort(rng.uniform(0, 2 * np.pi, n))
        rad = rng.uniform(5, 25, n)
        pts = np.c_[32 + rad * np.cos(ang), 24 + rad * np.sin(ang)]  # simple unless a gap > pi
        simple = Polygon(pts).is_valid
        assert (validate_polygon(pts) is None) == simple
        mask, _ = rasterize_polygons([pts], H, W)
        if simple:
            np.testing.assert_array_equal(mask, centre_mask(Polygon(pts)))


def test_rasterised_iou_close_to_shapely_iou() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        a, b = random_convex(rng, 5, 45), random_convex(rng, 15, 55)
        pa, pb = Polygon(a), Polygon(b)
        ma, _ = rasterize_polygons([a], H, W)
        mb, _ = rasterize_polygons([b], H, W)
        iou, _, _ = mask_iou(ma, mb)
        exact = pa.intersection(pb).area / pa.union(pb).area
        tol = 0.75 * (pa.length + pb.length) / pa.union(pb).area + 0.01
        assert abs(iou - exact) <= tol


def test_subpixel_vertices_are_respected() -> None:
    mask, _ = rasterize_polygons([rect(2.4, 3.4, 2.6, 3.6)], H, W)  # contains centre (2.5, 3.5)
    assert mask.sum() == 1 and mask[3, 2]
    mask, invalid = rasterize_polygons([rect(2.6, 3.6, 3.4, 4.4)], H, W)  # between centres
    assert mask.sum() == 0 and invalid == []
    mask, _ = rasterize_polygons([rect(0.49, 0.49, 2.51, 1.49)], H, W)
    assert mask.sum() == 3 and mask[0, :3].all()


def test_half_open_rule_tiles_without_gaps_or_overlap() -> None:
    left, right = np.array([[0.5, 0.5], [10.5, 0.5], [20.5, 20.5], [0.5, 20.5]]), np.array(
        [[10.5, 0.5], [30.5, 0.5], [30.5, 20.5], [20.5, 20.5]]
    )
    ml, _ = rasterize_polygons([left], H, W)
    mr, _ = rasterize_polygons([right], H, W)
    whole, _ = rasterize_polygons([rect(0.5, 0.5, 30.5, 20.5)], H, W)
    assert not (ml & mr).any()
    np.testing.assert_array_equal(ml | mr, whole)


@pytest.mark.parametrize(
    ("polygon", "reason"),
    [
        ([[0, 0], [5, 5], [10, 10]], "zero_area"),  # collinear
        ([[1, 1], [1, 1], [1, 1]], "too_few_vertices"),
        ([[0, 0], [5, 5]], "too_few_vertices"),
        ([[0, 0], [5, 5], [0, 0]], "too_few_vertices"),
        ([], "too_few_vertices"),
        ([[0, 0], [5, np.nan], [10, 0]], "non_finite"),
        ([[0, 0], [np.inf, 5], [10, 0]], "non_finite"),
        ([[0, 0], [-np.inf, 5], [10, 0]], "non_finite"),
        ([[0, 0], [2e6, 5], [10, 0]], "out_of_range"),
        ([[0, 0, 0], [1, 1, 1], [2, 0, 0]], "bad_shape"),
        ([[0, 0], [1], [2, 0]], "bad_shape"),
        ("abc", "bad_shape"),
    ],
)
def test_invalid_polygons_contribute_nothing(polygon, reason: str) -> None:
    assert reason in INVALID_REASONS
    assert validate_polygon(polygon) == reason
    good = rect(1, 1, 4, 4)
    mask, invalid = rasterize_polygons([good, polygon], H, W)
    assert invalid == [f"1:{reason}"]
    np.testing.assert_array_equal(mask, rasterize_polygons([good], H, W)[0])


def test_closed_ring_and_duplicate_vertices_are_fine() -> None:
    closed = np.vstack([rect(2, 2, 6, 6), [[2, 2]]])
    dup = np.array([[2, 2], [6, 2], [6, 2], [6, 6], [2, 6]], float)
    expected, _ = rasterize_polygons([rect(2, 2, 6, 6)], H, W)
    for poly in (closed, dup):
        assert validate_polygon(poly) is None
        mask, invalid = rasterize_polygons([poly], H, W)
        assert invalid == []
        np.testing.assert_array_equal(mask, expected)


def test_bow_tie_is_even_odd_and_valid_with_warning() -> None:
    bow = np.array([[0.3, 0.1], [20.3, 20.1], [20.3, 0.1], [0.3, 20.1]])  # no centre on an edge
    assert validate_polygon(bow) == "self_intersecting"
    mask, invalid = rasterize_polygons([bow], H, W)
    assert invalid == []
    lobes = Polygon([(0.3, 0.1), (10.3, 10.1), (0.3, 20.1)]).union(Polygon([(20.3, 0.1), (10.3, 10.1), (20.3, 20.1)]))
    np.testing.assert_array_equal(mask, centre_mask(lobes))


def test_pentagram_even_odd_leaves_centre_hole() -> None:
    ang = np.pi / 2 + np.arange(5) * 4 * np.pi / 5
    star = np.c_[30 + 20 * np.cos(ang), 24 - 20 * np.sin(ang)]
    assert validate_polygon(star) == "self_intersecting"
    mask, invalid = rasterize_polygons([star], H, W)
    assert invalid == [] and not mask[24, 30] and mask[8, 30]


def test_touching_and_fold_back_count_as_self_intersecting() -> None:
    assert validate_polygon([[0, 0], [10, 0], [5, 0], [5, 5]]) == "self_intersecting"  # fold back
    assert validate_polygon([[0, 0], [10, 0], [10, 10], [5, 0], [0, 10]]) == "self_intersecting"  # touch
    assert validate_polygon(rect(0, 0, 3, 3)) is None


def test_far_outside_polygons() -> None:
    mask, invalid = rasterize_polygons([rect(1e5, 1e5, 1e5 + 10, 1e5 + 10)], H, W)
    assert invalid == [] and not mask.any()
    mask, invalid = rasterize_polygons([rect(-5e5, -5e5, 5e5, 5e5)], H, W)
    assert invalid == [] and mask.all()
    tri = np.array([[-9e5, -9e5], [9e5, 0.0], [10.0, 9e5]])
    mask, invalid = rasterize_polygons([tri], H, W)
    assert invalid == []
    np.testing.assert_array_equal(mask, centre_mask(Polygon(tri)))
    mask, _ = rasterize_polygons([rect(-100, -100, -1, H + 100)], H, W)  # left of image
    assert not mask.any()


def test_empty_inputs() -> None:
    for polys in ([], None):
        mask, invalid = rasterize_polygons(polys, H, W)
        assert mask.shape == (H, W) and not mask.any() and invalid == []
    mask, _ = rasterize_polygons([rect(0, 0, 5, 5)], 0, 0)
    assert mask.shape == (0, 0)
    with pytest.raises(TypeError):
        rasterize_polygons(rect(0, 0, 5, 5), H, W)


def test_union_of_overlapping_polygons_is_the_or_of_their_single_fills() -> None:
    from sim_eval.metrics.raster import _fill_even_odd
    rng = np.random.default_rng(3)
    for _ in range(20):
        polys = [rng.uniform(-10, 70, size=(int(rng.integers(3, 8)), 2)) for _ in range(int(rng.integers(1, 4)))]
        mask, bad = rasterize_polygons(polys, 48, 64)
        ref = np.zeros((48, 64), bool)
        for p in polys:
            ref |= _fill_even_odd(p, 48, 64)
        assert not bad and np.array_equal(mask, ref)
        assert mask.any()
