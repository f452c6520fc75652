"""Parallelograms, enclosing parallelograms, planes and projections (numpy, no jit).

A parallelogram is (origin o, edge u, edge v): x(s, t) = o + s u + t v with
(s, t) in [0, 1]^2; its front normal is u x v / |u x v|.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry

__all__ = [
    "Parallelogram",
    "enclosing_parallelogram_2d",
    "strips_parallelogram",
    "surface_parallelogram",
    "to_st",
    "from_st",
    "ring_corners",
    "edge_connected_groups",
    "cluster_points",
    "segments_hit",
    "PlanarPolygon",
    "newell_normal",
    "plane_frame",
    "clean_polygonal",
    "to_local",
    "triangulate_polygon_2d",
]


@dataclass(frozen=True)
class Parallelogram:
    origin: np.ndarray  # f[3]
    u: np.ndarray  # f[3]
    v: np.ndarray  # f[3]

    @property
    def normal(self) -> np.ndarray:
        n = np.cross(self.u, self.v)
        return n / np.linalg.norm(n)

    @property
    def area(self) -> float:
        return float(np.linalg.norm(np.cross(self.u, self.v)))

    @property
    def corners(self) -> np.ndarray:
        o, u, v = self.origin, self.u, self.v
        return np.stack([o, o + u, o + u + v, o + v])

    def point(self, s, t) -> np.ndarray:
        s = np.asarray(s)[..., None]
        t = np.asarray(t)[..., None]
        return self.origin + s * self.u + t * self.v

    def sub(self, s0: float, s1: float, t0: float, t1: float) -> Parallelogram:
        """The sub-parallelogram [s0, s1] x [t0, t1]."""
        return Parallelogram(self.origin + s0 * self.u + t0 * self.v, (s1 - s0) * self.u, (t1 - t0) * self.v)


def enclosing_parallelogram_2d(
    points: np.ndarray, least_sheared: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Smallest-area parallelogram enclosing 2D points: (origin, u, v) with u x v > 0.

    Both side pairs of a minimal enclosing parallelogram can be taken flush with
    edges of the convex hull (Schwarz et al. 1995), so trying all pairs of hull
    edge directions, O(v^2), is exact. ``least_sheared``: among minimal ones (a
    triangle has three), the one whose corner angle is closest to 90 degrees;
    for a triangle its sides run along the legs of the largest angle, so the
    part outside the triangle lies beyond the longest edge (a split quad's
    diagonal, where the coplanar sibling is), not beyond an edge that meets
    another wall.
    """
    pts = np.asarray(points, dtype=np.float64)
    hull = shapely.convex_hull(shapely.MultiPoint(pts))
    if hull.geom_type != "Polygon":
        raise ValueError("enclosing_parallelogram_2d: points are collinear (no area)")
    ring = np.asarray(hull.exterior.coords)[:-1]
    edges = np.roll(ring, -1, axis=0) - ring
    dirs = edges / np.linalg.norm(edges, axis=1, keepdims=True)
    normals = np.stack([-dirs[:, 1], dirs[:, 0]], axis=1)
    # every pair's area w_i w_j / |n_i x n_j| from each direction's extent (computed once per direction, not
    # per pair); the pairs then visited in order, as one loop over scalars (the first smallest wins)
    proj = np.stack([ring @ n for n in normals])  # [E, V]: the same products as ``pts @ n1`` per pair
    lo, hi = proj.min(axis=1), proj.max(axis=1)
    width = hi - lo
    iu, ju = np.triu_indices(len(normals), k=1)
    sins = np.abs(normals[iu, 0] * normals[ju, 1] - normals[iu, 1] * normals[ju, 0])
    with np.errstate(divide="ignore", invalid="ignore"):
        areas = np.where(sins < 1e-12, np.inf, width[iu] * width[ju] / sins)
    best_a, best_k = np.inf, -1
    for k, area in enumerate(areas.tolist()):
        if area < best_a - 1e-12 * max(1.0, abs(area)):
            best_a, best_k = area, k
        elif least_sheared and area <= best_a + 1e-9 * max(1.0, abs(area)):
            if sins[k] > sins[best_k] + 1e-12:
                best_a, best_k = min(area, best_a), k
    i, j = int(iu[best_k]), int(ju[best_k])
    best = (best_a, (normals[i], normals[j], (lo[i], hi[i], lo[j], hi[j])))
    n1, n2, (a0, a1, b0, b1) = best[1]
    return strips_parallelogram(n1, n2, (a0, a1), (b0, b1))


def strips_parallelogram(n1, n2, a, b) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The parallelogram where two strips cross, a[0] <= n1.x <= a[1] and b[0] <= n2.x <= b[1] (unit normals
    n1, n2 f[2], not parallel): (origin, u, v) with u x v > 0, its corner where n1.x = a[0] and n2.x = b[0],
    its sides along the strips."""
    m = np.stack([n1, n2])
    origin = np.linalg.solve(m, [a[0], b[0]])
    u = np.linalg.solve(m, [a[1], b[0]]) - origin
    v = np.linalg.solve(m, [a[0], b[1]]) - origin
    if u[0] * v[1] - u[1] * v[0] < 0:
        u, v = v, u
    return origin, u, v


def _is_parallelogram(verts: np.ndarray, rtol: float = 1e-9) -> bool:
    if len(verts) != 4:
        return False
    scale = np.max(np.abs(verts - verts.mean(axis=0))) + 1e-300
    return bool(np.max(np.abs(verts[0] + verts[2] - verts[1] - verts[3])) <= rtol * scale)


def surface_parallelogram(surface) -> tuple[Parallelogram, bool]:
    """Enclosing parallelogram of a Surface, and whether it is exactly the surface.

    A parallelogram input keeps its own vertex order (o = v0, u = v1 - v0,
    v = v3 - v0). Anything else lives on its smallest enclosing parallelogram,
    oriented with the surface's front normal [HCA00].
    """
    verts = surface.vertices
    if _is_parallelogram(verts):
        return Parallelogram(verts[0].copy(), verts[1] - verts[0], verts[3] - verts[0]), True
    centre, e1, e2 = surface.frame
    o2, u2, v2 = enclosing_parallelogram_2d(surface.polygon2d, least_sheared=True)
    lift = lambda p: p[0] * e1 + p[1] * e2  # noqa: E731
    return Parallelogram(centre + lift(o2), lift(u2), lift(v2)), False


def to_st(par: Parallelogram, points: np.ndarray) -> np.ndarray:
    """(s, t) coordinates of 3D points (projected onto the parallelogram's plane): f[N, 2]."""
    d = np.asarray(points, dtype=np.float64) - par.origin
    g = np.array([[par.u @ par.u, par.u @ par.v], [par.u @ par.v, par.v @ par.v]])
    rhs = np.stack([d @ par.u, d @ par.v], axis=-1)
    return np.linalg.solve(g, rhs.T).T


def from_st(par: Parallelogram, st: np.ndarray) -> np.ndarray:
    st = np.asarray(st, dtype=np.float64)
    return par.point(st[..., 0], st[..., 1])


def _cross2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def ring_corners(pts2: np.ndarray, rtol: float = 1e-12) -> np.ndarray:
    """Indices of the corners of a polygon ring f[k, 2] (no closing repeat): i[m].

    Repeated vertices, collinear vertices and spikes (a vertex whose edges fold back onto each other)
    are not corners: each is dropped, repeatedly, while the triangle it makes with its neighbours has
    an area below ``rtol`` times the squared size of the ring. Fewer than 3 corners means zero area.
    """
    pts = np.asarray(pts2, dtype=np.float64)
    keep = list(range(len(pts)))
    if len(pts) == 0:
        return np.zeros(0, np.int64)
    size2 = float(np.max(np.ptp(pts, axis=0)) ** 2)
    tol = rtol * max(size2, np.finfo(float).tiny)
    changed = True
    while changed and len(keep) >= 3:
        changed = False
        for j in range(len(keep)):
            a, b, c = pts[keep[j - 1]], pts[keep[j]], pts[keep[(j + 1) % len(keep)]]
            if abs(_cross2(b - a, c - b)) <= tol:
                del keep[j]
                changed = True
                break
    return np.asarray(keep if len(keep) >= 3 else [], dtype=np.int64)


def _crosses(a, c, p, q) -> bool:
    """Whether segments a-c and p-q cross at a point inside both (touching at an end does not count)."""
    d1, d2 = _cross2(c - a, p - a), _cross2(c - a, q - a)
    d3, d4 = _cross2(q - p, a - p), _cross2(q - p, c - p)
    return bool(d1 * d2 < 0 and d3 * d4 < 0)


def _ear_clip(pts: np.ndarray, sign: float, tol: float) -> list[list[int]]:
    """Ear clipping of a (weakly) simple ring with orientation ``sign``: triangles as local indices.

    The fallback where GEOS refuses a ring (outlines that touch themselves). Corners that become
    degenerate while clipping (|turn| <= tol: repeats, spikes) are dropped without a triangle. An ear
    is a convex corner whose triangle holds no other vertex strictly inside (copies of its own corners
    do not count) and whose diagonal crosses no edge."""
    idx = list(range(len(pts)))
    tris = []
    while len(idx) > 3:
        n = len(idx)
        turns = [sign * _cross2(pts[idx[j]] - pts[idx[j - 1]], pts[idx[(j + 1) % n]] - pts[idx[j]]) for j in range(n)]
        flat = [j for j in range(n) if abs(turns[j]) <= tol]
        if flat:
            del idx[flat[0]]
            continue
        best = None
        for j in range(n):
            if turns[j] <= 0:
                continue
            ia, ib, ic = idx[j - 1], idx[j], idx[(j + 1) % n]
            a, b, c = pts[ia], pts[ib], pts[ic]
            q = pts[[k for k in idx if k not in (ia, ib, ic)]]
            same = np.all(np.abs(q[:, None, :] - np.stack([a, b, c])[None]) <= 1e-15, axis=2).any(axis=1)
            inside = (sign * _cross2(b - a, q - a) > 0) & (sign * _cross2(c - b, q - b) > 0)
            inside &= (sign * _cross2(a - c, q - c) > 0) & ~same
            if inside.any():
                continue
            if any(_crosses(a, c, pts[idx[m]], pts[idx[(m + 1) % n]]) for m in range(n)):
                continue
            best = j
            break
        if best is None:  # no ear found (rounding): cut the most convex corner
            best = int(np.argmax(turns))
        tris.append([idx[best - 1], idx[best], idx[(best + 1) % n]])
        del idx[best]
    if len(idx) == 3 and abs(_cross2(pts[idx[1]] - pts[idx[0]], pts[idx[2]] - pts[idx[1]])) > tol:
        tris.append(idx)
    return tris


def triangulate_polygon_2d(pts2: np.ndarray, rtol: float = 1e-12) -> np.ndarray:
    """Triangles covering a polygon ring f[k, 2] (no closing repeat): vertex indices i[m, 3] into pts2.

    Triangles have the ring's orientation (counter-clockwise for a counter-clockwise ring) and use only
    its vertices. Repeated, collinear and spike vertices are skipped first (``ring_corners``); convex
    rings are fanned, others go to shapely's constrained Delaunay triangulation, and rings GEOS refuses
    (outlines that touch themselves) are ear-clipped. A ring of zero area gives no triangles.
    """
    pts = np.asarray(pts2, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or not np.isfinite(pts).all():
        raise ValueError(f"triangulate_polygon_2d: expected finite points f[k, 2], got shape {pts.shape}")
    keep = ring_corners(pts, rtol)
    if len(keep) < 3:
        return np.zeros((0, 3), np.int64)
    sub = pts[keep]
    nxt = np.roll(sub, -1, axis=0)
    sign = 1.0 if np.sum(_cross2(sub, nxt)) > 0 else -1.0
    e = nxt - sub
    turn = sign * _cross2(e, np.roll(e, -1, axis=0))
    if np.all(turn >= 0):
        local = [[0, i, i + 1] for i in range(1, len(sub) - 1)]
    else:
        local = None
        poly = shapely.Polygon(sub)
        if poly.is_valid:
            try:
                local = []
                for tri in shapely.get_parts(shapely.constrained_delaunay_triangles(poly)):
                    c = np.asarray(tri.exterior.coords)[:3]
                    local.append([int(np.argmin(np.sum((sub - p) ** 2, axis=1))) for p in c])
            except shapely.errors.GEOSException:
                local = None
        if local is None:
            size2 = float(np.max(np.ptp(sub, axis=0)) ** 2)
            local = _ear_clip(sub, sign, rtol * size2)
    out = keep[np.asarray(local, dtype=np.int64).reshape(-1, 3)]
    a, b, c = pts[out[:, 0]], pts[out[:, 1]], pts[out[:, 2]]
    flip = sign * _cross2(b - a, c - a) < 0
    out[flip] = out[flip][:, ::-1]
    return out


def edge_connected_groups(polygons: list[np.ndarray], tol: float) -> np.ndarray:
    """Label polygons f[k_i, 3] by connected component, two polygons being joined when they share an edge
    (both end points equal within tol): i[n]. The faces of one box get one label."""
    seen: dict = {}
    pairs = []
    for j, poly in enumerate(polygons):
        q = [tuple(np.round(np.asarray(p) / tol).astype(np.int64)) for p in poly]
        for a, b in zip(q, q[1:] + q[:1], strict=True):
            if a != b:
                pairs.append((j, seen.setdefault(frozenset((a, b)), j)))
    n = len(polygons)
    ij = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    graph = coo_matrix((np.ones(len(ij)), (ij[:, 0], ij[:, 1])), shape=(n, n))
    return connected_components(graph, directed=False)[1].astype(np.int64)


def triangulate_surface(surface) -> np.ndarray:
    """The surface's polygon as 3D triangles f[m, 3, 3] (for ray casting and display)."""
    idx = triangulate_polygon_2d(surface.polygon2d)
    return surface.vertices[idx]


def cluster_points(points: np.ndarray, rtol: float) -> np.ndarray:
    """Label points that coincide within rtol * (extent of all points): i[N], the smallest index of each cluster."""
    from scipy.spatial import cKDTree

    if len(points) == 0:
        return np.zeros(0, int)
    tol = rtol * max(np.ptp(points, axis=0).max(), 1e-300)
    pairs = cKDTree(points).query_pairs(tol, output_type="ndarray")
    labels = np.arange(len(points))
    # Propagate the smallest index through the pairs until stable (clusters are small: a few rounds).
    while True:
        new = labels.copy()
        np.minimum.at(new, pairs[:, 0], labels[pairs[:, 1]])
        np.minimum.at(new, pairs[:, 1], labels[pairs[:, 0]])
        new = new[new]
        if np.array_equal(new, labels):
            break
        labels = new
    return labels


# Pieces below this fraction of the domain area are noise (zero-area leftovers of overlays).
CLEAN_AREA_RTOL = 1e-12


def clean_polygonal(geom: BaseGeometry | None, ref_area: float = 1.0) -> BaseGeometry:
    """A valid (Multi)Polygon made of the polygonal parts of geom with area > CLEAN_AREA_RTOL * ref_area.

    Returns an empty Polygon when nothing is left. Lines and points (zero-area
    leftovers of overlays) are dropped.
    """
    if geom is None or geom.is_empty:
        return Polygon()
    if geom.geom_type == "Polygon" and geom.is_valid:  # the common case, as the general path would return it
        return geom if geom.area > CLEAN_AREA_RTOL * ref_area else Polygon()
    geom = shapely.make_valid(geom)
    parts = [p for p in shapely.get_parts(geom) if p.geom_type in ("Polygon", "MultiPolygon")]
    polys = []
    for p in parts:
        polys.extend(shapely.get_parts(p))
    polys = [p for p in polys if p.area > CLEAN_AREA_RTOL * ref_area]
    if not polys:
        return Polygon()
    out = shapely.union_all(polys) if len(polys) > 1 else polys[0]
    if not out.is_valid:
        out = shapely.make_valid(out)
        return clean_polygonal(out, ref_area) if out.geom_type == "GeometryCollection" else out
    return out


def to_local(par: tuple[np.ndarray, np.ndarray, np.ndarray], st: np.ndarray) -> np.ndarray:
    """Local (a, b) coordinates of (s, t) points in parallelogram par: f[..., 2]."""
    o, u, v = (np.asarray(a, dtype=np.float64) for a in par)
    m = np.stack([u, v], axis=1)
    return np.linalg.solve(m, (np.asarray(st, dtype=np.float64) - o).reshape(-1, 2).T).T.reshape(np.shape(st))


# --------------------------------------------------------------------------- planar polygons

# Relative tolerances of polygon validation (relative to the polygon's diameter).
PLANARITY_RTOL = 1e-6
MIN_AREA_RTOL = 1e-10


def newell_normal(vertices: np.ndarray) -> np.ndarray:
    """Unnormalised polygon normal (length = 2 * area) by Newell's method.

    vertices: f[n, 3]; counter-clockwise seen from the front gives the front normal.
    """
    v = vertices - vertices.mean(axis=0)
    w = np.roll(v, -1, axis=0)
    return np.cross(v, w).sum(axis=0)


def plane_frame(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (e1, e2) with e1 x e2 = normal (unit)."""
    n = normal / np.linalg.norm(normal)
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(helper, n)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    return e1, e2


@dataclass(frozen=True)
class PlanarPolygon:
    """A validated simple planar polygon: its plane, an in-plane frame and its 2D ring (CCW seen from the front).

    Build with ``PlanarPolygon.of``; the checks (finite f[k >= 3, 3] is the caller's) raise ``error`` naming ``who``.
    """

    vertices: np.ndarray  # f[k, 3]
    normal: np.ndarray  # f[3], unit front normal (right-hand rule on the vertex order)
    area: float
    centre: np.ndarray  # f[3], mean of the vertices (a point of the plane)
    e1: np.ndarray  # f[3], in-plane unit vectors with e1 x e2 = normal
    e2: np.ndarray
    ring: np.ndarray  # f[k, 2], vertices in (e1, e2) coordinates about the centre
    diameter: float  # largest distance between two vertices

    @classmethod
    def of(cls, vertices: np.ndarray, who: str, error: type[ValueError] = ValueError) -> PlanarPolygon:
        verts = np.asarray(vertices, dtype=np.float64)
        diameter = float(np.max(np.linalg.norm(verts[:, None] - verts[None], axis=-1)))
        if diameter == 0.0:
            raise error(f"{who}: polygon has zero area (all vertices coincide)")
        nn = newell_normal(verts)
        area = 0.5 * float(np.linalg.norm(nn))
        if area <= MIN_AREA_RTOL * diameter**2:
            raise error(f"{who}: polygon has zero area, or a tiny area ({area:.3g} for diameter {diameter:.3g})")
        normal = nn / np.linalg.norm(nn)
        centre = verts.mean(axis=0)
        off_plane = float(np.max(np.abs((verts - centre) @ normal)))
        if off_plane > PLANARITY_RTOL * diameter:
            raise error(
                f"{who}: polygon is not planar (a vertex lies {off_plane:.3g} off its plane, "
                f"tolerance {PLANARITY_RTOL:g} x diameter {diameter:.3g})"
            )
        e1, e2 = plane_frame(normal)
        ring = np.stack([(verts - centre) @ e1, (verts - centre) @ e2], axis=1)
        if not shapely.LinearRing(ring).is_simple:
            raise error(f"{who}: polygon is self-intersecting")
        return cls(verts, normal, area, centre, e1, e2, ring, diameter)

    def lift(self, uv: np.ndarray) -> np.ndarray:
        """f[j, 2] plane coordinates -> f[j, 3] points."""
        return self.centre + uv[:, :1] * self.e1 + uv[:, 1:2] * self.e2


def segments_hit(
    points: np.ndarray,
    targets: np.ndarray,
    occ: np.ndarray,
    eps: float,
    chunk: int = 1 << 20,
    t_lo: float | None = None,
) -> np.ndarray:
    """Exact any-hit test of segments points[i] -> targets[i] against triangles (Moller-Trumbore, numpy float64): b[N].

    Hits with segment parameter t in (t_lo, 1 - eps) count (t_lo = eps unless given); triangles are
    two-sided. The JAX twin is ``wavjax.visibility.ray.segments_blocked``.
    """
    out = np.zeros(len(points), dtype=bool)
    if len(points) == 0 or len(occ) == 0:
        return out
    a, e1, e2 = occ[:, 0], occ[:, 1] - occ[:, 0], occ[:, 2] - occ[:, 0]
    step = max(1, chunk // len(occ))
    for s in range(0, len(points), step):
        o = points[s : s + step, None, :]
        dvec = targets[s : s + step, None, :] - o
        pvec = np.cross(dvec, e2)
        det = np.einsum("ntk,tk->nt", pvec, e1)
        ok = np.abs(det) > 1e-300
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        tvec = o - a
        uu = np.einsum("ntk,ntk->nt", tvec, pvec) * inv
        qvec = np.cross(tvec, e1)
        vv = np.einsum("ntk,ntk->nt", dvec, qvec) * inv
        tt = np.einsum("ntk,tk->nt", qvec, e2) * inv
        hit = ok & (uu >= 0) & (vv >= 0) & (uu + vv <= 1) & (tt > (eps if t_lo is None else t_lo)) & (tt < 1 - eps)
        out[s : s + step] = hit.any(axis=1)
    return out
