"""Tests of wavjax.reference.exact (all numpy float64, seeded).

Lambert's formula is checked against closed forms (exact to ~1e-13), against
an independent plain contour sum on shapely-clipped polygons (1e-11) and
against Monte Carlo with cosine-weighted rays (4 standard errors). The closed
forms are checked against tables and against the point form factor integrated
over the receiver with Gauss rules (1e-12 / 1e-10). Scene references are checked
against brute-force Monte Carlo with Moller-Trumbore ray-triangle tests.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from conftest import tol

from wavjax.reference.exact import (
    direct_irradiance_area,
    direct_irradiance_point,
    exact_direct_radiosity,
    ff_parallel_rectangles,
    ff_perpendicular_rectangles,
    furnace_radiosity,
    point_polygon_form_factor,
    point_visibility,
    region_form_factor,
    visible_form_factor,
    visible_light_region,
)
from wavjax.scene import PointLight, Scene, SceneError
from wavjax.scenes import cube_rgb, figure2_area, figure2_point, rectangle

EXACT = tol("float64", "exact")
FAR_FIELD_LIMIT = tol("float64", "far_field_limit")
FEW_ULPS = tol("float64", "few_ulps")
HOWELL_TABLE = tol("float64", "howell_table")
LAMBERT_CLIPPED = tol("float64", "lambert_clipped")
LAMBERT_CORNER = tol("float64", "lambert_corner")
LAMBERT_INTEGRATED = tol("float64", "lambert_integrated")
LAMBERT_INTEGRATED_EDGE = tol("float64", "lambert_integrated_edge")
POINT_LIGHT_EXACT = tol("float64", "point_light_exact")
RECIPROCITY = tol("float64", "reciprocity")
REGION_FF = tol("float64", "region_ff")
TALL_WALL_LIMIT = tol("float64", "tall_wall_limit")


N_SIGMA = 4.0  # Monte Carlo tolerance in standard errors


# --------------------------------------------------------------------------- independent helpers


def _frame(n):
    """Orthonormal (t, b) with t x b = n (test-side, independent of wavjax.scene)."""
    n = n / np.linalg.norm(n)
    a = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.8 else np.array([1.0, 0.0, 0.0])
    t = np.cross(a, n)
    t /= np.linalg.norm(t)
    return t, np.cross(n, t)


def _normal(poly):
    nn = np.zeros(3)
    for i in range(len(poly)):
        nn += np.cross(poly[i], poly[(i + 1) % len(poly)])
    return nn / np.linalg.norm(nn)


def _cosine_dirs(rng, n, m):
    """m cosine-weighted unit directions about n: f[m, 3]."""
    t, b = _frame(n)
    u1, u2 = rng.random(m), rng.random(m)
    r, phi = np.sqrt(u1), 2 * np.pi * u2
    z = np.sqrt(np.maximum(0.0, 1 - u1))
    return (r * np.cos(phi))[:, None] * t + (r * np.sin(phi))[:, None] * b + z[:, None] * n


def _ray_hits(x, dirs, poly, front_only):
    """Distance along rays x + s dirs to the polygon (inf when missed): f[m]."""
    m = _normal(poly)
    c = poly.mean(axis=0)
    denom = dirs @ m
    with np.errstate(divide="ignore", invalid="ignore"):
        s = ((c - x) @ m) / denom
    ok = np.isfinite(s) & (s > 0)
    if front_only:
        ok &= denom < 0
    t, b = _frame(m)
    q = x + np.where(ok, s, 0.0)[:, None] * dirs
    p2 = np.stack([(poly - c) @ t, (poly - c) @ b], axis=1)
    inside = shapely.contains_xy(shapely.Polygon(p2), (q - c) @ t, (q - c) @ b)
    return np.where(ok & inside, s, np.inf)


def _mc_visible_ff(x, n, light, occluders, m, rng):
    """Fraction of cosine rays whose first hit is the light's front: (F, standard error)."""
    dirs = _cosine_dirs(rng, n, m)
    s_light = _ray_hits(x, dirs, light, front_only=True)
    hit = np.isfinite(s_light)
    for occ in occluders:
        hit &= ~(_ray_hits(x, dirs, occ, front_only=False) < s_light)
    f = hit.mean()
    return f, math.sqrt(max(f * (1 - f), 1.0 / m) / m)


def _plain_contour(x, n, poly):
    """Lambert's contour sum without any clipping, for a polygon entirely in front of x: float."""
    total = 0.0
    for i in range(len(poly)):
        a, b = poly[i] - x, poly[(i + 1) % len(poly)] - x
        c = np.cross(b, a)
        nc = np.linalg.norm(c)
        if nc > 0:
            total += math.atan2(nc, a @ b) * (n @ c) / nc
    return total / (2 * np.pi)


def _star_polygon(rng, k, centre, normal, rmin, rmax):
    """Random star-shaped (generally non-convex) simple polygon, CCW about normal: f[k, 3]."""
    t, b = _frame(normal)
    ang = (np.arange(k) + rng.uniform(0.1, 0.9, k)) * (2 * np.pi / k)  # jittered, strictly increasing
    rad = rng.uniform(rmin, rmax, k)
    return centre + (rad * np.cos(ang))[:, None] * t + (rad * np.sin(ang))[:, None] * b


def _rand_unit(rng):
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _triangles(poly):
    """Fan triangulation of a convex polygon: f[k - 2, 3, 3]."""
    return np.stack([np.stack([poly[0], poly[i], poly[i + 1]]) for i in range(1, len(poly) - 1)])


def _segment_hits_triangles(x, y, tris):
    """Moller-Trumbore: does the open segment x -> y (f[m, 3] each) cross any triangle? bool[m]."""
    d = y - x
    hit = np.zeros(len(x), dtype=bool)
    for v0, v1, v2 in tris:
        e1, e2 = v1 - v0, v2 - v0
        p = np.cross(d, e2)
        det = p @ e1
        ok = np.abs(det) > 1e-14
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        s = x - v0
        u = np.einsum("mi,mi->m", s, p) * inv
        q = np.cross(s, e1)
        v = np.einsum("mi,mi->m", d, q) * inv
        t = (q @ e2) * inv
        hit |= ok & (u > 0) & (v > 0) & (u + v < 1) & (t > 1e-12) & (t < 1 - 1e-12)
    return hit


def _sample_polygon(rng, poly, m):
    """m uniform points on a convex polygon (fan triangles chosen by area): f[m, 3]."""
    tris = _triangles(poly)
    areas = 0.5 * np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1)
    idx = rng.choice(len(tris), size=m, p=areas / areas.sum())
    u, v = rng.random(m), rng.random(m)
    flip = u + v > 1
    u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
    tri = tris[idx]
    return tri[:, 0] + u[:, None] * (tri[:, 1] - tri[:, 0]) + v[:, None] * (tri[:, 2] - tri[:, 0])


def _mc_direct_radiosity(scene, recv, x, m, rng):
    """Brute-force B = E + rho H at one point: light-area sampling and ray-triangle shadow tests.

    Returns (B f[3], standard error f[3]).
    """
    s = scene.surfaces[recv]
    n = s.normal
    samples = []
    for j, light in enumerate(scene.surfaces):
        if j == recv or not light.is_emitter:
            continue
        y = _sample_polygon(rng, light.vertices, m)
        r = y - x
        d2 = np.einsum("mi,mi->m", r, r)
        cos_x = (r @ n) / np.sqrt(d2)
        cos_y = -(r @ light.normal) / np.sqrt(d2)
        g = np.where((cos_x > 0) & (cos_y > 0), cos_x * cos_y / (np.pi * d2), 0.0) * light.area
        xs = np.broadcast_to(x, y.shape)
        for i, occ in enumerate(scene.surfaces):
            if i not in (recv, j):
                g = np.where(_segment_hits_triangles(xs, y, _triangles(occ.vertices)), 0.0, g)
        samples.append(g[:, None] * light.emission[None, :])
    H = sum(v.mean(axis=0) for v in samples)
    se = np.sqrt(sum(v.var(axis=0, ddof=1) / m for v in samples))
    return s.emission + s.reflectance * H, s.reflectance * se


def _corner_ff(a, b, c):
    """Differential area below the corner of a parallel a x b rectangle at distance c (Howell B-3)."""
    A, B = a / c, b / c
    sa, sb = math.sqrt(1 + A * A), math.sqrt(1 + B * B)
    return (A / sa * math.atan(B / sa) + B / sb * math.atan(A / sb)) / (2 * np.pi)


def _random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


# --------------------------------------------------------------------------- Lambert's formula


@pytest.mark.parametrize(
    "a,b,c", [(1.0, 1.0, 1.0), (2.0, 0.5, 1.0), (0.3, 4.0, 0.7), (1e-3, 2e-3, 5.0), (10, 20, 1e-3)]
)
def test_lambert_corner_closed_form_float64(a, b, c):
    """float64: point below a rectangle's corner: 1e-13 relative; after rigid motions, plus the input's own rounding.

    A rigid motion rounds the vertices by ~eps * |coordinates|, which perturbs the form
    factor by ~eps * |coordinates| / min(edge, distance) (relative); the tolerance says so.
    """
    rng = np.random.default_rng(1)
    rect = np.array([[0, 0, c], [0, b, c], [a, b, c], [a, 0, c]], dtype=np.float64)  # CCW seen from below
    exact = _corner_ff(a, b, c)
    f = point_polygon_form_factor(np.zeros((1, 3)), [0.0, 0.0, 1.0], rect)
    assert f.dtype == np.float64
    assert abs(f[0] - exact) <= LAMBERT_CORNER * exact
    for _ in range(5):
        rot, shift = _random_rotation(rng), rng.normal(size=3)
        moved = rect @ rot.T + shift
        f = point_polygon_form_factor(shift[None], rot @ np.array([0.0, 0.0, 1.0]), moved)
        rounding = 64 * np.finfo(np.float64).eps * np.abs(moved).max() / min(a, b, c)
        assert abs(f[0] - exact) <= (1e-13 + rounding) * exact


def test_lambert_vs_monte_carlo_random_polygons_float64():
    """float64: random star polygons, non-convex and crossing the receiver plane, vs 2e5 cosine rays (4 sigma)."""
    rng = np.random.default_rng(2024)
    m = 200_000
    n_nonconvex = n_crossing = 0
    for case in range(10):
        x = rng.normal(size=3)
        n = _rand_unit(rng)
        crossing = case % 2 == 1
        # Crossing cases put the polygon's centre just above the tangent plane.
        height = rng.uniform(-0.2, 0.3) if crossing else rng.uniform(0.5, 1.5)
        t, b = _frame(n)
        centre = x + height * n + rng.uniform(-1, 1) * t + rng.uniform(-1, 1) * b
        poly = _star_polygon(rng, int(rng.integers(5, 12)), centre, _rand_unit(rng), 0.3, 1.3)
        if (x - centre) @ _normal(poly) < 0:
            poly = poly[::-1]  # make its front face x
        h = (poly - x) @ n
        n_crossing += bool(h.max() > 0 > h.min())
        shape = shapely.Polygon(np.stack([(poly - centre) @ _frame(_normal(poly))[i] for i in range(2)], axis=1))
        n_nonconvex += bool(shape.convex_hull.area > shape.area * (1 + 1e-9))
        f = point_polygon_form_factor(x[None], n, poly)[0]
        f_mc, se = _mc_visible_ff(x, n, poly, [], m, rng)
        assert abs(f - f_mc) <= N_SIGMA * se, (case, f, f_mc, se)
    assert n_crossing >= 4 and n_nonconvex >= 5  # the cases really cover what they claim


def test_lambert_clipping_equals_shapely_clipped_contour_float64():
    """float64: polygons crossing the tangent plane; clip in the polygon's plane with shapely, plain contour, 1e-11."""
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(30):
        x, n = rng.normal(size=3), _rand_unit(rng)
        t, b = _frame(n)
        centre = x + rng.uniform(-0.3, 0.3) * n + rng.uniform(-1, 1) * t + rng.uniform(-1, 1) * b
        poly = _star_polygon(rng, int(rng.integers(4, 10)), centre, _rand_unit(rng), 0.2, 1.2)
        m = _normal(poly)
        if (x - centre) @ m < 0:
            poly, m = poly[::-1], -m
        h = (poly - x) @ n
        if not h.max() > 0 > h.min():
            continue
        # In the polygon's plane, n . (y - x) >= 0 is the half-plane g0 + g . uv >= 0.
        e1, e2 = _frame(m)
        uv = np.stack([(poly - centre) @ e1, (poly - centre) @ e2], axis=1)
        g0, g = n @ (centre - x), np.array([n @ e1, n @ e2])
        p0, d = -g0 * g / (g @ g), np.array([-g[1], g[0]]) / np.linalg.norm(g)
        big, gn = 1e3, g / np.linalg.norm(g)
        half = shapely.Polygon([p0 - big * d, p0 + big * d, p0 + big * d + big * gn, p0 - big * d + big * gn])
        clipped = shapely.Polygon(uv).intersection(half)
        expected = 0.0
        for piece in getattr(clipped, "geoms", [clipped]):
            ring = np.asarray(shapely.geometry.polygon.orient(piece, 1.0).exterior.coords)[:-1]
            expected += _plain_contour(x, n, centre + ring[:, :1] * e1 + ring[:, 1:] * e2)
        f = point_polygon_form_factor(x[None], n, poly)[0]
        assert abs(f - expected) <= LAMBERT_CLIPPED, (f, expected)
        checked += 1
    assert checked >= 10


def test_lambert_one_sided_and_degenerate_positions_float64():
    """float64: behind the emitter, on its plane, or polygon behind the tangent plane: exactly 0."""
    sq = np.array([[0, 0, 1], [0, 1, 1], [1, 1, 1], [1, 0, 1]], dtype=np.float64)  # faces -z
    x = np.array([[0.5, 0.5, 0.0], [0.5, 0.5, 2.0], [0.5, 0.5, 1.0], [3.0, 0.5, 1.0], [0.5, 0.5, 0.0]])
    n = np.array([[0, 0, 1], [0, 0, -1], [0, 0, 1], [-1, 0, 0], [0, 0, -1]], dtype=np.float64)
    f = point_polygon_form_factor(x, n, sq)
    assert f[0] > 0.2
    assert f[1] == 0.0  # behind the emitter (its back does not emit)
    assert f[2] == 0.0  # on the emitter's plane, inside it
    assert f[3] == 0.0  # on the emitter's plane, outside it
    assert f[4] == 0.0  # emitter behind the receiver's tangent plane
    # Reversing the vertex order turns the emitter away: 0 from below, the same value from above.
    g = point_polygon_form_factor(x[:2], n[:2], sq[::-1])
    assert g[0] == 0.0 and abs(g[1] - f[0]) <= FEW_ULPS


# --------------------------------------------------------------------------- closed forms


def test_closed_forms_table_values_float64():
    """float64: Howell's tables (5 digits), limits and reciprocity."""
    assert abs(ff_parallel_rectangles(1, 1, 1) - 0.19982) <= HOWELL_TABLE
    assert abs(ff_perpendicular_rectangles(1, 1, 1) - 0.20004) <= HOWELL_TABLE
    # Far apart: F -> A / (pi c^2); very close: F -> 1.
    assert abs(ff_parallel_rectangles(1, 1, 1e3) * math.pi * 1e6 - 1) <= FAR_FIELD_LIMIT
    assert ff_parallel_rectangles(1, 1, 1e-4) > 1 - 2e-4
    # Reciprocity w F(w, h) = h F(h, w); a very tall wall takes half of what leaves the floor.
    for w, h, l in [(1, 2, 1), (0.3, 1.7, 1.2), (5, 0.1, 2)]:
        assert abs(w * ff_perpendicular_rectangles(w, h, l) - h * ff_perpendicular_rectangles(h, w, l)) <= RECIPROCITY
    assert abs(ff_perpendicular_rectangles(1, 1e4, 1e4) - 0.5) <= TALL_WALL_LIMIT


def _gauss(a, b, k):
    xg, wg = np.polynomial.legendre.leggauss(k)
    return 0.5 * (b - a) * xg + 0.5 * (a + b), 0.5 * (b - a) * wg


def _graded(length, ends, q=0.3, levels=30, k=8):
    """Composite Gauss rule on [0, length], geometrically graded towards the given ends (0 and/or length)."""
    cuts = {0.0, length}
    for level in range(1, levels + 1):
        if 0 in ends:
            cuts.add(length * 0.5 * q**level if len(ends) == 2 else length * q**level)
        if length in ends:
            cuts.add(length - length * 0.5 * q**level)
    if len(ends) == 2:
        cuts.add(0.5 * length)
    cuts = sorted(cuts)
    pts, wts = zip(*(_gauss(a, b, k) for a, b in zip(cuts[:-1], cuts[1:], strict=True)), strict=True)
    return np.concatenate(pts), np.concatenate(wts)


@pytest.mark.parametrize("a,b,c", [(1.0, 1.0, 1.0), (2.0, 0.5, 1.0), (1.0, 3.0, 0.7)])
def test_ff_parallel_vs_integrated_point_ff_float64(a, b, c):
    """float64: closed form == (1/A) * Gauss-integrated Lambert over the receiver, within 1e-12."""
    emitter = np.array([[0, 0, c], [0, b, c], [a, b, c], [a, 0, c]], dtype=np.float64)
    xs, wx = _gauss(0, a, 40)
    ys, wy = _gauss(0, b, 40)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    pts = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], axis=1)
    f = point_polygon_form_factor(pts, [0, 0, 1], emitter)
    integral = (f * np.outer(wx, wy).ravel()).sum() / (a * b)
    assert abs(integral - ff_parallel_rectangles(a, b, c)) <= LAMBERT_INTEGRATED


@pytest.mark.parametrize("w,h,l", [(1.0, 1.0, 1.0), (2.0, 0.5, 1.0), (0.3, 1.7, 1.2)])
def test_ff_perpendicular_vs_integrated_point_ff_float64(w, h, l):
    """float64: floor w x l to wall h x l sharing the edge, graded Gauss rule (singular edge), within 1e-10."""
    # Floor: x along the edge in [0, l], y in [0, w], normal +z. Wall: y = 0, z in [0, h], facing +y.
    wall = np.array([[0, 0, 0], [0, 0, h], [l, 0, h], [l, 0, 0]], dtype=np.float64)
    assert _normal(wall) @ np.array([0, 1, 0]) > 0.999
    xs, wx = _graded(l, ends=(0.0, l))
    ys, wy = _graded(w, ends=(0.0,))
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    pts = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], axis=1)
    f = point_polygon_form_factor(pts, [0, 0, 1], wall)
    integral = (f * np.outer(wx, wy).ravel()).sum() / (w * l)
    assert abs(integral - ff_perpendicular_rectangles(w, h, l)) <= LAMBERT_INTEGRATED_EDGE


def test_furnace_radiosity_and_validation():
    """float64: B = E / (1 - rho), per channel; rho outside [0, 1) and bad E raise ValueError."""
    assert furnace_radiosity(1.0, 0.5) == 2.0
    np.testing.assert_allclose(furnace_radiosity([1, 2, 3], [0.0, 0.5, 0.75]), [1, 4, 12], rtol=FEW_ULPS)
    for rho in (1.0, -0.1, float("nan")):
        with pytest.raises(ValueError, match="rho"):
            furnace_radiosity(1.0, rho)
    with pytest.raises(ValueError, match="E"):
        furnace_radiosity(-1.0, 0.5)
    for args in [(0, 1, 1), (1, float("nan"), 1), (1, 1, -2)]:
        with pytest.raises(ValueError):
            ff_parallel_rectangles(*args)
        with pytest.raises(ValueError):
            ff_perpendicular_rectangles(*args)


# --------------------------------------------------------------------------- visible regions


def _down_square(centre, half, z):
    """Horizontal square facing -z (CCW seen from below): f[4, 3]."""
    cx, cy = centre
    return np.array(
        [[cx - half, cy - half, z], [cx - half, cy + half, z], [cx + half, cy + half, z], [cx + half, cy - half, z]],
        dtype=np.float64,
    )


def test_visible_region_with_hole_float64():
    """float64: a small occluder inside the light's view leaves a hole; F = F(light) - F(occluder), 1e-13."""
    x, n = np.array([0.1, -0.2, 0.0]), np.array([0.0, 0.0, 1.0])
    light = _down_square((0.0, 0.0), 1.0, 2.0)
    occ = _down_square((0.05, 0.0), 0.1, 1.0)  # its projection lies inside the light: a hole
    region = visible_light_region(x, light, [occ])
    assert len(region) == 1 and len(region[0][1]) == 1
    ext, holes = region[0]
    assert np.allclose(ext[:, 2], 2.0) and np.allclose(holes[0][:, 2], 2.0)
    expected = point_polygon_form_factor(x[None], n, light)[0] - point_polygon_form_factor(x[None], n, occ)[0]
    assert abs(region_form_factor(x, n, region, light) - expected) <= REGION_FF
    assert abs(visible_form_factor(x[None], n, light, [occ])[0] - expected) <= REGION_FF
    # The same occluder flipped (its back faces x) blocks the same light.
    assert abs(visible_form_factor(x[None], n, light, [occ[::-1]])[0] - expected) <= REGION_FF


def test_occluders_that_cannot_block_float64():
    """float64: occluders behind x, beyond the light, coplanar with x, or edge-on give the unoccluded value."""
    x, n = np.array([[0.2, 0.1, 0.0]]), np.array([0.0, 0.0, 1.0])
    light = _down_square((0.0, 0.0), 0.5, 2.0)
    free = point_polygon_form_factor(x, n, light)[0]
    behind = _down_square((0.0, 0.0), 3.0, -1.0)  # below the receiver
    beyond = _down_square((0.0, 0.0), 3.0, 2.5)  # above the light
    coplanar = _down_square((0.0, 0.0), 3.0, 0.0)  # the receiver's own plane, contains x
    light_plane = _down_square((2.0, 0.0), 1.0, 2.0)  # beside the light, in its plane
    wall = np.array([[0.2, -5, -1], [0.2, 5, -1], [0.2, 5, 5], [0.2, -5, 5]], dtype=np.float64)  # plane through x
    for occ in (behind, beyond, coplanar, light_plane, wall):
        assert visible_form_factor(x, n, light, [occ])[0] == free
    region = visible_light_region(x[0], light, [behind, beyond, coplanar, light_plane, wall])
    assert len(region) == 1 and not region[0][1]
    assert abs(region_form_factor(x[0], n, region, light) - free) <= FEW_ULPS
    # Seen from behind the light, nothing is visible.
    assert visible_light_region(np.array([0.0, 0.0, 3.0]), light, []) == []


def test_visible_ff_nonconvex_and_straddling_occluders_vs_monte_carlo_float64():
    """float64: tilted light, an L-shaped occluder crossing the light's plane and one crossing x's tangent plane.

    Compared with 2e5 cosine rays whose first hit must be the light (4 sigma).
    """
    rng = np.random.default_rng(11)
    x, n = np.zeros(3), np.array([0.2, -0.1, 1.0]) / math.sqrt(1.05)
    light = _down_square((0.0, 0.0), 0.8, 1.5) + np.array([[0, 0, 0], [0, 0, 0], [0, 0, 0.3], [0, 0, 0.3]])  # tilted
    m = _normal(light)
    ell = np.array([[-0.6, -0.6, 0], [0.4, -0.6, 0], [0.4, -0.2, 0], [-0.2, -0.2, 0], [-0.2, 0.5, 0], [-0.6, 0.5, 0]])
    ell = ell @ np.array([[1, 0, 0], [0, np.cos(1.2), -np.sin(1.2)], [0, np.sin(1.2), np.cos(1.2)]]).T
    ell = ell + np.array([0.0, 0.0, 1.4])  # tilted: part of it lies beyond the light's plane
    beyond = (ell - light[0]) @ m
    assert beyond.max() > 0 > beyond.min()
    slab = np.array([[-1.0, 0.3, -0.4], [1.0, 0.3, -0.4], [1.0, 0.6, 0.6], [-1.0, 0.6, 0.6]])  # crosses z = 0
    occluders = [ell, slab]
    f = visible_form_factor(x[None], n, light, occluders)[0]
    free = point_polygon_form_factor(x[None], n, light)[0]
    assert 0.05 < f < free - 0.05  # really partly shadowed
    f_mc, se = _mc_visible_ff(x, n, light, occluders, 200_000, rng)
    assert abs(f - f_mc) <= N_SIGMA * se, (f, f_mc, se)


# --------------------------------------------------------------------------- direct light in scenes


def test_figure2_area_umbra_and_fully_lit_float64():
    """float64: under the occluder the light is hidden (B = 0 exactly); far away B = rho E F_unoccluded (1e-15)."""
    scene = figure2_area(angle=0.0)  # axis-aligned: the shadow is known in closed form
    light = scene.surfaces[2]
    pts = np.array([[2.0, 2.0, 0.0], [1.3, 2.7, 0.0], [0.2, 0.2, 0.0], [3.9, 1.0, 0.0]])
    B = exact_direct_radiosity(scene, "floor", pts)
    assert B.shape == (4, 3) and B.dtype == np.float64
    assert np.all(B[:2] == 0.0)  # umbra is [1.25, 2.75]^2
    free = point_polygon_form_factor(pts[2:], [0, 0, 1], light.vertices)
    np.testing.assert_allclose(B[2:], 0.5 * 40.0 * free[:, None] * np.ones(3), rtol=FEW_ULPS, atol=EXACT)
    # The occluder's top (index 1) sees the light unoccluded; its front faces up.
    top = exact_direct_radiosity(scene, 1, np.array([[2.1, 1.9, 1.0]]))
    np.testing.assert_allclose(
        top,
        0.5 * 40 * point_polygon_form_factor([[2.1, 1.9, 1.0]], [0, 0, 1], light.vertices)[0] * np.ones((1, 3)),
        rtol=FEW_ULPS,
    )


def test_figure2_area_vs_brute_force_monte_carlo_float64():
    """float64: penumbra and lit floor points vs light-area sampling, ray-triangle shadows (1e5 samples, 4 sigma)."""
    rng = np.random.default_rng(5)
    scene = figure2_area(angle=0.0)  # axis-aligned: the shadow is known in closed form
    pts = np.array([[1.0, 2.0, 0.0], [1.0, 1.0, 0.0], [3.1, 2.2, 0.0], [0.9, 3.0, 0.0], [2.0, 0.5, 0.0]])
    B = exact_direct_radiosity(scene, "floor", pts)
    for x, b in zip(pts, B, strict=True):
        b_mc, se = _mc_direct_radiosity(scene, 0, x, 100_000, rng)
        assert np.all(np.abs(b - b_mc) <= N_SIGMA * se + 1e-15), (x, b, b_mc, se)
    free = 0.5 * 40.0 * point_polygon_form_factor(pts, [0, 0, 1], scene.surfaces[2].vertices)
    assert np.all(B[:4, 0] > 0.05 * free[:4]) and np.all(B[:4, 0] < 0.95 * free[:4])  # penumbra
    assert B[4, 0] == free[4]  # lit


def test_cube_rgb_area_lights_vs_brute_force_monte_carlo_float64():
    """float64: three coloured area lights, cube faces as occluders, receivers on floor and cube, RGB (4 sigma)."""
    rng = np.random.default_rng(9)
    scene = cube_rgb(lights="area")
    cases = [
        ("floor", [1.68, 2.823, 0.0]),  # green in penumbra
        ("floor", [1.269, 1.165, 0.0]),  # red in penumbra
        ("floor", [2.928, 3.032, 0.0]),  # green in penumbra
        ("floor", [2.0, 2.9, 0.0]),  # green and blue hidden, red fully lit
        ("cube_north", [2.2, 2.5, 0.6]),  # only red in front
        ("cube_east", [2.5, 1.7, 0.5]),  # only blue in front
    ]
    for name, p in cases:
        x = np.array([p], dtype=np.float64)
        b = exact_direct_radiosity(scene, name, x)[0]
        b_mc, se = _mc_direct_radiosity(scene, scene.surface_index(name), x[0], 60_000, rng)
        assert np.all(np.abs(b - b_mc) <= N_SIGMA * se + 1e-15), (name, b, b_mc, se)
        assert b.max() > 0


def test_figure2_point_exact_shadow_float64():
    """float64: point light: B = rho I h / r^3 outside the shadow [1, 3]^2, 0 inside (1e-14 relative)."""
    scene = figure2_point(angle=0.0)  # axis-aligned: the shadow is known in closed form
    rng = np.random.default_rng(3)
    pts = np.concatenate([rng.uniform(0, 4, (400, 2)), np.zeros((400, 1))], axis=1)
    pts = np.concatenate([pts, [[0.999, 2.0, 0], [1.001, 2.0, 0], [3.0005, 1.5, 0], [2.5, 2.9995, 0]]])
    B = exact_direct_radiosity(scene, "floor", pts)
    shadow = np.all((pts[:, :2] > 1) & (pts[:, :2] < 3), axis=1)
    r = np.linalg.norm(pts - np.array([2.0, 2.0, 2.0]), axis=1)
    expected = np.where(shadow, 0.0, 0.5 * 10.0 * 2.0 / r**3)
    np.testing.assert_allclose(B, expected[:, None] * np.ones(3), rtol=POINT_LIGHT_EXACT, atol=EXACT)
    assert shadow[-4:].tolist() == [False, True, False, True]
    # The same through the building blocks, with the segment test on its own.
    occ = scene.surfaces[1].vertices
    h = direct_irradiance_point(pts, [0, 0, 1], [2, 2, 2], 10.0, [occ])
    np.testing.assert_allclose(0.5 * h, expected, rtol=POINT_LIGHT_EXACT, atol=EXACT)
    np.testing.assert_array_equal(point_visibility(pts, [2, 2, 2], [occ]), np.where(shadow, 0.0, 1.0))
    # Polygons beyond the light, below the receiver, or through the light's position block nothing more.
    ceiling, basement = _down_square((2, 2), 3.0, 3.0), _down_square((2, 2), 3.0, -1.0)
    through = np.array(
        [[0, 2, 0.5], [4, 2, 0.5], [4, 2, 4], [0, 2, 4]], dtype=np.float64
    )  # plane y = 2 holds the light
    np.testing.assert_array_equal(
        point_visibility(pts, [2, 2, 2], [occ, ceiling, basement, through]), np.where(shadow, 0.0, 1.0)
    )
    hrgb = direct_irradiance_point(pts[:3], [0, 0, 1], [2, 2, 2], [1.0, 2.0, 0.0], [occ])
    assert hrgb.shape == (3, 3) and np.all(hrgb[:, 2] == 0) and np.allclose(hrgb[:, 1], 2 * hrgb[:, 0], rtol=FEW_ULPS)


def test_emitting_receiver_and_point_light_behind_float64():
    """float64: an emitting receiver keeps its E and does not light itself; a light behind the plane gives E only."""
    floor = rectangle((0, 0, 0), (1, 0, 0), (0, 1, 0), reflectance=0.5, emission=2.0, name="floor")
    lamp = rectangle((0, 0, 1), (0, 0.2, 0), (0.2, 0, 0), reflectance=0.0, emission=10.0, name="lamp")
    scene = Scene([floor, lamp], [PointLight((0, 0, -1), 5.0, name="below")])
    x = np.array([[0.3, -0.2, 0.0]])
    B = exact_direct_radiosity(scene, "floor", x)
    F = point_polygon_form_factor(x, [0, 0, 1], lamp.vertices)[0]
    np.testing.assert_allclose(B, [[2.0 + 0.5 * 10.0 * F] * 3], rtol=FEW_ULPS)
    assert direct_irradiance_area(x, [0, 0, 1], lamp.vertices, [10.0, 0.0]).shape == (1, 2)


# --------------------------------------------------------------------------- validation


def test_validation_names_the_culprit():
    sq = _down_square((0, 0), 1, 1)
    good = np.zeros((2, 3))
    with pytest.raises(ValueError, match=r"x contains NaN"):
        point_polygon_form_factor([[0, 0, np.nan]], [0, 0, 1], sq)
    with pytest.raises(ValueError, match=r"x must have shape \(N, 3\)"):
        point_polygon_form_factor(np.zeros(3), [0, 0, 1], sq)
    with pytest.raises(ValueError, match=r"n must have shape"):
        point_polygon_form_factor(good, np.zeros((3, 3)), sq)
    with pytest.raises(ValueError, match=r"n must be unit"):
        point_polygon_form_factor(good, [0, 0, 2], sq)
    with pytest.raises(ValueError, match=r"polygon needs at least 3"):
        point_polygon_form_factor(good, [0, 0, 1], sq[:2])
    with pytest.raises(ValueError, match=r"polygon is not planar"):
        point_polygon_form_factor(good, [0, 0, 1], sq + np.array([[0, 0, 0], [0, 0, 0.1], [0, 0, 0], [0, 0, 0]]))
    with pytest.raises(ValueError, match=r"polygon is self-intersecting"):
        point_polygon_form_factor(good, [0, 0, 1], np.array([[0, 0, 1], [2, 0, 1], [2, 1, 1], [1, -1, 1.0]]))
    with pytest.raises(ValueError, match=r"polygon has zero area"):
        point_polygon_form_factor(good, [0, 0, 1], np.array([[0, 0, 1], [1, 0, 1], [2, 0, 1.0]]))
    with pytest.raises(ValueError, match=r"occluders\[1\] contains NaN"):
        visible_form_factor(good, [0, 0, 1], sq, [sq, sq * np.nan])
    with pytest.raises(ValueError, match=r"occluders must be a list"):
        visible_light_region(np.zeros(3), sq, sq)
    with pytest.raises(ValueError, match=r"light_polygon must have shape"):
        visible_light_region(np.zeros(3), sq[:, :2], [])
    with pytest.raises(ValueError, match=r"emission must be >= 0"):
        direct_irradiance_area(good, [0, 0, 1], sq, -1.0)
    with pytest.raises(ValueError, match=r"intensity contains NaN"):
        direct_irradiance_point(good, [0, 0, 1], [0, 0, 1], np.nan)
    with pytest.raises(ValueError, match=r"light_pos must have shape"):
        direct_irradiance_point(good, [0, 0, 1], [0, 1], 1.0)
    scene = figure2_area(angle=0.0)  # axis-aligned: the shadow is known in closed form
    with pytest.raises(ValueError, match=r"off the plane of surface 'floor'"):
        exact_direct_radiosity(scene, "floor", [[1.0, 1.0, 0.1]])
    with pytest.raises(ValueError, match=r"outside surface 'floor'"):
        exact_direct_radiosity(scene, "floor", [[5.0, 1.0, 0.0]])
    with pytest.raises(SceneError, match=r"no surface named 'ceiling'"):
        exact_direct_radiosity(scene, "ceiling", [[1.0, 1.0, 0.0]])
    with pytest.raises(ValueError, match=r"points on surface 'floor' contains NaN"):
        exact_direct_radiosity(scene, 0, [[np.nan, 1.0, 0.0]])
    with pytest.raises(ValueError, match=r"scene must be a wavjax Scene"):
        exact_direct_radiosity("figure2", 0, [[1.0, 1.0, 0.0]])
