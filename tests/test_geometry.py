"""Parallelograms, minimal enclosing parallelograms, (s, t) maps, triangulation (numpy float64).

References: exact areas (a triangle's minimal enclosing parallelogram has twice
its area), a brute-force search over direction pairs, shapely areas.
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from conftest import tol

from wavjax.geometry import (
    Parallelogram,
    enclosing_parallelogram_2d,
    from_st,
    ring_corners,
    surface_parallelogram,
    to_st,
    triangulate_polygon_2d,
    triangulate_surface,
)
from wavjax.scene import Surface

FITTED_PARALLELOGRAM = tol("float64", "fitted_parallelogram")
GEOMETRY = tol("float64", "geometry")


G = tol("float64", "geometry")


def _contains(o, u, v, pts, slack):
    m = np.stack([u, v], axis=1)
    st = np.linalg.solve(m, (pts - o).T).T
    return np.all(st >= -slack) and np.all(st <= 1 + slack)


def test_parallelogram_basics_float64():
    p = Parallelogram(np.array([1.0, 2, 3]), np.array([2.0, 0, 0]), np.array([1.0, 3, 0]))
    assert p.area == pytest.approx(6.0, rel=G)
    np.testing.assert_allclose(p.normal, [0, 0, 1], atol=G)
    np.testing.assert_allclose(p.corners[2], [4, 5, 3], atol=G)
    sub = p.sub(0.5, 1.0, 0.0, 0.5)
    assert sub.area == pytest.approx(1.5, rel=G)
    np.testing.assert_allclose(sub.origin, p.point(0.5, 0.0), atol=G)


def test_to_st_from_st_round_trip_float64(rng):
    p = Parallelogram(np.array([0.3, -1.0, 2.0]), np.array([2.0, 0.5, 0.0]), np.array([0.7, 1.5, 0.4]))
    st = rng.uniform(-0.5, 1.5, size=(100, 2))
    np.testing.assert_allclose(to_st(p, from_st(p, st)), st, atol=G)
    # a point off the plane projects onto it (same (s, t) as its foot)
    x = from_st(p, st[:1]) + 0.7 * p.normal
    np.testing.assert_allclose(to_st(p, x), st[:1], atol=G)


def test_triangle_enclosing_parallelogram_has_twice_its_area_float64(rng):
    for _ in range(20):
        tri = rng.normal(size=(3, 2))
        o, u, v = enclosing_parallelogram_2d(tri)
        area = u[0] * v[1] - u[1] * v[0]
        assert area > 0
        assert area == pytest.approx(2 * shapely.Polygon(tri).area, rel=FITTED_PARALLELOGRAM)
        assert _contains(o, u, v, tri, 1e-9)


def test_rectangle_encloses_itself_float64():
    rect = np.array([[0, 0], [3, 0], [3, 1], [0, 1]], float)
    o, u, v = enclosing_parallelogram_2d(rect)
    assert u[0] * v[1] - u[1] * v[0] == pytest.approx(3.0, rel=G)


def test_enclosing_parallelogram_is_minimal_vs_brute_force_float64(rng):
    """No pair of directions (fine grid, both sides free) gives a smaller enclosing parallelogram."""
    angles = np.linspace(0, np.pi, 360, endpoint=False)
    dirs = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    for _ in range(5):
        pts = rng.normal(size=(9, 2))
        o, u, v = enclosing_parallelogram_2d(pts)
        area = u[0] * v[1] - u[1] * v[0]
        assert _contains(o, u, v, pts, 1e-9)
        proj = pts @ dirs.T  # widths along each normal direction
        width = proj.max(axis=0) - proj.min(axis=0)
        sin = np.abs(np.sin(angles[:, None] - angles[None, :]))
        with np.errstate(divide="ignore"):
            brute = np.where(sin > 1e-9, width[:, None] * width[None, :] / np.where(sin > 1e-9, sin, 1), np.inf)
        assert area <= brute.min() * (1 + 1e-9)


def _enclosing_by_pairs(pts, least_sheared):
    """The enclosing parallelogram by one numpy evaluation per pair of hull directions (the loop that
    ``enclosing_parallelogram_2d`` replaced): the same selection, pair by pair."""
    hull = shapely.convex_hull(shapely.MultiPoint(pts))
    ring = np.asarray(hull.exterior.coords)[:-1]
    edges = np.roll(ring, -1, axis=0) - ring
    dirs = edges / np.linalg.norm(edges, axis=1, keepdims=True)
    normals = np.stack([-dirs[:, 1], dirs[:, 0]], axis=1)
    sin = lambda n1, n2: abs(n1[0] * n2[1] - n1[1] * n2[0])  # noqa: E731
    best = (np.inf, None)
    for i in range(len(normals)):
        for j in range(i + 1, len(normals)):
            p1, p2 = ring @ normals[i], ring @ normals[j]
            s = sin(normals[i], normals[j])
            area = np.inf if s < 1e-12 else (p1.max() - p1.min()) * (p2.max() - p2.min()) / s
            ext = (p1.min(), p1.max(), p2.min(), p2.max())
            if area < best[0] - 1e-12 * max(1.0, abs(area)):
                best = (area, (normals[i], normals[j], ext))
            elif least_sheared and area <= best[0] + 1e-9 * max(1.0, abs(area)):
                if s > sin(*best[1][:2]) + 1e-12:
                    best = (min(area, best[0]), (normals[i], normals[j], ext))
    n1, n2, (a0, a1, b0, b1) = best[1]
    m = np.stack([n1, n2])
    origin = np.linalg.solve(m, [a0, b0])
    u = np.linalg.solve(m, [a1, b0]) - origin
    v = np.linalg.solve(m, [a0, b1]) - origin
    return (origin, v, u) if u[0] * v[1] - u[1] * v[0] < 0 else (origin, u, v)


@pytest.mark.parametrize("least_sheared", [False, True])
def test_enclosing_parallelogram_equals_the_pair_by_pair_search_float64(rng, least_sheared):
    """The vectorised pair areas choose the same parallelogram, to the bit, as evaluating pair by pair: random
    point sets of 3-11 points and scales 0.01-10, and shapes with tied minima (rectangle, right triangles)."""
    sets = [rng.random((n, 2)) * rng.uniform(0.01, 10) for n in range(3, 12) for _ in range(40)]
    sets += [
        np.array(p, float)
        for p in ([[0, 0], [3, 0], [3, 1], [0, 1]], [[0, 0], [2, 0], [0, 1]], [[0, 0], [1, 0], [0.5, 1]])
    ]
    for pts in sets:
        got = enclosing_parallelogram_2d(pts, least_sheared=least_sheared)
        ref = _enclosing_by_pairs(pts, least_sheared)
        for a, b in zip(got, ref, strict=True):
            np.testing.assert_array_equal(a, b)


def test_collinear_points_raise():
    with pytest.raises(ValueError, match="collinear"):
        enclosing_parallelogram_2d(np.array([[0, 0], [1, 1], [2, 2]], float))


def test_surface_parallelogram_keeps_parallelogram_order_float64():
    s = Surface([[0, 0, 0], [2, 0, 0], [3, 1, 0], [1, 1, 0]])
    par, exact = surface_parallelogram(s)
    assert exact
    np.testing.assert_allclose(par.origin, [0, 0, 0], atol=G)
    np.testing.assert_allclose(par.u, [2, 0, 0], atol=G)
    np.testing.assert_allclose(par.v, [1, 1, 0], atol=G)
    np.testing.assert_allclose(par.normal, s.normal, atol=G)


def test_surface_parallelogram_of_a_triangle_float64():
    s = Surface([[0, 0, 1], [2, 0, 1], [0, 0, 3]])  # in the plane y = 0, normal -y
    par, exact = surface_parallelogram(s)
    assert not exact
    np.testing.assert_allclose(par.normal, s.normal, atol=G)
    assert par.area == pytest.approx(2 * s.area, rel=FITTED_PARALLELOGRAM)
    st = to_st(par, s.vertices)
    assert np.all(st >= -1e-9) and np.all(st <= 1 + 1e-9)


def test_triangulate_nonconvex_polygon_float64():
    ell = Surface([[0, 0, 0], [2, 0, 0], [2, 1, 0], [1, 1, 0], [1, 2, 0], [0, 2, 0]])
    tris = triangulate_surface(ell)
    areas = 0.5 * np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1)
    assert areas.sum() == pytest.approx(3.0, rel=G)
    # every triangle's centroid is inside the polygon
    cen = tris.mean(axis=1)
    assert shapely.contains_xy(shapely.Polygon(ell.vertices[:, :2]), cen[:, 0], cen[:, 1]).all()


def _signed_areas(poly, tris):
    a, b, c = poly[tris[:, 0]], poly[tris[:, 1]], poly[tris[:, 2]]
    return 0.5 * ((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0])


# A discontinuity piece's outline from a solve (cube_rgb_area, M3 + discontinuities): a repeated vertex and a
# spike running back along an edge; GEOS answered "Unable to find a convex corner" and the render failed.
SPIKE_RING = np.array(
    [[0.989354, 1], [0.989354, 1], [0.989354, 0], [1, 0], [1, 0.850009], [0.989354, 0.850009]], dtype=np.float64
)


def test_ring_corners_skip_repeats_collinear_and_spikes_float64():
    keep = ring_corners(SPIKE_RING)
    np.testing.assert_array_equal(SPIKE_RING[keep], [[0.989354, 0], [1, 0], [1, 0.850009], [0.989354, 0.850009]])
    square = np.array([[0, 0], [0.5, 0], [1, 0], [1, 1], [1, 1], [0, 1]], dtype=np.float64)
    np.testing.assert_array_equal(square[ring_corners(square)], [[0, 0], [1, 0], [1, 1], [0, 1]])
    assert len(ring_corners(np.array([[0, 0], [1, 0], [2, 0], [1, 0]], dtype=np.float64))) == 0  # zero area


@pytest.mark.parametrize(
    "ring, area",
    [
        (SPIKE_RING, (1 - 0.989354) * 0.850009),
        # two squares touching at one vertex, traced as one ring (GEOS: not a valid polygon)
        (np.array([[0, 0], [1, 0], [1, 1], [2, 1], [2, 2], [1, 2], [1, 1], [0, 1]], dtype=np.float64), 2.0),
        # an L with collinear points and a repeated vertex
        (np.array([[0, 0], [1, 0], [2, 0], [2, 1], [1, 1], [1, 1], [1, 2], [0, 2], [0, 1]], dtype=np.float64), 3.0),
    ],
)
def test_triangulate_degenerate_rings_covers_their_area_float64(ring, area):
    """Triangles keep the ring's orientation, use only its vertices and sum to its area (exact, 1e-12)."""
    for poly, sign in ((ring, 1.0), (ring[::-1].copy(), -1.0)):
        tris = triangulate_polygon_2d(poly)
        areas = sign * _signed_areas(poly, tris)
        assert np.all(areas > 0), areas
        assert areas.sum() == pytest.approx(area, rel=G)


def test_triangulate_zero_area_ring_gives_no_triangles_and_bad_input_raises():
    flat = np.array([[0, 0], [1, 1], [1, 1], [0, 0]], dtype=np.float64)
    assert triangulate_polygon_2d(flat).shape == (0, 3)
    with pytest.raises(ValueError, match="finite points"):
        triangulate_polygon_2d(np.array([[0, 0], [1, np.nan], [0, 1]]))


def test_least_sheared_parallelogram_of_a_triangle_runs_along_its_largest_angle_float64(rng):
    """Among a triangle's three minimal enclosing parallelograms, ``least_sheared`` takes the one whose sides
    run along the legs of its largest angle (corner angle closest to 90 degrees), still of twice its area;
    a right triangle gets the rectangle on its legs, whatever its vertex order; float64."""
    for _ in range(20):
        tri = rng.normal(size=(3, 2))
        o, u, v = enclosing_parallelogram_2d(tri, least_sheared=True)
        assert u[0] * v[1] - u[1] * v[0] == pytest.approx(2 * shapely.Polygon(tri).area, rel=FITTED_PARALLELOGRAM)
        assert _contains(o, u, v, tri, 1e-9)
        legs = [(tri[(i + 1) % 3] - tri[i], tri[(i + 2) % 3] - tri[i]) for i in range(3)]
        cos = [abs(a @ b) / (np.linalg.norm(a) * np.linalg.norm(b)) for a, b in legs]  # |cos| of each angle
        i = int(np.argmin(cos))  # the largest angle is the one closest to 90 degrees
        assert abs(u @ v) / (np.linalg.norm(u) * np.linalg.norm(v)) == pytest.approx(cos[i], abs=FITTED_PARALLELOGRAM)
    for order in ([0, 1, 2], [1, 2, 0], [2, 0, 1], [0, 2, 1]):
        tri = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 1.0]])[order]
        o, u, v = enclosing_parallelogram_2d(tri, least_sheared=True)
        assert abs(u @ v) <= GEOMETRY
        assert sorted([np.linalg.norm(u), np.linalg.norm(v)]) == pytest.approx([1.0, 3.0], rel=GEOMETRY)


def test_surface_parallelogram_of_a_split_quads_triangle_is_the_quad_float64():
    """Both triangles of a rectangle split along its diagonal live on the rectangle itself (not on a sheared
    parallelogram reaching past one of its edges); float64."""
    quad = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [2.0, 1.0, 0.0], [0.0, 1.0, 0.0]])
    for tri in (quad[[0, 1, 2]], quad[[0, 2, 3]]):
        par, exact = surface_parallelogram(Surface(tri))
        assert not exact
        key = lambda c: tuple(np.round(c, 12) + 0.0)  # noqa: E731
        assert sorted(map(key, par.corners)) == sorted(map(key, quad))
