"""Support-polygon geometry: hull, halfspaces, shrink, distances."""

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog
from scipy.spatial import ConvexHull
from zmp_test_helpers import FOOT, POLYGONS, double_support, single_support

from icub_teleop.errors import DegeneratePolygonError
from icub_teleop.geometry.polygon import (
    HeldHull,
    SupportPolygon,
    area,
    centroid,
    contains,
    convex_hull,
    project,
    rect_corners,
    rect_polygon,
    shrink,
    signed_distance,
)

coords = st.floats(-0.3, 0.3, allow_nan=False)
point_clouds = st.lists(st.tuples(coords, coords), min_size=3, max_size=30)


def _non_degenerate(points) -> bool:
    try:
        return ConvexHull(np.asarray(points, float)).volume > 1e-9
    except Exception:  # scipy: QhullError on flat inputs
        return False


def _chebyshev_radius(poly: SupportPolygon) -> float:
    """Radius [m] of the largest disc inside (LP: max r s.t. A p + r <= b)."""
    res = linprog([0, 0, -1], A_ub=np.c_[poly.A, np.ones(poly.num_edges)], b_ub=poly.b,
                  bounds=[(None, None), (None, None), (0, None)])
    return float(res.x[2])


def _check_valid(poly: SupportPolygon) -> None:
    V, A, b = poly.vertices, poly.A, poly.b
    assert area(poly) > 0  # counter-clockwise
    np.testing.assert_allclose(np.linalg.norm(A, axis=1), 1.0, atol=1e-12)
    # Each vertex lies on its own edge and the next one's, inside all others.
    K = V.shape[0]
    for i in range(K):
        assert abs(A[i] @ V[i] - b[i]) < 1e-12
        assert abs(A[i] @ V[(i + 1) % K] - b[i]) < 1e-12
    assert np.all(V @ A.T <= b + 1e-12)
    # Strictly convex: every turn is to the left.
    E = np.roll(V, -1, axis=0) - V
    En = np.roll(E, -1, axis=0)
    assert np.all(E[:, 0] * En[:, 1] - E[:, 1] * En[:, 0] > 0)


def test_square_with_interior_duplicate_and_collinear_points():
    pts = [[0, 0], [1, 0], [1, 0], [0.5, 0], [1, 1], [0, 1], [0.5, 1], [0.5, 0.5], [0, 0.25]]
    poly = convex_hull(pts)
    _check_valid(poly)
    assert poly.num_edges == 4
    assert sorted(map(tuple, poly.vertices.tolist())) == [(0, 0), (0, 1), (1, 0), (1, 1)]
    assert area(poly) == pytest.approx(1.0)
    np.testing.assert_allclose(centroid(poly), [0.5, 0.5])


@settings(max_examples=200, deadline=None)
@given(point_clouds)
def test_hull_matches_scipy_and_contains_all_points(points):
    P = np.asarray(points, float)
    try:
        ref_area = ConvexHull(P).volume
    except Exception:  # flat for scipy too
        with pytest.raises(DegeneratePolygonError):
            convex_hull(P)
        return
    diameter = np.max(np.linalg.norm(P[:, None] - P[None, :], axis=2))
    try:
        poly = convex_hull(P)
    except DegeneratePolygonError:
        # only slivers no thicker than the 1 nm tolerance are refused
        # (multiplied out: points a few 1e-217 m apart have diameter 0.0)
        assert 2 * ref_area <= 4e-9 * diameter
        return
    _check_valid(poly)
    # points within the 1 nm tolerance of the hull may be merged into it
    perimeter = np.sum(np.linalg.norm(np.roll(poly.vertices, -1, 0) - poly.vertices, axis=1))
    assert abs(area(poly) - ref_area) <= 2e-9 * perimeter
    assert np.all(signed_distance(poly, P) >= -2e-9)
    for v in poly.vertices:  # every hull vertex is one of the input points
        assert np.min(np.linalg.norm(P - v, axis=1)) < 1e-12


@pytest.mark.parametrize("points", [
    [[0, 0], [1, 1], [2, 2], [3, 3]],  # collinear
    [[0.1, 0.2]] * 5,  # one point
    [[0, 0], [1, 0]],  # two points
    [[0, 0], [1, 0], [0.5, 1e-12]],  # zero area within tolerance
])
def test_degenerate_points_raise_a_clear_value_error(points):
    with pytest.raises(DegeneratePolygonError) as e:
        convex_hull(points)
    assert isinstance(e.value, ValueError)
    assert "area" in str(e.value) or "collinear" in str(e.value)


def test_non_finite_points_raise_value_error():
    with pytest.raises(ValueError, match="NaN"):
        convex_hull([[0, 0], [1, 0], [np.nan, 1]])


def test_polygon_is_immutable():
    poly = rect_polygon([0, 0], (0.1, 0.05))
    with pytest.raises(dataclasses.FrozenInstanceError):
        poly.b = np.zeros(4)
    with pytest.raises(ValueError):
        poly.A[0, 0] = 3.0


def test_rect_rotation_and_feet_polygons():
    r = rect_polygon([0.1, -0.2], FOOT, np.deg2rad(30))
    _check_valid(r)
    assert area(r) == pytest.approx(FOOT[0] * FOOT[1])
    np.testing.assert_allclose(centroid(r), [0.1, -0.2], atol=1e-15)
    # the long axis points along 30°
    d = np.array([np.cos(np.deg2rad(30)), np.sin(np.deg2rad(30))])
    assert contains(r, [0.1, -0.2] + 0.059 * d) and not contains(r, [0.1, -0.2] + 0.061 * d)
    for name, poly in POLYGONS.items():
        _check_valid(poly)
    ds = double_support(20.0)
    # symmetric about x: centroid on the x axis; toes turned out: wider at front
    assert abs(centroid(ds)[1]) < 1e-15
    assert ds.num_edges == 6
    assert single_support().num_edges == 4


def _triangle_fan_centroid(V):
    tot, acc = 0.0, np.zeros(2)
    for i in range(1, len(V) - 1):
        a, b, c = V[0], V[i], V[i + 1]
        w = 0.5 * ((b - a)[0] * (c - a)[1] - (b - a)[1] * (c - a)[0])
        tot += w
        acc += w * (a + b + c) / 3
    return acc / tot


@settings(max_examples=100, deadline=None)
@given(point_clouds)
def test_centroid_matches_triangle_fan(points):
    if not _non_degenerate(points):
        return
    poly = convex_hull(points)
    np.testing.assert_allclose(centroid(poly), _triangle_fan_centroid(poly.vertices), atol=1e-12)
    assert contains(poly, centroid(poly))


def test_signed_distance_vectorised_and_meaning():
    sq = rect_polygon([0, 0], (2.0, 2.0))
    P = np.array([[0, 0], [0.5, 0], [1, 1], [2, 0], [0, -3]])
    d = signed_distance(sq, P)
    np.testing.assert_allclose(d, [1.0, 0.5, 0.0, -1.0, -2.0])
    for p, di in zip(P, d):
        assert signed_distance(sq, p) == di
    assert list(contains(sq, P)) == [True, True, True, False, False]
    assert contains(sq, [1.05, 0], tol=0.1) and not contains(sq, [1.05, 0])


def test_shrink_rectangle_and_errors():
    s = shrink(rect_polygon([0, 0], FOOT), 0.01)
    assert area(s) == pytest.approx((FOOT[0] - 0.02) * (FOOT[1] - 0.02))
    with pytest.raises(DegeneratePolygonError, match="leaves no support area"):
        shrink(rect_polygon([0, 0], FOOT), 0.025)  # half the sole width
    with pytest.raises(DegeneratePolygonError):
        shrink(rect_polygon([0, 0], FOOT), 0.03)
    with pytest.raises(ValueError):
        shrink(rect_polygon([0, 0], FOOT), -0.01)
    assert shrink(s, 0.0) is s


@settings(max_examples=100, deadline=None)
@given(point_clouds, st.floats(0.0, 0.05), st.lists(st.tuples(coords, coords), min_size=20,
                                                     max_size=20))
def test_shrink_offsets_every_edge_inwards(points, margin, probes):
    if not _non_degenerate(points):
        return
    poly = convex_hull(points)
    try:
        s = shrink(poly, margin)
    except DegeneratePolygonError:
        assert _chebyshev_radius(poly) <= margin + 1e-9  # really no area left
        return
    assert _chebyshev_radius(poly) > margin - 1e-9
    _check_valid(s)
    X = np.vstack([np.asarray(probes, float), s.vertices, centroid(s)])
    d0, d1 = signed_distance(poly, X), signed_distance(s, X)
    inside = d1 >= 0
    np.testing.assert_allclose(d1[inside], d0[inside] - margin, atol=1e-12)
    # a point is in the shrunk polygon iff it is margin deep in the original
    assert np.all((d0 >= margin + 1e-9) <= inside)
    assert np.all(inside <= (d0 >= margin - 1e-9))


def test_shrink_drops_edges_that_vanish():
    # A pentagon with a short bevelled corner: a large margin removes the bevel.
    poly = convex_hull([[0, 0], [1, 0], [1, 0.95], [0.95, 1], [0, 1]])
    assert poly.num_edges == 5
    s = shrink(poly, 0.2)
    _check_valid(s)
    assert s.num_edges in (4, 5)
    assert np.all(s.vertices @ poly.A.T <= poly.b - 0.2 + 1e-12)


@settings(max_examples=100, deadline=None)
@given(point_clouds, st.tuples(st.floats(-1, 1), st.floats(-1, 1)))
def test_project_is_the_closest_point(points, p):
    if not _non_degenerate(points):
        return
    poly = convex_hull(points)
    q = project(poly, np.asarray(p))
    assert signed_distance(poly, q) >= -1e-12
    if contains(poly, p):
        np.testing.assert_array_equal(q, p)
        return
    # no boundary sample is closer than q
    V = poly.vertices
    W = np.roll(V, -1, axis=0)
    s = np.linspace(0, 1, 201)[:, None, None]
    B = (V + s * (W - V)).reshape(-1, 2)
    assert np.linalg.norm(q - p) <= np.min(np.linalg.norm(B - np.asarray(p), axis=1)) + 1e-12
    assert abs(signed_distance(poly, q)) < 1e-12


def test_shrink_by_a_box_moves_each_edge_by_its_support_value():
    import numpy as np

    from icub_teleop.geometry.polygon import rect_polygon, shrink, signed_distance

    rect = rect_polygon(np.zeros(2), (0.15, 0.19))
    s = shrink(rect, (0.04, 0.055))
    assert np.allclose(np.sort(np.abs(s.vertices), axis=0)[0], [0.075 - 0.04, 0.095 - 0.055])
    # a rotated square: the box's support value along the diagonal normal
    sq = rect_polygon(np.zeros(2), (0.2, 0.2), np.pi / 4)
    s2 = shrink(sq, (0.02, 0.04))
    n = np.array([1.0, 1.0]) / np.sqrt(2)
    h = 0.02 * abs(n[0]) + 0.04 * abs(n[1])
    d0 = float(signed_distance(sq, np.zeros(2)))
    assert float(signed_distance(s2, np.zeros(2))) == pytest.approx(d0 - h, abs=1e-12)
    # a scalar margin is the disc (every edge by the same amount)
    assert float(signed_distance(shrink(rect, 0.03), np.zeros(2))) == pytest.approx(0.075 - 0.03)


# ---------------------------------------------------------------- HeldHull
def _two_soles() -> np.ndarray:
    """(8, 2) the corners of two iCub soles 14 cm apart [m]."""
    return np.concatenate([rect_corners([0.0, 0.07], FOOT), rect_corners([0.0, -0.07], FOOT)])


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(-1e-4, 1e-4), st.floats(-1e-4, 1e-4)), min_size=8,
                max_size=8),
       st.floats(0.2, 3.0))
def test_held_hull_holds_within_its_tolerance_and_remakes_beyond(jitter, scale):
    """Feet corners that drift by micrometres keep the same polygon object
    (the consumers' shrink caches live on it); past 0.1 mm on any corner the
    hull is made again of the points as they are."""
    corners = _two_soles()
    held = HeldHull().update(corners)
    np.testing.assert_array_equal(held.polygon.vertices, convex_hull(corners).vertices)
    J = np.asarray(jitter)
    moved = corners + J
    again = held.update(moved)
    if np.abs(moved - corners).max() <= held.tol_m:  # the points' own deviation
        assert again is held and again.polygon is held.polygon
    else:
        assert again is not held
        np.testing.assert_array_equal(again.polygon.vertices, convex_hull(moved).vertices)
    # one corner 2 mm off: always a new hull, of the new points
    far = moved.copy()
    far[3] += [0.0, 0.002 * scale]
    remade = again.update(far)
    assert remade is not again
    np.testing.assert_array_equal(remade.polygon.vertices, convex_hull(far).vertices)
    # the held polygon's vertices are never farther than tol from the points now
    d = np.abs(again.polygon.vertices[:, None, :] - moved[None, :, :]).max(axis=2).min(axis=1)
    assert d.max() <= held.tol_m + 1e-15


def test_held_hull_other_point_counts_degenerate_and_bad_points():
    corners = _two_soles()
    held = HeldHull().update(corners)
    one_foot = held.update(corners[:4])  # a foot lifted: another count, another hull
    assert one_foot is not held
    np.testing.assert_array_equal(one_foot.polygon.vertices, convex_hull(corners[:4]).vertices)
    line = held.update(np.array([[0.0, 0.0], [0.1, 0.0], [0.2, 0.0]]))
    assert line.polygon is None  # no area: no polygon, no exception
    bad = corners.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError):
        held.update(bad)
