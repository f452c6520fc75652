"""Gauss rules, testing points and masked weights (numpy float64, exact polynomial integrals)."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from conftest import tol

from wavjax import quadrature
from wavjax.quadrature import fine_square, gauss_1d, gauss_square, influence_cells, mask_weights, point_mask


@pytest.mark.parametrize("q", [1, 2, 3, 5, 8])
def test_gauss_1d_exact_to_degree_2q_minus_1_float64(q):
    x, w = gauss_1d(q)
    assert np.all((x > 0) & (x < 1))
    for d in range(2 * q):
        assert np.dot(w, x**d) == pytest.approx(1.0 / (d + 1), rel=tol("float64", "quadrature"))


@pytest.mark.parametrize("q", [2, 3, 4])
def test_gauss_square_and_fine_square_integrate_polynomials_float64(q):
    for rule in (gauss_square(q), fine_square(q)):
        st, w = rule
        assert w.sum() == pytest.approx(1.0, rel=tol("float64", "quadrature"))
        for i in range(2 * q):
            for j in range(2 * q - i):
                exact = 1.0 / ((i + 1) * (j + 1))
                got = np.sum(w * st[:, 0] ** i * st[:, 1] ** j)
                assert got == pytest.approx(exact, rel=tol("float64", "quadrature"))
    st, _ = fine_square(q)
    assert st.shape == (4 * q * q, 2)
    # node index i * q + j for s_i, t_j
    sq, _ = gauss_square(q)
    x, _ = gauss_1d(q)
    assert sq[1, 0] == x[0] and sq[1, 1] == x[1] and sq[q, 0] == x[1]


def test_test_points_include_the_boundary():
    st = quadrature.test_points(4)
    assert st.shape == (16, 2)
    for corner in ([0, 0], [1, 0], [0, 1], [1, 1]):
        assert np.any(np.all(st == corner, axis=1))
    assert np.sum((st[:, 0] == 0) | (st[:, 0] == 1) | (st[:, 1] == 0) | (st[:, 1] == 1)) == 12


@pytest.mark.parametrize("q", [2, 3])
def test_influence_cells_tile_the_square_and_hold_their_nodes_float64(q):
    cells = influence_cells(q)
    st, _ = gauss_square(q)
    areas = (cells[:, 1] - cells[:, 0]) * (cells[:, 3] - cells[:, 2])
    assert areas.sum() == pytest.approx(1.0, rel=tol("float64", "quadrature"))
    assert np.all(
        (cells[:, 0] < st[:, 0]) & (st[:, 0] < cells[:, 1]) & (cells[:, 2] < st[:, 1]) & (st[:, 1] < cells[:, 3])
    )
    union = shapely.union_all(shapely.box(cells[:, 0], cells[:, 2], cells[:, 1], cells[:, 3]))
    assert union.area == pytest.approx(1.0, rel=tol("float64", "quadrature"))


def test_mask_weights_are_exact_cell_fractions_float64():
    q = 3
    tri = shapely.Polygon([(0, 0), (1, 0), (0, 1)])
    m = mask_weights(tri, (0.0, 1.0, 0.0, 1.0), q)
    cells = influence_cells(q)
    boxes = shapely.box(cells[:, 0], cells[:, 2], cells[:, 1], cells[:, 3])
    ref = shapely.area(shapely.intersection(boxes, tri)) / shapely.area(boxes)
    np.testing.assert_allclose(m, ref, rtol=0, atol=tol("float64", "quadrature"))
    # the area-weighted fractions add up to the support's area
    areas = shapely.area(boxes)
    assert np.dot(areas, m) == pytest.approx(0.5, rel=tol("float64", "quadrature"))
    # a box given in other coordinates: the left half of [0, 2] x [0, 1]
    half = mask_weights(shapely.box(0, 0, 1, 1), (0.0, 2.0, 0.0, 1.0), q)
    x, _ = gauss_1d(q)
    expect = np.repeat([1.0, 0.5, 0.0], q)  # the middle cell straddles s = 1 exactly at its node
    np.testing.assert_allclose(half, expect, atol=tol("float64", "quadrature"))
    assert x[1] == pytest.approx(0.5, abs=tol("float64", "quadrature"))


def test_point_mask_counts_boundary_as_inside():
    sq = shapely.box(0, 0, 0.5, 1)
    st = np.array([[0.25, 0.5], [0.5, 0.5], [0.75, 0.5], [0.0, 0.0]])
    assert point_mask(sq, st).tolist() == [1.0, 1.0, 0.0, 1.0]


def test_polygon_moments_match_the_triangulated_rule_and_masks_match_one_at_a_time():
    # float64: Green's theorem moments against the exact triangulated collapsed rule (both exact for L_i L_j)
    # on a box, a clockwise triangle, a box with a hole (either orientation), a multipolygon; empty gives 0
    from wavjax.basis import legendre_2d
    from wavjax.hierarchy import polygon_moments
    from wavjax.quadrature import integrate_over, mask_weights_boxes, support_masks

    holed = shapely.box(0, 0, 1, 1).difference(shapely.box(0.2, 0.2, 0.5, 0.6))
    geoms = [
        shapely.box(0.1, 0.2, 0.7, 0.9),
        shapely.Polygon([(0, 0), (1, 0), (0.3, 0.8)]).reverse(),
        holed,
        holed.reverse(),
        shapely.MultiPolygon([shapely.box(0, 0, 0.3, 0.3), shapely.box(0.5, 0.5, 1, 0.9)]),
        shapely.Polygon(),
    ]
    for k in (1, 2, 3):
        got = polygon_moments(geoms, k)
        ref = [integrate_over(g, lambda st, k=k: legendre_2d(k, st[:, 0], st[:, 1]), k + 1) for g in geoms]
        np.testing.assert_allclose(got, np.array(ref), rtol=0, atol=tol("float64", "moments_green"))
    assert np.all(polygon_moments(geoms, 3)[-1] == 0.0)
    st = quadrature.test_points(5)
    m_q, m_t = support_masks(geoms[:5], 3, st)
    for i, g in enumerate(geoms[:5]):
        assert np.array_equal(m_q[i], mask_weights(g, (0.0, 1.0, 0.0, 1.0), 3))
        assert np.array_equal(m_t[i], point_mask(g, st))
    boxes = ((0, 0.5, 0, 0.5), (0.5, 1, 0, 0.5), (0, 0.5, 0.5, 1), (0.5, 1, 0.5, 1))
    one = np.concatenate([mask_weights(geoms[1], b, 3) for b in boxes])
    assert np.array_equal(mask_weights_boxes(geoms[1], boxes, 3), one)
