"""Gauss-Legendre rules on the unit square, testing points, and masked weights.

A q x q tensor Gauss rule on [0, 1]^2 has nodes st f[q*q, 2] (node index
i * q + j for s_i, t_j) and weights summing to 1; multiplied by a patch's area
it integrates over the patch.

Masked supports [HCA00, HA04 3.2.3]: a patch whose real support is a polygon
inside its parallelogram keeps the parallelogram's rule, and each weight is
multiplied by the fraction of the node's area of influence (its cell of the
tensor grid of midpoints between nodes) that lies inside the polygon.
"""

from __future__ import annotations

from functools import cache

import numpy as np
import shapely

N_TEST = 5  # oracle testing points per axis (5 x 5 including the boundary)

__all__ = [
    "gauss_1d",
    "gauss_square",
    "fine_square",
    "test_points",
    "influence_cells",
    "mask_weights",
    "mask_weights_boxes",
    "cell_fractions",
    "point_mask",
    "integrate_over",
    "support_masks",
    "triangle_rule",
    "triangulate",
    "N_TEST",
]


@cache
def gauss_1d(q: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [0, 1] (weights sum to 1)."""
    x, w = np.polynomial.legendre.leggauss(q)
    return 0.5 * (x + 1.0), 0.5 * w


@cache
def gauss_square(q: int) -> tuple[np.ndarray, np.ndarray]:
    """Tensor rule on [0, 1]^2: nodes f[q*q, 2], weights f[q*q]."""
    x, w = gauss_1d(q)
    s, t = np.meshgrid(x, x, indexing="ij")
    return np.stack([s.ravel(), t.ravel()], axis=1), np.outer(w, w).ravel()


@cache
def fine_square(q: int) -> tuple[np.ndarray, np.ndarray]:
    """The q x q rule on each quarter of the square (the emitter's children): f[4*q*q, 2], f[4*q*q]."""
    st, w = gauss_square(q)
    offsets = np.array([[0.0, 0.0], [0.5, 0.0], [0.0, 0.5], [0.5, 0.5]])
    nodes = (offsets[:, None, :] + 0.5 * st[None]).reshape(-1, 2)
    return nodes, np.tile(0.25 * w, 4)


@cache
def test_points(n: int = 4) -> np.ndarray:
    """Oracle testing points: an n x n grid including the patch boundary [BW96, CAH00]: f[n*n, 2]."""
    x = np.linspace(0.0, 1.0, n)
    s, t = np.meshgrid(x, x, indexing="ij")
    return np.stack([s.ravel(), t.ravel()], axis=1)


@cache
def influence_cells(q: int) -> np.ndarray:
    """Cells of influence of the q x q Gauss nodes: f[q*q, 4] as (s0, s1, t0, t1)."""
    x, _ = gauss_1d(q)
    edges = np.concatenate([[0.0], 0.5 * (x[1:] + x[:-1]), [1.0]])
    s0, t0 = np.meshgrid(edges[:-1], edges[:-1], indexing="ij")
    s1, t1 = np.meshgrid(edges[1:], edges[1:], indexing="ij")
    return np.stack([s0.ravel(), s1.ravel(), t0.ravel(), t1.ravel()], axis=1)


def mask_weights(support, box: tuple[float, float, float, float], q: int) -> np.ndarray:
    """Fraction of each node's cell inside the support: f[q*q] in [0, 1].

    support: shapely polygon in the coordinates in which ``box`` = (s0, s1, t0, t1)
    is the patch's parameter square (e.g. the root surface's (s, t)).
    """
    s0, s1, t0, t1 = box
    cells = influence_cells(q)
    cs0 = s0 + (s1 - s0) * cells[:, 0]
    cs1 = s0 + (s1 - s0) * cells[:, 1]
    ct0 = t0 + (t1 - t0) * cells[:, 2]
    ct1 = t0 + (t1 - t0) * cells[:, 3]
    return cell_fractions(support, np.stack([cs0, cs1, ct0, ct1], axis=1))


def mask_weights_boxes(support, boxes, q: int) -> np.ndarray:
    """``mask_weights`` of one support over several boxes, concatenated, in one array call: f[len(boxes) * q*q]."""
    cells = influence_cells(q)
    b = np.asarray(boxes, dtype=np.float64)[:, None]  # [B, 1, 4] as (s0, s1, t0, t1)
    s0, s1, t0, t1 = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    cs0, cs1 = s0 + (s1 - s0) * cells[None, :, 0], s0 + (s1 - s0) * cells[None, :, 1]
    ct0, ct1 = t0 + (t1 - t0) * cells[None, :, 2], t0 + (t1 - t0) * cells[None, :, 3]
    return cell_fractions(support, np.stack([cs0, cs1, ct0, ct1], axis=-1).reshape(-1, 4))


def cell_fractions(support, cells: np.ndarray) -> np.ndarray:
    """Fraction of each cell (s0, s1, t0, t1) f[n, 4] inside the support (exact shapely areas): f[n] in [0, 1]."""
    boxes = shapely.box(cells[:, 0], cells[:, 2], cells[:, 1], cells[:, 3])
    inside = shapely.area(shapely.intersection(boxes, support))
    return np.clip(inside / ((cells[:, 1] - cells[:, 0]) * (cells[:, 3] - cells[:, 2])), 0.0, 1.0)


def support_masks(supports, q: int, st: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``mask_weights`` on the unit square and ``point_mask`` at st f[T, 2] for many supports in two array calls:
    f[n, q*q], f[n, T] (the same numbers as one support at a time)."""
    sup = np.asarray(supports, dtype=object)[:, None]
    cells = influence_cells(q)
    boxes = shapely.box(cells[:, 0], cells[:, 2], cells[:, 1], cells[:, 3])[None]
    inside = shapely.area(shapely.intersection(boxes, sup))
    m_q = np.clip(inside / ((cells[:, 1] - cells[:, 0]) * (cells[:, 3] - cells[:, 2])), 0.0, 1.0)
    m_t = shapely.intersects_xy(sup, st[None, :, 0], st[None, :, 1]).astype(np.float64)
    return m_q, m_t


def point_mask(support, st: np.ndarray) -> np.ndarray:
    """1.0 where a point lies in (or on the boundary of) the support, else 0.0: f[N]."""
    return shapely.intersects_xy(support, st[:, 0], st[:, 1]).astype(np.float64)


def triangle_rule(tris: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Collapsed Gauss rule on triangles f[T, 3, 2]: points f[T*n*n, 2], weights f[T*n*n].

    x = A + xi (B - A) + xi eta (C - B) has Jacobian xi |det(B - A, C - B)|; with n
    points per direction it is exact for total degree 2n - 2.
    """
    x, w = gauss_1d(n)
    xi, eta = np.meshgrid(x, x, indexing="ij")
    xi, eta = xi.ravel(), eta.ravel()
    ww = np.outer(w, w).ravel() * xi
    a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
    det = np.abs((b - a)[:, 0] * (c - b)[:, 1] - (b - a)[:, 1] * (c - b)[:, 0])
    pts = a[:, None] + xi[None, :, None] * (b - a)[:, None] + (xi * eta)[None, :, None] * (c - b)[:, None]
    return pts.reshape(-1, 2), (det[:, None] * ww[None]).ravel()


def triangulate(geom) -> np.ndarray:
    """Triangles f[T, 3, 2] tiling a polygonal geometry exactly (constrained Delaunay, holes respected)."""
    tris = []
    for poly in shapely.get_parts(geom):
        if poly.geom_type != "Polygon" or poly.area <= 0:
            continue
        for t in shapely.get_parts(shapely.constrained_delaunay_triangles(poly)):
            tris.append(np.asarray(t.exterior.coords)[:3])
    return np.array(tris).reshape(-1, 3, 2)


def integrate_over(geom, f, n: int) -> np.ndarray:
    """int_geom f(st) d(st) with the n x n collapsed rule on an exact triangulation: f(st f[N, 2]) -> f[N, ...].

    Exact for polynomial integrands of total degree <= 2n - 2.
    """
    pts, w = triangle_rule(triangulate(geom), n)
    if len(w) == 0:
        return np.zeros(np.shape(f(np.zeros((1, 2))))[1:])
    return np.einsum("q,q...->...", w, f(pts))
