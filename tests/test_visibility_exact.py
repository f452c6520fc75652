"""Exact visibility backend (wavjax.visibility.exact) against the shapely reference, float64.

The kernel sees occluders as triangles (as the solver does), the reference the polygons they
come from; shared diagonals, box silhouettes and flush edges are the tie cases the kernel's
edge rule must count once. Every test here uses at most 16 candidate triangles and at most
256 points per call, so the kernel compiles once for all of them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import tol

import wavjax as wj
from wavjax.reference import exact as ref
from wavjax.scenes import figure2_area
from wavjax.visibility import backends, ray
from wavjax.visibility import exact as ex

LIGHT = np.array([[1.75, 1.75, 2.0], [1.75, 2.25, 2.0], [2.25, 2.25, 2.0], [2.25, 1.75, 2.0]])  # faces -z
UP = np.array([0.0, 0.0, 1.0])


def _tris(poly):
    """Fan triangulation of a convex polygon f[k, 3]."""
    return [poly[[0, i, i + 1]] for i in range(1, len(poly) - 1)]


def _quad(centre, half, angle, z, tilt=0.0):
    c, s = np.cos(angle), np.sin(angle)
    u = half * np.array([c, s, 0.0])
    v = half * np.array([-s, c, tilt])
    p = np.array([centre[0], centre[1], z], float)
    return np.array([p - u - v, p + u - v, p + u + v, p - u + v])


def _box(lo, hi):
    """The 6 faces of an axis-aligned box as quads."""
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    v = np.array([[x, y, z] for x in (x0, x1) for y in (y0, y1) for z in (z0, z1)])
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    return [v[list(f)] for f in faces]


def _occluder_sets(rng):
    """Random convex and non-convex occluder sets between the floor and the light: (polygons, triangles)."""
    sets = []
    for _ in range(3):  # overlapping tilted quads (two triangles each, shared diagonals)
        polys = [
            _quad(
                rng.uniform(1.6, 2.4, 2),
                rng.uniform(0.1, 0.35),
                rng.uniform(0, np.pi),
                rng.uniform(0.5, 1.7),
                tilt=rng.uniform(-0.3, 0.3),
            )
            for _ in range(4)
        ]
        sets.append(polys)
    for _ in range(2):  # random triangles
        sets.append(
            [
                np.array([rng.uniform(1.4, 2.6), rng.uniform(1.4, 2.6), rng.uniform(0.3, 1.8)])
                + rng.uniform(-0.4, 0.4, (3, 3))
                for _ in range(8)
            ]
        )
    sets.append(_box([1.8, 1.7, 0.8], [2.3, 2.2, 1.2]))  # a closed box: silhouette edges fold
    # a non-convex L-shaped occluder and a quad flush with it along one edge
    L = np.array([[1.6, 1.6, 1.0], [2.4, 1.6, 1.0], [2.4, 1.9, 1.0], [1.9, 1.9, 1.0], [1.9, 2.4, 1.0], [1.6, 2.4, 1.0]])
    flush = np.array([[1.9, 1.9, 1.0], [2.4, 1.9, 1.0], [2.4, 2.1, 1.0], [1.9, 2.1, 1.0]])
    sets.append([L, flush])
    out = []
    for polys in sets:
        tris = []
        for p in polys:
            if len(p) == 6:  # the L: its own triangulation (not a fan)
                tris += [p[[0, 1, 2]], p[[0, 2, 3]], p[[0, 3, 5]], p[[3, 4, 5]]]
            else:
                tris += _tris(p)
        out.append((polys, np.array(tris)))
    return out


def test_random_occluder_sets_match_reference(x64, rng):
    """float64: visible form factors of a square light through 7 occluder sets, 160 floor points each."""
    worst = 0.0
    for polys, tris in _occluder_sets(rng):
        pts = np.c_[rng.uniform(0.5, 3.5, (160, 2)), np.zeros(160)]
        got = ex.visible_form_factor(pts, UP, LIGHT, tris)
        want = ref.visible_form_factor(pts, UP, LIGHT, polys)
        free = ref.point_polygon_form_factor(pts, UP, LIGHT)
        assert np.all(np.isfinite(got))
        assert np.any(want < free - 1e-3) and np.any(want > 1e-3)  # the set really shadows part of the floor
        worst = max(worst, float(np.max(np.abs(got - want))))
    assert worst <= tol("float64", "exact_visibility"), worst


def test_nonconvex_emitter_and_tilted_receivers_match_reference(x64, rng):
    """float64: an L-shaped (non-convex) light, receivers on a wall and on tilted planes (tangent clipping)."""
    light = np.array([[1.5, 1.5, 2], [1.5, 2.5, 2], [1.8, 2.5, 2], [1.8, 1.8, 2], [2.5, 1.8, 2], [2.5, 1.5, 2]], float)
    polys = [_quad([2.0, 2.0], 0.3, 0.4, 1.2), _quad([1.7, 2.2], 0.2, 1.0, 1.5, tilt=0.2)]
    tris = np.array(sum((_tris(p) for p in polys), []))
    pts = np.c_[rng.uniform(0.5, 3.5, (128, 2)), rng.uniform(0.0, 1.0, 128)]
    nrm = rng.normal(size=(128, 3))
    nrm[:, 2] = np.abs(nrm[:, 2]) * 0.5  # many tangent planes cut the light
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    got = ex.visible_form_factor(pts, nrm, light, tris)
    want = ref.visible_form_factor(pts, nrm, light, polys)
    assert np.max(np.abs(got - want)) <= tol("float64", "exact_visibility")


def test_zero_when_fully_occluded_and_lambert_when_nothing_blocks(x64, rng):
    """float64: a large occluder gives 0 under it (up to the rounding of its two halves' shared diagonal,
    whose pieces cancel: 1e-16 of the unoccluded value); occluders off the shaft change nothing."""
    big = _quad([2.0, 2.0], 1.0, 0.0, 1.0)
    pts = np.c_[rng.uniform(1.9, 2.1, (32, 2)), np.zeros(32)]
    F = ex.visible_form_factor(pts, UP, LIGHT, np.array(_tris(big)))
    free = ref.point_polygon_form_factor(pts, UP, LIGHT)
    assert np.all(np.abs(F) <= tol("float64", "exact_full_occlusion") * free)
    aside = [_quad([0.3, 0.3], 0.2, 0.3, 1.0), _quad([3.8, 0.5], 0.1, 0.0, 2.5)]  # one beside, one above the light
    pts = np.c_[rng.uniform(1.0, 3.0, (64, 2)), np.zeros(64)]
    F = ex.visible_form_factor(pts, UP, LIGHT, np.array(sum((_tris(p) for p in aside), [])))
    free = ref.point_polygon_form_factor(pts, UP, LIGHT)
    assert np.max(np.abs(F - free) / free) <= tol("float64", "lambert")
    V = ex.area_fraction(
        pts,
        np.repeat([[LIGHT[0], LIGHT[1] - LIGHT[0], LIGHT[3] - LIGHT[0]]], 64, 0),
        np.array(sum((_tris(p) for p in aside), [])),
        normals=np.broadcast_to(UP, (64, 3)),
    )
    np.testing.assert_allclose(V, 1.0, rtol=0, atol=tol("float64", "exact_unoccluded_fraction"))


def test_no_nan_on_shadow_planes_and_on_the_light_plane(x64, rng):
    """float64: points in an occluder's plane, on the light's plane and in a light edge's tangent plane."""
    occ = _quad([2.0, 2.0], 0.3, 0.0, 1.0)
    tris = np.array(_tris(occ))
    on_occ = np.c_[rng.uniform(0.5, 3.5, (16, 2)), np.ones(16)]  # z = 1: the occluder's plane
    on_light = np.c_[rng.uniform(0.5, 3.5, (16, 2)), np.full(16, 2.0)]  # z = 2: the light's plane
    edge = np.array([[2.25, y, 1.0] for y in np.linspace(1.0, 3.0, 8)])  # occluder corners' shadow planes
    pts = np.concatenate([on_occ, on_light, edge])
    for nrm in (UP, np.array([1.0, 0.0, 0.0])):
        got = ex.visible_form_factor(pts, nrm, LIGHT, tris)
        assert np.all(np.isfinite(got))
        want = ref.visible_form_factor(pts, nrm, LIGHT, [occ])
        assert np.max(np.abs(got - want)) <= tol("float64", "exact_visibility")
    assert np.all(ex.visible_form_factor(on_light, UP, LIGHT, tris) == 0.0)  # nothing is in front of the light
    light_pos = np.array([2.0, 2.0, 1.0])  # a point light in the occluder's plane: nothing blocks it
    assert np.all(ex.point_fraction(pts[:16], light_pos, tris) == 1.0)


def test_point_light_visibility_is_exact_0_or_1(x64, rng):
    """float64: exact segment test against the reference at random points (boxes, quads: shared edges)."""
    polys = _box([1.8, 1.7, 0.5], [2.3, 2.2, 1.2]) + [_quad([1.5, 2.5], 0.3, 0.5, 1.5)]
    tris = np.array(sum((_tris(p) for p in polys), []))
    pts = np.c_[rng.uniform(0.0, 4.0, (256, 2)), np.zeros(256)]
    light = np.array([2.1, 2.0, 2.5])
    got = ex.point_fraction(pts, light, tris)
    want = ref.point_visibility(pts, light, polys)
    assert set(np.unique(got)) <= {0.0, 1.0}
    np.testing.assert_array_equal(got, want)
    assert 0 < got.sum() < len(got)


def test_equal_to_ray_within_its_sampling_error(x64, rng):
    """float64 exact vs the ray backend's kernel-weighted fractions with 32 x 32 stratified samples.

    A stratified estimate of V errs only in the cells that a shadow boundary crosses: with n x n
    cells the error is below (cells cut) / n^2 <= 4 n / n^2 for a convex shadow outline meeting
    each row and column of cells at most twice per boundary piece (two occluder outlines here)."""
    polys = [_quad([2.0, 2.0], 0.3, 0.3, 1.0), _quad([2.3, 1.8], 0.2, 1.1, 1.4)]
    tris = np.array(sum((_tris(p) for p in polys), []))
    L = 64
    pts = np.c_[rng.uniform(1.0, 3.0, (L, 2)), np.zeros(L)]
    emit = np.array([LIGHT[0], LIGHT[1] - LIGHT[0], LIGHT[3] - LIGHT[0]])  # u x v = -z: faces the floor
    V_exact = ex.area_fraction(pts, np.repeat(emit[None], L, 0), tris, normals=np.broadcast_to(UP, (L, 3)))
    n = 32
    st = ray.emitter_samples(n * n)
    y = emit[0] + st[:, :1] * emit[1] + st[:, 1:] * emit[2]
    T = 8
    tp = np.zeros((L, T, 9))
    tp[:, : len(tris)] = tris.reshape(-1, 9)
    tv = np.broadcast_to(np.arange(T) < len(tris), (L, T))
    V_ray = ray.link_fractions(
        pts[:, None, :],
        np.repeat(y[None], L, 0),
        np.ones((L, n * n)),
        tp,
        tv,
        np.broadcast_to(UP, (L, 3)),
        np.broadcast_to(-UP, (L, 3)),
    )[:, 0]
    assert 0.05 < V_exact.mean() < 0.95 and np.any((V_exact > 0.02) & (V_exact < 0.98))  # penumbrae sampled
    bound = 2 * 4 * n / n**2  # two outlines
    assert np.max(np.abs(V_ray - V_exact)) <= bound
    assert np.mean(np.abs(V_ray - V_exact)) <= bound / 4


def test_config_and_registry():
    """SolverConfig reads the registry: 'exact' accepted, unknown names rejected naming the known ones."""
    assert {"ray", "gl", "exact", "none"} <= set(backends.names())
    assert wj.SolverConfig(visibility="exact").visibility == "exact"
    with pytest.raises(ValueError, match="'exact'"):
        wj.SolverConfig(visibility="exactly")
    with pytest.raises(ValueError, match="visibility"):
        backends.get_backend("nope")


def test_a_registered_backend_is_used_by_the_solver():
    """A new backend is one register call: a backend answering V = 1 gives the 'none' solution (float64)."""

    def ones(solver, V, x, e_idx, r_idx, need, per_link, counts, light_pos):
        V[need] = 1.0

    backends.register(backends.VisibilityBackend("test_ones", True, ones))
    try:
        scene = figure2_area()
        cfg = dict(basis="M1", eps=5e-2, min_area=1e-2, dtype="float64")
        a = wj.solve(scene, wj.SolverConfig(visibility="test_ones", **cfg))
        b = wj.solve(scene, wj.SolverConfig(visibility="none", **cfg))
        pts = a.surface_points("floor", 12)
        np.testing.assert_array_equal(a.radiosity(pts, "floor"), b.radiosity(pts, "floor"))
        assert a.stats["visibility"]["backend"] == "test_ones"
    finally:
        backends._REGISTRY.pop("test_ones", None)


@pytest.mark.slow  # compiles the solver's kernels and the exact kernel at its call sizes
def test_solve_with_exact_visibility_matches_the_exact_direct_light():
    """float64 M3 solve of figure2_area with visibility="exact" against exact_direct_radiosity on the floor."""
    scene = wj.load_scene(Path(__file__).parents[1] / "configs" / "scenes" / "figure2_area.toml")
    sol = wj.solve(scene, wj.SolverConfig(basis="M3", eps=1e-3, min_area=1e-4, visibility="exact", dtype="float64"))
    pts = sol.surface_points("floor", 48)
    B = sol.radiosity(pts, "floor")
    want = ref.exact_direct_radiosity(scene, "floor", pts)
    err = np.linalg.norm(B - want) / np.linalg.norm(want)
    assert err <= tol("float64", "exact_direct_l2"), err
    v = sol.stats["visibility"]
    assert v["backend"] == "exact" and v["exact_fallbacks"] == 0 and v["exact_kernel_points"] > 0
    emitted = np.asarray(sol.stats["emitted_power"])
    assert np.max(np.abs(sol.stats["balance_residual"]) / emitted) <= tol("float64", "balance")


@pytest.mark.parametrize(
    "ring",
    [
        [(0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (1, 1), (0, 1)],  # a zero-width spike
        [(0, 0), (2, 0), (1, 0), (1, 1), (0, 1)],  # an edge doubling back along the previous one
    ],
)
def test_convex_pieces_of_rings_geos_cannot_triangulate(ring):
    """float64: an emitter support ring with a zero-width spike (GEOS: 'Unable to find a convex corner')
    becomes counter-clockwise convex pieces covering the same area, to 1e-12."""
    import shapely

    pieces = ex.convex_pieces(np.array(ring, float))
    area = lambda q: 0.5 * np.sum(q[:, 0] * np.roll(q[:, 1], -1) - np.roll(q[:, 0], -1) * q[:, 1])  # noqa: E731
    assert pieces and all(area(q) > 0 for q in pieces)
    assert abs(sum(area(q) for q in pieces) - shapely.make_valid(shapely.Polygon(ring)).area) <= 1e-12
