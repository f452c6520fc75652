"""Splitting a patch along a shadow boundary [HA04 3.2.2, 3.2.3, 3.2.5] (numpy + shapely).

All geometry is in the receiver's (s, t) plane. A parallelogram there is a tuple
(origin f[2], u f[2], v f[2]) with u x v > 0 (the receiver's orientation), its
points origin + a u + b v for (a, b) in [0, 1]^2.

* ``split_patch`` cuts a patch polygon by a region into connected pieces and
  accepts the split only when it is simple: at least one piece convex, none with
  more than ``max_vertices`` vertices, none a sliver. Each piece lives on its
  smallest enclosing parallelogram (of its convex hull if it is not convex).
* ``extend_to_cover`` [HA04 3.2.5]: when a non-convex piece is cut again, its
  children's parallelograms need not cover the parent's parallelogram; it extends
  them (and hands out the uncovered parts as cells) so that they do.
* ``piece_mask_weights``: the [HCA00] influence-area mask of a piece on its
  parallelogram's Gauss rule.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry

from wavjax.discontinuity.events import clean_polygonal
from wavjax.geometry import enclosing_parallelogram_2d, strips_parallelogram, to_local
from wavjax.quadrature import cell_fractions
from wavjax.quadrature import gauss_1d as _gauss

__all__ = [
    "SplitResult",
    "CoverResult",
    "cut_halves",
    "split_patch",
    "extend_to_cover",
    "piece_mask_weights",
    "composite_rule",
    "parallelogram_polygon",
    "piece_parallelogram",
    "flush_parallelogram",
    "to_local",
    "vertex_count",
    "is_convex",
]

ParallelogramST = tuple[np.ndarray, np.ndarray, np.ndarray]

_NOISE_RTOL = 1e-12  # pieces below this fraction of the patch are overlay noise, dropped silently
_CONVEX_RTOL = 1e-9


@dataclass(frozen=True)
class SplitResult:
    """Pieces of a split patch, each with its enclosing parallelogram.

    pieces: connected Polygons in (s, t), together equal to the patch.
    parallelograms: (origin f[2], u f[2], v f[2]) per piece, u x v > 0.
    inside: whether each piece lies in the cutting region (e.g. in the umbra).
    convex: whether each piece is convex.
    flush: None, or the unit direction f[2] of the one straight cut between two pieces whose parallelograms are
        flush with it (``flush_parallelogram``); a piece cut again keeps them on their sides of the cut
        (``extend_to_cover``'s direction).
    """

    pieces: list[Polygon]
    parallelograms: list[ParallelogramST]
    inside: list[bool]
    convex: list[bool]
    flush: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.pieces)


@dataclass(frozen=True)
class CoverResult:
    """Children's parallelograms extended to cover the parent's, and the cells tiling it.

    parallelograms: (origin, u, v) per child, each containing its cell.
    cells: disjoint Polygons (or MultiPolygons), cell i containing child i's piece,
        together tiling the parent's parallelogram (the pull supports of the
        special push-pull coefficients).
    """

    parallelograms: list[ParallelogramST]
    cells: list[BaseGeometry]


def parallelogram_polygon(par: ParallelogramST) -> Polygon:
    """The parallelogram (origin, u, v) as a counter-clockwise shapely Polygon."""
    o, u, v = (np.asarray(a, dtype=np.float64) for a in par)
    return Polygon([o, o + u, o + u + v, o + v])


def vertex_count(poly: Polygon) -> int:
    """Vertices of a polygon, holes included (the closing coordinate not counted twice)."""
    return len(poly.exterior.coords) - 1 + sum(len(r.coords) - 1 for r in poly.interiors)


def is_convex(poly: Polygon) -> bool:
    """Convex within a relative area tolerance (holes make it non-convex)."""
    hull = poly.convex_hull
    return len(poly.interiors) == 0 and hull.area - poly.area <= _CONVEX_RTOL * hull.area


def piece_parallelogram(poly: BaseGeometry) -> ParallelogramST:
    """Smallest enclosing parallelogram of a polygon's convex hull, u x v > 0."""
    ring = np.asarray(poly.convex_hull.exterior.coords)[:-1]
    o, u, v = enclosing_parallelogram_2d(ring)
    if u[0] * v[1] - u[1] * v[0] < 0:
        u, v = v, u
    return o, u, v


def flush_parallelogram(poly: BaseGeometry, direction) -> ParallelogramST:
    """Smallest parallelogram enclosing a polygon's convex hull with one pair of sides parallel to direction
    f[2], u x v > 0.

    For a piece cut off along a line of that direction, the side on the cut lies along the line: the
    parallelogram stays on the piece's side of the line, and its overhang lies beyond the patch's other sides
    (where a light that is smooth across the line continues the piece's own branch), not across the line.
    With one side pair fixed, the area w_d w_e / |n_d x n_e| is monotone in the second direction between hull
    edge directions (a ratio of linear forms in its sine and cosine), so trying every hull edge is exact.
    Raises ValueError for a zero direction or a polygon without area.
    """
    d = np.asarray(direction, dtype=np.float64).reshape(2)
    nd = float(np.hypot(d[0], d[1]))
    if not nd > 0:
        raise ValueError(f"direction: must be a nonzero 2D vector, got {d}")
    hull = shapely.convex_hull(poly)
    if hull.geom_type != "Polygon" or hull.area <= 0:
        raise ValueError("poly: its convex hull has no area")
    ring = np.asarray(hull.exterior.coords)[:-1]
    n1 = np.array([-d[1], d[0]]) / nd
    edges = np.roll(ring, -1, axis=0) - ring
    normals = np.stack([-edges[:, 1], edges[:, 0]], axis=1) / np.linalg.norm(edges, axis=1, keepdims=True)
    sins = np.abs(n1[0] * normals[:, 1] - n1[1] * normals[:, 0])
    p1 = ring @ n1
    proj = ring @ normals.T  # [V, E]
    width = proj.max(axis=0) - proj.min(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        areas = np.where(sins < 1e-9, np.inf, (p1.max() - p1.min()) * width / sins)
    j = int(np.argmin(areas))
    if not np.isfinite(areas[j]):
        raise ValueError("poly: no hull edge crosses the direction (a degenerate hull)")
    return strips_parallelogram(n1, normals[j], (p1.min(), p1.max()), (proj[:, j].min(), proj[:, j].max()))


def _check_polygon(poly, who: str) -> Polygon:
    if not isinstance(poly, Polygon):
        raise ValueError(f"{who}: expected a shapely Polygon, got {type(poly).__name__}")
    if poly.is_empty or not poly.is_valid or poly.area <= 0:
        raise ValueError(f"{who}: polygon is empty, invalid or has zero area")
    return poly


def split_patch(
    patch_polygon: Polygon,
    region: BaseGeometry,
    *,
    max_vertices: int = 8,
    min_area_fraction: float = 1e-3,
) -> SplitResult | None:
    """Cut a patch by a region into simple pieces, or None when the split is not simple enough.

    patch_polygon: the patch's support in (s, t). region: any polygonal geometry
    (e.g. an umbra). The pieces are the connected parts of patch & region and of
    patch - region, with collinear vertices removed. Returns None when one side is
    empty (nothing to split), when a piece is a sliver (area below
    min_area_fraction of the patch), when no piece is convex, or when a piece has
    more than max_vertices vertices [HA04 3.2.2].
    """
    patch = _check_polygon(patch_polygon, "patch_polygon")
    if not isinstance(region, BaseGeometry):
        raise ValueError(f"region: expected a shapely geometry, got {type(region).__name__}")
    if max_vertices < 3:
        raise ValueError(f"max_vertices must be >= 3, got {max_vertices}")
    if not (0 <= min_area_fraction < 1):
        raise ValueError(f"min_area_fraction must lie in [0, 1), got {min_area_fraction}")
    area = patch.area
    region = clean_polygonal(region, area)
    if region.is_empty:
        return None
    # Collinear points left by the overlay are not vertices of the piece.
    eps = 1e-9 * np.sqrt(area)
    sides = []
    for inside, geom in ((True, shapely.intersection(patch, region)), (False, shapely.difference(patch, region))):
        geom = clean_polygonal(geom, area)
        parts = [] if geom.is_empty else list(shapely.get_parts(geom))
        parts = [shapely.make_valid(shapely.simplify(p, eps)) for p in parts]
        sides.append([(inside, p) for p in parts if p.geom_type == "Polygon" and p.area > _NOISE_RTOL * area])
    if not sides[0] or not sides[1]:
        return None
    pieces = sides[0] + sides[1]
    if any(p.area < min_area_fraction * area for _, p in pieces):
        return None
    if any(vertex_count(p) > max_vertices for _, p in pieces):
        return None
    convex = [is_convex(p) for _, p in pieces]
    if not any(convex):
        return None
    return SplitResult(
        pieces=[p for _, p in pieces],
        parallelograms=[piece_parallelogram(p) for _, p in pieces],
        inside=[i for i, _ in pieces],
        convex=convex,
    )


def extend_to_cover(
    children: list[ParallelogramST],
    parent: ParallelogramST,
    pieces: list[BaseGeometry] | None = None,
    direction=None,
) -> CoverResult:
    """Extend the children's parallelograms so that together they cover the parent's [HA04 3.2.5].

    children: parallelograms (origin, u, v) of the children of a cut piece;
    parent: the cut piece's parallelogram; pieces: the children's pieces (default:
    the children's parallelograms themselves).

    How: the part of the parent's parallelogram covered by no piece is split into
    connected parts; each goes to the child whose piece shares the longest border
    with it (the nearest one if none touches). A child's cell is its piece (minus
    earlier cells, so that cells are disjoint) plus the parts it received, clipped
    to the parent. A child whose parallelogram already contains its cell keeps it
    (its coefficients stay valid); otherwise it gets the smallest parallelogram
    enclosing its old parallelogram and its cell. The cells tile the parent's
    parallelogram, so pull with the special coefficients preserves constants.

    direction: f[2], for two pieces cut apart along one straight line of that direction (pieces on
    parallelograms flush with the cut, ``flush_parallelogram``): the uncovered parts are divided along that
    line instead, each side going to the piece on it, and a child that must grow gets the smallest
    parallelogram flush with the line enclosing its old one and its cell. Without it, a part that borders
    both pieces goes wholly to one, whose parallelogram then reaches across the line (where the other
    side's branch of the light is fitted again). Raises ValueError unless there are two pieces on either
    side of such a line.
    """
    if not children:
        raise ValueError("children: at least one child parallelogram is needed")
    parent_poly = parallelogram_polygon(parent)
    ref = parent_poly.area
    if pieces is None:
        pieces = [parallelogram_polygon(c) for c in children]
    if len(pieces) != len(children):
        raise ValueError(f"pieces: {len(pieces)} pieces for {len(children)} children")
    cells = []
    taken = Polygon()
    for p in pieces:
        cell = clean_polygonal(shapely.difference(shapely.intersection(p, parent_poly), taken), ref)
        cells.append(cell)
        taken = shapely.union(taken, cell)
    left = clean_polygonal(shapely.difference(parent_poly, taken), ref)
    if direction is not None:
        halves = cut_halves(pieces, direction, parent_poly)
        for j, half in enumerate(halves):
            cells[j] = clean_polygonal(shapely.union(cells[j], shapely.intersection(left, half)), ref)
        left = Polygon()
    for part in [] if left.is_empty else shapely.get_parts(left):
        border = [shapely.intersection(part.boundary, p.boundary).length for p in pieces]
        if max(border) > 1e-12 * np.sqrt(ref):
            j = int(np.argmax(border))
        else:
            j = int(np.argmin([part.distance(p) for p in pieces]))
        cells[j] = clean_polygonal(shapely.union(cells[j], part), ref)
    out = []
    for child, cell in zip(children, cells, strict=True):
        child_poly = parallelogram_polygon(child)
        if cell.is_empty or shapely.difference(cell, child_poly).area <= 1e-12 * ref:
            out.append(tuple(np.asarray(a, dtype=np.float64) for a in child))
        elif direction is not None:
            out.append(flush_parallelogram(shapely.union(child_poly, cell), direction))
        else:
            out.append(piece_parallelogram(shapely.union(child_poly, cell)))
    return CoverResult(parallelograms=out, cells=cells)


def cut_halves(pieces: list[BaseGeometry], direction, frame: BaseGeometry) -> list[Polygon]:
    """The two closed half-planes (as polygons covering ``frame``) on either side of the straight line of
    ``direction`` f[2] between two pieces, in the pieces' order: the line lies midway between the nearer
    extents of their projections on its normal. Raises ValueError for a zero direction, a count other than
    two, or pieces whose projections overlap by more than 1e-9 of the frame's size (no such line)."""
    d = np.asarray(direction, dtype=np.float64).reshape(2)
    nd = float(np.hypot(d[0], d[1]))
    if not nd > 0:
        raise ValueError(f"direction: must be a nonzero 2D vector, got {d}")
    if len(pieces) != 2:
        raise ValueError(f"pieces: a straight cut separates two pieces, got {len(pieces)}")
    d = d / nd
    n = np.array([-d[1], d[0]])
    proj = [np.asarray(shapely.get_coordinates(shapely.convex_hull(p))) @ n for p in pieces]
    x0, y0, x1, y1 = shapely.union_all([frame, *pieces]).bounds
    size = max(x1 - x0, y1 - y0)
    lo, hi = (0, 1) if proj[0].mean() <= proj[1].mean() else (1, 0)
    gap = proj[hi].min() - proj[lo].max()
    if gap < -1e-9 * size:
        raise ValueError(f"pieces: no line of direction {d} separates them (their projections overlap by {-gap:.3g})")
    c = 0.5 * (proj[hi].min() + proj[lo].max())
    mid = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    base = mid + (c - mid @ n) * n  # the line's point nearest the frame's centre
    big = 4 * size
    out = [None, None]
    for j, sgn in ((lo, -1.0), (hi, 1.0)):
        out[j] = Polygon(
            [base - big * d, base + big * d, base + big * d + sgn * big * n, base - big * d + sgn * big * n]
        )
    return out


@cache
def composite_rule(q: int, subdiv: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """q x q Gauss-Legendre rule on each of subdiv x subdiv sub-squares of [0, 1]^2.

    Returns nodes f[n, 2], weights f[n] (summing to 1) and influence cells f[n, 4]
    as (a0, a1, b0, b1), n = subdiv^2 q^2, ordered by sub-square (row-major in a)
    then node (i * q + j for a_i, b_j, as wavjax.quadrature). A node's cell is the
    product of its 1D cells, bounded by the midpoints between nodes [HCA00].
    """
    if q < 1 or subdiv < 1:
        raise ValueError(f"q and subdiv must be >= 1, got q={q}, subdiv={subdiv}")
    x, w = _gauss(q)
    edges = np.concatenate([[0.0], 0.5 * (x[1:] + x[:-1]), [1.0]])
    h = 1.0 / subdiv
    nodes, weights, cells = [], [], []
    for a in range(subdiv):
        for b in range(subdiv):
            sa, sb = np.meshgrid(a + x, b + x, indexing="ij")
            nodes.append(h * np.stack([sa.ravel(), sb.ravel()], axis=1))
            weights.append(h * h * np.outer(w, w).ravel())
            a0, b0 = np.meshgrid(a + edges[:-1], b + edges[:-1], indexing="ij")
            a1, b1 = np.meshgrid(a + edges[1:], b + edges[1:], indexing="ij")
            cells.append(h * np.stack([a0.ravel(), a1.ravel(), b0.ravel(), b1.ravel()], axis=1))
    return np.concatenate(nodes), np.concatenate(weights), np.concatenate(cells)


def piece_mask_weights(piece_polygon: BaseGeometry, piece_parallelogram: ParallelogramST, q: int, subdiv: int = 1):
    """Fraction of each quadrature node's area of influence inside the piece: f[subdiv^2 q^2] in [0, 1].

    piece_polygon: the piece in (s, t); piece_parallelogram: its (origin, u, v).
    The rule is ``composite_rule(q, subdiv)`` on the parallelogram (subdiv = 1: the
    plain q x q rule, f[q*q]). The affine map to the parallelogram's local
    coordinates preserves area ratios, so fractions are computed there exactly
    (shapely intersection areas). sum(weights * mask) * area(parallelogram)
    approximates the piece's area; the error comes only from sub-squares cut by
    the piece's boundary and vanishes like 1 / subdiv.
    """
    if not isinstance(piece_polygon, BaseGeometry):
        raise ValueError(f"piece_polygon: expected a shapely geometry, got {type(piece_polygon).__name__}")
    o, u, v = (np.asarray(a, dtype=np.float64) for a in piece_parallelogram)
    if abs(u[0] * v[1] - u[1] * v[0]) <= 0:
        raise ValueError("piece_parallelogram: degenerate (u x v = 0)")
    local = shapely.transform(piece_polygon, lambda c: to_local((o, u, v), c))
    local = shapely.make_valid(local)
    return cell_fractions(local, composite_rule(q, subdiv)[2])
