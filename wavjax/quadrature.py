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

__all__ = [
    "gauss_1d",
    "gauss_square",
    "fine_square",
    "test_points",
    "influence_cells",
    "mask_weights",
    "cell_fractions",
    "point_mask",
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


def cell_fractions(support, cells: np.ndarray) -> np.ndarray:
    """Fraction of each cell (s0, s1, t0, t1) f[n, 4] inside the support (exact shapely areas): f[n] in [0, 1]."""
    boxes = shapely.box(cells[:, 0], cells[:, 2], cells[:, 1], cells[:, 3])
    inside = shapely.area(shapely.intersection(boxes, support))
    return np.clip(inside / ((cells[:, 1] - cells[:, 0]) * (cells[:, 3] - cells[:, 2])), 0.0, 1.0)


def point_mask(support, st: np.ndarray) -> np.ndarray:
    """1.0 where a point lies in (or on the boundary of) the support, else 0.0: f[N]."""
    return shapely.intersects_xy(support, st[:, 0], st[:, 1]).astype(np.float64)
