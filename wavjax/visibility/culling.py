"""Orientation and shaft culling: which occluders can lie between two patches.

A segment from a point of the emitter to a point of the receiver lies inside
the convex hull of the two polygons (the shaft). A triangle entirely on or
outside one face plane of that hull cannot block any such segment, and a pair
with no candidate occluder needs no visibility query at all.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, QhullError

__all__ = ["faces_each_other", "faces_point", "shaft_candidates", "boxes_overlap"]


def faces_each_other(verts_a: np.ndarray, n_a: np.ndarray, verts_b: np.ndarray, n_b: np.ndarray, tol: float) -> bool:
    """Whether some part of b is in front of a and some part of a in front of b (one-sided surfaces)."""
    ca = verts_a.mean(axis=0)
    cb = verts_b.mean(axis=0)
    return bool(np.max((verts_b - ca) @ n_a) > tol and np.max((verts_a - cb) @ n_b) > tol)


def faces_point(verts: np.ndarray, n: np.ndarray, p: np.ndarray, tol: float) -> bool:
    return bool((p - verts.mean(axis=0)) @ n > tol)


def shaft_candidates(verts_a: np.ndarray, verts_b: np.ndarray, tris: np.ndarray, tri_ids: np.ndarray) -> np.ndarray:
    """Indices (into tri_ids) of the triangles that may block segments between polygons a and b.

    verts_a, verts_b: f[n,3] (or a single point for a point light); tris f[T,3,3].
    """
    if len(tris) == 0:
        return np.zeros(0, np.int64)
    pts = np.concatenate([np.atleast_2d(verts_a), np.atleast_2d(verts_b)])
    scale = float(np.max(np.ptp(pts, axis=0))) + 1e-300
    tol = 1e-7 * scale
    lo, hi = pts.min(axis=0) - tol, pts.max(axis=0) + tol
    # elementwise over the three vertices, not a reduction over the middle axis (this runs once per pair:
    # 5,000 pairs of the Cabin's receivers per surface shooter, hundreds of triangles each)
    tlo = np.minimum(np.minimum(tris[:, 0], tris[:, 1]), tris[:, 2])
    thi = np.maximum(np.maximum(tris[:, 0], tris[:, 1]), tris[:, 2])
    keep = np.all((thi >= lo) & (tlo <= hi), axis=1)
    idx = np.nonzero(keep)[0]
    if len(idx) == 0:
        return tri_ids[idx]
    try:
        hull = ConvexHull(pts)
    except (QhullError, ValueError):
        return tri_ids[idx]  # flat shaft: keep the box test only (conservative)
    normals, offsets = hull.equations[:, :3], hull.equations[:, 3]
    t = tris[idx]
    # signed distance of every vertex to every face plane (outside > 0), one matrix product: f[T, 3, faces]
    d = (t.reshape(-1, 3) @ normals.T + offsets).reshape(len(idx), 3, len(offsets))
    dmin = np.minimum(np.minimum(d[:, 0], d[:, 1]), d[:, 2])
    on_or_out = dmin >= -tol  # f[T, faces]: the whole triangle on or outside that face's plane
    # a triangle lying in the receiver's plane on the receiver and facing it (the underside of a plate lying
    # on the floor, gap 0) touches every segment's receiver end: a contact occluder, kept (the ray test counts
    # hits down to t = 0). One facing the receiver's way is a coincident surface, not an occluder (window
    # muntins crossing in one plane; a decal): the exact shadow (reference.exact, the exact backend, the DM
    # shadow regions) lets a segment touching a polygon's plane at its end through, and kept, each such
    # surface darkened the other over their overlap (the Cabin's 1 cm window-frame strips: 17-23 % of the
    # testing points of their root links blocked against wholly lit)
    vb = np.atleast_2d(verts_b)
    if len(vb) >= 3:
        rec_face = np.all(np.abs(vb @ normals.T + offsets[None]) <= tol, axis=0)  # hull faces in b's plane
        if rec_face.any():
            dr = d[:, :, rec_face]
            dmax = np.maximum(np.maximum(dr[:, 0], dr[:, 1]), dr[:, 2])
            touch = np.nonzero(np.any((dmax <= tol) & (dmin[:, rec_face] >= -tol), axis=1))[0]  # in b's plane
            if len(touch):
                touch = touch[_tri_normals(t[touch]) @ _newell_normal(vb) < 0]  # front looking at b's front
            if len(touch):
                on_or_out[touch[_overlaps_in_plane(t[touch], vb)]] &= ~rec_face[None]
    outside = np.any(on_or_out, axis=1)
    return tri_ids[idx[~outside]]


def _tri_normals(tris: np.ndarray) -> np.ndarray:
    """Front normals (not unit) of triangles f[T,3,3], counter-clockwise seen from the front: f[T,3]."""
    return np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])


def _newell_normal(poly: np.ndarray) -> np.ndarray:
    """Front normal (not unit) of a planar polygon f[V,3] by Newell's formula (convex or not)."""
    return 0.5 * np.sum(np.cross(poly, np.roll(poly, -1, axis=0)), axis=0)


def _overlaps_in_plane(tris: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Whether each triangle f[T,3,3] lying in the plane of the polygon poly f[V,3] overlaps it (positive
    area, not just an edge): b[T]."""
    import shapely

    o = poly[0]
    u = poly[1] - o
    u = u / np.linalg.norm(u)
    n = np.cross(u, poly[2] - o)
    for j in range(3, len(poly) + 1):  # a polygon whose first three vertices are collinear
        if np.linalg.norm(n) > 0:
            break
        n = np.cross(u, poly[j % len(poly)] - o)
    v = np.cross(n / np.linalg.norm(n), u)
    flat = lambda p: np.stack([(p - o) @ u, (p - o) @ v], axis=-1)  # noqa: E731
    base = shapely.Polygon(flat(poly)).buffer(0)
    tri = shapely.polygons(flat(tris))
    return shapely.area(shapely.intersection(tri, base)) > 1e-9 * max(base.area, 1e-300)


def boxes_overlap(lo: np.ndarray, hi: np.ndarray, tlo: np.ndarray, thi: np.ndarray) -> np.ndarray:
    """Box overlap of L query boxes with T boxes: b[L, T]."""
    return np.all((thi[None] >= lo[:, None]) & (tlo[None] <= hi[:, None]), axis=-1)
