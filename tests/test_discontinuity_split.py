"""Patch splitting, enclosing parallelograms of pieces, covering extension and piece masks, float64."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from conftest import tol
from shapely.geometry import MultiPolygon, Polygon

from wavjax.discontinuity.split import (
    composite_rule,
    cut_halves,
    extend_to_cover,
    flush_parallelogram,
    parallelogram_polygon,
    piece_mask_weights,
    split_patch,
    to_local,
    vertex_count,
)

SPLIT = tol("float64", "split_area")
RULE_SUM = tol("float64", "rule_sum")
MASK = tol("float64", "piece_mask")

UNIT = shapely.box(0.0, 0.0, 1.0, 1.0)


def brute_force_parallelogram_area(poly, n_angles=720):
    """Smallest enclosing parallelogram area over a grid of side-direction pairs (an upper bound)."""
    pts = np.asarray(poly.convex_hull.exterior.coords)[:-1]
    th = np.pi * np.arange(n_angles) / n_angles
    normals = np.stack([np.cos(th), np.sin(th)], axis=1)
    proj = pts @ normals.T
    width = proj.max(axis=0) - proj.min(axis=0)
    sin = np.abs(np.sin(th[:, None] - th[None, :]))
    with np.errstate(divide="ignore"):
        area = np.where(sin > 1e-9, width[:, None] * width[None, :] / sin, np.inf)
    return float(area.min())


def random_convex(rng, centre, radius, n):
    ang = np.sort(rng.uniform(0, 2 * np.pi, n))
    r = radius * rng.uniform(0.6, 1.0, n)
    return shapely.convex_hull(shapely.MultiPoint(centre + np.stack([r * np.cos(ang), r * np.sin(ang)], axis=1)))


def assert_pieces(result, patch):
    total = sum(p.area for p in result.pieces)
    assert total == pytest.approx(patch.area, rel=SPLIT)
    assert shapely.union_all(result.pieces).symmetric_difference(patch).area <= SPLIT * patch.area
    for piece, (o, u, v) in zip(result.pieces, result.parallelograms, strict=True):
        assert piece.geom_type == "Polygon" and piece.is_valid
        assert u[0] * v[1] - u[1] * v[0] > 0  # same orientation as the receiver
        par = parallelogram_polygon((o, u, v))
        assert shapely.difference(piece, par).area <= SPLIT * piece.area


def test_split_by_random_convex_polygons_and_minimal_parallelograms():
    # float64, seeded: each piece's parallelogram matches brute force over 720 x 720 direction
    # pairs: ours <= brute (it is exact) and brute <= ours * (1 + 1e-2) (grid resolution 0.25 deg).
    rng = np.random.default_rng(0)
    done = 0
    for _ in range(40):
        cut = random_convex(rng, rng.uniform(0.2, 0.8, 2), rng.uniform(0.4, 0.9), rng.integers(3, 6))
        result = split_patch(UNIT, cut, max_vertices=12, min_area_fraction=1e-3)
        if result is None:
            continue
        done += 1
        assert_pieces(result, UNIT)
        assert any(result.convex)
        assert all(vertex_count(p) <= 12 for p in result.pieces)
        for piece, (_, u, v) in zip(result.pieces, result.parallelograms, strict=True):
            ours = abs(u[0] * v[1] - u[1] * v[0])
            brute = brute_force_parallelogram_area(piece)
            assert ours <= brute * (1 + 1e-12)
            assert brute <= ours * (1 + 1e-2)
    assert done >= 20


def test_split_half_plane_exact():
    cut = Polygon([(0.3, -1), (2, -1), (2, 2), (0.6, 2)])  # line from (0.3, -1) to (0.6, 2): x = 0.4 at y = 0
    result = split_patch(UNIT, cut)
    assert result is not None and len(result) == 2
    assert_pieces(result, UNIT)
    assert result.convex == [True, True]
    inside = result.pieces[result.inside.index(True)]
    assert inside.area == pytest.approx(1 - 0.45, rel=SPLIT)  # trapezoid right of x = 0.4 + 0.1 y
    assert vertex_count(inside) == 4
    # A convex piece's parallelogram is flush with two of its edges: the trapezoid's is exact here.
    o, u, v = result.parallelograms[result.inside.index(True)]
    assert abs(u[0] * v[1] - u[1] * v[0]) == pytest.approx(0.6, rel=SPLIT)


def test_split_multipolygon_gives_connected_pieces():
    strips = MultiPolygon([shapely.box(0.2, -1, 0.4, 2), shapely.box(0.6, -1, 0.8, 2)])
    result = split_patch(UNIT, strips)
    assert result is not None
    assert len(result) == 5
    assert sum(result.inside) == 2
    assert_pieces(result, UNIT)
    assert all(result.convex)


def test_split_rejections():
    assert split_patch(UNIT, Polygon()) is None  # nothing to split
    assert split_patch(UNIT, shapely.box(-1, -1, 2, 2)) is None  # all inside
    assert split_patch(UNIT, shapely.box(2, 2, 3, 3)) is None  # all outside
    assert split_patch(UNIT, shapely.box(-1, -1, 1e-4, 2)) is None  # sliver of 1e-4 < 1e-3
    assert split_patch(UNIT, shapely.box(-1, -1, 1e-4, 2), min_area_fraction=1e-5) is not None
    disk = shapely.Point(0.5, 0.5).buffer(0.2, quad_segs=3)  # a 12-gon inside: outside has a hole
    assert split_patch(UNIT, disk) is None
    assert split_patch(UNIT, disk, max_vertices=16) is not None
    stair = Polygon([(-1, -1), (0.6, -1), (0.6, 0.4), (0.4, 0.4), (0.4, 2), (-1, 2)])  # both sides non-convex
    assert split_patch(UNIT, stair) is None
    # Region edges along the patch's own edges leave only noise: no split, no crash.
    assert split_patch(UNIT, shapely.box(0, 0, 1, 1 + 1e-15)) is None
    with pytest.raises(ValueError, match="patch_polygon"):
        split_patch(Polygon([(0, 0), (1, 1), (2, 2)]), disk)
    with pytest.raises(ValueError, match="region"):
        split_patch(UNIT, [(0, 0)])
    with pytest.raises(ValueError, match="max_vertices"):
        split_patch(UNIT, disk, max_vertices=2)


def test_extend_to_cover_tiles_parent():
    # float64: an L-shaped (non-convex) piece lives on the unit square; cutting it again gives
    # children whose parallelograms leave the missing corner uncovered; after extension the
    # cells tile the parent, each within its (possibly enlarged) parallelogram.
    rng = np.random.default_rng(3)
    ell = Polygon([(0, 0), (1, 0), (1, 0.5), (0.5, 0.5), (0.5, 1), (0, 1)])
    parent = (np.zeros(2), np.array([1.0, 0.0]), np.array([0.0, 1.0]))
    cuts = [Polygon([(0.2, -1), (2, -1), (2, 2), (0.3, 2)])]
    cuts += [random_convex(rng, rng.uniform(0.2, 0.8, 2), 0.5, 4) for _ in range(10)]
    used = 0
    for cut in cuts:
        result = split_patch(ell, cut, max_vertices=10)
        if result is None:
            continue
        used += 1
        cover = extend_to_cover(result.parallelograms, parent, result.pieces)
        pp = parallelogram_polygon(parent)
        assert sum(c.area for c in cover.cells) == pytest.approx(1.0, rel=SPLIT)
        assert shapely.union_all(cover.cells).symmetric_difference(pp).area <= SPLIT
        for i, (cell, piece, par) in enumerate(zip(cover.cells, result.pieces, cover.parallelograms, strict=True)):
            assert cell.is_valid
            assert shapely.difference(piece, cell).area <= SPLIT
            assert shapely.difference(cell, parallelogram_polygon(par)).area <= SPLIT
            assert par[1][0] * par[2][1] - par[1][1] * par[2][0] > 0
            for other in cover.cells[:i]:
                assert shapely.intersection(cell, other).area <= SPLIT
        assert (
            shapely.difference(pp, shapely.union_all([parallelogram_polygon(p) for p in cover.parallelograms])).area
            <= SPLIT
        )
    assert used >= 3
    # Children already covering the parent keep their parallelograms unchanged.
    halves = [
        (np.zeros(2), np.array([0.5, 0]), np.array([0, 1.0])),
        (np.array([0.5, 0]), np.array([0.5, 0]), np.array([0, 1.0])),
    ]
    cover = extend_to_cover(halves, parent)
    for a, b in zip(halves, cover.parallelograms, strict=True):
        assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


def _flush_recut_cases(rng, n):
    """A flush piece cut again along a random straight line: the parent piece is the part of a unit square
    below a random first cut, living on its parallelogram flush with that cut (overhang beyond the square, as
    ``driver.SHADOW_FLUSH`` makes it), in that parallelogram's (s, t); yields (piece, split) with the split's
    pieces on parallelograms flush with the second line."""
    from wavjax.discontinuity.split import to_local

    made = 0
    while made < n:
        p0, d0 = rng.uniform(0.3, 0.7, 2), rng.normal(size=2)
        nrm0 = np.array([-d0[1], d0[0]]) / np.linalg.norm(d0)
        half0 = Polygon([p0 - 9 * d0, p0 + 9 * d0, p0 + 9 * d0 - 9 * nrm0, p0 - 9 * d0 - 9 * nrm0])
        first = split_patch(UNIT, half0, max_vertices=12)
        if first is None or len(first) != 2:
            continue
        k = int(np.argmax([p.area for p in first.pieces]))
        par = flush_parallelogram(first.pieces[k], d0)
        piece = shapely.Polygon(to_local(par, np.asarray(first.pieces[k].exterior.coords)))
        c = np.asarray(piece.centroid.coords)[0]
        p1, d1 = c + rng.uniform(-0.15, 0.15, 2), rng.normal(size=2)
        d1 /= np.linalg.norm(d1)
        nrm1 = np.array([-d1[1], d1[0]])
        half1 = Polygon([p1 - 9 * d1, p1 + 9 * d1, p1 + 9 * d1 + 9 * nrm1, p1 - 9 * d1 + 9 * nrm1])
        second = split_patch(piece, half1, max_vertices=12)
        if second is None or len(second) != 2 or min(p.area for p in second.pieces) < 1e-3:
            continue
        pars = [flush_parallelogram(p, d1) for p in second.pieces]
        made += 1
        yield piece, second.pieces, pars, d1, p1


def test_extend_to_cover_along_a_straight_cut_keeps_children_on_their_sides_float64():
    """float64: a flush piece (its parallelogram, the unit square, reaches beyond the patch) cut again along a
    straight line into two pieces flush with it. The plain cover gives a part of the parent's overhang that
    borders both pieces wholly to one, whose grown parallelogram then reaches across the line (that was
    SHADOW_FLUSH + EVENT_FLUSH's 0.258 % at eps 1e-4 on figure2_area); with the cut's direction the overhang is
    divided along the line: cells still tile the parent, each child's parallelogram contains its cell, is flush
    with the line and lies on its own side of it; the special push-pull keeps constants."""
    from wavjax.discontinuity.pushpull import special_push_pull

    rng = np.random.default_rng(13)
    unit = (np.zeros(2), np.array([1.0, 0.0]), np.array([0.0, 1.0]))
    crossed_plain = 0
    for _parent_piece, pieces, pars, d, p in _flush_recut_cases(rng, 25):
        nrm = np.array([-d[1], d[0]])
        side = [np.sign((np.asarray(q.centroid.coords)[0] - p) @ nrm) for q in pieces]
        assert side[0] == -side[1]

        def across(par, s, p=p, nrm=nrm):  # how far a parallelogram reaches across the line, against its side s
            xy = np.asarray(parallelogram_polygon(par).exterior.coords)
            return max(0.0, float(np.max(-s * ((xy - p) @ nrm))))

        plain = extend_to_cover(pars, unit, pieces)
        crossed_plain += any(across(q, s) > 1e-3 for q, s in zip(plain.parallelograms, side, strict=True))
        cover = extend_to_cover(pars, unit, pieces, direction=d)
        pp = parallelogram_polygon(unit)
        assert sum(c.area for c in cover.cells) == pytest.approx(1.0, rel=SPLIT)
        assert shapely.union_all(cover.cells).symmetric_difference(pp).area <= SPLIT
        assert shapely.intersection(cover.cells[0], cover.cells[1]).area <= SPLIT
        for cell, q, par, s in zip(cover.cells, pieces, cover.parallelograms, side, strict=True):
            poly = parallelogram_polygon(par)
            assert shapely.difference(q, cell).area <= SPLIT
            assert shapely.difference(cell, poly).area <= SPLIT
            assert across(par, s) <= 1e-9
            edges = np.diff(np.asarray(poly.exterior.coords), axis=0)
            assert np.min(np.abs(edges @ nrm) / np.linalg.norm(edges, axis=1)) <= 1e-9  # a side along the line
        pp_ = special_push_pull(3, unit, cover.parallelograms, cover.cells)
        one = np.zeros(9)
        one[0] = 1.0
        np.testing.assert_allclose(pp_.pull(pp_.push(one)), one, atol=1e-10)
    assert crossed_plain >= 5  # the plain rule does cross the line in these cases


def test_cut_halves_bad_input():
    a, b = shapely.box(0, 0, 0.5, 1), shapely.box(0.5, 0, 1, 1)
    halves = cut_halves([a, b], (0.0, 1.0), UNIT)
    assert shapely.difference(a, halves[0]).area <= SPLIT and shapely.difference(b, halves[1]).area <= SPLIT
    assert shapely.intersection(halves[0], halves[1]).area <= SPLIT
    with pytest.raises(ValueError, match="direction"):
        cut_halves([a, b], (0.0, 0.0), UNIT)
    with pytest.raises(ValueError, match="two pieces"):
        cut_halves([a, b, a], (0.0, 1.0), UNIT)
    with pytest.raises(ValueError, match="separates"):
        cut_halves([a, b], (1.0, 0.0), UNIT)  # no horizontal line separates two side-by-side boxes


def test_composite_rule():
    for q, sd in ((1, 1), (3, 1), (2, 3)):
        nodes, w, cells = composite_rule(q, sd)
        assert nodes.shape == (sd * sd * q * q, 2) and w.shape == (sd * sd * q * q,)
        assert w.sum() == pytest.approx(1.0, rel=RULE_SUM)
        assert ((cells[:, 1] - cells[:, 0]) * (cells[:, 3] - cells[:, 2])).sum() == pytest.approx(1.0, rel=RULE_SUM)
        assert np.all((cells[:, 0] <= nodes[:, 0]) & (nodes[:, 0] <= cells[:, 1]))
        assert np.all((cells[:, 2] <= nodes[:, 1]) & (nodes[:, 1] <= cells[:, 3]))
        # Exact for polynomials of degree 2q - 1 per variable.
        assert np.sum(w * nodes[:, 0] ** (2 * q - 1) * nodes[:, 1] ** (2 * q - 1)) == pytest.approx(
            1 / (2 * q) ** 2, rel=tol("float64", "quadrature")
        )


def test_piece_mask_weights_exact_fractions_and_area():
    # float64: the piece a < 0.37 on a skewed parallelogram: fractions are exact per cell
    # (linear in the cell's a-extent), and sum(w * mask) * area converges to the piece's area,
    # the error coming only from the sub-squares cut by the boundary (bounded below).
    par = (np.array([0.1, 0.2]), np.array([0.5, 0.1]), np.array([0.2, 0.6]))
    area = par[1][0] * par[2][1] - par[1][1] * par[2][0]
    o, u, v = par
    piece = Polygon([o, o + 0.37 * u, o + 0.37 * u + v, o + v])
    q = 3
    mask = piece_mask_weights(piece, par, q)
    assert mask.shape == (q * q,)
    _, w, cells = composite_rule(q, 1)
    expect = np.clip((0.37 - cells[:, 0]) / (cells[:, 1] - cells[:, 0]), 0, 1)
    assert np.allclose(mask, expect, atol=MASK)
    full = piece_mask_weights(parallelogram_polygon(par), par, q)
    assert np.allclose(full, 1.0, atol=MASK)
    assert np.sum(w * full) * area == pytest.approx(area, rel=MASK)
    # A random convex piece: error <= (#cut sub-squares) * sum|w - cell| / subdiv^2.
    rng = np.random.default_rng(4)
    blob_local = random_convex(rng, np.array([0.5, 0.5]), 0.45, 7)
    blob = shapely.transform(blob_local, lambda c: o + c[:, :1] * u + c[:, 1:] * v)
    _, w1, c1 = composite_rule(q, 1)
    delta = np.abs(w1 - (c1[:, 1] - c1[:, 0]) * (c1[:, 3] - c1[:, 2])).sum()
    errors = []
    for sd in (1, 2, 4, 8, 16):
        m = piece_mask_weights(blob, par, q, sd)
        _, wq, _ = composite_rule(q, sd)
        err = abs(np.sum(wq * m) * area - blob.area)
        h = 1 / sd
        subs = shapely.box(
            *np.meshgrid(np.arange(sd) * h, np.arange(sd) * h),
            *np.meshgrid(np.arange(1, sd + 1) * h, np.arange(1, sd + 1) * h),
        )
        n_cut = int(np.sum(shapely.intersects(subs.ravel(), blob_local.boundary)))
        assert err <= n_cut * delta * h * h * area * (1 + 1e-9) + 1e-14
        errors.append(err)
    assert errors[-1] < 0.2 * errors[0]
    assert np.all((0 <= m) & (m <= 1))
    local = to_local(par, np.asarray(blob.exterior.coords))
    assert np.allclose(local, np.asarray(blob_local.exterior.coords), atol=tol("float64", "st_round_trip"))


def brute_force_flush_area(poly, d, n_angles=7200):
    """Smallest area of a parallelogram enclosing poly with one side pair along d, over a grid of directions of
    the other pair (an upper bound)."""
    pts = np.asarray(poly.convex_hull.exterior.coords)[:-1]
    n1 = np.array([-d[1], d[0]]) / np.linalg.norm(d)
    th = np.pi * np.arange(n_angles) / n_angles
    normals = np.stack([np.cos(th), np.sin(th)], axis=1)
    proj = pts @ normals.T
    sin = np.abs(n1[0] * normals[:, 1] - n1[1] * normals[:, 0])
    w1 = np.ptp(pts @ n1)
    with np.errstate(divide="ignore"):
        area = np.where(sin > 1e-9, w1 * np.ptp(proj, axis=0) / sin, np.inf)
    return float(area.min())


def test_flush_parallelogram_covers_the_piece_and_stays_on_its_side_of_the_cut_float64():
    """Squares and sheared quads cut along random lines: each piece's flush parallelogram contains it, has a side
    pair along the line and lies on the piece's side of it (its overhang never reaches across the cut), and is
    the smallest such (brute force over 7,200 directions of the other pair: ours <= brute, and brute <= ours
    (1 + 1e-3), the grid's resolution of 0.025 degrees). A triangle cut off a corner fills half of it, as its
    smallest parallelogram does."""
    rng = np.random.default_rng(13)
    n_split = 0
    for trial in range(60):
        patch = UNIT if trial % 2 == 0 else Polygon([(0, 0), (1, 0.2), (1.3, 1.1), (0.3, 0.9)])
        a = np.asarray(patch.centroid.coords)[0] + rng.uniform(-0.3, 0.3, 2)
        ang = rng.uniform(0, np.pi)
        d = np.array([np.cos(ang), np.sin(ang)])
        nrm = np.array([-d[1], d[0]])
        half = Polygon([a - 5 * d, a + 5 * d, a + 5 * d + 5 * nrm, a - 5 * d + 5 * nrm])
        split = split_patch(patch, half, max_vertices=8)
        if split is None:
            continue
        n_split += 1
        for piece, inside in zip(split.pieces, split.inside, strict=True):
            o, u, v = flush_parallelogram(piece, d)
            assert u[0] * v[1] - u[1] * v[0] > 0
            par = parallelogram_polygon((o, u, v))
            assert shapely.difference(piece, par).area <= SPLIT * piece.area
            assert min(abs(u[0] * d[1] - u[1] * d[0]), abs(v[0] * d[1] - v[1] * d[0])) <= 1e-12 * np.linalg.norm(u)
            side = (np.asarray(par.exterior.coords) - a) @ nrm * (1.0 if inside else -1.0)
            assert side.min() >= -1e-12, side  # on the piece's side of the line
            ours, brute = abs(u[0] * v[1] - u[1] * v[0]), brute_force_flush_area(piece, d)
            assert ours <= brute * (1 + 1e-12) and brute <= ours * (1 + 1e-3), (ours, brute)
    assert n_split >= 40
    corner = Polygon([(0, 0), (0.4, 0), (0, 0.3)])
    o, u, v = flush_parallelogram(corner, np.array([0.4, -0.3]))
    assert abs(u[0] * v[1] - u[1] * v[0]) == pytest.approx(2 * corner.area, rel=1e-12)


def test_flush_parallelogram_bad_input():
    with pytest.raises(ValueError, match="direction"):
        flush_parallelogram(UNIT, np.zeros(2))
    with pytest.raises(ValueError, match="poly"):
        flush_parallelogram(Polygon([(0, 0), (1, 0), (2, 0)]), np.array([1.0, 0.0]))
