"""The light of an inner emitter node as its leaves send it, for links that visibility leaves partly occluded.

Hierarchical transport from an emitter node uses the node's own coefficients: the average of the unshot
radiosity of the leaves under it. Where that light is correlated with the kernel (a wall lit from above sends
more from its top, which far receivers see less foreshortened), the node's function delivers less than its
leaves would. Unoccluded links get their exact power from the leaves (``exact_power``); a partly occluded link
gets none and keeps V(x) H_node(x), with V(x) the visible fraction of the leaves' light (the ray backend
weights its samples by U at the leaves, ``visibility.unshot_weights``). Measured on the triangle Cornell box
(M1, float64, the back wall's first shot, 296 partly occluded links, 239 of them from the wall's root): 3.4 %
of the shot lost on those links against a float64 brute force, 2.8 % of it this level mismatch.

``leaf_ratio`` gives, at the receiver's points, the ratio of the irradiance from the leaves' light to that from
the node's function, both summed over the same points of the leaves' real supports:
rho(x) = sum_j w_j G(x, y_j) U_leaf(y_j) / sum_j w_j G(x, y_j) U_node(y_j), per channel. The transport then
multiplies H_node(x) by V(x) rho(x) = V(x) H_leaf(x) / H_node(x), whose quadrature error is that of a ratio of
two integrals with one rule (smooth where G is). Leaf emitters have rho = 1.

The V of those links is the ray backend's 16-sample grid on the node's square, each sample weighted by the
leaves' U at its point: on a triangle's root only 6-10 of them fall inside, and the error (+4.3 % of the
floor's shot in the triangle Cornell box, one sign for every link from the node) does not go away with more
samples or rotated grids. ``visible_leaf_light`` samples V where the light is instead: one ray per leaf (per
subtree above ``MAX_STRATA`` leaves), or with ``per_point`` (the solver's choice when more visibility samples
than the default are asked for) one ray per point of the leaf rule, weighted by the light that leaf or point
sends to the receiver point on the same rule as rho, so V and rho come from the same leaves.
"""

from __future__ import annotations

import numpy as np
import shapely

from .basis import legendre_2d
from .quadrature import gauss_square, triangle_rule
from .refine import has_support

__all__ = [
    "POINT_ORDER",
    "MAX_STRATA",
    "front_samples",
    "leaf_points",
    "leaves_rule",
    "leaf_ratio",
    "leaf_strata",
    "visible_leaf_light",
]

_CHUNK = 1_000_000  # link points x leaf points per numpy pass
POINT_ORDER = 3  # Gauss points per axis on each leaf (a collapsed rule per triangle on masked leaves): rho to ~2e-5 at
# a distance of twice the leaf's size (tests/test_leaf_light.py)
MAX_STRATA = 256  # visibility samples per emitter node in visible_leaf_light: one per leaf up to this many, else one
# per subtree at the deepest cut of the node's tree that has at most this many; with ``per_point`` a ray to every
# rule point where there are at most this many (finer per link, but at 16 samples the 14 Cornell shots came out no
# closer to Monte Carlo, escaped 0.40 % against 0.32 %, x1.2 the time: so only where more samples are asked for;
# benchmarks/README.md)


def _st(p, o, u, v):
    """(s, t) of the points p f[M,3] in the parallelogram (o, u, v f[3]): f[M,2]."""
    d = p - o
    uu, uv, vv = u @ u, u @ v, v @ v
    du, dv = d @ u, d @ v
    det = uu * vv - uv * uv
    return np.stack([(vv * du - uv * dv) / det, (uu * dv - uv * du) / det], axis=1)


def leaf_points(h, node: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points y f[N,3] on the real supports of the non-empty leaves under ``node``, their weights w f[N] (area
    element) and the leaves' unshot radiosity there U_leaf f[N,3]."""
    return _leaf_rule(h, node)[:3]


def _leaf_rule(h, node: int):
    """``leaf_points`` and the leaf each point lies on i[N] (each leaf's points one run)."""
    nodes = np.concatenate(h.descendants_by_level(np.array([node], np.int64)))
    leaves = nodes[(h.n_children[nodes] == 0) & ~h.empty[nodes]]
    y, w, u, pos = leaves_rule(h, leaves)
    return y, w, u, leaves[pos]


def leaves_rule(h, leaves: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``leaf_points``' rule on the leaves i[M] themselves (repeats allowed), all at once: points y f[N,3] on their
    real supports, weights w f[N] (area element), the leaves' unshot radiosity there U_leaf f[N,3] and the
    position in leaves of the leaf each point lies on i[N] (whole parallelograms first, then masked ones)."""
    leaves = np.asarray(leaves, np.int64)
    st_g, w_g = gauss_square(POINT_ORDER)
    masked = has_support(h, leaves)
    whole = np.nonzero(~masked)[0]  # whole parallelograms: one rule for all, as arrays
    pos = [np.repeat(whole, len(w_g))]
    st_all, w_all = [np.tile(st_g, (len(whole), 1))], [np.tile(w_g, len(whole))]
    if masked.any():  # masked leaves: an exact triangulation of each support (``quadrature.triangulate``'s)
        ml = np.nonzero(masked)[0]
        geoms = np.empty(len(ml), dtype=object)
        geoms[:] = [h.support[int(n)] for n in leaves[ml]]
        parts, of = shapely.get_parts(geoms, return_index=True)
        keep = (shapely.get_type_id(parts) == 3) & (shapely.area(parts) > 0)  # polygons with area
        tris, j = shapely.get_parts(shapely.constrained_delaunay_triangles(parts[keep]), return_index=True)
        st, w = triangle_rule(shapely.get_coordinates(tris).reshape(-1, 4, 2)[:, :3], POINT_ORDER)
        pos.append(np.repeat(ml[of[keep][j]], POINT_ORDER * POINT_ORDER))
        st_all.append(st)
        w_all.append(w)
    pos, st, w = np.concatenate(pos).astype(np.int64), np.concatenate(st_all), np.concatenate(w_all)
    if len(w) == 0:
        return np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), pos
    own = leaves[pos]
    y = h.origin[own] + st[:, :1] * h.u[own] + st[:, 1:] * h.v[own]
    Lq = legendre_2d(h.k, st[:, 0], st[:, 1])  # f[N, n2]
    u = np.einsum("qa,qac->qc", Lq, h.U[own]) / np.sqrt(h.area[own])[:, None]
    return y, w * h.area[own], u, pos


def leaf_strata(h, node: int, max_strata: int | None = None, per_point: bool = False):
    """The leaf rule of ``node`` (``leaf_points``: y f[N,3], w f[N], U_leaf f[N,3]) grouped into strata for
    visibility: the stratum of each point i[N] (0 .. S-1, each stratum's points one run, starting at
    starts i[S]) and one sample point per stratum c f[S,3], the stratum's rule point nearest its centroid
    (so inside its real support). A stratum is a leaf, or where the node has more than ``max_strata``
    (default ``MAX_STRATA``) leaves, the subtree at the deepest cut of the node's tree that has at most that
    many (leaves above the cut stay strata of their own). With ``per_point`` each rule point is a stratum of its
    own where the node has at most ``max_strata`` of them. Returns (c, starts, stratum, y, w, U_leaf)."""
    max_strata = MAX_STRATA if max_strata is None else max_strata
    if max_strata < 1:
        raise ValueError(f"leaf_strata: max_strata must be >= 1, got {max_strata}")
    y, w, u, own = _leaf_rule(h, node)
    if len(w) == 0:
        return np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros(0, np.int64), y, w, u
    if per_point and len(w) <= max_strata:  # a ray to every point of the rule
        return y, np.arange(len(w)), np.arange(len(w)), y, w, u
    depth = h.level[own] - h.level[node]
    key = own.copy()
    for cut in range(int(depth.max()), -1, -1):  # the tree's depth under the node, not the links
        anc = own.copy()
        for _ in range(int(depth.max()) - cut):  # each point's ancestor at depth min(depth, cut)
            up = h.level[anc] - h.level[node] > cut
            anc = np.where(up, h.parent[anc], anc)
        key = anc
        if len(np.unique(anc)) <= max_strata:
            break
    order = np.argsort(key, kind="stable")  # strata as runs (a leaf's points already are one)
    y, w, u, key = y[order], w[order], u[order], key[order]
    new = np.r_[True, key[1:] != key[:-1]]
    starts = np.nonzero(new)[0]
    stratum = np.cumsum(new) - 1
    area = np.add.reduceat(w, starts)
    cen = np.add.reduceat(w[:, None] * y, starts, axis=0) / area[:, None]
    d2 = np.sum((y - cen[stratum]) ** 2, axis=1)
    best = np.minimum.reduceat(d2, starts)
    pick = np.nonzero(d2 <= best[stratum])[0]
    first = np.full(len(starts), -1, np.int64)
    first[stratum[pick[::-1]]] = pick[::-1]  # the first point of each stratum at its least distance
    return y[first], starts, stratum, y, w, u


def front_samples(c, starts, stratum, y, w, p0, n_r) -> np.ndarray:
    """Each link's visibility samples f[l, S, 3]: ``leaf_strata``'s c f[S,3], except that a stratum whose sample
    lies on or behind the link's receiver plane (through p0 f[l,3], normal n_r f[l,3]) while some of its rule
    points lie in front gets the rule point in front nearest the centroid of its front part. Such a stratum's
    light I_s comes from its front points only (G is zero behind the receiver), and the centroid's ray
    crossed what stands on the receiver's plane (the triangle Cornell box: floor leaves straddling the plane
    of a block face, their samples under or behind the block, so V = 0 where float64 segments to the
    stratum's lit part see it all). starts, stratum, y, w as ``leaf_strata`` returns them."""
    L, S = len(p0), len(c)
    out = np.array(np.broadcast_to(c, (L, S, 3)))
    if L == 0 or S == 0:
        return out
    n = n_r / np.maximum(np.linalg.norm(n_r, axis=1), 1e-300)[:, None]
    scale = np.max(np.abs(y - y.mean(axis=0))) + 1e-300
    tol = 1e-9 * scale
    dy = np.einsum("nc,lc->ln", y, n) - np.einsum("lc,lc->l", p0, n)[:, None]  # f[l, N]
    dc = np.einsum("sc,lc->ls", c, n) - np.einsum("lc,lc->l", p0, n)[:, None]  # f[l, S]
    front = dy > tol
    wf = np.where(front, w[None, :], 0.0)
    area = np.add.reduceat(wf, starts, axis=1)  # f[l, S]: each stratum's area in front
    move = (dc <= tol) & (area > 0)
    if not move.any():
        return out
    cen = np.stack([np.add.reduceat(wf * y[None, :, k], starts, axis=1) for k in range(3)], axis=-1)
    cen = cen / np.where(area > 0, area, 1.0)[..., None]  # f[l, S, 3]
    d2 = np.sum((y[None] - cen[:, stratum]) ** 2, axis=-1)
    d2 = np.where(front, d2, np.inf)
    best = np.minimum.reduceat(d2, starts, axis=1)  # f[l, S]
    pos = np.where(front & (d2 <= best[:, stratum]), np.arange(len(w))[None, :], len(w))
    first = np.minimum.reduceat(pos, starts, axis=1)  # the first front point at the least distance
    li, si = np.nonzero(move)
    out[li, si] = y[first[li, si]]
    return out


def leaf_ratio(h, e_idx: np.ndarray, x: np.ndarray, n_r: np.ndarray, n_e: np.ndarray) -> np.ndarray:
    """rho f[L, P, 3] (module docstring) for links from the emitter nodes e_idx i[L] to receiver points x
    f[L, P, 3] with receiver / emitter normals n_r, n_e f[L, 3]. 1 for leaf emitters, and where the node's
    function sends nothing to x (no ratio to take)."""
    e_idx = np.asarray(e_idx, np.int64)
    L, P = x.shape[:2]
    out = np.ones((L, P, 3))
    for e in np.unique(e_idx[h.n_children[e_idx] > 0]):  # once per distinct inner emitter node
        y, w, u_leaf = leaf_points(h, int(e))
        if len(w) == 0:
            continue
        st = _st(y, h.origin[e], h.u[e], h.v[e])
        u_node = legendre_2d(h.k, st[:, 0], st[:, 1]) @ h.U[e] / np.sqrt(h.area[e])
        all_links = np.nonzero(e_idx == e)[0]
        step = max(1, _CHUNK // (P * len(w)))
        for a in range(0, len(all_links), step):  # bounded temporaries: chunks of links
            links = all_links[a : a + step]
            g = _kernel(y, w, x[links], n_r[links], n_e[links]).reshape(-1, len(w))
            out[links] = _ratio((g @ u_leaf).reshape(len(links), P, 3), (g @ u_node).reshape(len(links), P, 3))
    return out


def _kernel(y, w, xl, n_r, n_e) -> np.ndarray:
    """w_j cos_x cos_y / r^4 (times r^2 in the numerators: G's point-to-point kernel) from the points y f[N,3]
    (weights w f[N]) to xl f[l,P,3] with normals n_r, n_e f[l,3]: f[l, P, N]. Per component, not einsums over
    a length-3 axis (7x slower here)."""
    d = [y[None, None, :, c] - xl[:, :, None, c] for c in range(3)]  # f[l, P, N] each
    r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
    nr, ne = n_r[:, None, None, :], n_e[:, None, None, :]
    cx = np.maximum(d[0] * nr[..., 0] + d[1] * nr[..., 1] + d[2] * nr[..., 2], 0.0)
    cy = np.maximum(-(d[0] * ne[..., 0] + d[1] * ne[..., 1] + d[2] * ne[..., 2]), 0.0)
    return w * cx * cy / np.where(r2 > 0, r2 * r2, np.inf)


def _ratio(num, den):
    """num / den where den carries light (1 elsewhere: no ratio to take) and num >= 0."""
    ok = den > 1e-12 * np.maximum(np.abs(num), 1e-300)
    return np.where(ok & (num >= 0), num / np.where(ok, den, 1.0), 1.0)


def visible_leaf_light(
    h, e_idx, x, xv, n_r, n_e, V, blocked, max_strata: int | None = None, per_point: bool = False
) -> np.ndarray:
    """V(x) rho(x) with V sampled where the leaves' light is: f[L, P, 3] for links from the inner emitter
    nodes e_idx i[L] (a leaf emitter's link keeps V) to receiver points x f[L,P,3], whose visibility rays
    start at xv f[L,P,3] (the backend's points: moved inside masked supports, testing points off the edges).

    One visibility sample per stratum of the node's leaves (``leaf_strata``: each leaf, or each subtree where
    there are more than ``max_strata``, default ``MAX_STRATA``; with ``per_point`` each point of the leaf rule
    where there are at most that many), weighted by the light that
    stratum sends to xv: I_s(xv) = sum over its leaf-rule points of w_j G(xv, y_j) U_leaf(y_j), per channel,
    clipped at zero. V_leaf = sum_s seen_s I_s / sum_s I_s, and the result is V_leaf times ``leaf_ratio``'s
    rho (at x, the points where the transport takes H). So V and rho come from the same leaves and the
    same light; the backend's 16-sample grid on the node's square weighted by point values of U (a root whose
    triangle holds 6-10 of them: +4.3 % of a floor shot in the triangle Cornell box) is not used here.
    V f[L,P] or f[L,P,3]: the backend's fraction, kept where the strata send x no light.
    A stratum that straddles a link's receiver plane gets, for that link, a sample in front of it
    (``front_samples``): the part behind sends nothing, and a ray to it only crosses what lies behind.
    blocked(links i[l], c f[l,S,3]) -> b[l,P,S]: whether the ray from xv[links] to each link's sample is blocked."""
    e_idx = np.asarray(e_idx, np.int64)
    L, P = x.shape[:2]
    out = np.array(np.broadcast_to(V[..., None] if V.ndim == 2 else V, (L, P, 3)), np.float64)
    for e in np.unique(e_idx[h.n_children[e_idx] > 0]):  # once per distinct inner emitter node
        c, starts, stratum, y, w, u_leaf = leaf_strata(h, int(e), max_strata, per_point)
        if len(w) == 0:
            continue
        st = _st(y, h.origin[e], h.u[e], h.v[e])
        u_node = legendre_2d(h.k, st[:, 0], st[:, 1]) @ h.U[e] / np.sqrt(h.area[e])
        all_links = np.nonzero(e_idx == e)[0]
        c_l = front_samples(c, starts, stratum, y, w, xv[all_links, 0], n_r[all_links])
        seen = ~np.asarray(blocked(all_links, c_l), bool)  # b[l, P, S], one backend call per node
        step = max(1, _CHUNK // (P * len(w)))
        for a in range(0, len(all_links), step):  # bounded temporaries: chunks of links
            sl = slice(a, a + step)
            links = all_links[sl]
            g = _kernel(y, w, x[links], n_r[links], n_e[links]).reshape(-1, len(w))
            rho = _ratio((g @ u_leaf).reshape(len(links), P, 3), (g @ u_node).reshape(len(links), P, 3))
            gv = _kernel(y, w, xv[links], n_r[links], n_e[links])
            I = np.maximum(np.add.reduceat(gv[..., None] * u_leaf, starts, axis=2), 0.0)  # f[l, P, S, 3]
            tot = I.sum(axis=2)
            vis = np.einsum("lpsc,lps->lpc", I, seen[sl].astype(np.float64))
            Vl = np.where(tot > 0, vis / np.where(tot > 0, tot, 1.0), out[links])
            out[links] = Vl * rho
    return out
