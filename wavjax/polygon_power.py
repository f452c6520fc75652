"""Exact power of unoccluded area links whose receiver or emitter is a masked support (a polygon inside its
parallelogram): triangles, non-parallelogram quads, their sub-patches and discontinuity pieces.

``energy.area_link_power`` integrates over whole parallelograms. Here both patches are their real support
polygons: the power an emitter with unshot radiosity U sends into the receiver's real support is

    P = int_E U(y) F(y -> R) dy        (over the emitter, unless it is BIG times the larger)
      = int_R [U(y*) F(x -> E) + int_E (U(y) - U(y*)) G(x, y) dy] dx   (over the receiver, y* nearest to x)

with F Lambert's contour formula summed over the support's boundary edges (any polygon, holes and several
parts included: padded edges have zero length and add nothing) and the integrals over a support by a
collapsed Gauss rule on an exact triangulation of it (every node inside, positive weights), so a closed
scene's form factors from each emitter node sum to one and the shot's power is delivered. A whole node
gets the same cells, all whole.

An emitter that crosses the receiver's plane (a floor patch running under a block whose side face
receives): its part behind that plane sees nothing of the receiver's front, so the rule is over the part in
front only (``clipped_rule``, cached per node and receiver surface), and the jump of the form factor where
the two meet (about 1/2 to 0 at a contact edge) lies on the rule's boundary instead of inside a cell.

The rule of a node is a function of its support (and, clipped, of the receiver's plane) alone (``node_rule``,
cached on the hierarchy), so the oracle, ``exact_power.power_rows`` (the frozen transport's power links)
and the Galerkin mode's rebuilt power links compute the same numbers.
"""

from __future__ import annotations

import numpy as np
import shapely

from . import polygon_power_kernel
from .basis import legendre_2d
from .energy import lambert_edges, nearest_st
from .quadrature import gauss_square, triangle_rule

__all__ = [
    "POLY_DEPTH",
    "MAX_WORK",
    "node_rule",
    "whole_rule",
    "leaf_rule",
    "clipped_rule",
    "clipped_rules",
    "front_parts",
    "crosses_plane",
    "gather_rule",
    "rules",
    "link_power",
    "kernel_link_power",
    "node_link_power",
]

POLY_DEPTH = 2  # levels of cells of a masked support's rule (``_support_rule``): 16 cells
BIG = 4.0  # over the receiver where the emitter's support is this many times larger
MAX_WORK = 4_000_000  # links x nodes x nodes (or edges) per chunk: bounds the temporaries
# multiply-adds per link in a block of the remainder: one BLAS thread (OpenBLAS threads from 2**18), whose
# second thread on a loaded machine stalls the product for a time slice; and temporaries that stay in cache
REM_PRODUCT = 1 << 17
JIT = True  # node_link_power by the jitted kernels (polygon_power_kernel); False: by link_power, the numpy reference
# node pairs of a batch (bound) from which the kernels are used: below, a few calls' fixed cost exceeds numpy's
JIT_WORK = 1 << 16


def _support_rule(support, q: int, depth: int = POLY_DEPTH) -> tuple[np.ndarray, np.ndarray]:
    """A rule over the support (node's (s, t)): st f[N, 2], w f[N] (weights sum to the support's area).

    The square split in 4 ** depth cells: a cell inside the support gets the q x q Gauss rule (a tensor rule
    along the parallelogram's sides, where supports meet other walls: the form factor's logarithmic edge), a
    cut cell the collapsed rule of order q + 1 on an exact triangulation of its piece; cells outside none."""
    return _support_rules([support], q, depth)[0]


def _support_rules(supports: list, q: int, depth: int = POLY_DEPTH) -> list:
    """``_support_rule`` of several supports, each level's cells of all of them in one shapely call."""
    empty = (np.zeros((0, 2)), np.zeros(0))
    g_st, g_w = gauss_square(q)
    live = [i for i, sp in enumerate(supports) if sp is not None and not sp.is_empty]
    quarters = np.array([(s0, s0 + 0.5, t0, t0 + 0.5) for t0 in (0.0, 0.5) for s0 in (0.0, 0.5)])
    owner = np.repeat(np.asarray(live, np.int64), 4)  # cells of each support, in its visiting order
    cells = np.tile(quarters, (len(live), 1))
    geoms = np.empty(len(supports), object)  # None where a support is missing or empty
    for i in live:
        geoms[i] = supports[i]
    for level in range(1, depth + 1):  # a few levels of cells, all supports at once
        box = shapely.box(cells[:, 0], cells[:, 2], cells[:, 1], cells[:, 3])
        sup = geoms[owner]
        inside = shapely.contains(sup, box) if level == depth else np.zeros(len(cells), bool)
        piece = np.empty(len(cells), object)
        cut = np.nonzero(~inside)[0]
        piece[cut] = shapely.intersection(sup[cut], box[cut])
        keep = inside.copy()
        keep[cut] = ~shapely.is_empty(piece[cut]) & (shapely.area(piece[cut]) > 0)
        if level < depth:
            sel = np.nonzero(keep)[0]
            s0, s1, t0, t1 = cells[sel].T
            sm, tm = 0.5 * (s0 + s1), 0.5 * (t0 + t1)
            kids = np.stack(
                [np.stack(c, axis=1) for c in ((s0, sm, t0, tm), (sm, s1, t0, tm), (s0, sm, tm, t1), (sm, s1, tm, t1))],
                axis=1,
            )
            cells, owner = kids.reshape(-1, 4), np.repeat(owner[sel], 4)
            continue
        leaf = np.nonzero(keep)[0]  # the leaf cells, in each support's order (owner is sorted)
        return _leaf_rules(cells[leaf], inside[leaf], piece[leaf], owner[leaf], len(supports), g_st, g_w, q + 1)
    return [empty for _ in supports]


def _leaf_rules(cells, inside, piece, owner, n: int, g_st, g_w, order: int) -> list:
    """The rules of ``_support_rules``' leaf cells (s0, s1, t0, t1) f[C, 4] (sorted by owner i[C]): the Gauss
    rule g_st, g_w on a cell inside, the collapsed rule of ``order`` on the triangulated piece of a cut one;
    concatenated per support in cell order: [(st f[N, 2], w f[N])] * n. Every cell's triangles and rule in a
    few array calls (the same numbers as ``triangle_rule(triangulate(piece))`` per cell)."""
    s0, s1, t0, t1 = cells.T
    ins = np.nonzero(inside)[0]
    cut = np.nonzero(~inside)[0]
    tris, tri_cell = _triangulate_many(piece[cut])
    t_pts, t_w = triangle_rule(tris, order)
    per_tri = order * order
    count = np.where(inside, len(g_w), 0)
    np.add.at(count, cut, per_tri * np.bincount(tri_cell, minlength=len(cut)))
    start = np.concatenate([[0], np.cumsum(count)])
    pts, w = np.zeros((start[-1], 2)), np.zeros(start[-1])
    pos = start[ins][:, None] + np.arange(len(g_w))[None, :]
    pts[pos, 0] = s0[ins, None] + (s1 - s0)[ins, None] * g_st[None, :, 0]
    pts[pos, 1] = t0[ins, None] + (t1 - t0)[ins, None] * g_st[None, :, 1]
    w[pos] = g_w[None, :] * (s1 - s0)[ins, None] * (t1 - t0)[ins, None]
    if len(tris):  # a cut cell's triangles are contiguous and in its order: its points follow its start
        first = np.searchsorted(tri_cell, np.arange(len(cut)))
        rank = np.arange(len(tris)) - first[tri_cell]
        tpos = (start[cut][tri_cell] + rank * per_tri)[:, None] + np.arange(per_tri)[None, :]
        pts[tpos.ravel()], w[tpos.ravel()] = t_pts, t_w
    ends = np.bincount(owner, weights=count, minlength=n).astype(np.int64).cumsum()
    bounds = np.concatenate([[0], ends])
    return [(pts[bounds[i] : bounds[i + 1]], w[bounds[i] : bounds[i + 1]]) for i in range(n)]


def _triangulate_many(pieces) -> tuple[np.ndarray, np.ndarray]:
    """``quadrature.triangulate`` of each piece at once: triangles f[T, 3, 2] (each piece's in its order) and
    their piece i[T]."""
    if len(pieces) == 0:
        return np.zeros((0, 3, 2)), np.zeros(0, np.int64)
    parts, own = shapely.get_parts(pieces, return_index=True)
    ok = (shapely.get_type_id(parts) == 3) & (shapely.area(parts) > 0)  # polygons with an area
    parts, own = parts[ok], own[ok]
    tri, sub = shapely.get_parts(shapely.constrained_delaunay_triangles(parts), return_index=True)
    ring = shapely.get_exterior_ring(tri)
    if len(tri) and np.any(shapely.get_num_coordinates(ring) != 4):
        raise ValueError("polygon_power: a constrained Delaunay triangle without 4 ring coordinates")
    xy = shapely.get_coordinates(ring).reshape(-1, 4, 2)[:, :3]
    return xy, own[sub].astype(np.int64)


_WHOLE_RULES: dict = {}  # (q, depth) -> the rule of a whole node (every whole node's is the same)


def whole_rule(q: int, depth: int = POLY_DEPTH) -> tuple[np.ndarray, np.ndarray]:
    """``_support_rule`` of the whole unit square (a node whose support is its parallelogram), made once per
    (q, depth) and shared, read-only: the same numbers as the shapely path on the unit box."""
    r = _WHOLE_RULES.get((int(q), int(depth)))
    if r is None:
        st, w = _support_rule(shapely.box(0.0, 0.0, 1.0, 1.0), q, depth)
        st.flags.writeable = w.flags.writeable = False
        r = _WHOLE_RULES[(int(q), int(depth))] = (st, w)
    return r


def node_rule(h, i: int, q: int) -> tuple[np.ndarray, np.ndarray]:
    """The rule of node i over its real support: (st f[N, 2], w f[N]), weights summing to the support's area
    in the node's (s, t) (1 for a whole node: ``whole_rule``), ``_support_rule``. Cached on the hierarchy."""
    cache = _rule_cache(h, q)
    r = cache.get(int(i))
    if r is None:
        sup = h.support[int(i)]
        r = cache[int(i)] = whole_rule(q) if sup is None else _support_rule(sup, q)
    return r


def _rule_cache(h, q: int) -> dict:
    """The hierarchy's cache of ``node_rule`` for quadrature order q: {node: (st, w)}."""
    cache = getattr(h, "_poly_rules", None)
    if cache is None or cache[0] != q:
        cache = h._poly_rules = (q, {})
    return cache[1]


def _node_rules(h, idx, q: int) -> None:
    """``node_rule`` of nodes idx made and cached, those not yet cached in one ``_support_rules`` call."""
    cache = _rule_cache(h, q)
    miss = [int(i) for i in idx if int(i) not in cache]
    if not miss:
        return
    whole = [i for i in miss if h.support[i] is None]  # the shared rule of a whole node, no shapely work
    cache.update((i, whole_rule(q)) for i in whole)
    masked = [i for i in miss if h.support[i] is not None]
    if masked:
        cache.update(zip(masked, _support_rules([h.support[i] for i in masked], q), strict=True))


def _front_part(h, i: int, r: int):
    """The part of node i's square (s, t) in [0, 1]^2 in front of node r's plane, a shapely polygon."""
    o, u, v = h.origin[i], h.u[i], h.v[i]
    n = np.cross(h.u[r], h.v[r])
    n = n / np.linalg.norm(n)
    c0, cu, cv = float((o - h.origin[r]) @ n), float(u @ n), float(v @ n)
    pts = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]
    d = [c0 + cu * a + cv * b for a, b in pts]
    out = []
    for j in range(4):  # Sutherland-Hodgman against one line: the square's four corners
        (a, da), (b, db) = (pts[j], d[j]), (pts[(j + 1) % 4], d[(j + 1) % 4])
        if da >= 0:
            out.append(a)
        if (da >= 0) != (db >= 0):
            f = da / (da - db)
            out.append((a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])))
    return shapely.Polygon(out) if len(out) >= 3 else shapely.Polygon()


def clipped_rule(h, i: int, r: int, q: int) -> tuple[np.ndarray, np.ndarray]:
    """``node_rule`` of node i over the part of its support in front of receiver node r's plane (the plane of
    r's surface: cached per node and receiver surface)."""
    cache = getattr(h, "_poly_clip_rules", None)
    if cache is None or cache[0] != q:
        cache = h._poly_clip_rules = (q, {})
    key = (int(i), int(h.surface[int(r)]))
    out = cache[1].get(key)
    if out is None:
        sup = h.support[int(i)]
        sup = shapely.box(0.0, 0.0, 1.0, 1.0) if sup is None else sup
        out = cache[1][key] = _support_rule(shapely.intersection(sup, _front_part(h, int(i), int(r))), q)
    return out


def clipped_rules(h, pairs, q: int) -> list:
    """``clipped_rule`` of several (node, receiver node) pairs: [(st, w)], those not yet cached made in one
    ``_support_rules`` call (the same numbers as one at a time). pairs: a list of (node, receiver node), or
    two arrays (nodes i[M], receiver nodes i[M])."""
    cache = getattr(h, "_poly_clip_rules", None)
    if cache is None or cache[0] != q:
        cache = h._poly_clip_rules = (q, {})
    if isinstance(pairs, tuple) and len(pairs) == 2 and isinstance(pairs[0], np.ndarray):
        nodes, recs = (np.asarray(x, np.int64) for x in pairs)
    else:
        nodes = np.array([int(i) for i, _ in pairs], np.int64)
        recs = np.array([int(r) for _, r in pairs], np.int64)
    keys = list(zip(nodes.tolist(), h.surface[recs].tolist(), strict=True))
    miss, at = {}, []
    for j, key in enumerate(keys):  # a loop over the batch's distinct pairs (dict look-ups only)
        if key not in cache[1] and key not in miss:
            miss[key] = len(at)
            at.append(j)
    if miss:
        at = np.asarray(at, np.int64)
        sup = np.array([shapely.box(0.0, 0.0, 1.0, 1.0) if h.support[i] is None else h.support[i] for i in nodes[at]])
        parts = shapely.intersection(sup, front_parts(h, nodes[at], recs[at]))
        cache[1].update(zip(miss, _support_rules(list(parts), q), strict=True))
    return [cache[1][key] for key in keys]


def front_parts(h, nodes, recs) -> np.ndarray:
    """``_front_part`` of nodes i[M] and receiver nodes i[M], in array operations: shapely polygons o[M] (the same
    coordinates: the same float64 operations in the same order, the dot products summed left to right)."""
    o, u, v = h.origin[nodes], h.u[nodes], h.v[nodes]
    ur, vr = h.u[recs], h.v[recs]
    n = np.stack(
        [ur[:, 1] * vr[:, 2] - ur[:, 2] * vr[:, 1], ur[:, 2] * vr[:, 0] - ur[:, 0] * vr[:, 2],
         ur[:, 0] * vr[:, 1] - ur[:, 1] * vr[:, 0]], axis=1,
    )  # fmt: skip
    n = n / np.sqrt(n[:, 0] * n[:, 0] + n[:, 1] * n[:, 1] + n[:, 2] * n[:, 2])[:, None]
    dot = lambda a: a[:, 0] * n[:, 0] + a[:, 1] * n[:, 1] + a[:, 2] * n[:, 2]  # noqa: E731
    c0, cu, cv = dot(o - h.origin[recs]), dot(u), dot(v)
    pts = np.array([(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)])
    d = np.stack([c0 + cu * a + cv * b for a, b in pts], axis=1)  # f[M, 4]
    M = len(nodes)
    out = np.zeros((M, 8, 2))  # Sutherland-Hodgman against one line: corner j, then edge j's crossing
    keep = np.zeros((M, 8), bool)
    for j in range(4):  # the square's four edges
        a, b = pts[j], pts[(j + 1) % 4]
        da, db = d[:, j], d[:, (j + 1) % 4]
        keep[:, 2 * j] = da >= 0
        out[:, 2 * j] = a
        cross = (da >= 0) != (db >= 0)
        with np.errstate(divide="ignore", invalid="ignore"):  # rows that do not cross this edge are not kept
            f = da / (da - db)
            out[:, 2 * j + 1, 0] = a[0] + f * (b[0] - a[0])
            out[:, 2 * j + 1, 1] = a[1] + f * (b[1] - a[1])
        keep[:, 2 * j + 1] = cross
    count = keep.sum(axis=1)
    res = np.empty(M, object)
    res[count < 3] = shapely.Polygon()  # fewer than 3 corners in front: empty (as ``_front_part``)
    ok = np.nonzero(count >= 3)[0]
    if len(ok):
        k = keep[ok]
        rings = shapely.linearrings(out[ok][k], indices=np.repeat(np.arange(len(ok)), k.sum(axis=1)))
        res[ok] = shapely.polygons(rings)
    return res


def crosses_plane(h, supports, e_idx, r_idx) -> np.ndarray:
    """b[L]: emitter node e_idx's support has points on both sides of receiver node r_idx's plane."""
    e_idx, r_idx = np.asarray(e_idx, np.int64), np.asarray(r_idx, np.int64)
    if len(e_idx) == 0:
        return np.zeros(0, bool)
    eg, rg = h.geom(e_idx), h.geom(r_idx)
    ee, eok = supports.gather(e_idx)
    ea = _to3(eg, ee[..., :2])
    rn = np.cross(rg[:, 1], rg[:, 2])
    rn = rn / np.linalg.norm(rn, axis=1)[:, None]
    d = np.einsum("lvc,lc->lv", ea - rg[:, None, 0], rn)
    tol = 1e-9 * np.sqrt(np.linalg.norm(np.cross(eg[:, 1], eg[:, 2]), axis=1))[:, None]
    return np.any((d < -tol) & (eok > 0), axis=1) & np.any((d > tol) & (eok > 0), axis=1)


def leaf_rule(h, i: int, q: int) -> tuple[np.ndarray, np.ndarray]:
    """The q x q rule of a leaf under an inner emitter (``exact_power.LEAF``) with its quadrature masks."""
    st, w = gauss_square(q)
    return st, w * h.m_q[int(i)]


def gather_rule(rules: list) -> tuple[np.ndarray, np.ndarray]:
    """Rules (st, w) of several nodes padded to one size: st f[L, N, 2], w f[L, N] (padded weights 0)."""
    N = max([len(w) for _, w in rules] + [1])
    st, w = np.full((len(rules), N, 2), 0.5), np.zeros((len(rules), N))
    for i, (s, ww) in enumerate(rules):  # a loop over the distinct nodes of a batch at most
        st[i, : len(ww)], w[i, : len(ww)] = s, ww
    return st, w


def _to3(geom, st):
    """Points of parallelograms geom f[L, 3, 3] at st f[L, N, 2]: f[L, N, 3]."""
    return geom[:, None, 0] + st[..., 0, None] * geom[:, None, 1] + st[..., 1, None] * geom[:, None, 2]


def _u_at(st, U, k, A):
    """Radiosity of coefficients U f[L, n2, 3] at st f[L, N, 2] of nodes of area A f[L]: f[L, N, 3]."""
    L, N = st.shape[:2]
    Ls = legendre_2d(k, st[..., 0].ravel(), st[..., 1].ravel()).reshape(L, N, k * k)
    return np.einsum("lna,lac->lnc", Ls, U) / np.sqrt(A)[:, None, None]


def link_power(
    r_geom, r_edges, r_eok, r_st, r_w, e_geom, e_edges, e_eok, e_st, e_w, U_e, k: int, e_cut=None
) -> np.ndarray:
    """Power emitters (parallelograms e_geom f[L, 3, 3], coefficients U_e f[L, n2, C]) send into receivers
    (r_geom), both restricted to their real supports, unoccluded: f[L, C]; NaN where Lambert's formula does
    not apply directly (a support not entirely in front of the other's plane).

    Supports: directed boundary edges (s0, t0, s1, t1) f[L, E, 4] in the node's (s, t) with validity f[L, E]
    (``supports.SupportEdges.gather``); rules: nodes st f[L, N, 2] and weights w f[L, N] over the support in
    (s, t) (``node_rule``; padded weights 0). Over the emitter unless its support is BIG times the larger, then over
    the receiver with the emitter's radiosity at the nearest point subtracted (the rest is smooth). ``e_cut``
    b[L]: the emitter rule covers only the part in front of the receiver's plane (``clipped_rule``): over
    the emitter, whose other part sends the receiver's front nothing."""
    L = len(r_geom)
    if L == 0:
        return np.zeros((0, np.shape(U_e)[2]))
    r_geom, e_geom = np.asarray(r_geom, np.float64), np.asarray(e_geom, np.float64)
    rn, en = np.cross(r_geom[:, 1], r_geom[:, 2]), np.cross(e_geom[:, 1], e_geom[:, 2])
    A_r, A_e = np.linalg.norm(rn, axis=1), np.linalg.norm(en, axis=1)
    rn, en = rn / A_r[:, None], en / A_e[:, None]
    ra, rb = _to3(r_geom, r_edges[..., :2]), _to3(r_geom, r_edges[..., 2:])
    ea, eb = _to3(e_geom, e_edges[..., :2]), _to3(e_geom, e_edges[..., 2:])
    front, big = _sides(r_geom, r_edges, r_eok, r_w, e_geom, e_edges, e_eok, e_w, e_cut)
    dist = lambda p, o, n: np.einsum("lvc,lc->lv", p - o[:, None], n)  # noqa: E731
    y = _to3(e_geom, e_st)  # f[L, Y, 3]
    u_y = _u_at(e_st, U_e, k, A_e)
    # over the emitter: U(y) F(y -> R)
    F = lambert_edges(y, ra, rb, en)
    F = np.where(dist(y, r_geom[:, 0], rn) > 0, F, 0.0)  # a node in the receiver's plane sends nothing
    P = np.einsum("lf,lf,lfc->lc", e_w, F, u_y) * A_e[:, None]
    if big.any():  # ... or over the receiver where the emitter's support is the larger
        b = np.nonzero(big)[0]
        x = _to3(r_geom[b], r_st[b])
        Fx = lambert_edges(x, ea[b], eb[b], rn[b])
        Fx = np.where(dist(x, e_geom[b, 0], en[b]) > 0, Fx, 0.0)
        sn = nearest_st(x, e_geom[b, 0], e_geom[b, 1], e_geom[b, 2])
        u_s = _u_at(sn, U_e[b], k, A_e[b])  # U(y*) f[B, X, 3]
        P_rem = _remainder(x, y[b], rn[b], en[b], e_w[b], u_y[b], u_s) * A_e[b, None, None]
        P[b] = np.einsum("lx,lxc->lc", r_w[b], Fx[..., None] * u_s + P_rem) * A_r[b, None]
    return np.where(front[:, None], P, np.nan)


def _sides(r_geom, r_edges, r_eok, r_w, e_geom, e_edges, e_eok, e_w, e_cut=None) -> tuple[np.ndarray, np.ndarray]:
    """``link_power``'s choices (float64 arguments): (front b[L], where Lambert's formula applies; big b[L],
    where the power is integrated over the receiver)."""
    rn, en = np.cross(r_geom[:, 1], r_geom[:, 2]), np.cross(e_geom[:, 1], e_geom[:, 2])
    A_r, A_e = np.linalg.norm(rn, axis=1), np.linalg.norm(en, axis=1)
    rn, en = rn / A_r[:, None], en / A_e[:, None]
    ra, ea = _to3(r_geom, r_edges[..., :2]), _to3(e_geom, e_edges[..., :2])
    size = np.sqrt(A_e)[:, None]
    dist = lambda p, o, n: np.einsum("lvc,lc->lv", p - o[:, None], n)  # noqa: E731
    r_front = np.all((dist(ra, e_geom[:, 0], en) >= -1e-9 * size) | (r_eok <= 0), axis=1)
    e_front = np.all((dist(ea, r_geom[:, 0], rn) >= -1e-9 * size) | (e_eok <= 0), axis=1)
    cut = np.zeros(len(r_geom), bool) if e_cut is None else np.asarray(e_cut, bool)
    big = (A_e * e_w.sum(axis=1) > BIG * A_r * r_w.sum(axis=1)) & ~cut
    return r_front & (e_front | cut), big


def kernel_link_power(
    r_geom, r_edges, r_eok, r_st, r_w, e_geom, e_edges, e_eok, e_st, e_w, U_e, k: int, e_cut=None
) -> np.ndarray:
    """``link_power`` by the jitted kernels of ``polygon_power_kernel`` (same arguments, same result to
    rounding): f[L, C], NaN where Lambert's formula does not apply (those links are not computed)."""
    L = len(r_geom)
    U_e = np.asarray(U_e, np.float64)
    out = np.full((L, U_e.shape[2]), np.nan)
    if L == 0:
        return out
    r_geom, e_geom = np.asarray(r_geom, np.float64), np.asarray(e_geom, np.float64)
    r_w, e_w = np.asarray(r_w, np.float64), np.asarray(e_w, np.float64)
    front, big = _sides(r_geom, r_edges, r_eok, r_w, e_geom, e_edges, e_eok, e_w, e_cut)
    f = np.nonzero(front)[0]
    if len(f):
        rows_f = polygon_power_kernel.basis_power(
            r_geom[f], r_edges[f], r_eok[f], r_st[f], r_w[f], e_geom[f], e_edges[f], e_eok[f], e_st[f], e_w[f], k,
            big[f],
        )  # fmt: skip
        out[f] = np.einsum("la,lac->lc", rows_f, U_e[f])
    return out


def _remainder(x, y, rn, en, e_w, u_y, u_s):
    """int_E (U(y) - U(y*)) G(x, y) dy at receiver points x f[B, X, 3] from emitter nodes y f[B, Y, 3] of
    weights e_w f[B, Y] (per unit area), normals rn, en f[B, 3], U at the nodes u_y f[B, Y, C] and at the
    nearest points u_s f[B, X, C]: f[B, X, C].

    In blocks of whole links, or of one link's receiver points, whose f[b, X, Y] temporaries stay in cache and
    whose products (X Y C multiply-adds per link) stay under ``REM_PRODUCT``."""
    B, X, Y, C = x.shape[0], x.shape[1], y.shape[1], u_y.shape[2]
    pairs = max(1, REM_PRODUCT // max(C, 1))
    out = np.empty(u_s.shape)
    if X * Y <= pairs:
        step = pairs // max(X * Y, 1)
        for a in range(0, B, step):  # blocks of links
            c = slice(a, a + step)
            out[c] = _remainder_block(x[c], y[c], rn[c], en[c], e_w[c], u_y[c], u_s[c])
        return out
    step = max(1, pairs // Y)
    for i in range(B):  # blocks of one link's receiver points: a link has X Y > pairs here
        for a in range(0, X, step):
            c = slice(a, a + step)
            l = slice(i, i + 1)
            out[l, c] = _remainder_block(x[l, c], y[l], rn[l], en[l], e_w[l], u_y[l], u_s[l, c])
    return out


def _remainder_block(x, y, rn, en, e_w, u_y, u_s):
    """``_remainder`` of one block, per component on f[b, X, Y] arrays, in place (a stacked length-3 axis, and
    einsum over it, is several times slower); the cosines' (y - x).n as differences of heights over a common
    origin (one subtraction per pair)."""
    o = x[:, :1]
    h = lambda p, n: np.einsum("lpc,lc->lp", p - o, n)  # noqa: E731
    cx = h(y, rn)[:, None, :] - h(x, rn)[:, :, None]
    cy = h(x, en)[:, :, None] - h(y, en)[:, None, :]
    d = np.subtract(y[:, None, :, 0], x[:, :, None, 0])
    r2 = d * d
    for c in (1, 2):
        np.subtract(y[:, None, :, c], x[:, :, None, c], out=d)
        d *= d
        r2 += d
    np.maximum(cx, 0.0, out=cx)
    np.maximum(cy, 0.0, out=cy)
    cx *= cy
    # r2 = 0 only where y = x, whose cosines are then exactly 0: G = 0 there (no distance is near 1e-150)
    np.maximum(r2, 1e-150, out=r2)
    r2 *= r2
    cx /= r2
    cx *= (e_w / np.pi)[:, None, :]
    # G.U(y) - U(y*) sum G, as power_kernel's receiver side: one batched product instead of f[B, X, Y, C]
    return np.matmul(cx, u_y) - u_s * cx.sum(axis=2)[..., None]


def rules(h, idx, kind, q: int) -> tuple[np.ndarray, np.ndarray]:
    """Padded rules of nodes idx i[L]: ``node_rule`` (kind "node") or ``leaf_rule`` (kind "leaf"), looked up
    once per distinct node: st f[L, N, 2], w f[L, N]."""
    idx = np.asarray(idx, np.int64)
    u, inv = np.unique(idx, return_inverse=True)
    get = node_rule if kind == "node" else leaf_rule
    if kind == "node":
        _node_rules(h, u, q)
    st, w = gather_rule([get(h, i, q) for i in u])  # a loop over distinct nodes
    return st[inv], w[inv]


def node_link_power(h, supports, r_idx, e_idx, U_e, e_rule, q: int, e_cut=None) -> np.ndarray:
    """``link_power`` of hierarchy nodes: receivers r_idx i[L] on their ``node_rule``, emitters e_idx i[L]
    with coefficients U_e f[L, n2, C] on e_rule = (st f[L, N, 2], w f[L, N]) (``rules``); supports: the
    hierarchy's ``SupportEdges``. Chunked so that temporaries stay bounded (the result does not depend on
    it); ``e_cut`` b[L]: e_rule is ``clipped_rule`` (``link_power``): f[L, C]."""
    r_idx, e_idx = np.asarray(r_idx, np.int64), np.asarray(e_idx, np.int64)
    cut = np.zeros(len(r_idx), bool) if e_cut is None else np.asarray(e_cut, bool)
    L = len(r_idx)
    out = np.zeros((L, np.shape(U_e)[2]))
    if L == 0:
        return out
    rs, rw = rules(h, r_idx, "node", q)
    es, ew = e_rule
    re, rok = supports.gather(r_idx)
    ee, eok = supports.gather(e_idx)
    nx, ny = _used(rw), _used(ew)
    ner, nee = _used(rok), _used(eok)
    if JIT and int((ny * (nx + ner)).sum()) >= JIT_WORK:  # tiles of any rule sizes: one batch
        return kernel_link_power(h.geom(r_idx), re, rok, rs, rw, h.geom(e_idx), ee, eok, es, ew, U_e, h.k, cut)
    # rows padded to the batch's largest rule: grouped by their own sizes, each group cut to its largest
    group = np.ceil(np.log2(np.maximum(nx, 1)) * 4) * 64 + np.ceil(np.log2(np.maximum(ny, 1)) * 4)
    for g in np.unique(group):  # a few size classes
        rows = np.nonzero(group == g)[0]
        X, Y, Er, Ee = (max(int(n[rows].max()), 1) for n in (nx, ny, ner, nee))
        step = max(1, MAX_WORK // (max(X, Er) * max(Y, 8)))
        for a in range(0, len(rows), step):  # bounded temporaries
            c = rows[a : a + step]
            out[c] = link_power(
                h.geom(r_idx[c]), re[c, :Er], rok[c, :Er], rs[c, :X], rw[c, :X], h.geom(e_idx[c]), ee[c, :Ee],
                eok[c, :Ee], es[c, :Y], ew[c, :Y], U_e[c], h.k, cut[c],
            )  # fmt: skip
    return out


def _used(w) -> np.ndarray:
    """Per row of w f[L, N], the length of its part up to the last nonzero entry (padding is at the end): i[L]."""
    nz = w != 0
    return np.where(nz.any(axis=1), w.shape[1] - np.argmax(nz[:, ::-1], axis=1), 0)
