"""Shadow regions (EV/VE exact, EEE band) and point queries, float64 throughout.

References: exact projections for point lights, closed forms for parallel squares,
and an independent Monte Carlo classification by numpy ray casting (stratified
light samples; a point whose class differs from ours must lie within the
sampling band of a boundary, whose width follows from the sample spacing).
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from conftest import tol
from shapely.geometry import Polygon

from wavjax.discontinuity.events import shadow_regions, umbra_at
from wavjax.discontinuity.query import LIT, PENUMBRA, UMBRA, RegionQuery
from wavjax.geometry import Parallelogram, edge_connected_groups, newell_normal

SHADOW = tol("float64", "shadow_region")
PROJ = tol("float64", "shadow_projection")
PROJ_EXACT = tol("float64", "shadow_projection_exact")
EEE_SUBSET = tol("float64", "eee_refined_subset")

RECEIVER = Parallelogram(np.zeros(3), np.array([4.0, 0.0, 0.0]), np.array([0.0, 4.0, 0.0]))  # st = xy / 4


def square(cx, cy, z, half):
    return np.array(
        [[cx - half, cy - half, z], [cx + half, cy - half, z], [cx + half, cy + half, z], [cx - half, cy + half, z]]
    )


def light_square(cx, cy, z, half):
    """A square light facing down (-z): counter-clockwise seen from below."""
    return square(cx, cy, z, half)[::-1].copy()


def assert_valid(regions):
    for g in (regions.umbra, regions.penumbra, regions.shadow):
        assert g.is_valid
        assert g.geom_type in ("Polygon", "MultiPolygon")
        assert shapely.difference(g, regions.domain).area <= SHADOW
    assert shapely.intersection(regions.umbra, regions.penumbra).area <= SHADOW
    for line in regions.boundaries:
        assert line.is_valid and line.length > 0


# ------------------------------------------------------------------- Monte Carlo reference


def _hits(x, l, poly):
    """Segments x[N, 3] -> l[M, 3] hit convex planar polygon poly[k, 3]: bool[N, M]."""
    n = np.cross(poly[1] - poly[0], poly[2] - poly[0])
    d = n @ poly[0]
    dx = x @ n - d  # f[N]
    dl = l @ n - d  # f[M]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = dx[:, None] / (dx[:, None] - dl[None, :])
    cross = (dx[:, None] * dl[None, :]) < 0
    p = x[:, None] + t[..., None] * (l[None] - x[:, None])  # f[N, M, 3]
    inside = np.ones(cross.shape, bool)
    k = len(poly)
    for i in range(k):
        a, b = poly[i], poly[(i + 1) % k]
        inside &= np.einsum("nmj,j->nm", np.cross(b - a, p - a), n) >= 0
    return cross & inside


def mc_classes(st, light, occluders, g, rng):
    """Classify receiver points by counting visible stratified light samples: i[N] (0 lit, 1 penumbra, 2 umbra)."""
    x = RECEIVER.point(st[:, 0], st[:, 1])
    o, e1, e2 = light[0], light[1] - light[0], light[3] - light[0]  # the lights here are parallelograms
    a, b = np.meshgrid((np.arange(g) + rng.random(g)) / g, (np.arange(g) + rng.random(g)) / g, indexing="ij")
    samples = o + a.reshape(-1, 1) * e1 + b.reshape(-1, 1) * e2
    blocked = np.zeros((len(x), len(samples)), bool)
    for occ in occluders:
        blocked |= _hits(x, samples, occ)
    visible = (~blocked).sum(axis=1)
    return np.where(visible == len(samples), LIT, np.where(visible == 0, UMBRA, PENUMBRA))


def check_against_mc(regions, light, occluders, band, n=3000, g=24, seed=0):
    """Points where Monte Carlo and the regions disagree lie within `band` (s, t units) of a boundary."""
    rng = np.random.default_rng(seed)
    st = rng.random((n, 2))
    ours = RegionQuery(regions).classify(st)
    ref = mc_classes(st, light, occluders, g, rng)
    wrong = ours != ref
    near = RegionQuery(regions).on_boundary(st, band)
    assert np.all(near[wrong]), f"{np.sum(wrong & ~near)} of {n} points misclassified away from any boundary"
    return ours, ref


# ------------------------------------------------------------------------------ point light


def test_point_light_square_occluder_is_exact_projected_square():
    # float64: occluder half-size 0.5 at z = 1, light at z = 2 -> shadow twice the size, centred below.
    regions = shadow_regions(RECEIVER, [2.0, 2.0, 2.0], [square(2.0, 2.0, 1.0, 0.5)])
    assert_valid(regions)
    assert regions.penumbra.is_empty
    assert regions.umbra.area == pytest.approx(4.0 / 16.0, rel=SHADOW)
    expect = Polygon([(0.25, 0.25), (0.75, 0.25), (0.75, 0.75), (0.25, 0.75)])
    assert shapely.symmetric_difference(regions.umbra, expect).area <= PROJ_EXACT
    verts = np.asarray(regions.umbra.exterior.coords)[:-1]
    assert len(verts) == 4
    assert np.allclose(
        np.sort(verts, axis=0), np.sort(np.asarray(expect.exterior.coords)[:-1], axis=0), atol=PROJ_EXACT
    )
    assert regions.n_ev == 4 and regions.n_ve == 0 and regions.n_eee == 0
    assert sum(line.length for line in regions.boundaries) == pytest.approx(2.0, rel=SHADOW)


def test_point_light_tilted_occluder_matches_projected_vertices():
    # float64: the hard shadow of a convex polygon is the polygon of its projected vertices.
    rng = np.random.default_rng(1)
    light = np.array([1.7, 2.2, 3.0])
    for _ in range(10):
        ang = rng.uniform(0, 2 * np.pi, 5)
        base = np.stack([0.4 * np.cos(np.sort(ang)), 0.3 * np.sin(np.sort(ang)), np.zeros(5)], axis=1)
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        th = rng.uniform(0, 0.8)
        k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        rot = np.eye(3) + np.sin(th) * k + (1 - np.cos(th)) * k @ k
        occ = base @ rot.T + [2.0, 2.0, 1.2]
        proj = light + (occ - light) * (light[2] / (light[2] - occ[:, 2]))[:, None]
        expect = shapely.convex_hull(shapely.MultiPoint(proj[:, :2] / 4.0))
        regions = shadow_regions(RECEIVER, light, [occ])
        assert_valid(regions)
        assert shapely.symmetric_difference(regions.umbra, expect).area <= SHADOW * expect.area


def test_point_light_occluder_standing_on_receiver():
    # float64: a vertical wall x = 2, y in [1, 3], z in [0, 1] (and the same wall sunk below the
    # receiver plane: clipping must give the same shadow). Light at (1, 2, 2): the shadow is the
    # trapezoid from the wall's foot to the projection of its top edge, x = 3, y in [0, 4].
    light = np.array([1.0, 2.0, 2.0])
    wall = np.array([[2.0, 1.0, 0.0], [2.0, 3.0, 0.0], [2.0, 3.0, 1.0], [2.0, 1.0, 1.0]])
    sunk = wall - [0, 0, 0.5]
    sunk[2:, 2] = 1.0
    expect = Polygon([(0.5, 0.25), (0.5, 0.75), (0.75, 1.0), (0.75, 0.0)])
    for occ in (wall, sunk):
        regions = shadow_regions(RECEIVER, light, [occ])
        assert_valid(regions)
        assert shapely.symmetric_difference(regions.umbra, expect).area <= PROJ
    # Monte Carlo with a tiny "area" light degenerates to the point: check a few points by rays.
    st = np.random.default_rng(2).random((500, 2))
    hit = _hits(RECEIVER.point(st[:, 0], st[:, 1]), light[None], wall)[:, 0]
    ours = RegionQuery(regions).classify(st) == UMBRA
    assert np.array_equal(hit, ours)


L_SHAPE = np.array(
    [[1.5, 1.5, 1.0], [2.5, 1.5, 1.0], [2.5, 2.0, 1.0], [2.0, 2.0, 1.0], [2.0, 2.5, 1.0], [1.5, 2.5, 1.0]]
)


def test_non_convex_occluder():
    # float64: an L-shaped occluder (cut into triangles internally). Point light: the shadow is
    # the L scaled by 2 about the light's foot, exactly. Area light: Monte Carlo within the band.
    r = shadow_regions(RECEIVER, [2.0, 2.0, 2.0], [L_SHAPE])
    assert_valid(r)
    expect = Polygon((2.0 + 2.0 * (L_SHAPE[:, :2] - 2.0)) / 4.0)
    assert shapely.symmetric_difference(r.umbra, expect).area <= PROJ
    light = light_square(2.0, 2.0, 2.0, 0.2)
    r = shadow_regions(RECEIVER, light, [L_SHAPE], eec_tol=2e-3)
    assert_valid(r)
    g = 24
    band = 2 * 0.4 / g * 1.0 / 4 * 1.5 + 2 * 2e-3
    # The ray caster wants convex polygons: the L is two rectangles.
    halves = [
        np.array([[1.5, 1.5, 1.0], [2.5, 1.5, 1.0], [2.5, 2.0, 1.0], [1.5, 2.0, 1.0]]),
        np.array([[1.5, 2.0, 1.0], [2.0, 2.0, 1.0], [2.0, 2.5, 1.0], [1.5, 2.5, 1.0]]),
    ]
    check_against_mc(r, light, halves, band, n=2000, g=g)


def test_point_light_unbounded_shadow_is_clipped_to_domain():
    # float64: an occluder reaching above the light casts a shadow to infinity; with a margin the
    # domain grows and the shadow follows.
    occ = np.array([[2.5, 1.0, 0.5], [2.5, 3.0, 0.5], [2.5, 3.0, 3.0], [2.5, 1.0, 3.0]])
    light = [2.0, 2.0, 2.0]
    r0 = shadow_regions(RECEIVER, light, [occ])
    r1 = shadow_regions(RECEIVER, light, [occ], margin=0.5)
    assert_valid(r0)
    assert_valid(r1)
    assert r1.domain.area == pytest.approx(4.0)
    assert shapely.difference(r0.umbra, r1.umbra).area <= SHADOW
    assert r1.umbra.area > r0.umbra.area
    st = np.random.default_rng(3).uniform(-0.5, 1.5, (2000, 2))
    hit = _hits(RECEIVER.point(st[:, 0], st[:, 1]), np.array([light]), occ)[:, 0]
    assert np.array_equal(hit, RegionQuery(r1).classify(st) == UMBRA)


# ------------------------------------------------------------------------------- area light


def test_area_light_parallel_squares_closed_form():
    # float64: light half-size 0.25 at z = 2, occluder half-size 0.5 at z = 1 (Figure 2b):
    # umbra side 2 * 1 - 0.5 = 1.5 m, outer penumbra side 2 * 1 + 0.5 = 2.5 m.
    regions = shadow_regions(RECEIVER, light_square(2, 2, 2, 0.25), [square(2, 2, 1, 0.5)])
    assert_valid(regions)
    assert regions.umbra.area == pytest.approx(1.5**2 / 16, rel=SHADOW)
    assert regions.penumbra.area == pytest.approx((2.5**2 - 1.5**2) / 16, rel=SHADOW)
    assert regions.n_eee == 0 and not regions.umbra_refined
    assert regions.n_ev > 0 and regions.n_ve > 0


def _rotation(axis, th):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(th) * k + (1 - np.cos(th)) * k @ k


def test_area_light_tilted_single_occluder_against_monte_carlo():
    # float64: tilted light and occluder (EV and VE events in general position); exact for one
    # convex occluder. Band: light sample spacing (2 * extent / g for jittered strata) times the
    # boundary's sensitivity h_occ / (h_light - h_occ) <= 1.3 / 0.6, in s, t units (/ 4).
    light = (light_square(0, 0, 0, 0.3) @ _rotation([1, 0.3, 0], 0.3).T) + [2.1, 1.9, 2.6]
    occ = (square(0, 0, 0, 0.45) @ _rotation([0.2, 1, 0], 0.35).T) + [2.0, 2.0, 1.2]
    regions = shadow_regions(RECEIVER, light, [occ])
    assert_valid(regions)
    assert regions.n_eee == 0
    g = 24
    band = 2 * 0.6 / g * (1.3 / 0.6) / 4 * 1.5
    ours, ref = check_against_mc(regions, light, [occ], band, g=g)
    # Areas against the Monte Carlo fractions: 4 sigma + the band's area.
    perimeter = sum(line.length for line in regions.boundaries)
    for cls, geom in ((UMBRA, regions.umbra), (PENUMBRA, regions.penumbra)):
        p = np.mean(ref == cls)
        assert abs(p - geom.area) <= 4 * np.sqrt(p * (1 - p) / len(ref)) + perimeter * band


def test_area_light_two_occluders_eee_band():
    # float64: two squares at different heights, rotated against each other, whose vertex shadows
    # overlap: the light can peek between them. The refined umbra must agree with Monte Carlo up
    # to the sampling band plus eec_tol; the unrefined U_sup must be a superset of it.
    light = light_square(2.0, 2.0, 2.5, 0.3)
    a = square(1.55, 2.0, 1.0, 0.45)
    b = (square(0, 0, 0, 0.45) @ _rotation([0, 0, 1], 0.4).T) + [2.5, 2.05, 1.3]
    eec_tol = 2e-3
    regions = shadow_regions(RECEIVER, light, [a, b], eec_tol=eec_tol)
    rough = shadow_regions(RECEIVER, light, [a, b], refine_eee=False)
    assert_valid(regions)
    assert_valid(rough)
    assert regions.n_eee >= 1 and regions.umbra_refined
    assert shapely.difference(regions.umbra, rough.umbra).area <= EEE_SUBSET
    assert rough.umbra.area > regions.umbra.area + 1e-4  # the band matters here
    g = 24
    band = 2 * 0.6 / g * (1.3 / 1.2) / 4 * 1.5 + 2 * eec_tol
    check_against_mc(regions, light, [a, b], band, n=3000, g=g)
    # Without refinement U_sup claims umbra where Monte Carlo sees light through the gap.
    with pytest.raises(AssertionError, match="misclassified away"):
        check_against_mc(rough, light, [a, b], band, n=3000, g=g)
    # The refined boundary inside the band agrees with the exact per-point test.
    st = np.random.default_rng(5).random((400, 2))
    st = st[shapely.contains_xy(regions.eee_region, st[:, 0], st[:, 1])]
    exact = umbra_at(RECEIVER.point(st[:, 0], st[:, 1]), light, [a, b])
    q = RegionQuery(regions)
    wrong = exact != (q.classify(st) == UMBRA)
    assert np.all(q.on_boundary(st[wrong], 2 * eec_tol))


def _box_on_receiver(lo, hi, skip=("bottom",)):
    from wavjax.scenes import box_faces

    return [f.vertices for f in box_faces(lo, hi, inward=False, prefix="b_", reflectance=(0.5,) * 3, skip=skip)]


def test_box_standing_on_the_receiver_is_one_convex_occluder():
    # float64: the five faces of a box standing on the receiver, light off to one side. Taken one by one they
    # leave an EEE band (U_sup - U_inf) that only the quadtree would resolve; together they are one convex
    # solid, whose umbra is exact by the vertex rule: no band, no refinement, the same umbra as the quadtree's
    # (within eec_tol) and each point of it agrees with the exact per-point test.
    light = light_square(1.2, 1.4, 2.5, 0.3)
    faces = _box_on_receiver((1.5, 1.5, 0.0), (2.5, 2.5, 1.0))
    eec_tol = 2e-3
    regions = shadow_regions(RECEIVER, light, faces, eec_tol=eec_tol)
    assert_valid(regions)
    assert regions.n_eee == 0 and not regions.umbra_refined and regions.umbra.area > 0.01
    # the same faces, but apart (no shared edges): the general path, EEE events and the quadtree in the band
    apart = [f + 1e-3 * (i + 1) * np.array([1.0, 1.0, 0.0]) for i, f in enumerate(faces)]
    loose = shadow_regions(RECEIVER, light, apart, eec_tol=eec_tol)
    assert loose.n_eee >= 1 and loose.umbra_refined
    assert shapely.symmetric_difference(regions.umbra, loose.umbra).area <= 2 * eec_tol * regions.umbra.length + 1e-3
    st = np.random.default_rng(3).random((600, 2))
    exact = umbra_at(RECEIVER.point(st[:, 0], st[:, 1]), light, faces)
    q = RegionQuery(regions)
    wrong = exact != (q.classify(st) == UMBRA)
    assert np.all(q.on_boundary(st[wrong], 1e-9)), np.sum(wrong)


def test_open_box_is_not_taken_as_one_occluder():
    # float64: a box without its top: light comes in from above and leaves the box's own floor area lit
    # through the opening; taken as one solid it would be wrongly umbra. The faces' free top edges are not on
    # the receiver, so they stay separate pieces and the exact test agrees with the classification.
    light = light_square(2.0, 2.0, 3.0, 0.2)
    faces = _box_on_receiver((1.5, 1.5, 0.0), (2.5, 2.5, 0.3), skip=("bottom", "top"))
    regions = shadow_regions(RECEIVER, light, faces, eec_tol=2e-3)
    assert_valid(regions)
    centre = np.array([[0.5, 0.5]])
    assert RegionQuery(regions).classify(centre)[0] != UMBRA
    assert not umbra_at(RECEIVER.point(centre[:, 0], centre[:, 1]), light, faces)[0]


def test_area_light_many_occluders_against_monte_carlo():
    # float64, seeded: 8 small squares at heights 0.3..1 under a light at z = 2, shadows
    # overlapping at random (several EEE bands). Band: sensitivity h / (2 - h) <= 1.
    rng = np.random.default_rng(9)
    light = light_square(2.0, 2.0, 2.0, 0.25)
    occs = [square(*rng.uniform(1.0, 3.0, 2), rng.uniform(0.3, 1.0), 0.25) for _ in range(8)]
    eec_tol = 2e-3
    regions = shadow_regions(RECEIVER, light, occs, eec_tol=eec_tol)
    assert_valid(regions)
    assert regions.n_eee >= 1
    g = 20
    band = 2 * 0.5 / g * 1.0 / 4 * 1.5 + 2 * eec_tol
    check_against_mc(regions, light, occs, band, n=2000, g=g, seed=1)


# ---------------------------------------------------------------------------- degenerate input


def test_degenerate_occluders_give_valid_regions():
    light_pt = np.array([2.0, 2.0, 2.0])
    area = light_square(2, 2, 2, 0.25)
    edge_on = np.array(
        [[2.0, 1.0, 1.0], [2.0, 3.0, 1.0], [2.0, 3.0, 3.0], [2.0, 1.0, 3.0]]
    )  # plane x = 2 holds the light
    coplanar = square(2, 2, 0.0, 0.5)
    below = square(2, 2, -1.0, 0.5)
    above_point = square(2, 2, 3.0, 0.5)
    behind_area = square(2, 2, 2.5, 0.5)  # on the back side of the one-sided light
    zero_area = np.array([[1.0, 1.0, 1.0], [2.0, 2.0, 1.0], [3.0, 3.0, 1.0]])
    for occ in (edge_on, coplanar, below, above_point, zero_area):
        r = shadow_regions(RECEIVER, light_pt, [occ])
        assert_valid(r)
        assert r.umbra.area <= SHADOW, occ
    for occ in (coplanar, below, behind_area, zero_area):
        r = shadow_regions(RECEIVER, area, [occ])
        assert_valid(r)
        assert r.shadow.area <= SHADOW
    # Edge-on to a point light but not to an area light: a thin penumbra only.
    r = shadow_regions(RECEIVER, area, [edge_on])
    assert_valid(r)
    assert r.umbra.area <= SHADOW < r.penumbra.area
    # An occluder touching the light: valid, the shadow reaches the domain's border.
    touching = square(2.5, 2.0, 1.999999, 0.25)
    r = shadow_regions(RECEIVER, area, [touching])
    assert_valid(r)
    # The light and the receiver themselves in the occluder list hide nothing.
    r = shadow_regions(RECEIVER, area, [area, RECEIVER.corners])
    assert_valid(r)
    assert r.shadow.area <= SHADOW
    # No occluders at all.
    r = shadow_regions(RECEIVER, area, [])
    assert_valid(r)
    assert r.shadow.is_empty and r.boundaries == []


def test_coincident_and_touching_occluders():
    # float64: the same occluder twice gives the same regions; two squares sharing an edge cast
    # the shadow of their union (exact umbra after the EEE refinement: the band is empty or tiny).
    light = light_square(2, 2, 2, 0.25)
    occ = square(2, 2, 1, 0.5)
    once = shadow_regions(RECEIVER, light, [occ])
    twice = shadow_regions(RECEIVER, light, [occ, occ.copy()])
    assert_valid(twice)
    assert shapely.symmetric_difference(once.umbra, twice.umbra).area <= SHADOW
    assert shapely.symmetric_difference(once.penumbra, twice.penumbra).area <= SHADOW
    left, right = square(1.75, 2, 1, 0.25), square(2.25, 2, 1, 0.25)
    left[:, 1] = occ[:, 1]
    right[:, 1] = occ[:, 1]
    joined = shadow_regions(RECEIVER, light, [left, right], eec_tol=1e-3)
    assert_valid(joined)
    assert shapely.symmetric_difference(once.shadow, joined.shadow).area <= SHADOW
    assert shapely.symmetric_difference(once.umbra, joined.umbra).area <= 4 * 1e-3 * once.umbra.length


def test_random_degenerate_configurations_never_crash():
    # Seeded loop: random small occluders near or across the receiver plane, snapped to a
    # coarse lattice so that coincidences, touching edges and edge-on cases are frequent.
    rng = np.random.default_rng(7)
    for it in range(40):
        occs = []
        for _ in range(rng.integers(1, 4)):
            c = np.round(rng.uniform([1, 1, -0.2], [3, 3, 2.2]) * 4) / 4
            e1 = np.round(rng.normal(size=3) * 2) / 4
            e2 = np.round(rng.normal(size=3) * 2) / 4
            occs.append(np.array([c, c + e1, c + e1 + e2, c + e2]))
        light = [2.0, 2.0, 2.0] if it % 2 else light_square(2, 2, 2, 0.25)
        r = shadow_regions(RECEIVER, light, occs, eec_tol=5e-3)
        assert_valid(r)
        q = RegionQuery(r)
        cls = q.classify(rng.random((50, 2)))
        assert set(np.unique(cls)) <= {LIT, PENUMBRA, UMBRA}


def test_bad_input_raises_naming_culprit():
    occ = square(2, 2, 1, 0.5)
    with pytest.raises(ValueError, match="occluders\\[1\\]"):
        shadow_regions(RECEIVER, [2, 2, 2], [occ, occ[:, :2]])
    with pytest.raises(ValueError, match="occluders\\[0\\].*NaN"):
        shadow_regions(RECEIVER, [2, 2, 2], [np.full((4, 3), np.nan)])
    bent = occ.copy()
    bent[0, 2] += 0.3
    with pytest.raises(ValueError, match="occluders\\[0\\].*not planar"):
        shadow_regions(RECEIVER, [2, 2, 2], [bent])
    with pytest.raises(ValueError, match="light.*not in front"):
        shadow_regions(RECEIVER, [2, 2, -1], [occ])
    with pytest.raises(ValueError, match="light.*front"):
        shadow_regions(RECEIVER, light_square(2, 2, -1, 0.25), [occ])
    with pytest.raises(ValueError, match="light"):
        shadow_regions(RECEIVER, [[0, 0, 1], [1, 1, 1]], [occ])
    with pytest.raises(ValueError, match="eec_tol"):
        shadow_regions(RECEIVER, [2, 2, 2], [occ], eec_tol=0)
    with pytest.raises(ValueError, match="margin"):
        shadow_regions(RECEIVER, [2, 2, 2], [occ], margin=-1)
    with pytest.raises(ValueError, match="receiver"):
        shadow_regions("floor", [2, 2, 2], [occ])


# ------------------------------------------------------------------------------------- query


def test_classify_matches_shapely_contains():
    light = light_square(2, 2, 2.5, 0.3)
    occs = [square(1.6, 2.0, 1.0, 0.45), (square(0, 0, 0, 0.4) @ _rotation([0, 0, 1], 0.4).T) + [2.5, 2.1, 1.3]]
    regions = shadow_regions(RECEIVER, light, occs, eec_tol=5e-3)
    st = np.random.default_rng(11).uniform(-0.1, 1.1, (5000, 2))
    cls = RegionQuery(regions).classify(st)
    pts = shapely.points(st)
    expect = np.where(
        shapely.contains(regions.umbra, pts), UMBRA, np.where(shapely.contains(regions.penumbra, pts), PENUMBRA, LIT)
    )
    assert np.array_equal(cls, expect)
    assert {LIT, PENUMBRA, UMBRA} <= set(np.unique(cls))


def test_on_boundary():
    regions = shadow_regions(RECEIVER, [2.0, 2.0, 2.0], [square(2.0, 2.0, 1.0, 0.5)])
    q = RegionQuery(regions)
    st = np.array([[0.25, 0.5], [0.25 + 1e-4, 0.5], [0.5, 0.5], [0.5, 0.75 - 2e-3], [0.0, 0.5]])
    assert q.on_boundary(st, 1e-3).tolist() == [True, True, False, False, False]
    # Against brute-force distances on random points.
    rnd = np.random.default_rng(12).random((2000, 2))
    dist = shapely.distance(shapely.MultiLineString(regions.boundaries), shapely.points(rnd))
    assert np.array_equal(q.on_boundary(rnd, 0.05), dist <= 0.05)
    with pytest.raises(ValueError, match="st"):
        q.classify(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="tol"):
        q.on_boundary(st, -1.0)


def test_umbra_memo_gives_the_same_regions(monkeypatch):
    # float64: the many-occluders scene on the whole receiver, then on a quarter of it, with one memo: the
    # remembered exact tests give exactly the regions computed without memory, and the quarter (whose
    # quadtree corners are corners of the whole receiver's) tests fewer points with the memo.
    from wavjax.discontinuity import events

    rng = np.random.default_rng(9)
    light = light_square(2.0, 2.0, 2.0, 0.25)
    occs = [square(*rng.uniform(1.0, 3.0, 2), rng.uniform(0.3, 1.0), 0.25) for _ in range(8)]
    quarter = Parallelogram(np.array([2.0, 2.0, 0.0]), np.array([2.0, 0.0, 0.0]), np.array([0.0, 2.0, 0.0]))
    tested = []
    exact = events.umbra_at
    monkeypatch.setattr(events, "umbra_at", lambda x, *a, **k: (tested.append(len(x)), exact(x, *a, **k))[1])
    memo: dict = {}
    for rec in (RECEIVER, quarter):
        tested.clear()
        with_memo = shadow_regions(rec, light, occs, eec_tol=4e-3, umbra_memo=memo)
        n_memo = sum(tested)
        tested.clear()
        plain = shadow_regions(rec, light, occs, eec_tol=4e-3)
        assert with_memo.umbra_refined
        assert shapely.symmetric_difference(with_memo.umbra, plain.umbra).area == 0.0
    assert n_memo < sum(tested)


def test_umbra_at_pieces_reaching_the_point_level_recorded_cabin_case():
    # float64, recorded from the Cabin living room (area light, a wall and a door frame cut into triangles):
    # pieces running down to the receiver point's own level project to ~1e12 light sizes, where GEOS's
    # overlay loses the light's precision and can leave a false hole, hence pieces clipped to what projects
    # near the light. A 300 x 300 ray cast of the light finds no sample visible.
    x = np.array([[0.46475297198489196, 0.9346899917419879, 0.0]])
    light = np.array([[5.18369, 1.9574, 2.4384], [5.18369, 2.1574, 2.4384], [5.38369, 2.1574, 2.4384],
                      [5.38369, 1.9574, 2.4384]])  # fmt: skip
    pieces = [
        np.array([[3.5814000000000012, 2.1336, 1.9812], [3.5814000000000012, 0.0, 0.0],
                  [3.5814000000000012, 2.1336, 0.0]]),
        np.array([[3.5814000000000012, 2.608682662128454e-33, 0.0], [3.5814000000000012, 2.1336, 1.9812],
                  [3.5814000000000012, 0.0, 2.4384], [3.5814000000000012, 0.0, 0.0]]),
        np.array([[3.568706604, 2.1386797968, 1.9684212600000002], [3.568706604, 2.0878818288, 0.0],
                  [3.568706604, 2.1386797968, 0.0]]),
        np.array([[3.568706604, 2.0878818288, 0.0], [3.568706604, 2.1386797968, 1.9684212600000002],
                  [3.568706604, 2.0878818288, 2.0192192280000003]]),
    ]  # fmt: skip
    g = (np.arange(300) + 0.5) / 300
    s, t = (a.ravel() for a in np.meshgrid(g, g))
    y = light[0] + s[:, None] * (light[3] - light[0]) + t[:, None] * (light[1] - light[0])
    blocked = np.zeros(len(y), bool)
    for pc in pieces:
        for k in range(1, len(pc) - 1):
            blocked |= _segment_hits(x[0], y, pc[0], pc[k], pc[k + 1])
    assert blocked.all()
    assert umbra_at(x, light, pieces)[0]


def _segment_hits(o, y, v0, v1, v2):
    """Moller-Trumbore, numpy float64: segments o -> y[i] against one triangle (ends excluded)."""
    d = y - o
    e1, e2 = v1 - v0, v2 - v0
    p = np.cross(d, e2)
    det = p @ e1
    ok = np.abs(det) > 1e-14
    inv = np.where(ok, 1 / np.where(ok, det, 1), 0)
    tv = np.broadcast_to(o - v0, d.shape)
    u = np.einsum("ij,ij->i", tv, p) * inv
    q = np.cross(tv, e1)
    v = np.einsum("ij,ij->i", d, q) * inv
    tt = (q @ e2) * inv
    return ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (tt > 1e-9) & (tt < 1 - 1e-9)


def test_umbra_work_bound_falls_back_to_u_sup_and_says_so():
    # float64: the many-occluders scene with a tiny work bound: the refinement stops, the umbra is U_sup (as
    # with refine_eee=False) and umbra_exact is False; the shadow is the same exact region either way.
    rng = np.random.default_rng(9)
    light = light_square(2.0, 2.0, 2.0, 0.25)
    occs = [square(*rng.uniform(1.0, 3.0, 2), rng.uniform(0.3, 1.0), 0.25) for _ in range(8)]
    full = shadow_regions(RECEIVER, light, occs, eec_tol=4e-3)
    capped = shadow_regions(RECEIVER, light, occs, eec_tol=4e-3, max_umbra_work=100)
    rough = shadow_regions(RECEIVER, light, occs, refine_eee=False)
    assert full.umbra_exact and full.umbra_refined
    assert not capped.umbra_exact and not capped.umbra_refined and not rough.umbra_exact
    assert shapely.symmetric_difference(capped.umbra, rough.umbra).area <= SHADOW
    assert shapely.symmetric_difference(capped.shadow, full.shadow).area <= SHADOW


def test_batched_halfplane_regions_equal_the_one_at_a_time_reference():
    # float64: the separating planes of random light points and convex occluder pieces (triangles, quads,
    # clipped shapes) over a tilted receiver, cut out of the (s, t) box by _halfplane_regions for all pieces
    # at once and by _halfplane_region one at a time: the same polygons to the bit, the same counts of planes
    # that cut, and the empty regions in the same places (a plane parallel to the receiver included).
    from wavjax.discontinuity import events

    rng = np.random.default_rng(21)
    rec = Parallelogram(np.array([0.0, 0.0, 0.0]), np.array([3.0, 0.4, 0.0]), np.array([-0.3, 2.5, 0.2]))
    box = np.array([[-0.01, -0.01], [1.01, -0.01], [1.01, 1.01], [-0.01, 1.01]])
    pieces = []
    for _ in range(40):  # convex polygons of 3-5 vertices in random tilted planes above the receiver
        k = int(rng.integers(3, 6))
        ang = np.sort(rng.uniform(0, 2 * np.pi, k))
        e1, e2 = np.linalg.qr(rng.normal(size=(3, 2)))[0].T
        c = np.r_[rng.uniform(-0.5, 3.0, 2), rng.uniform(0.2, 1.5)]
        pieces.append(c + rng.uniform(0.05, 0.6) * (np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2))
    lift = rec.origin + 0.8 * rec.normal  # a piece parallel to the receiver: its own plane is parallel too
    pieces.append(lift + np.array([[0.2, 0.2], [0.6, 0.2], [0.5, 0.6]]) @ np.stack([rec.u, rec.v]))
    for light in (np.array([[1.0, 1.0, 3.0]]), rng.uniform([0, 0, 2.5], [2, 2, 3.5], size=(4, 3))):
        sets = events._separating_planes_many(light, pieces, 1e-9)
        c_one: dict = {}
        c_many: dict = {}
        one = [events._halfplane_region(p, k, rec, box, c_one) for p, k in sets]
        many = events._halfplane_regions(sets, rec, box, c_many)
        assert c_one == c_many and sum(c_one.values()) > 0
        assert sum(not g.is_empty for g in one) > 10 and sum(g.is_empty for g in one) > 0
        for g1, g2 in zip(one, many, strict=True):
            assert g1.is_empty == g2.is_empty
            assert g1.is_empty or np.array_equal(shapely.get_coordinates(g1), shapely.get_coordinates(g2))


def test_umbra_memo_is_bounded(monkeypatch):
    # float64: with the memo bounded to a few entries, it is cleared when full and the regions stay exactly those
    # computed without memory.
    from wavjax.discontinuity import events

    monkeypatch.setattr(events, "MEMO_MAX", 5)
    rng = np.random.default_rng(9)
    light = light_square(2.0, 2.0, 2.0, 0.25)
    occs = [square(*rng.uniform(1.0, 3.0, 2), rng.uniform(0.3, 1.0), 0.25) for _ in range(8)]

    class Memo(dict):
        cleared = 0

        def clear(self):
            Memo.cleared += 1
            super().clear()

    memo = Memo()
    with_memo = shadow_regions(RECEIVER, light, occs, eec_tol=4e-3, umbra_memo=memo)
    plain = shadow_regions(RECEIVER, light, occs, eec_tol=4e-3)
    assert with_memo.umbra_refined and Memo.cleared > 0
    assert shapely.symmetric_difference(with_memo.umbra, plain.umbra).area == 0.0


def test_umbra_at_area_decisions_equal_the_overlay_reference():
    # float64, seeded: umbra_at (projections clipped to the convex light, decided by their areas where that is
    # certain, GEOS's union only for the rest) against _umbra_at_overlay (union and difference for every
    # point) at points in and around the EEE bands of random occluders, where the light is hidden jointly by
    # several pieces: the same answer at every point; and a non-convex (L-shaped) light takes the overlay.
    from wavjax.discontinuity import events

    rng = np.random.default_rng(17)
    light = light_square(2.0, 2.0, 2.0, 0.25)
    hidden = seen = 0
    for _ in range(6):
        occs = [square(*rng.uniform(1.0, 3.0, 2), rng.uniform(0.3, 1.0), 0.25) for _ in range(8)]
        rough = shadow_regions(RECEIVER, light, occs, refine_eee=False)
        pieces = [events._convex_pieces(o, "o")[0] for o in occs]
        st = rng.random((3000, 2))
        near = shapely.dwithin(shapely.buffer(rough.eee_region, 0.0), shapely.points(st), 0.02)
        st = np.concatenate([st[near], st[~near][:200]])
        x = RECEIVER.point(st[:, 0], st[:, 1])
        new, ref = umbra_at(x, light, pieces), events._umbra_at_overlay(x, light, pieces)
        np.testing.assert_array_equal(new, ref)
        hidden, seen = hidden + int(new.sum()), seen + int((~new).sum())
    assert hidden > 100 and seen > 100
    ell = np.array(
        [[1.7, 2.3, 2.0], [2.3, 2.3, 2.0], [2.3, 2.0, 2.0], [2.0, 2.0, 2.0], [2.0, 1.7, 2.0], [1.7, 1.7, 2.0]]
    )
    occs = [square(2.1, 2.1, 1.0, 0.3), square(1.8, 1.8, 0.8, 0.25)]
    st = rng.random((400, 2))
    x = RECEIVER.point(st[:, 0], st[:, 1])
    np.testing.assert_array_equal(umbra_at(x, ell, occs), events._umbra_at_overlay(x, ell, occs))


def _eee_scenes(rng, n: int) -> list:
    """n random scenes of 8 square occluders and one of two (one turned), each casting an EEE band from
    ``light_square(2, 2, 2, 0.25)`` onto RECEIVER."""
    scenes = [[square(*rng.uniform(1.0, 3.0, 2), rng.uniform(0.3, 1.0), 0.25) for _ in range(8)] for _ in range(n)]
    a = square(1.55, 2.0, 1.0, 0.45)
    b = (square(0, 0, 0, 0.45) @ _rotation([0, 0, 1], 0.4).T) + [2.5, 2.05, 1.3]
    return scenes + [[a, b]]


def _count_umbra_tests(monkeypatch) -> list:
    """A list that gets the number of points of every ``events.umbra_at`` call from now on."""
    from wavjax.discontinuity import events

    tested = []
    exact = events.umbra_at
    monkeypatch.setattr(events, "umbra_at", lambda x, *a, **k: (tested.append(len(x)), exact(x, *a, **k))[1])
    return tested


def _refine_umbra_every_level(band, u_inf, receiver, light, pieces, piece_shadows, eec_tol, ref_area, memo=None,
                              max_work=None):  # fmt: skip
    """The EEE quadtree tested at every level, kept as the reference for events._refine_umbra: it tests the
    corners and centre of every level's cells, also at levels where no cell can be a leaf (h > 8 eec_tol)."""
    from wavjax.discontinuity import events

    if band.is_empty:
        return u_inf
    pieces = [pc for pc, sh in zip(pieces, piece_shadows, strict=True) if sh.intersects(band)]
    x0, y0, x1, y1 = band.bounds
    cells = np.array([[x0, y0, max(x1 - x0, y1 - y0)]])
    offsets = np.array([[0, 0], [1, 0], [0, 1], [1, 1], [0.5, 0.5]])
    inside, work = [], 0
    while len(cells):
        boxes = shapely.box(cells[:, 0], cells[:, 1], cells[:, 0] + cells[:, 2], cells[:, 1] + cells[:, 2])
        cells = cells[shapely.intersects(band, boxes)]
        if not len(cells):
            break
        pts = (cells[:, None, :2] + cells[:, None, 2:] * offsets[None]).reshape(-1, 2)
        uniq, inv = np.unique(np.round(pts, 13), axis=0, return_inverse=True)
        work += len(uniq) * max(1, len(pieces))
        if max_work is not None and work > max_work:
            return None
        r = events.umbra_at(receiver.point(uniq[:, 0], uniq[:, 1]), light, pieces)[inv.ravel()].reshape(-1, 5)
        h = cells[:, 2]
        agree = r.all(axis=1) | ~r.any(axis=1)
        leaf = (h <= eec_tol) | (agree & (h <= 8 * eec_tol))
        done = cells[leaf & r[:, 4]]
        inside += list(shapely.box(done[:, 0], done[:, 1], done[:, 0] + done[:, 2], done[:, 1] + done[:, 2]))
        split = cells[~leaf]
        half = split[:, 2:] / 2
        cells = np.concatenate([np.c_[split[:, :2] + half * o, half] for o in offsets[:4]])
    found = shapely.intersection(shapely.union_all(inside), band) if inside else Polygon()
    found = shapely.simplify(shapely.union(found, u_inf), 0.5 * eec_tol)
    return events.clean_polygonal(found, ref_area)


def test_refine_umbra_without_tests_at_levels_without_leaves_equals_every_level_reference(monkeypatch):
    # float64, seeded: the EEE quadtree tests no point at levels where no cell can be a leaf (cells larger than
    # 8 eec_tol split whatever their answers). Against the old loop that tested every level: the same umbra to
    # the bit (WKB), the same flags, with and without a memo and with work bounds that stop the refinement at
    # different levels; fewer points tested; a bound reached before the first possible leaf tests no point.
    from wavjax.discontinuity import events

    light = light_square(2.0, 2.0, 2.0, 0.25)
    scenes = _eee_scenes(np.random.default_rng(23), 3)
    tested = _count_umbra_tests(monkeypatch)
    fast = events._refine_umbra
    n_fast = n_ref = stopped_untested = refined = 0
    for occs in scenes:
        for eec_tol, max_work in [(4e-3, None), (4e-3, 400), (4e-3, 3000), (1e-2, None), (1e-2, 2000), (2e-2, 800)]:
            out = {}
            for tag, fn in (("fast", fast), ("ref", _refine_umbra_every_level)):
                monkeypatch.setattr(events, "_refine_umbra", fn)
                for with_memo in (False, True):
                    tested.clear()
                    kw = {"umbra_memo": {}} if with_memo else {}
                    r = shadow_regions(RECEIVER, light, occs, eec_tol=eec_tol, max_umbra_work=max_work, **kw)
                    out[tag, with_memo] = (shapely.to_wkb(r.umbra), shapely.to_wkb(r.penumbra), r.umbra_exact,
                                           r.umbra_refined, r.n_eee, sum(tested))  # fmt: skip
            for with_memo in (False, True):
                f, ref = out["fast", with_memo], out["ref", with_memo]
                assert f[:5] == ref[:5]
                assert f[5] <= ref[5]
                n_fast, n_ref = n_fast + f[5], n_ref + ref[5]
            assert f[4] >= 1  # every scene has an EEE band
            refined += f[3]
            stopped_untested += (not f[2]) and f[5] == 0 and ref[5] > 0
    assert refined > 0 and stopped_untested > 0 and n_fast < n_ref


def test_umbra_work_ahead_predicts_a_refinement_stopped_before_any_test(monkeypatch):
    # float64, seeded: events.umbra_work_ahead on a refine_eee=False call's band, with the number of its
    # piece_shadows that meet the band, is the exact threshold of max_umbra_work below which the EEE refinement
    # stops before testing any point: at max_work = prediction - 1 no point is tested, the umbra is U_sup (the
    # rough call's, to the bit) and umbra_exact is False; at max_work = prediction points are tested. Both sides
    # of the threshold at several eec_tol over random 8-occluder scenes and a two-occluder scene.
    from wavjax.discontinuity import events

    light = light_square(2.0, 2.0, 2.0, 0.25)
    scenes = _eee_scenes(np.random.default_rng(29), 4)
    tested = _count_umbra_tests(monkeypatch)
    checked = 0
    for occs in scenes:
        for eec_tol in (2e-3, 4e-3, 1e-2, 3e-2):
            rough = shadow_regions(RECEIVER, light, occs, eec_tol=eec_tol, refine_eee=False)
            assert rough.n_eee >= 1 and len(rough.piece_shadows) >= len(occs)  # every scene has an EEE band
            n = int(np.sum(shapely.intersects(np.array(rough.piece_shadows, dtype=object), rough.eee_region)))
            w = events.umbra_work_ahead(rough.eee_region, n, eec_tol)
            assert w >= 5 * n > 0
            tested.clear()
            r = shadow_regions(RECEIVER, light, occs, eec_tol=eec_tol, max_umbra_work=w - 1, umbra_memo={})
            assert sum(tested) == 0 and not r.umbra_exact and not r.umbra_refined
            assert shapely.to_wkb(r.umbra) == shapely.to_wkb(rough.umbra)
            assert shapely.to_wkb(r.penumbra) == shapely.to_wkb(rough.penumbra)
            tested.clear()
            shadow_regions(RECEIVER, light, occs, eec_tol=eec_tol, max_umbra_work=w, umbra_memo={})
            assert sum(tested) > 0
            checked += 1
    assert checked == 20
    assert events.umbra_work_ahead(Polygon(), 10, 1e-2) == 0
    with pytest.raises(ValueError, match="eec_tol"):
        events.umbra_work_ahead(rough.eee_region, 10, 0.0)


def _closed_convex_groups_loop(pieces: list[np.ndarray], n_r: np.ndarray, d_r: float, tol: float) -> list[list[int]]:
    """events._closed_convex_groups before session 14 (dict loops over the edges), kept as the reference.

    Pieces are grouped by shared edges (end points equal within tol). A group counts when every piece's plane
    has all the group's vertices on one side (within tol) and every edge used by a single piece of the group
    lies on the receiver plane (n_r . x = d_r within tol): then a segment from a receiver point that crosses
    the solid crosses one of the pieces. Groups of one piece are left out (a convex piece is its own case)."""
    if len(pieces) < 2:
        return []
    # every vertex's key at once (the end points of an edge, equal within tol)
    keys = np.round(np.concatenate(pieces) / tol).astype(np.int64).tolist()
    edge_owner: dict = {}
    start = 0
    for j, pc in enumerate(pieces):
        kj = [tuple(k) for k in keys[start : start + len(pc)]]
        start += len(pc)
        for i in range(len(pc)):
            ka, kb = kj[i], kj[(i + 1) % len(pc)]
            if ka != kb:
                edge_owner.setdefault(frozenset((ka, kb)), []).append((j, i))
    labels = edge_connected_groups(pieces, tol)
    groups: dict = {}
    for j, label in enumerate(labels):
        groups.setdefault(int(label), []).append(j)
    # per group, whether it is closed: every edge owned by one of its pieces lies on the receiver plane, none is
    # owned by more than two (one pass over the edges, each edge's owners counted per group)
    open_: set = set()
    for owners in edge_owner.values():
        per: dict = {}
        for o in owners:
            per.setdefault(int(labels[o[0]]), []).append(o)
        for label, mine in per.items():
            if len(mine) == 1:
                j, i = mine[0]
                a, b = pieces[j][i], pieces[j][(i + 1) % len(pieces[j])]
                if abs(a @ n_r - d_r) > tol or abs(b @ n_r - d_r) > tol:
                    open_.add(label)
            elif len(mine) > 2:
                open_.add(label)
    out = []
    for label, members in groups.items():
        if len(members) < 2 or label in open_:
            continue
        verts = np.concatenate([pieces[j] for j in members])
        convex = True
        for j in members:
            n = newell_normal(pieces[j])
            n = n / np.linalg.norm(n)
            g = (verts - pieces[j][0]) @ n
            if g.max() > tol and g.min() < -tol:
                convex = False
                break
        if convex:
            out.append(members)
    return out


def test_closed_convex_groups_equal_the_edge_loop_reference():
    # float64, seeded: random scenes of boxes (standing on the receiver, floating, open at the top, with a
    # face missing, touching each other along an edge), loose triangles and squares sharing edges with them:
    # the array version gives the same groups, in the same order, as the dict loop over the edges.
    from wavjax.discontinuity import events

    rng = np.random.default_rng(31)
    n_r, d_r, tol = np.array([0.0, 0.0, 1.0]), 0.0, 1e-9 * 4
    found = 0
    for trial in range(40):
        pieces = []
        for _ in range(rng.integers(1, 5)):
            lo = np.r_[rng.uniform(0, 3, 2), rng.choice([0.0, rng.uniform(0.1, 1.0)])]
            hi = lo + np.r_[rng.uniform(0.2, 1.0, 2), rng.uniform(0.2, 1.0)]
            skip = [("bottom",), ("bottom", "top"), ("bottom", "east"), ()][rng.integers(0, 4)]
            faces = _box_on_receiver(lo, hi, skip=skip)
            if rng.random() < 0.3:  # one face cut into its two triangles
                k = int(rng.integers(0, len(faces)))
                f = faces.pop(k)
                faces += [f[[0, 1, 2]], f[[0, 2, 3]]]
            pieces += faces
        for _ in range(rng.integers(0, 4)):
            if pieces and rng.random() < 0.5:  # a triangle on an existing edge
                f = pieces[int(rng.integers(0, len(pieces)))]
                i = int(rng.integers(0, len(f)))
                pieces.append(np.stack([f[i], f[(i + 1) % len(f)], rng.uniform(0, 3, 3)]))
            else:
                pieces.append(rng.uniform(0, 3, (3, 3)))
        order = rng.permutation(len(pieces))
        pieces = [np.asarray(pieces[i], dtype=np.float64) for i in order]
        got = events._closed_convex_groups(pieces, n_r, d_r, tol)
        assert got == _closed_convex_groups_loop(pieces, n_r, d_r, tol), trial
        found += len(got)
    assert found >= 10
