"""Batched support geometry (wavjax.supports, Hierarchy.split_regular_many): the same numbers as one node at a time.

numpy float64 throughout. The references are the per-support formulas written out here with
``quadrature.integrate_over`` (one triangulation per support) and ``shapely.geometry.polygon.orient``; the
batched versions must give the same bits (the refinement's decisions depend on them).
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from shapely.geometry.polygon import orient

from wavjax.basis import legendre_2d
from wavjax.hierarchy import Hierarchy, SplitKind
from wavjax.quadrature import gauss_square, integrate_over, mask_weights_boxes
from wavjax.scene import PointLight, Scene, Surface
from wavjax.supports import (
    PROJECTION_RCOND,
    SupportEdges,
    fitted_weights_many,
    support_edges,
    support_edges_many,
    support_projections,
)

QUARTERS = ((0, 0.5, 0, 0.5), (0.5, 1, 0, 0.5), (0, 0.5, 0.5, 1), (0.5, 1, 0.5, 1))


def _supports(rng):
    out = [shapely.Polygon(rng.random((3, 2))) for _ in range(12)]
    out += [shapely.Polygon(rng.random((7, 2))).convex_hull for _ in range(6)]
    out += [
        shapely.box(0, 0, 1, 1).difference(shapely.box(0.2, 0.2, 0.4, 0.5)),  # a hole
        shapely.MultiPolygon([shapely.box(0, 0, 0.3, 0.3), shapely.box(0.5, 0.5, 0.9, 0.9)]),
        shapely.Polygon([(0, 0), (0, 1), (1, 1)]),  # clockwise exterior
        shapely.Polygon([(0, 0), (1, 0), (1, 1e-3), (0, 2e-3)]),  # a sliver: eigenvalues dropped
        shapely.box(0, 0, 1, 1),
    ]
    return out


def _edges_ref(support):
    out = []
    for p in shapely.get_parts(support):
        p = orient(p, 1.0)
        for ring in (p.exterior, *p.interiors):
            xy = np.asarray(ring.coords)[:-1]
            out.append(np.concatenate([xy, np.roll(xy, -1, axis=0)], axis=1))
    return np.concatenate(out)


def _projection_ref(support, k):
    L = lambda st: legendre_2d(k, st[:, 0], st[:, 1])  # noqa: E731
    G = integrate_over(support, lambda st: L(st)[:, :, None] * L(st)[:, None, :], 2 * k)
    m = G[:, 0]
    w, V = np.linalg.eigh(G)
    keep = w > PROJECTION_RCOND * float(w.max())
    P = (V[:, keep] / w[keep]) @ V[:, keep].T
    P[0] += (np.eye(k * k)[0] - m @ P) / m[0]
    return P


def _fitted_ref(support, q, box):
    s0, s1, t0, t1 = box
    st, w = gauss_square(q)
    if shapely.contains(support, shapely.box(s0, t0, s1, t1)):
        return np.ones(len(w))
    cell = shapely.intersection(support, shapely.box(s0, t0, s1, t1))
    if cell.is_empty or cell.area <= 0:
        return np.zeros(len(w))
    Lq = lambda p: legendre_2d(q, (p[:, 0] - s0) / (s1 - s0), (p[:, 1] - t0) / (t1 - t0))  # noqa: E731
    b = integrate_over(cell, Lq, q + 1) / ((s1 - s0) * (t1 - t0))
    A = (w[:, None] * legendre_2d(q, st[:, 0], st[:, 1])).T
    return np.linalg.solve(A, b)


def test_support_edges_many_match_one_at_a_time_float64(rng):
    sups = _supports(rng) + [None]
    e, own = support_edges_many(sups)
    for i, s in enumerate(sups):
        ref = support_edges(None) if s is None else _edges_ref(s)
        assert np.array_equal(e[own == i], ref), i
    with pytest.raises(ValueError, match="LineString"):
        support_edges_many([shapely.box(0, 0, 1, 1), shapely.LineString([(0, 0), (1, 1)])])


@pytest.mark.parametrize("k", [2, 3])
def test_support_projections_match_the_formula_bit_for_bit_float64(k, rng):
    sups = _supports(rng)
    P = support_projections(sups + [None], k)
    for i, s in enumerate(sups[:-1]):
        assert np.array_equal(P[i], _projection_ref(s, k)), i
    assert np.array_equal(P[-2], np.eye(k * k)) and np.array_equal(P[-1], np.eye(k * k))  # whole square, None


def test_fitted_weights_many_match_the_formula_bit_for_bit_float64(rng):
    sups = _supports(rng)
    pairs = [(s, b) for s in sups for b in QUARTERS + ((0.0, 1.0, 0.0, 1.0),)]
    got = fitted_weights_many([s for s, _ in pairs], 4, [b for _, b in pairs])
    for i, (s, b) in enumerate(pairs):
        assert np.array_equal(got[i], _fitted_ref(s, 4, b)), i


def _pentagon_scene():
    """A pentagonal floor (masked: not a parallelogram) and a triangle, lit by a point light."""
    floor = Surface([[0, 0, 0], [2, 0, 0], [2.4, 1.2, 0], [1, 2, 0], [0, 1.5, 0]], name="floor")
    tri = Surface([[0, 0, 1], [1, 0, 1], [0, 1, 1]], name="tri")
    return Scene([floor, tri], [PointLight((1.0, 1.0, 2.0), 1.0, name="lamp")])


def test_split_regular_many_matches_split_regular_one_by_one_float64(rng):
    scene = _pentagon_scene()
    a, b = Hierarchy(scene, 3, 4), Hierarchy(scene, 3, 4)
    B0 = rng.standard_normal((a.size, 9, 3))
    for h in (a, b):
        h.B[: h.size] = B0
    for _ in range(3):
        leaves = a.leaves()
        pick = leaves[~a.empty[leaves]]
        pick = pick[rng.permutation(len(pick))]
        for i in pick:
            a.split_regular(int(i))
        b.split_regular_many(pick)
    assert a.size == b.size and np.count_nonzero(a.kind[: a.size] == SplitKind.MASKED) > 8
    for f in Hierarchy._array_names():
        x, y = getattr(a, f)[: a.size], getattr(b, f)[: b.size]
        if f in ("B", "U"):  # whole parallelograms push by one einsum (as refine.split_full), not per node
            np.testing.assert_allclose(y, x, rtol=1e-15, atol=1e-15 * np.abs(x).max())
        else:
            assert np.array_equal(x, y), f
    assert len(a.mats) == len(b.mats) and all(np.array_equal(x, y) for x, y in zip(a.mats, b.mats, strict=True))
    for x, y in zip(a.support, b.support, strict=True):
        assert (x is None) == (y is None)
        assert x is None or shapely.equals_exact(x, y, 0.0)
    with pytest.raises(ValueError, match="split_regular_many"):
        b.split_regular_many(pick[:1])  # already split


def test_support_edges_and_fine_masks_per_node_float64(rng):
    scene = _pentagon_scene()
    h = Hierarchy(scene, 3, 4)
    for _ in range(2):
        leaves = h.leaves()
        h.split_regular_many(leaves[~h.empty[leaves]])
    se = SupportEdges(h)
    idx = np.arange(h.size)
    fine = se.fine_masks(idx[::-1])[::-1]
    for i in idx:
        s = h.support[i]
        kind = h.support_kind(int(i))
        assert se.fitted([i])[0] == (kind == "masked")
        assert h.in_piece([i])[0] == (kind == "piece")
        if s is None:
            assert np.array_equal(fine[i], np.ones(4 * h.Q))
            assert np.array_equal(se.projection([i])[0], np.eye(9))
            continue
        ref = np.concatenate([_fitted_ref(s, h.q, box) for box in QUARTERS])
        assert np.array_equal(fine[i], ref), i
        assert np.array_equal(se.weights([i])[0], _fitted_ref(s, h.q, (0.0, 1.0, 0.0, 1.0))), i
        e, ok = se.gather([i])
        n = int(ok.sum())
        assert np.array_equal(e[0, :n], _edges_ref(s)) and not e[0, n:].any()
    # a discontinuity piece keeps cell fractions for its quarter masks
    piece = shapely.Polygon([(0, 0), (1, 0), (0, 1)])
    leaf = next(int(i) for i in h.leaves() if h.surface[i] == 1 and not h.empty[i])
    j = h.split_pieces(
        leaf,
        [(np.zeros(2), np.array([1.0, 0.0]), np.array([0.0, 1.0]))],
        [piece],
        np.eye(9)[None],
        np.eye(9)[None],
    )[0]
    assert h.in_piece([j])[0] and not se.fitted([j])[0]
    assert np.array_equal(se.fine_masks([j])[0], mask_weights_boxes(h.support[j], QUARTERS, h.q))
