"""Orientation and shaft culling: which occluders can lie between two patches.

A segment from a point of the emitter to a point of the receiver lies inside
the convex hull of the two polygons (the shaft). A triangle entirely on or
outside one face plane of that hull cannot block any such segment, and a pair
with no candidate occluder needs no visibility query at all.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, QhullError

__all__ = [
    "faces_each_other",
    "faces_point",
    "shaft_candidates",
    "shaft_candidates_many",
    "ShaftBatch",
    "boxes_overlap",
    "boxes_overlap_rows",
]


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

    o, u, v, base = _plane_frame(poly)
    flat = lambda p: np.stack([(p - o) @ u, (p - o) @ v], axis=-1)  # noqa: E731
    tri = shapely.polygons(flat(tris))
    return shapely.area(shapely.intersection(tri, base)) > 1e-9 * max(base.area, 1e-300)


def _overlaps_in_plane_many(tris: np.ndarray, verts: np.ndarray, nverts: np.ndarray, which: np.ndarray) -> np.ndarray:
    """``_overlaps_in_plane`` of triangle i (f[T,3,3]) with polygon which[i] (verts f[S,V,3] padded, nverts
    i[S]), many polygons at once: b[T] (each polygon's frame and GEOS polygon made once)."""
    import shapely

    u_of, inv = np.unique(np.asarray(which, np.int64), return_inverse=True)
    frames = [_plane_frame(verts[j, : nverts[j]]) for j in u_of.tolist()]  # a loop over distinct polygons
    o, u, v = (np.stack([f[k] for f in frames])[inv] for k in range(3))
    base = np.array([f[3] for f in frames], dtype=object)
    d = tris - o[:, None, :]
    flat = np.stack([np.matmul(d, u[:, :, None])[..., 0], np.matmul(d, v[:, :, None])[..., 0]], axis=-1)
    tri = shapely.polygons(flat)
    area = shapely.area(base)
    return shapely.area(shapely.intersection(tri, base[inv])) > 1e-9 * np.maximum(area, 1e-300)[inv]


def _plane_frame(poly: np.ndarray):
    """Origin, in-plane unit axes u, v (f[3] each) of a planar polygon f[V,3] and its GEOS polygon in them."""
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
    return o, u, v, shapely.Polygon(np.stack([(poly - o) @ u, (poly - o) @ v], axis=-1)).buffer(0)


def boxes_overlap(lo: np.ndarray, hi: np.ndarray, tlo: np.ndarray, thi: np.ndarray) -> np.ndarray:
    """Box overlap of L query boxes with T boxes: b[L, T]."""
    return np.all((thi[None] >= lo[:, None]) & (tlo[None] <= hi[:, None]), axis=-1)


def boxes_overlap_rows(lo: np.ndarray, hi: np.ndarray, tlo: np.ndarray, thi: np.ndarray) -> np.ndarray:
    """``boxes_overlap`` of row i against row i only (N box pairs, f[N, 3] each): b[N]."""
    return np.all((thi >= lo) & (tlo <= hi), axis=-1)


# -- many pairs at once -----------------------------------------------------------------------------------------
# The hull of two planar convex polygons A and B: every face contains an edge of one polygon and a vertex of the
# other, or is one polygon's own plane (a face meeting A and B in a vertex each would be a segment). So the faces
# are found among those candidate planes, each kept iff every vertex of the pair lies on one side of it (a
# supporting plane through three non-collinear points of the set is a face plane). Triples that are nearly
# collinear give a plane of uncertain direction, and shafts that are nearly flat are where Qhull itself
# decides (it fails on a flat one, and the box test is all): those pairs go to ``shaft_candidates``.
_FLAT = 1e-6  # a shaft thinner than this (relative to its extent) goes to the per-pair path
_SIN_SKIP = 1e-12  # a triple this collinear (sine of its angle) has no plane (padding, shared corner lines)
_SIN_SURE = 1e-5  # between the two: an uncertain plane, the pair goes to the per-pair path
_SIDE = 1e-10  # a vertex this far (relative) on the wrong side still counts as on the plane's side


class ShaftBatch:
    """``shaft_candidates`` of many polygon pairs in array operations, the same candidates pair by pair.

    verts f[S, V, 3]: the polygons' vertices, padded by repeating the last one; nverts i[S]; tris f[T, 3, 3] with
    tri_owner i[T]: the triangles owned by a pair's two polygons are not its candidates (the solver's
    ``exclude``). What depends on the scene only (normals, convexity, the sorted triangles) is made once here;
    ``candidates(a, b)`` does the pairs.

    The triangles are kept in groups (classes of extent along the scene's longest axis x ``cells`` x ``cells``
    cells of the two others), each sorted along that axis and cut into blocks of ``block`` triangles with their
    boxes. A pair meets each group whose box meets its own in one sorted range; the range's blocks whose box
    misses the pair's box, or lies outside one of the pair's shaft planes by more than a rounding margin, are
    dropped whole (each of their triangles would have been dropped by the per-triangle test), and only the
    triangles of the remaining blocks get the box and plane tests. The result does not depend on ``cells``,
    ``block`` or ``max_entries``.
    """

    def __init__(self, verts: np.ndarray, nverts: np.ndarray, tris: np.ndarray, tri_owner: np.ndarray,
                 max_entries: int = 1 << 19, cells: int = 8, block: int = 8):  # fmt: skip
        self.verts = verts = np.asarray(verts, float)
        self.nverts = nverts = np.asarray(nverts, np.int64)
        if verts.ndim != 3 or verts.shape[-1] != 3 or len(nverts) != len(verts):
            raise ValueError("ShaftBatch: verts must be f[S, V, 3] and nverts i[S]")
        if np.any(nverts < 3) or np.any(nverts > verts.shape[1]):
            raise ValueError("ShaftBatch: polygons need 3 <= nverts <= verts.shape[1]")
        self.tris = tris = np.asarray(tris, float).reshape(-1, 3, 3)
        self.tri_owner = np.asarray(tri_owner, np.int64)
        if len(self.tri_owner) != len(tris):
            raise ValueError("ShaftBatch: tri_owner must give one owner per triangle")
        self.max_entries = int(max_entries)
        self.tri_lo = np.minimum(np.minimum(tris[:, 0], tris[:, 1]), tris[:, 2])
        self.tri_hi = np.maximum(np.maximum(tris[:, 0], tris[:, 1]), tris[:, 2])
        self.tri_n = _tri_normals(tris)
        self.newell = np.stack([_newell_normal(verts[s, : nverts[s]]) for s in range(len(verts))])
        self.convex = _convex(verts, nverts, self.newell)
        # triangles sorted along the longest axis in groups: classes of their extent along it (a floor's long
        # triangles would widen every pair's sorted range to the room), each split into cells of the two other axes
        # (by where the triangles start along them). A pair meets a group's triangles in one sorted range, and only
        # groups whose box meets the pair's box at all: a superset of the box test, which is then done exactly
        self.cells = int(cells)
        if self.cells < 1:
            raise ValueError(f"ShaftBatch: cells must be >= 1, got {cells}")
        g_order, g_ls, g_off, g_reach, g_lo, g_hi = [], [], [0], [], [], []
        if len(tris):
            self.ax = ax = int(np.argmax(np.ptp(self.tri_lo, axis=0)))
            ext = self.tri_hi[:, ax] - self.tri_lo[:, ax]
            cls = np.searchsorted(np.unique(np.quantile(ext, [0.5, 0.9, 0.99])), ext, side="left")
            others = [k for k in range(3) if k != ax]
            for c in np.unique(cls):
                mine = np.nonzero(cls == c)[0]
                cell = np.zeros(len(mine), np.int64)
                for k in others:  # cells of equal triangle counts along each other axis (by the triangles' lo)
                    x = self.tri_lo[mine, k]
                    edges = np.unique(np.quantile(x, np.arange(1, self.cells) / self.cells)) if self.cells > 1 else []
                    cell = cell * self.cells + np.searchsorted(edges, x, side="right")
                for j in np.unique(cell):
                    m = mine[cell == j]
                    o = m[np.argsort(self.tri_lo[m, ax], kind="stable")]
                    g_order.append(o)
                    g_ls.append(self.tri_lo[o, ax])
                    g_off.append(g_off[-1] + len(o))
                    g_reach.append(float(ext[o].max()))
                    g_lo.append(self.tri_lo[o].min(axis=0))
                    g_hi.append(self.tri_hi[o].max(axis=0))
        self.g_order = np.concatenate(g_order) if g_order else np.zeros(0, np.int64)
        self.g_ls, self.g_off, self.g_reach = g_ls, np.array(g_off[:-1], np.int64), g_reach
        self.g_lo = np.array(g_lo).reshape(-1, 3)
        self.g_hi = np.array(g_hi).reshape(-1, 3)
        # blocks of `block` consecutive triangles of each group's sorted order, with their boxes: a pair's range
        # is cut into blocks, and a block whose box lies outside one of the pair's shaft planes (with a margin
        # for rounding, so that every triangle in it would be found outside that plane) is dropped whole
        self.block = int(block)
        if self.block < 1:
            raise ValueError(f"ShaftBatch: block must be >= 1, got {block}")
        n_g = np.diff(np.append(self.g_off, len(self.g_order)))
        nb_g = -(-n_g // self.block)
        self.g_blk = np.cumsum(nb_g) - nb_g  # the group's first block
        b_start = np.repeat(self.g_off, nb_g) + self.block * (np.arange(nb_g.sum()) - np.repeat(self.g_blk, nb_g))
        b_end = np.minimum(b_start + self.block, np.repeat(self.g_off + n_g, nb_g))
        self.b_start, self.b_end = b_start, b_end
        lo_s, hi_s = self.tri_lo[self.g_order], self.tri_hi[self.g_order]
        self.b_lo = np.minimum.reduceat(lo_s, b_start, axis=0) if len(b_start) else np.zeros((0, 3))
        self.b_hi = np.maximum.reduceat(hi_s, b_start, axis=0) if len(b_start) else np.zeros((0, 3))
        self.b_mid, self.b_half = 0.5 * (self.b_lo + self.b_hi), 0.5 * (self.b_hi - self.b_lo)
        self.coord = float(np.max(np.abs(tris))) if len(tris) else 0.0  # the scene's largest coordinate
        self.blocks_met = 0  # (pair, block) rows whose box met the pair's box, over all candidates calls
        self.blocks_dropped = 0  # ... of which the shaft planes dropped

    def candidates(self, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        """Pairs (a[P], b[P]) of polygon indices, b the receiver: (flat, start, counts, fallbacks); pair p's
        candidates, ascending as ``shaft_candidates`` gives them, are ``flat[start[p]:start[p] + counts[p]]``
        (``candidates.LinkCandidates`` layout); fallbacks: how many pairs went through ``shaft_candidates``
        itself (non-convex polygons, nearly flat shafts, nearly collinear plane triples, tiny receivers)."""
        verts, nverts = self.verts, self.nverts
        a, b = np.asarray(a, np.int64).ravel(), np.asarray(b, np.int64).ravel()
        S, P = len(verts), len(a)
        if len(b) != P or (P and (min(a.min(), b.min()) < 0 or max(a.max(), b.max()) >= S)):
            raise ValueError(f"ShaftBatch.candidates: pair indices out of range 0..{S - 1} or of different lengths")
        counts = np.zeros(P, np.int64)
        if P == 0 or not len(self.tris):
            return np.zeros(0, np.int64), np.zeros(P, np.int64), counts, 0
        # the pairs' boxes, with shaft_candidates' own arithmetic
        pts = np.concatenate([verts[a], verts[b]], axis=1)  # f[P, 2V, 3] (padding repeats a real vertex)
        scale = np.max(pts.max(axis=1) - pts.min(axis=1), axis=1) + 1e-300
        tol = 1e-7 * scale
        lo, hi = pts.min(axis=1) - tol[:, None], pts.max(axis=1) + tol[:, None]
        # each pair's ranges in the groups whose box meets its box: (pair, start in g_order, width) rows, by pair
        rp, rs, rw, rg = [], [], [], []  # rs: start within the group
        for g in range(len(self.g_ls)):  # a loop over the scene's triangle groups (classes x cells^2), not pairs
            m = np.nonzero(np.all((self.g_hi[g] >= lo) & (self.g_lo[g] <= hi), axis=1))[0]
            i0 = np.searchsorted(self.g_ls[g], lo[m, self.ax] - self.g_reach[g], side="left")
            i1 = np.searchsorted(self.g_ls[g], hi[m, self.ax], side="right")
            keep = i1 > i0
            rp.append(m[keep])
            rs.append(i0[keep])
            rw.append(i1[keep] - i0[keep])
            rg.append(np.full(int(keep.sum()), g))
        rp, rs, rw, rg = np.concatenate(rp), np.concatenate(rs), np.concatenate(rw), np.concatenate(rg)
        o = np.argsort(rp, kind="stable")
        rp, rs, rw, rg = rp[o], rs[o], rw[o], rg[o]
        rb = np.searchsorted(rp, np.arange(P + 1))  # pair p's ranges: rows rb[p]:rb[p + 1]
        width = np.bincount(rp, weights=rw, minlength=P).astype(np.int64)
        out_flat, fallbacks, p0 = [], 0, 0
        while p0 < P:  # chunks of pairs with at most max_entries sorted-range entries (one pair at least)
            cum = np.cumsum(width[p0:])
            p1 = p0 + max(1, int(np.searchsorted(cum, self.max_entries, side="right")))
            rows = np.arange(p0, p1)
            q = slice(rb[p0], rb[p1])
            un, ub, per_pair = _pair_planes(verts[a[rows]], verts[b[rows]], pts[rows], scale[rows])
            # the pairs that go through shaft_candidates itself (_many_chunk): a non-convex polygon, or a tiny
            # receiver in a long shaft (the batched test's margins would not hold); no plane drops anything there
            per_pair |= ~self.convex[a[rows]] | ~self.convex[b[rows]]
            per_pair |= np.max(np.ptp(verts[b[rows]], axis=1), axis=1) < 1e-3 * scale[rows]
            planes = (un, ub, per_pair)
            pe, te = self._blocks(rp[q] - p0, rs[q], rw[q], rg[q], rows, planes, verts[b[rows]], tol, lo, hi)
            fallbacks += _many_chunk(
                rows, pe, te, planes, a, b, verts, nverts, pts, scale, tol, lo, hi,
                self.tris, self.tri_lo, self.tri_hi, self.tri_n, self.tri_owner, self.newell, self.convex, out_flat,
                counts,
            )  # fmt: skip
            p0 = p1
        flat = np.concatenate(out_flat) if out_flat else np.zeros(0, np.int64)
        return flat, np.cumsum(counts) - counts, counts, fallbacks

    def _blocks(self, rp, rs, rw, rg, rows, planes, vb, tol, lo, hi) -> tuple[np.ndarray, np.ndarray]:
        """The (pair, triangle) entries of ranges (local pair rp, start rs within group rg, width rw; by pair)
        cut into blocks: blocks whose box misses the pair's box or lies outside one of its shaft planes are
        dropped (exact: every triangle of such a block would be dropped by the tests after it). Pairs done per
        pair, and the planes in b's plane (the contact rule may keep a triangle outside one), drop nothing by
        the planes. Returns (pe ascending, te)."""
        un, ub, per_pair = planes
        B, off = self.block, self.g_off[rg]
        b0 = self.g_blk[rg] + rs // B
        nb = self.g_blk[rg] + (rs + rw - 1) // B - b0 + 1
        bp = np.repeat(rp, nb)
        bk = np.repeat(b0, nb) + np.arange(int(nb.sum())) - np.repeat(np.cumsum(nb) - nb, nb)
        g0 = np.repeat(off + rs, nb)
        start = np.maximum(g0, self.b_start[bk])
        end = np.minimum(np.repeat(off + rs + rw, nb), self.b_end[bk])
        lr, hr = lo[rows], hi[rows]
        keep = np.all((self.b_hi[bk] >= lr[bp]) & (self.b_lo[bk] <= hr[bp]), axis=1)
        # the planes: the box's lowest signed distance (centre minus half extents along |n|), against the
        # tolerance of the test after it plus a rounding margin (coordinates up to `coord`, unit normals)
        rec = np.all(np.abs(np.einsum("pvk,pjk->pvj", vb, un) + ub[:, None, :]) <= tol[rows][:, None, None], axis=1)
        cut = np.where(rec | per_pair[:, None], -np.inf, ub)  # f[p, K]: -inf never drops
        margin = 1e-12 * (4.0 * self.coord + np.abs(np.where(np.isfinite(ub), ub, 0.0)))
        lim = -tol[rows][:, None] + margin  # dropped where the lowest distance >= lim
        i = np.nonzero(keep)[0]
        p = bp[i]
        dist = (
            np.einsum("ek,ejk->ej", self.b_mid[bk[i]], un[p])
            - np.einsum("ek,ejk->ej", self.b_half[bk[i]], np.abs(un[p]))
            + cut[p]
        )
        out = i[np.any(dist >= lim[p], axis=1)]
        keep[out] = False
        self.blocks_met += len(i)
        self.blocks_dropped += len(out)
        start, end, bp = start[keep], end[keep], bp[keep]
        w = end - start
        n = int(w.sum())
        pe = np.repeat(bp, w)
        te = self.g_order[np.repeat(start, w) + np.arange(n) - np.repeat(np.cumsum(w) - w, w)]
        return pe, te


def shaft_candidates_many(verts, nverts, a, b, tris, tri_owner) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """``ShaftBatch(verts, nverts, tris, tri_owner).candidates(a, b)``: one batch, nothing kept."""
    return ShaftBatch(verts, nverts, tris, tri_owner).candidates(a, b)


def _convex(verts: np.ndarray, nverts: np.ndarray, newell: np.ndarray) -> np.ndarray:
    """b[S]: each polygon convex (collinear vertices allowed), by its turns against its Newell normal."""
    e = np.roll(verts, -1, axis=1) - verts  # padded edges: zero, or the closing edge last
    turn = np.einsum("svk,sk->sv", np.cross(e, np.roll(e, -1, axis=1)), newell)  # |e|^2 |N| sin(turn)
    size = np.max(np.linalg.norm(e, axis=-1), axis=1)
    return np.all(turn >= -1e-9 * (size**2 * np.linalg.norm(newell, axis=1))[:, None], axis=1)


def _pair_planes(va: np.ndarray, vb: np.ndarray, pts: np.ndarray, scale: np.ndarray):
    """The face planes of the shafts of pairs (va f[P, V, 3], vb f[P, V, 3]): unit normals f[P, C, 3] and
    offsets f[P, C] pointing out (padding: zero normal, offset -inf), and b[P] the pairs to do per pair."""
    P, V, _ = va.shape
    planes_n, planes_p, sins = [], [], []
    for x in (vb, va):  # the polygons' own planes (Newell) first: they cull the most
        n = 0.5 * np.sum(np.cross(x, np.roll(x, -1, axis=1)), axis=1)
        planes_n.append(n[:, None])
        planes_p.append(x[:, :1])
        sins.append(np.ones((P, 1)))
    for x, y in ((va, vb), (vb, va)):  # edge of x, vertex of y
        e = np.roll(x, -1, axis=1) - x  # f[P, V, 3]
        w = y[:, None, :, :] - x[:, :, None, :]  # f[P, V(edge), V(vertex), 3]
        n = np.cross(e[:, :, None, :], w)
        sins.append(
            np.linalg.norm(n, axis=-1) / (np.linalg.norm(e, axis=-1)[:, :, None] * np.linalg.norm(w, axis=-1) + 1e-300)
        )
        planes_n.append(n.reshape(P, V * V, 3))
        planes_p.append(np.broadcast_to(x[:, :, None, :], (P, V, V, 3)).reshape(P, V * V, 3))
        sins[-1] = sins[-1].reshape(P, V * V)
    n = np.concatenate(planes_n, axis=1)
    p = np.concatenate(planes_p, axis=1)
    sin = np.concatenate(sins, axis=1)
    has = sin > _SIN_SKIP
    unit = n / np.where(has, np.linalg.norm(n, axis=-1), 1.0)[..., None]
    off = -np.einsum("pck,pck->pc", unit, p)
    d = np.einsum("pvk,pck->pcv", pts, unit) + off[..., None]  # f[P, C, 2V]
    eps = _SIDE * scale[:, None]
    below = np.all(d <= eps[..., None], axis=-1)
    above = np.all(d >= -eps[..., None], axis=-1)
    valid = has & (below | above)
    flip = has & above & ~below
    unit = np.where(flip[..., None], -unit, unit)
    off = np.where(flip, -off, off)
    # per pair: nearly flat (a polygon's own plane with every vertex within _FLAT), an uncertain triple
    thick = np.max(np.abs(d[:, :2]), axis=-1).min(axis=1)
    per_pair = (thick <= _FLAT * scale) | ~np.isfinite(thick)  # ... or a polygon with no area (no plane)
    per_pair |= np.any(has & (sin < _SIN_SURE) & valid, axis=1) | ~np.any(valid, axis=1)
    # one plane per face: a valid plane the same as an earlier valid one of its pair (a face through several
    # triples) is dropped
    near = np.matmul(unit, unit.transpose(0, 2, 1)) >= 1 - 1e-12  # a cheap superset of the same normals
    near &= valid[:, :, None] & valid[:, None, :] & np.tri(unit.shape[1], k=-1, dtype=bool)[None]  # c' < c
    p, c, c2 = np.nonzero(near)
    same = np.all(np.abs(unit[p, c] - unit[p, c2]) <= 1e-9, axis=-1) & (
        np.abs(off[p, c] - off[p, c2]) <= 1e-9 * scale[p]
    )
    valid[p[same], c[same]] = False
    unit = np.where(valid[..., None], unit, 0.0)
    off = np.where(valid, off, -np.inf)
    # valid planes first, then cut to the widest pair's count
    o = np.argsort(~valid, axis=1, kind="stable")
    K = max(1, int(valid.sum(axis=1).max()))
    o = o[:, :K]
    return np.take_along_axis(unit, o[..., None], axis=1), np.take_along_axis(off, o, axis=1), per_pair


def _many_chunk(rows, pe, te, planes, a, b, verts, nverts, pts, scale, tol, lo, hi, tris, tri_lo, tri_hi, tri_n,
                tri_owner, newell, convex, out_flat, counts) -> int:  # fmt: skip
    """``ShaftBatch.candidates`` for the pairs ``rows`` with their entries from the blocks kept (pe: local pair,
    ascending, te: triangle) and their shaft planes ``_pair_planes`` (un, ub, per_pair): appends their candidates
    to out_flat, sets counts; returns how many went per pair."""
    ga, gb = a[rows], b[rows]
    keep = np.all((tri_hi[te] >= lo[rows][pe]) & (tri_lo[te] <= hi[rows][pe]), axis=1)
    own = tri_owner[te]
    keep &= (own != ga[pe]) & (own != gb[pe])
    pe, te = pe[keep], te[keep]  # pe ascending (the ranges come by pair), te not yet within a pair
    un, ub, per_pair = planes  # per_pair: the pairs done by shaft_candidates (set by ``ShaftBatch.candidates``)
    t = tris[te]
    tl = tol[rows][pe]
    # entries near b's plane (a generous superset of those the contact rule can keep): every plane at once, the
    # rule of shaft_candidates as it is written
    nb = newell[gb] / np.linalg.norm(newell[gb], axis=1)[:, None]
    cb = np.einsum("pk,pk->p", verts[gb][:, 0], nb)
    nbe, lim = nb[pe], 1e-3 * scale[rows][pe]
    near = np.ones(len(pe), bool)
    for v in range(3):
        near &= np.abs(t[:, v, 0] * nbe[:, 0] + t[:, v, 1] * nbe[:, 1] + t[:, v, 2] * nbe[:, 2] - cb[pe]) <= lim
    inside = np.zeros(len(pe), bool)
    ne = np.nonzero(near)[0]
    if len(ne):
        d = np.matmul(t[ne], un.transpose(0, 2, 1)[pe[ne]]) + ub[pe[ne]][:, None, :]  # f[n, 3, K]
        dmin, dmax = d.min(axis=1), d.max(axis=1)
        on_or_out = dmin >= -tl[ne, None]
        vb = verts[gb]
        rec_face = np.all(
            np.abs(np.einsum("pvk,pjk->pvj", vb, un) + ub[:, None, :]) <= tol[rows][:, None, None], axis=1
        )
        rf = rec_face[pe[ne]]
        touch = np.any(rf & (dmax <= tl[ne, None]) & (dmin >= -tl[ne, None]), axis=1)
        cand = np.nonzero(touch)[0]
        cand = cand[np.einsum("ek,ek->e", tri_n[te[ne[cand]]], newell[gb[pe[ne[cand]]]]) < 0]
        ent = cand[~per_pair[pe[ne[cand]]]]  # the pairs with a triangle lying on b facing it: GEOS, all at once
        if len(ent):
            q = pe[ne[ent]]
            hit = ent[_overlaps_in_plane_many(tris[te[ne[ent]]], verts, nverts, gb[q])]
            on_or_out[hit] &= ~rf[hit]
        inside[ne] = ~np.any(on_or_out, axis=1)
    # the others: plane by plane (the polygons' own planes first), each step only on the entries still inside
    idx = np.nonzero(~near)[0]
    # contiguous columns (a masked copy of each per step is cheap): the nine coordinates, the pair, its tolerance
    cols = [np.ascontiguousarray(t[idx, v, k]) for v in range(3) for k in range(3)]
    pi, li = pe[idx], -tl[idx]
    for k in range(un.shape[1]):
        if not len(idx):
            break
        nx, ny, nz, c = (np.ascontiguousarray(x[:, k]) for x in (un[..., 0], un[..., 1], un[..., 2], ub))
        nx, ny, nz, c = nx[pi], ny[pi], nz[pi], c[pi]
        dmin = cols[0] * nx + cols[1] * ny + cols[2] * nz
        dmin = np.minimum(dmin, cols[3] * nx + cols[4] * ny + cols[5] * nz)
        dmin = np.minimum(dmin, cols[6] * nx + cols[7] * ny + cols[8] * nz)
        stay = dmin + c < li
        idx, pi, li = idx[stay], pi[stay], li[stay]
        cols = [x[stay] for x in cols]
    inside[idx] = True
    # per-pair path for the pairs the batch does not handle
    fb = np.nonzero(per_pair)[0]
    bounds = np.searchsorted(pe, np.arange(len(rows) + 1))
    for q in fb:
        i, j = bounds[q], bounds[q + 1]
        if i == j:
            continue
        ids = te[i:j]
        res = shaft_candidates(verts[ga[q], : nverts[ga[q]]], verts[gb[q], : nverts[gb[q]]], tris[ids], ids)
        inside[i:j] = np.isin(ids, res)
    pe, te = pe[inside], te[inside]
    out_flat.append(np.sort(pe * len(tris) + te) % len(tris))  # ascending within each pair (pairs stay in order)
    counts[rows] = np.bincount(pe, minlength=len(rows))
    return int(np.count_nonzero(bounds[fb + 1] > bounds[fb]))  # the pairs shaft_candidates did (with entries)
