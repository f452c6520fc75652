"""Shadow regions cast on a receiver plane by polygonal occluders [HA04 3.3] (numpy + shapely).

Everything is returned in the (s, t) parameter plane of the receiver parallelogram
P = (o, u, v): a point of the plane is o + s u + t v. Affine maps preserve polygon
operations, convexity and area ratios, so all later 2D work happens there.

Method (exact for convex light and convex occluder pieces, EV and VE events):

* Each occluder is clipped to the receiver's front half-space (what lies behind or
  on the receiver plane cannot hide anything from it) and, for an area light, to the
  light's front half-space (a one-sided light sends nothing backwards). Non-convex
  occluders (and lights) are cut into triangles first.
* For a convex light L (or a point) and a convex occluder O, a receiver point X sees
  part of L hidden iff conv(X, L) meets O, i.e. iff no plane separates conv(X, L)
  from O. The planes that separate L from O form a polyhedral cone whose extreme
  rays are planes through three vertices: a light vertex and an occluder edge (EV),
  a light edge and an occluder vertex (VE), or O's or L's own plane. So the shadow
  of O is the intersection, over those extreme planes, of their occluder-side
  half-planes on the receiver plane: a convex polygon, exact, computed by clipping
  the domain square. With L a single point this is the hard shadow (the point's
  view of the EV wedges), with L an area light it is umbra plus penumbra.
* umbra of a convex occluder = intersection over light vertices of its point
  shadows (all vertices hidden <=> the whole convex light hidden);
  penumbra = (union over occluders of their shadows) minus umbra.
* Closed convex solids: pieces that together form the surface of a convex solid in
  front of the receiver (each piece's plane supports all their vertices, and every
  edge used by only one of them lies on the receiver plane: a box standing on the
  receiver) hide from X exactly what their convex hull hides, so they are one convex
  occluder for the umbra: the same rule over the union of their point shadows. This
  is exact and leaves no EEE band between the faces of one box.

EEE events. With several occluders (or a non-convex occluder cut into pieces) the
light can be hidden jointly, by pieces that each hide only part of it. The true
umbra U then lies between U_inf = union over occluders of their own umbrae and
U_sup = intersection over light vertices of the union of the point shadows (the
[HA04] construction); inside U_sup - U_inf its boundary consists of VE events of
combined occluders and EEE events (quadric surfaces through a light edge and two
skew occluder edges, conics on the receiver). That band is resolved numerically:
an exact per-point test (clip the light polygon by the occluders' projections from
X) drives a quadtree down to cells of size ``eec_tol`` and the resulting boundary
is simplified with tolerance ``eec_tol`` (``refine_eee=True``, default). With
``refine_eee=False`` the umbra is U_sup, which may include points that still see a
sliver of the light between two occluders.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from functools import cache

import numpy as np
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from shapely.geometry import LineString, Polygon
from shapely.geometry.base import BaseGeometry

from wavjax.checks import finite_array
from wavjax.geometry import CLEAN_AREA_RTOL, Parallelogram, clean_polygonal
from wavjax.geometry import newell_normal as _newell
from wavjax.geometry import plane_frame as _frame

__all__ = ["ShadowRegions", "shadow_regions", "clean_polygonal", "umbra_at", "umbra_work_ahead"]

# Relative tolerances (relative to the scene extent / the domain area).
_SEP_RTOL = 1e-9  # a vertex this close to a separating plane counts as on it
_PLANAR_RTOL = 1e-6  # planarity of occluder / light input (as in wavjax.scene)
MEMO_MAX = 200_000  # umbra memo entries kept (a few hundred bytes each) before it is cleared


@dataclass(frozen=True)
class ShadowRegions:
    """Umbra and penumbra on a receiver, in its (s, t) plane, clipped to ``domain``.

    umbra: where the light is entirely hidden (point light: the hard shadow).
    penumbra: where it is partly hidden, umbra excluded (empty for a point light).
    boundaries: the discontinuity lines inside the domain (edges of umbra and of
        umbra + penumbra, the domain's own border removed), as LineStrings.
    domain: the clipping square [-margin, 1 + margin]^2.
    n_ev, n_ve: EV (light vertex, occluder edge) and VE (light edge, occluder vertex)
        event planes that cut a shadow inside the domain.
    n_eee: connected parts of the band U_sup - U_inf where EEE events can bound the
        umbra (see the module docstring); 0 means the umbra is exact.
    eee_region: that band (empty when n_eee == 0).
    umbra_refined: whether the umbra in eee_region was resolved to eec_tol.
    umbra_exact: False when an EEE band was left unresolved (refine_eee=False, or max_umbra_work): the
        umbra is then U_sup, which may hold points that see a sliver of the light; the shadow stays exact.
    piece_shadows: the shadow (umbra and penumbra) of each clipped convex occluder piece, in the same (s, t),
        where an area light leaves an EEE band (else empty): the pieces whose shadow reaches a part of the band
        are the ones its refinement tests (``umbra_work_ahead``).
    """

    umbra: BaseGeometry
    penumbra: BaseGeometry
    boundaries: list[LineString]
    domain: Polygon
    n_ev: int
    n_ve: int
    n_eee: int
    eee_region: BaseGeometry
    umbra_refined: bool = False
    n_occluders: int = field(default=0)
    umbra_exact: bool = True
    piece_shadows: tuple = ()

    @property
    def shadow(self) -> BaseGeometry:
        """Umbra and penumbra together: where any part of the light is hidden."""
        return clean_polygonal(shapely.union(self.umbra, self.penumbra), self.domain.area)


# ----------------------------------------------------------------------------- input


def _polygon3(arr, who: str) -> np.ndarray:
    return finite_array(arr, who, ("k", 3), min_rows=3, rows="vertices")


_PIECES_CACHE: dict = {}  # polygon bytes -> its convex pieces (read-only arrays)
_PIECES_CACHE_MAX = 20_000


def _convex_pieces(p: np.ndarray, who: str) -> list[np.ndarray]:
    """Convex planar pieces f[k, 3] of a planar polygon (itself if convex, else triangles), read-only.

    A polygon of (numerically) zero area gives no piece: it hides nothing. Remembered by the polygon's exact
    coordinates: a solve asks for the same scene occluders at every discontinuity split (a point-light solve
    of the Cabin detail spent 5.9 of its 16 s here); a polygon that raises is not remembered.
    """
    p = np.asarray(p, dtype=np.float64)
    key = (p.shape, p.tobytes())
    hit = _PIECES_CACHE.get(key)
    if hit is None:
        hit = _convex_pieces_uncached(p, who)
        for a in hit:
            a.setflags(write=False)
        if len(_PIECES_CACHE) >= _PIECES_CACHE_MAX:
            _PIECES_CACHE.clear()
        _PIECES_CACHE[key] = hit
    return list(hit)


def _convex_pieces_uncached(p: np.ndarray, who: str) -> list[np.ndarray]:
    diam = float(np.max(np.linalg.norm(p - p[0], axis=1)))
    nn = _newell(p)
    if diam == 0.0 or np.linalg.norm(nn) <= 1e-12 * diam**2:
        return []
    n = nn / np.linalg.norm(nn)
    c = p.mean(axis=0)
    off = float(np.max(np.abs((p - c) @ n)))
    if off > _PLANAR_RTOL * diam:
        raise ValueError(f"{who}: polygon is not planar (a vertex lies {off:.3g} off its plane)")
    e1, e2 = _frame(n)
    q = np.stack([(p - c) @ e1, (p - c) @ e2], axis=1)
    poly = clean_polygonal(Polygon(q), diam**2)
    if poly.is_empty:
        return []
    lift = lambda xy: c + xy[:, :1] * e1 + xy[:, 1:] * e2  # noqa: E731
    hull = poly.convex_hull
    if hull.area - poly.area <= 1e-9 * hull.area:
        return [lift(np.asarray(shapely.simplify(hull, 0.0).exterior.coords)[:-1])]
    tris = shapely.get_parts(shapely.constrained_delaunay_triangles(poly))
    return [lift(np.asarray(t.exterior.coords)[:-1]) for t in tris if t.area > 1e-12 * diam**2]


def _clip3(p: np.ndarray, n: np.ndarray, d: float) -> np.ndarray:
    """Sutherland-Hodgman: the part of convex polygon p with n.x >= d: f[k', 3] (k' may be 0)."""
    if len(p) == 0:
        return p
    g = p @ n - d
    if np.all(g >= 0):  # wholly kept: the loop below would copy every vertex unchanged
        return p
    out = []
    for i in range(len(p)):
        a, b, ga, gb = p[i], p[(i + 1) % len(p)], g[i], g[(i + 1) % len(p)]
        if ga >= 0:
            out.append(a)
        if (ga >= 0) != (gb >= 0):
            out.append(a + (b - a) * (ga / (ga - gb)))
    return np.array(out).reshape(-1, 3)


# ------------------------------------------------------------------ separating planes

_KIND_NAMES = {0: "occluder plane", 1: "EV", 2: "VE", 3: "light plane"}


def _separating_planes_many(light: np.ndarray, pieces: list[np.ndarray], tol: float) -> list[tuple]:
    """Extreme rays of the cone of planes separating conv(light) from each convex piece conv(occ).

    light: f[a, 3], pieces: f[b, 3] each. Per piece: planes f[m, 4] as (n, d), |n| = 1, oriented
    so that n.l >= d >= n.p for light points l and occluder points p, and the kind of
    each (number of light vertices among the three defining points: 1 EV, 2 VE,
    0 the occluder's plane, 3 the light's plane): i[m]. m = 0 when the sets
    intersect properly (no separating plane). Vectorised over pieces of equal size.
    """
    out: list = [None] * len(pieces)
    a = len(light)
    by_size: dict = {}
    for j, pc in enumerate(pieces):
        by_size.setdefault(len(pc), []).append(j)
    for b, idx in by_size.items():
        occ = np.stack([pieces[j] for j in idx])  # [P, b, 3]
        pts = np.concatenate([np.broadcast_to(light, (len(idx), a, 3)), occ], axis=1)  # [P, a + b, 3]
        is_light = np.r_[np.ones(a, bool), np.zeros(b, bool)]
        tri = _triples(a + b)
        A, B, C = pts[:, tri[:, 0]], pts[:, tri[:, 1]], pts[:, tri[:, 2]]
        n = np.cross(B - A, C - A)
        norm = np.linalg.norm(n, axis=2)
        scale = np.maximum(np.ptp(pts, axis=1).max(axis=1), 1e-300)  # [P]
        ok = norm > 1e-12 * scale[:, None] ** 2  # collinear triples define no plane
        n = n / np.where(ok, norm, 1.0)[..., None]
        d = np.einsum("ptk,ptk->pt", n, A)
        sl = np.einsum("ak,ptk->pat", light, n) - d[:, None, :]
        so = np.einsum("pbk,ptk->pbt", occ, n) - d[:, None, :]
        plus = ok & (sl.min(axis=1) >= -tol) & (so.max(axis=1) <= tol)
        minus = ok & (sl.max(axis=1) <= tol) & (so.min(axis=1) >= -tol)
        kinds_t = is_light[tri].sum(axis=1)
        # per piece: the plus planes then the minus ones (negated), duplicates (to 1e-9 of the scale) dropped,
        # first occurrences kept in that order; done for all pieces of this size at once
        nd = np.concatenate([n, d[..., None]], axis=2)  # [P, T, 4]
        planes = np.concatenate([nd, -nd], axis=1)  # [P, 2T, 4]
        keep = np.concatenate([plus, minus], axis=1)  # [P, 2T]
        kinds2 = np.concatenate([kinds_t, kinds_t])
        q_of, t_of = np.nonzero(keep)  # row-major: grouped by piece, in plane order within a piece
        rows = planes[q_of, t_of]
        key = np.round(rows / (1e-9 * np.c_[np.ones((len(rows), 3)), scale[q_of]]), 0)
        _, first = np.unique(np.c_[q_of, key], axis=0, return_index=True)
        first = np.sort(first)
        q_first = q_of[first]
        bounds = np.searchsorted(q_first, np.arange(len(idx) + 1))
        for q, j in enumerate(idx):
            sel = first[bounds[q] : bounds[q + 1]]
            out[j] = (rows[sel].reshape(-1, 4), kinds2[t_of[sel]])
    return out


_PLANES_CACHE: dict = {}  # (light, piece, tol) bytes -> that piece's separating planes (read-only arrays)
_PLANES_CACHE_MAX = 50_000


def _separating_planes_memo(light: np.ndarray, pieces: list[np.ndarray], tol: float) -> list[tuple]:
    """``_separating_planes_many``, remembered per (light, piece): the patches of one surface under one light
    ask for the planes of the same occluder pieces at every split. The arithmetic is row by row, so a piece
    computed with others gives the same planes (to the bit) as alone."""
    lk = (light.shape, light.tobytes(), float(tol))
    keys = [(lk, pc.shape, pc.tobytes()) for pc in pieces]
    out = [_PLANES_CACHE.get(k) for k in keys]
    miss = [j for j, o in enumerate(out) if o is None]
    if miss:
        if len(_PLANES_CACHE) + len(miss) > _PLANES_CACHE_MAX:
            _PLANES_CACHE.clear()
        for j, res in zip(miss, _separating_planes_many(light, [pieces[j] for j in miss], tol), strict=True):
            for a in res:
                a.setflags(write=False)
            out[j] = _PLANES_CACHE[keys[j]] = res
    return out


@cache
def _triples(m: int) -> np.ndarray:
    return np.array(list(itertools.combinations(range(m), 3)))


def _clip2(poly: np.ndarray, a: float, b: float, c: float) -> np.ndarray:
    """Part of convex polygon poly f[k, 2] with a s + b t <= c: f[k', 2]."""
    if len(poly) == 0:
        return poly
    g = c - (poly[:, 0] * a + poly[:, 1] * b)
    out = []
    for i in range(len(poly)):
        j = (i + 1) % len(poly)
        if g[i] >= 0:
            out.append(poly[i])
        if (g[i] >= 0) != (g[j] >= 0):
            out.append(poly[i] + (poly[j] - poly[i]) * (g[i] / (g[i] - g[j])))
    return np.array(out).reshape(-1, 2)


def _halfplane_region(
    planes: np.ndarray, kinds: np.ndarray, receiver: Parallelogram, box: np.ndarray, counts: dict
) -> Polygon:
    """Receiver points X with n.X <= d for every plane, inside the convex box: a convex Polygon.

    counts[kind] is incremented for every plane that actually cuts the region. The one-region reference of
    ``_halfplane_regions`` (which the solver uses; a test keeps the two equal to the bit).
    """
    region = box
    n, d = planes[:, :3], planes[:, 3]
    a, b = n @ receiver.u, n @ receiver.v
    c = d - n @ receiver.origin
    size = max(np.linalg.norm(receiver.u), np.linalg.norm(receiver.v))
    for i in range(len(planes)):
        if len(region) < 3:
            return Polygon()
        ab = np.hypot(a[i], b[i])
        if ab <= 1e-13 * size:  # plane parallel to the receiver: all or nothing
            if c[i] < 0:
                return Polygon()
            continue
        ai, bi, ci = a[i] / ab, b[i] / ab, c[i] / ab
        if np.min(ci - (region[:, 0] * ai + region[:, 1] * bi)) >= -1e-12:
            continue  # the region lies on the kept side (to rounding): this plane does not cut it
        region = _clip2(region, ai, bi, ci)
        counts[int(kinds[i])] = counts.get(int(kinds[i]), 0) + 1
    if len(region) < 3:
        return Polygon()
    return clean_polygonal(Polygon(region), shapely.Polygon(box).area)


def _object_array(rows: list[list]) -> np.ndarray:
    """A 2D object array of geometries (np.array would try to unpack them)."""
    out = np.empty((len(rows), len(rows[0]) if rows else 0), dtype=object)
    for i, r in enumerate(rows):
        out[i, :] = r
    return out


def _halfplane_regions(sets: list, receiver: Parallelogram, box: np.ndarray, counts: dict) -> list:
    """``_halfplane_region`` for many (planes, kinds) sets at once: the same arithmetic, element by element,
    so the same polygons (to the bit) and the same counts; the clipping runs on all regions together (one
    numpy pass per plane index instead of one Python loop per plane and region)."""
    R = len(sets)
    if R == 0:
        return []
    m = max(len(p) for p, _ in sets)
    W = len(box) + m  # a convex region gains at most one vertex per clip
    a = np.zeros((R, m))
    b = np.zeros((R, m))
    c = np.zeros((R, m))
    kinds = np.zeros((R, m), np.int64)
    has = np.zeros((R, m), bool)
    for r, (planes, kd) in enumerate(sets):  # per set, exactly as _halfplane_region computes them
        k = len(planes)
        if k:
            n, d = planes[:, :3], planes[:, 3]
            a[r, :k], b[r, :k] = n @ receiver.u, n @ receiver.v
            c[r, :k] = d - n @ receiver.origin
            kinds[r, :k], has[r, :k] = kd, True
    size = max(np.linalg.norm(receiver.u), np.linalg.norm(receiver.v))
    ring = np.zeros((R, W, 2))
    ring[:, : len(box)] = box
    count = np.full(R, len(box))
    alive = np.ones(R, bool)
    cols = np.arange(W)
    for i in range(m):
        act = has[:, i] & alive
        alive &= ~(act & (count < 3))  # an empty region stays empty
        act &= count >= 3
        ab = np.hypot(a[:, i], b[:, i])
        par = act & (ab <= 1e-13 * size)  # plane parallel to the receiver: all or nothing
        alive &= ~(par & (c[:, i] < 0))
        rows = np.nonzero(act & ~par)[0]
        if not len(rows):
            continue
        abr = ab[rows]
        ai, bi, ci = a[rows, i] / abr, b[rows, i] / abr, c[rows, i] / abr
        rg, cnt = ring[rows], count[rows]
        g = ci[:, None] - (rg[..., 0] * ai[:, None] + rg[..., 1] * bi[:, None])
        real = cols[None] < cnt[:, None]
        cuts = np.min(np.where(real, g, np.inf), axis=1) < -1e-12  # else it does not cut (to rounding)
        rows, rg, cnt, g = rows[cuts], rg[cuts], cnt[cuts], g[cuts]
        if not len(rows):
            continue
        for kind, num in zip(*np.unique(kinds[rows, i], return_counts=True), strict=True):
            counts[int(kind)] = counts.get(int(kind), 0) + int(num)
        clipped, count[rows] = _clip_rings(rg, g, cnt)
        ring[rows, : clipped.shape[1]] = clipped
    out = [Polygon()] * R
    box_area = shapely.Polygon(box).area
    live = np.nonzero(alive & (count >= 3))[0]
    if len(live):
        # all rings built in one call; clean_polygonal's valid-Polygon case done on arrays, the rest by it
        cnt = count[live]
        coords = ring[live][np.arange(ring.shape[1])[None] < cnt[:, None]]
        polys = shapely.polygons(shapely.linearrings(coords, indices=np.repeat(np.arange(len(live)), cnt)))
        valid = shapely.is_valid(polys)
        big = shapely.area(polys) > CLEAN_AREA_RTOL * box_area
        for r, p, ok, keep in zip(live, polys, valid, big, strict=True):
            out[r] = (p if keep else Polygon()) if ok else clean_polygonal(p, box_area)
    return out


# ------------------------------------------------------------------- exact umbra test


def _clip_rings(rings: np.ndarray, d: np.ndarray, count: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Sutherland-Hodgman of n convex rings at once: rings f[n, m, k] (k = 2 or 3), d f[n, m] signed distances
    of their vertices (the part with d >= 0 is kept). Without ``count`` every ring has m vertices (shorter ones
    padded by repeating their last vertex); with it, ring i is its first count[i] vertices and the rest is
    ignored. Returns the clipped rings f[n, m', k], padded by repeating their last vertex, and their vertex
    counts i[n] (< 3: nothing left). The arithmetic of ``_clip3`` / ``_clip2``, ring by ring."""
    n, m = d.shape
    cols = np.arange(m)
    if count is None:
        real = np.ones((n, m), bool)
        j = np.broadcast_to(np.roll(cols, -1), (n, m))
    else:
        real = cols[None] < count[:, None]
        j = (cols[None] + 1) % np.maximum(count, 1)[:, None]
    inside = d >= 0
    dj = np.take_along_axis(d, j, axis=1)
    crossing = real & (inside != (dj >= 0))
    inside = real & inside
    den = d - dj
    t = np.where(crossing, d / np.where(den != 0, den, 1.0), 0.0)
    cut = rings + (np.take_along_axis(rings, j[..., None], axis=1) - rings) * t[..., None]
    verts = np.stack([rings, cut], axis=2).reshape(n, 2 * m, rings.shape[-1])
    keep = np.stack([inside, crossing], axis=2).reshape(n, 2 * m)
    new = keep.sum(axis=1)
    width = max(1, int(new.max(initial=0)))
    order = np.argsort(~keep, axis=1, kind="stable")[:, :width]
    pick = np.take_along_axis(order, np.minimum(np.arange(width)[None], np.maximum(new, 1)[:, None] - 1), axis=1)
    return np.take_along_axis(verts, pick[..., None], axis=1), new


def _projected_parts(x, gx, fi, occluder_pieces, c0, nl, e1, e2, ring_l):
    """Each occluder piece's part strictly between a front point x[fi] and the light's plane (normal nl through
    c0, gx the points' heights over it), projected from the point onto that plane in its (e1, e2) frame:
    (piece i[P], point i[P], ring f[P, K, 2]) for the parts with three vertices or more. Parts are first cut
    in 3D (linear in P) to what projects into the box of the light's ring ring_l f[m, 2], padded by half its
    size: a part reaching the point's level projects to ~1e12 light sizes, where GEOS's overlay loses the
    light's precision. All (piece, point) pairs at once: pieces padded to one vertex count by repeating their
    last vertex (the convention of _clip_rings)."""
    level = gx * (1 - 1e-12)  # of each piece, keep the part nearer the light plane than x
    lo, hi = ring_l.min(axis=0), ring_l.max(axis=0)
    pad = 0.5 * float(np.max(hi - lo))
    sides = [(e1, hi[0] + pad, 1.0), (e1, lo[0] - pad, -1.0), (e2, hi[1] + pad, 1.0), (e2, lo[1] - pad, -1.0)]
    kmax = max(len(pc) for pc in occluder_pieces)
    rings = np.stack([np.concatenate([pc, np.repeat(pc[-1:], kmax - len(pc), axis=0)]) for pc in occluder_pieces])
    g = (rings - c0) @ nl  # f[n_pieces, kmax]
    pp, ii = np.nonzero(g.min(axis=1)[:, None] < level[fi][None, :])  # (piece, point) pairs with some piece
    idx = fi[ii]  # between the point and the light's plane
    xs, gs = x[idx], gx[idx]
    ring, count = _clip_rings(rings[pp], level[idx, None] - g[pp])
    for e, bound, sign in sides:
        # s(projection of P) <= bound (sign +1) or >= bound (-1), times gx - g_P > 0: linear in P
        gP = (ring - c0) @ nl
        sx = (xs - c0) @ e
        d = sign * ((bound - sx)[:, None] * (gs[:, None] - gP) - gs[:, None] * ((ring - xs[:, None]) @ e))
        ring, count = _clip_rings(ring, d)
    ok = count >= 3
    pp, idx, ring, xs, gs = pp[ok], idx[ok], ring[ok], xs[ok], gs[ok]
    gP = (ring - c0) @ nl
    P = xs[:, None] + (ring - xs[:, None]) * (gs[:, None] / (gs[:, None] - gP))[..., None]
    return pp, idx, np.stack([(P - c0) @ e1, (P - c0) @ e2], axis=-1)


def umbra_at(x: np.ndarray, light: np.ndarray, occluder_pieces: list[np.ndarray], *, rtol: float = 1e-9) -> np.ndarray:
    """Exact test: is the whole area light hidden from each receiver point? bool[N].

    x: f[N, 3] points; light: f[m, 3] planar polygon; occluder_pieces: convex
    f[k, 3] pieces. Projects each piece from x onto the light's plane (the part
    strictly between x and that plane) and checks whether the projections cover
    the light polygon up to rtol of its area. Points behind the light see nothing
    of it and count as hidden. Vectorised over (piece, point) pairs.

    For a convex light the projections are clipped to the light itself (numpy, all pairs at once), so that
    their areas decide most points without an overlay: a point whose parts' areas sum to less than the light's
    (less 2 rtol) sees some of it, one with a single part covering all but rtol / 2 of it sees none, and only
    the others take GEOS's union of their parts (whose area is then the covered area). The same answers as the
    overlay of ``_umbra_at_overlay`` up to rounding (margins of rtol / 2 on either side of the decision); a
    non-convex light takes that overlay.
    """
    x = np.atleast_2d(np.asarray(x, dtype=np.float64))
    nl = _newell(light)
    nl = nl / np.linalg.norm(nl)
    e1, e2 = _frame(nl)
    c0 = light.mean(axis=0)
    to2 = lambda p: np.stack([(p - c0) @ e1, (p - c0) @ e2], axis=-1)  # noqa: E731
    ring_l = to2(light)
    light2 = Polygon(ring_l)
    A_L = light2.area
    if not (A_L > 0 and light2.is_valid and light2.convex_hull.area - A_L <= 1e-12 * A_L):
        return _umbra_at_overlay(x, light, occluder_pieces, rtol=rtol)
    gx = (x - c0) @ nl  # f[N]
    front = gx > 0
    hidden = ~front
    fi = np.flatnonzero(front)
    if not (len(occluder_pieces) and len(fi)):
        return hidden
    if np.sum(ring_l[:, 0] * np.roll(ring_l[:, 1], -1) - np.roll(ring_l[:, 0], -1) * ring_l[:, 1]) < 0:
        ring_l = ring_l[::-1]  # counter-clockwise: the light lies left of each edge
    edge_a, edge_d = ring_l, np.roll(ring_l, -1, axis=0) - ring_l
    pp, idx, proj = _projected_parts(x, gx, fi, occluder_pieces, c0, nl, e1, e2, ring_l)
    if not len(idx):
        return hidden
    for a, dv in zip(edge_a, edge_d, strict=True):  # the projections clipped to the convex light
        proj, count = _clip_rings(proj, dv[0] * (proj[..., 1] - a[1]) - dv[1] * (proj[..., 0] - a[0]))
    ok = count >= 3
    pp, idx, proj = pp[ok], idx[ok], proj[ok]
    if not len(idx):
        return hidden
    # areas of the clipped parts (padding repeats the last vertex: its edges add nothing)
    area = 0.5 * np.abs(np.sum(proj[..., 0] * np.roll(proj[..., 1], -1, axis=1)
                               - np.roll(proj[..., 0], -1, axis=1) * proj[..., 1], axis=1))  # fmt: skip
    total = np.bincount(idx, area, minlength=len(x))
    largest = np.zeros(len(x))
    np.maximum.at(largest, idx, area)
    hidden |= front & (largest >= (1 - 0.5 * rtol) * A_L)
    open_ = front & ~hidden & (total >= (1 - 2 * rtol) * A_L)  # neither decided by the areas alone
    if open_.any():
        sel = np.nonzero(open_[idx])[0]
        pts, inv = np.unique(idx[sel], return_inverse=True)
        parts = np.full((len(occluder_pieces), len(pts)), None, dtype=object)
        parts[pp[sel], inv.ravel()] = shapely.make_valid(shapely.polygons(proj[sel]))
        covered = shapely.area(shapely.union_all(parts, axis=0))
        hidden[pts] = A_L - covered <= rtol * A_L
    return hidden


def _umbra_at_overlay(
    x: np.ndarray, light: np.ndarray, occluder_pieces: list[np.ndarray], *, rtol: float = 1e-9
) -> np.ndarray:
    """The overlay reference of ``umbra_at`` (kept for tests and non-convex lights): bool[N], hidden or not.

    x: f[N, 3] points; light: f[m, 3] planar polygon; occluder_pieces: convex
    f[k, 3] pieces. Projects each piece from x onto the light's plane (the part
    strictly between x and that plane) and checks whether the projections cover
    the light polygon up to rtol of its area. Points behind the light see nothing
    of it and count as hidden. Vectorised over points with shapely's array API.
    """
    x = np.atleast_2d(np.asarray(x, dtype=np.float64))
    nl = _newell(light)
    nl = nl / np.linalg.norm(nl)
    e1, e2 = _frame(nl)
    c0 = light.mean(axis=0)
    to2 = lambda p: np.stack([(p - c0) @ e1, (p - c0) @ e2], axis=-1)  # noqa: E731
    ring_l = to2(light)
    light2 = Polygon(ring_l)
    gx = (x - c0) @ nl  # f[N]
    front = gx > 0
    parts = np.full((len(occluder_pieces), len(x)), None, dtype=object)  # projections; None: nothing
    fi = np.flatnonzero(front)
    if len(occluder_pieces) and len(fi):
        pp, idx, proj = _projected_parts(x, gx, fi, occluder_pieces, c0, nl, e1, e2, ring_l)
        if len(idx):
            parts[pp, idx] = shapely.make_valid(shapely.polygons(proj))
    # one cascaded union per point (GEOS UnaryUnion) instead of one union per piece
    covered = shapely.union_all(parts, axis=0) if len(occluder_pieces) else np.full(len(x), Polygon(), dtype=object)
    left = shapely.area(shapely.difference(light2, covered))
    return ~front | (left <= rtol * light2.area)


def _closed_convex_groups(pieces: list[np.ndarray], n_r: np.ndarray, d_r: float, tol: float) -> list[list[int]]:
    """Groups of pieces (indices) that are the whole surface of a convex solid in front of the receiver plane.

    Pieces are grouped by shared edges (end points equal within tol). A group counts when every piece's plane
    has all the group's vertices on one side (within tol) and every edge used by a single piece of the group
    lies on the receiver plane (n_r . x = d_r within tol): then a segment from a receiver point that crosses
    the solid crosses one of the pieces. Groups of one piece are left out (a convex piece is its own case).
    The edges, their owners and the groups as arrays (``geometry.edge_connected_groups``' rounding and
    partition); only each candidate group's convexity is a loop."""
    if len(pieces) < 2:
        return []
    verts = np.concatenate(pieces)
    keys = np.round(verts / tol).astype(np.int64)  # the end points of an edge, equal within tol
    sizes = np.array([len(pc) for pc in pieces])
    owner = np.repeat(np.arange(len(pieces)), sizes)
    first = np.repeat(np.cumsum(sizes) - sizes, sizes)
    nxt = first + (np.arange(len(verts)) - first + 1) % sizes[owner]  # the next vertex of the same piece
    vid = np.unique(keys, axis=0, return_inverse=True)[1].ravel()
    real = vid != vid[nxt]  # an edge whose two ends coincide is no edge
    occ_v, occ_j = np.flatnonzero(real), owner[real]  # each edge occurrence: its first vertex and its piece
    ends = np.sort(np.stack([vid[occ_v], vid[nxt[occ_v]]], axis=1), axis=1)
    eid = np.unique(ends, axis=0, return_inverse=True)[1].ravel() if len(ends) else np.zeros(0, np.int64)
    # pieces joined by a shared edge; the same partition (and so the same labels) as edge_connected_groups
    n = len(pieces)
    lead = np.full(int(eid.max(initial=-1)) + 1, n)  # each edge's first piece
    np.minimum.at(lead, eid, occ_j)
    graph = coo_matrix((np.ones(len(eid)), (occ_j, lead[eid])), shape=(n, n))
    labels = connected_components(graph, directed=False)[1].astype(np.int64)
    groups: dict = {}
    for j, label in enumerate(labels.tolist()):
        groups.setdefault(label, []).append(j)
    # per group, whether it is closed: every edge owned by one of its pieces lies on the receiver plane, none is
    # owned by more than two
    pair = eid * (int(labels.max()) + 1) + labels[occ_j]
    _, at, count = np.unique(pair, return_index=True, return_counts=True)
    open_ = set(labels[occ_j[at[count > 2]]].tolist())
    single = occ_v[at[count == 1]]
    if len(single):
        off = np.abs(verts @ n_r - d_r)
        near = np.abs(off - tol) <= 1e-4 * tol  # at the threshold: the scalar arithmetic of the loop it replaced
        for k in np.flatnonzero(near):
            off[k] = abs(verts[k] @ n_r - d_r)
        far = (off[single] > tol) | (off[nxt[single]] > tol)
        open_ |= set(labels[owner[single[far]]].tolist())
    out = []
    for label, members in groups.items():
        if len(members) < 2 or label in open_:
            continue
        verts_g = np.concatenate([pieces[j] for j in members])
        convex = True
        for j in members:
            nj = _newell(pieces[j])
            nj = nj / np.linalg.norm(nj)
            g = (verts_g - pieces[j][0]) @ nj
            if g.max() > tol and g.min() < -tol:
                convex = False
                break
        if convex:
            out.append(members)
    return out


_GROUPS_CACHE: dict = {}  # (pieces, receiver plane, tol) bytes -> _closed_convex_groups
_GROUPS_CACHE_MAX = 20_000


def _closed_convex_groups_memo(pieces: list[np.ndarray], n_r: np.ndarray, d_r: float, tol: float) -> list[list[int]]:
    """``_closed_convex_groups``, remembered: the patches of one surface ask it for the same pieces."""
    key = (np.asarray(n_r, np.float64).tobytes(), float(d_r), float(tol)) + tuple(
        (pc.shape, pc.tobytes()) for pc in pieces
    )
    hit = _GROUPS_CACHE.get(key)
    if hit is None:
        if len(_GROUPS_CACHE) >= _GROUPS_CACHE_MAX:
            _GROUPS_CACHE.clear()
        hit = _GROUPS_CACHE[key] = _closed_convex_groups(pieces, n_r, d_r, tol)
    return [list(g) for g in hit]


def _umbra_memo(x: np.ndarray, light: np.ndarray, pieces, memo) -> np.ndarray:
    """umbra_at, remembering answers per (light, world point) in ``memo`` (a dict, or None for no memory)."""
    if memo is None:
        return umbra_at(x, light, pieces)
    scale = max(float(np.ptp(np.concatenate([x, light]), axis=0).max()), 1e-300)
    lk = np.round(light / (1e-12 * scale)).astype(np.int64).tobytes()
    keys = [lk + k.tobytes() for k in np.round(x / (1e-12 * scale)).astype(np.int64)]
    known = np.array([k in memo for k in keys], dtype=bool)
    out = np.zeros(len(x), dtype=bool)
    out[known] = [memo[k] for k, hit in zip(keys, known, strict=True) if hit]
    if (~known).any():
        new = umbra_at(x[~known], light, pieces)
        out[~known] = new
        if len(memo) > MEMO_MAX:  # a bound on memory: forget everything, keep exactness
            memo.clear()
        memo.update(zip([k for k, hit in zip(keys, known, strict=True) if not hit], new.tolist(), strict=True))
    return out


def umbra_work_ahead(band: BaseGeometry, n_pieces: int, eec_tol: float) -> int:
    """The work (points times max(1, n_pieces)) that the EEE refinement of ``shadow_regions`` counts on this band
    up to and including its first quadtree level where a cell can be a leaf (cells of size <= 8 eec_tol).

    Every cell of a level has the same size, and a cell larger than 8 eec_tol splits whatever its points'
    answers, so these levels' cells (those meeting the band) and their unique points follow from the band's
    geometry alone; the refinement counts a level's work before testing it. So with max_umbra_work below this
    figure the refinement stops before it tests any point and the umbra is U_sup (``umbra_exact`` False); with
    max_umbra_work at or above it, it tests points (and may still stop later). band in the receiver's (s, t),
    n_pieces the occluder pieces whose shadow meets the band (``ShadowRegions.piece_shadows``)."""
    if not (np.isfinite(eec_tol) and eec_tol > 0):
        raise ValueError(f"eec_tol must be a positive number, got {eec_tol!r}")
    if band.is_empty:
        return 0
    cells = _root_cell(band)
    work = 0
    while len(cells):
        cells, uniq, _ = _band_level(band, cells)
        if not len(cells):
            break
        work += len(uniq) * max(1, int(n_pieces))
        if not np.all(cells[:, 2] > 8 * eec_tol):
            break  # the first level with possible leaves: tested, after its work is counted
        cells = _children(cells)
    return work


_CELL_POINTS = np.array([[0, 0], [1, 0], [0, 1], [1, 1], [0.5, 0.5]])  # a cell's four corners and its centre


def _root_cell(band: BaseGeometry) -> np.ndarray:
    """The umbra quadtree's root cell f[1, 3] (x, y, size): the square on the band's bounds (band prepared)."""
    x0, y0, x1, y1 = band.bounds
    shapely.prepare(band)
    return np.array([[x0, y0, max(x1 - x0, y1 - y0)]])


def _band_level(band: BaseGeometry, cells: np.ndarray):
    """One quadtree level: the cells f[c, 3] that meet the band, their points' unique (s, t) f[u, 2] (rounded, so
    that neighbours share corners) and the inverse i[c * 5] from the cells' points to them."""
    boxes = shapely.box(cells[:, 0], cells[:, 1], cells[:, 0] + cells[:, 2], cells[:, 1] + cells[:, 2])
    cells = cells[shapely.intersects(band, boxes)]
    pts = (cells[:, None, :2] + cells[:, None, 2:] * _CELL_POINTS[None]).reshape(-1, 2)
    uniq, inv = np.unique(np.round(pts, 13), axis=0, return_inverse=True)
    return cells, uniq, inv


def _children(cells: np.ndarray) -> np.ndarray:
    """The four quadrants of each cell f[c, 3]."""
    half = cells[:, 2:] / 2
    return np.concatenate([np.c_[cells[:, :2] + half * o, half] for o in _CELL_POINTS[:4]])


def _refine_umbra(
    band: BaseGeometry,
    u_inf,
    receiver,
    light,
    pieces,
    piece_shadows,
    eec_tol: float,
    ref_area: float,
    memo=None,
    max_work: int | None = None,
):
    """The umbra: u_inf plus the truly hidden part of the EEE band, by a quadtree on the exact test.

    Cells are split breadth-first (each level's corners tested in one vectorised
    call) down to size eec_tol where their corners and centre disagree; cells that
    agree stop at 8 eec_tol. Leaves follow their centre, so the boundary is found
    to within one cell (eec_tol), then simplified with eec_tol / 2. memo, max_work: see ``shadow_regions``;
    None when the work would pass max_work.
    """
    if band.is_empty:
        return u_inf
    # Only occluder pieces whose shadow reaches the band can take part in hiding the light there.
    pieces = [pc for pc, sh in zip(pieces, piece_shadows, strict=True) if sh.intersects(band)]
    cells = _root_cell(band)
    inside = []
    work = 0
    while len(cells):
        cells, uniq, inv = _band_level(band, cells)
        if not len(cells):
            break
        work += len(uniq) * max(1, len(pieces))
        if max_work is not None and work > max_work:
            return None
        h = cells[:, 2]
        if np.all(h > 8 * eec_tol):
            # no cell of this level can be a leaf, whatever its points' answers: all split, and the answers
            # would only be remembered. Test nothing here (the corners come back as the children's corners), so
            # that a refinement that max_work stops before its first possible leaf tests no point at all.
            split = cells
        else:
            r = _umbra_memo(receiver.point(uniq[:, 0], uniq[:, 1]), light, pieces, memo)[inv.ravel()].reshape(-1, 5)
            agree = r.all(axis=1) | ~r.any(axis=1)
            leaf = (h <= eec_tol) | (agree & (h <= 8 * eec_tol))
            done = cells[leaf & r[:, 4]]
            inside += list(shapely.box(done[:, 0], done[:, 1], done[:, 0] + done[:, 2], done[:, 1] + done[:, 2]))
            split = cells[~leaf]
        cells = _children(split)
    found = shapely.intersection(shapely.union_all(inside), band) if inside else Polygon()
    found = shapely.simplify(shapely.union(found, u_inf), 0.5 * eec_tol)
    return clean_polygonal(found, ref_area)


# --------------------------------------------------------------------------- main entry


_CLIPPED_CACHE: dict = {}  # (receiver and light planes, occluder bytes) -> its clipped pieces (read-only), heights
_CLIPPED_CACHE_MAX = 50_000  # entries of a few hundred bytes: tens of MB at most


def _occluder_arrays(occluders: list) -> list[np.ndarray]:
    """The occluders as float64 f[k, 3] arrays, checked as ``_polygon3`` checks them (ValueError naming the first
    bad one). Arrays already of that form are taken as they are and checked for finite values all at once: the
    solver passes hundreds of scene polygons per call."""
    occ = [
        p if type(p) is np.ndarray and p.dtype == np.float64 and p.ndim == 2 and p.shape[1] == 3 and len(p) >= 3
        else _polygon3(p, f"occluders[{i}]")
        for i, p in enumerate(occluders)
    ]  # fmt: skip
    if occ and not np.isfinite(np.concatenate(occ)).all():
        for i, p in enumerate(occ):
            _polygon3(p, f"occluders[{i}]")  # raises for the first one holding NaN or inf
    return occ


def _light_input(light) -> tuple[str, np.ndarray]:
    try:
        arr = np.asarray(light, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError("light: must be a point f[3] or a polygon f[m, 3]") from exc
    if arr.shape == (3,):
        if not np.all(np.isfinite(arr)):
            raise ValueError("light: point light position contains NaN or inf")
        return "point", arr
    return "area", _polygon3(arr, "light")


def shadow_regions(
    receiver: Parallelogram,
    light,
    occluders: list,
    *,
    eec_tol: float = 1e-3,
    margin: float = 0.0,
    refine_eee: bool = True,
    umbra_memo: dict | None = None,
    max_umbra_work: int | None = None,
) -> ShadowRegions:
    """Umbra and penumbra cast by occluders on the receiver's plane, in its (s, t) coordinates.

    receiver: the receiving parallelogram (its front side receives).
    light: a point f[3] (point light) or a planar polygon f[m, 3] (area light,
        emitting toward the side from which its vertices run counter-clockwise).
    occluders: planar polygons f[k, 3] (any orientation; both sides occlude).
    eec_tol: tolerance, in (s, t) units, of the polyline approximation of EEE
        boundaries (see the module docstring).
    margin: the result is clipped to [-margin, 1 + margin]^2.
    refine_eee: resolve the umbra in the EEE band numerically (else use U_sup).
    umbra_memo: a dict kept between calls that remembers the exact per-point umbra test by (light, world
        point); valid only while each call's occluders include every occluder that can hide the light from
        its receiver (the solver's candidates do), since the answer is then that of the whole scene.
    max_umbra_work: a bound on the EEE refinement (points tested times occluder pieces); past it the
        refinement stops and the umbra is U_sup, with ``umbra_exact`` False (an umbra that intricate would
        not give a simple split anyway).

    Raises ValueError naming the culprit for malformed input, a non-planar polygon,
    or a light with no part in front of the receiver plane. Degenerate geometry
    (edge-on, coplanar, behind the light, touching) gives valid, possibly empty, regions.
    """
    if not isinstance(receiver, Parallelogram):
        raise ValueError(f"receiver: expected a Parallelogram, got {type(receiver).__name__}")
    if not (np.isfinite(eec_tol) and eec_tol > 0):
        raise ValueError(f"eec_tol must be a positive number, got {eec_tol!r}")
    if not (np.isfinite(margin) and margin >= 0):
        raise ValueError(f"margin must be a number >= 0, got {margin!r}")
    if receiver.area <= 0 or not np.isfinite(receiver.area):
        raise ValueError("receiver: degenerate parallelogram (zero area)")
    kind, L = _light_input(light)
    occ = _occluder_arrays(occluders)

    n_r = receiver.normal
    d_r = float(n_r @ receiver.origin)
    box = np.array([[-margin, -margin], [1 + margin, -margin], [1 + margin, 1 + margin], [-margin, 1 + margin]])
    domain = Polygon(box)
    ref_area = domain.area
    all_pts = np.concatenate([receiver.corners, np.atleast_2d(L)] + occ)
    scale = float(np.ptp(all_pts, axis=0).max())
    tol = _SEP_RTOL * scale
    height_tol = 1e-9 * scale

    # The light: only what lies in front of the receiver plane shines on it.
    if kind == "point":
        if L @ n_r - d_r <= height_tol:
            raise ValueError("light: the point light is not in front of the receiver plane")
        light_pieces = [L[None]]
    else:
        light_pieces = [_clip3(pc, n_r, d_r) for pc in _convex_pieces(L, "light")]
        light_pieces = [pc for pc in light_pieces if len(pc) >= 3 and np.max(pc @ n_r - d_r) > height_tol]
        if not light_pieces:
            raise ValueError("light: no part of the light polygon lies in front of the receiver plane")
        n_l = _newell(L)
        n_l = n_l / np.linalg.norm(n_l)
        d_l = float(n_l @ L[0])

    # Occluders: the part in front of the receiver (and of a one-sided area light), remembered per occluder and
    # planes (the patches of one surface under one shooter ask for the same occluders again and again).
    planes = (n_r.tobytes(), d_r) + ((n_l.tobytes(), d_l) if kind == "area" else ())
    pieces = []
    for i, p in enumerate(occ):
        key = (planes, p.shape, p.tobytes())
        hit = _CLIPPED_CACHE.get(key)
        if hit is None:
            hit = []
            for pc in _convex_pieces(p, f"occluders[{i}]"):
                pc = _clip3(pc, n_r, d_r)
                if kind == "area":
                    pc = _clip3(pc, n_l, d_l)
                if len(pc) >= 3:
                    pc.setflags(write=False)
                    hit.append((pc, float(np.max(pc @ n_r - d_r))))
            if len(_CLIPPED_CACHE) >= _CLIPPED_CACHE_MAX:
                _CLIPPED_CACHE.clear()
            _CLIPPED_CACHE[key] = hit
        # Lying on the receiver plane only touches the open segments' endpoints.
        pieces.extend(pc for pc, height in hit if height > height_tol)

    counts: dict = {}
    empty = Polygon()
    vertices = np.concatenate(light_pieces) if kind == "area" else L[None]
    vertices = np.unique(np.round(vertices, 15), axis=0)
    # Point shadows S_i(O) for every light vertex i and occluder piece O.
    # one batch of half-plane clips for every (light vertex, piece) and (light piece, piece) set
    sets = [s for vtx in vertices for s in _separating_planes_memo(vtx[None], pieces, tol)]
    if kind == "area":
        sets += [s for lp in light_pieces for s in _separating_planes_memo(lp, pieces, tol)]
    regions = _halfplane_regions(sets, receiver, box, counts)
    P = len(pieces)
    point_shadows = [regions[i * P : (i + 1) * P] for i in range(len(vertices))]
    if kind == "point":
        umbra = clean_polygonal(shapely.union_all(point_shadows[0]) if pieces else empty, ref_area)
        penumbra, band, n_eee, refined, piece_shadows = empty, empty, 0, False, []
    else:
        off = len(vertices) * P
        per_light_regions = [regions[off + i * P : off + (i + 1) * P] for i in range(len(light_pieces))]
        piece_shadows = list(shapely.union_all(_object_array(per_light_regions), axis=0)) if pieces else []
        shadow = clean_polygonal(shapely.union_all(piece_shadows) if pieces else empty, ref_area)
        if pieces:
            shadows_vp = _object_array(point_shadows)  # [vertex, piece]
            u_sup = clean_polygonal(shapely.intersection_all(shapely.union_all(shadows_vp, axis=1)), ref_area)
            # own umbrae: of each convex piece, and of each closed convex solid as a whole
            groups = _closed_convex_groups_memo(pieces, n_r, d_r, tol)
            grouped = {j for g in groups for j in g}
            units = groups + [[j] for j in range(len(pieces)) if j not in grouped]
            # per unit and vertex the union of its pieces' point shadows (None pads: union_all ignores it), then
            # per unit the intersection over vertices, all in two array calls
            idx = np.full((len(units), max(len(u) for u in units)), -1)
            for r, unit in enumerate(units):
                idx[r, : len(unit)] = unit
            per_unit = np.where(idx[None] >= 0, shadows_vp[:, idx], None)  # [vertex, unit, member]
            own = shapely.intersection_all(shapely.union_all(per_unit, axis=2), axis=0)
            u_inf = clean_polygonal(shapely.union_all(own), ref_area)
        else:
            u_sup = u_inf = empty
        band = clean_polygonal(shapely.difference(u_sup, u_inf), ref_area)
        # Slivers thinner than the tolerance are overlay noise, not EEE bands.
        band = clean_polygonal(shapely.buffer(shapely.buffer(band, -0.05 * eec_tol), 0.05 * eec_tol), ref_area)
        band = clean_polygonal(shapely.intersection(band, u_sup), ref_area)
        n_eee = len(shapely.get_parts(band)) if not band.is_empty else 0
        refined = bool(refine_eee and n_eee)
        if refined:
            umbra = _refine_umbra(
                band, u_inf, receiver, L, pieces, piece_shadows, eec_tol, ref_area, umbra_memo, max_umbra_work
            )
            if umbra is None:
                refined, umbra = False, u_sup
        else:
            umbra = u_sup
        umbra = clean_polygonal(shapely.intersection(umbra, shadow), ref_area)
        penumbra = clean_polygonal(shapely.difference(shadow, umbra), ref_area)

    boundaries = _boundaries([umbra, shapely.union(umbra, penumbra)], domain, scale=1.0 + margin)
    return ShadowRegions(
        umbra=umbra,
        penumbra=penumbra,
        boundaries=boundaries,
        domain=domain,
        n_ev=counts.get(1, 0),
        n_ve=counts.get(2, 0),
        n_eee=n_eee,
        eee_region=band,
        umbra_refined=refined,
        n_occluders=len(occ),
        umbra_exact=n_eee == 0 or refined,
        piece_shadows=tuple(piece_shadows) if n_eee else (),
    )


def _boundaries(regions: list[BaseGeometry], domain: Polygon, scale: float) -> list[LineString]:
    """Edges of the regions that lie inside the domain (the domain's border removed)."""
    lines = [r.boundary for r in regions if not r.is_empty]
    if not lines:
        return []
    merged = shapely.union_all(lines)
    border = domain.exterior.buffer(1e-10 * scale)
    inner = shapely.difference(merged, border)
    lines = [g for g in shapely.get_parts(inner) if g.geom_type in ("LineString", "MultiLineString")]
    if not lines:
        return []
    inner = shapely.line_merge(shapely.union_all(lines))
    return [g for g in shapely.get_parts(inner) if g.geom_type == "LineString" and g.length > 1e-10 * scale]
