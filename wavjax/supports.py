"""Support polygons of patches as padded edge arrays (the kernels' exact Lambert term) and projections.

A patch's real support (``Hierarchy.support[i]``, a shapely polygon in the node's (s, t) unit square, None
for the full parallelogram) becomes its directed boundary edges f[E, 4] = (s0, t0, s1, t1): every ring
(exteriors counter-clockwise, holes clockwise, all parts of a multipolygon), so that Lambert's contour
formula summed over the edges is the exact point-to-support form factor. Batches gather them from one
per-node array, padded to a power-of-two edge count with a validity mask; padded edges are zero-length.
A masked receiver's received function is the projection over its real support (``support_projection``),
its moments taken by ``receive_rules`` from the values at its quadrature nodes.
"""

from __future__ import annotations

import numpy as np
import shapely

__all__ = [
    "UNIT_SQUARE_EDGES",
    "support_edges",
    "support_edges_many",
    "support_projection",
    "support_projections",
    "receive_rules",
    "fitted_weights",
    "fitted_weights_many",
    "integrate_many",
    "SupportEdges",
    "edge_bucket",
]

# Eigenvalues of a support's Gram matrix below this fraction of the largest are dropped (a sliver's
# polynomials across it are undetermined; inverting them would amplify the quadrature's noise).
PROJECTION_RCOND = 1e-4

# padded values per einsum call of integrate_many (a bound on its memory: 8 bytes each)
INTEGRATE_CHUNK = 1 << 22

# the full parallelogram, counter-clockwise in (s, t) as the kernels' corner order
UNIT_SQUARE_EDGES = np.array([[0.0, 0.0, 1.0, 0.0], [1.0, 0.0, 1.0, 1.0], [1.0, 1.0, 0.0, 1.0], [0.0, 1.0, 0.0, 0.0]])


def edge_bucket(n: int) -> int:
    """Padded edge count: the next power of two, at least 4 (one compile per bucket)."""
    return max(4, 1 << max(0, int(n - 1).bit_length()))


def _polygons(geoms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The polygons of each geometry as ``support_edges`` reads them (the polygonal parts of a collection, each
    multipolygon's parts), in order: (polygons, index of their geometry)."""
    parts, own = shapely.get_parts(geoms, return_index=True)
    tid = shapely.get_type_id(parts)
    keep = (tid == 3) | (tid == 6)
    polys, j = shapely.get_parts(parts[keep], return_index=True)
    return polys, own[keep][j]


def support_edges_many(supports) -> tuple[np.ndarray, np.ndarray]:
    """``support_edges`` of many supports (None: the unit square) in a few array calls: the edges of all, f[E, 4],
    and the index of each edge's support, i[E] (each support's edges in ``support_edges``' order)."""
    sup = np.asarray(supports, dtype=object)
    full = shapely.is_missing(sup)
    real = np.nonzero(~full)[0]
    polys, own = _polygons(sup[real])
    seen = np.bincount(own, minlength=len(real)) > 0
    if not seen.all():
        bad = real[~seen & ~shapely.is_empty(sup[real])]
        if len(bad):
            g = sup[bad[0]]
            raise ValueError(f"support_edges: support must be a polygon or multipolygon, got {g.geom_type}")
    polys = shapely.orient_polygons(polys)  # exterior counter-clockwise, holes clockwise
    rings, r_poly = shapely.get_rings(polys, return_index=True)
    xy, r_of = shapely.get_coordinates(rings, return_index=True)
    n = np.bincount(r_of, minlength=len(rings)) - 1  # shapely closes rings with a copy of the first vertex
    start = np.cumsum(n + 1) - (n + 1)
    ok = n >= 3
    n_ok, start_ok = n[ok], start[ok]
    first = np.repeat(np.cumsum(n_ok) - n_ok, n_ok)
    pos = np.arange(int(n_ok.sum())) - first  # vertex within its ring
    a = np.repeat(start_ok, n_ok) + pos
    b = np.repeat(start_ok, n_ok) + (pos + 1) % np.repeat(n_ok, n_ok)
    e = np.concatenate([xy[a], xy[b]], axis=1)
    e_own = real[own[r_poly[ok]]].repeat(n_ok)
    if not full.any():
        return e, e_own
    # the full squares' edges, merged in support order
    e = np.concatenate([e, np.tile(UNIT_SQUARE_EDGES, (int(full.sum()), 1))])
    e_own = np.concatenate([e_own, np.repeat(np.nonzero(full)[0], 4)])
    o = np.argsort(e_own, kind="stable")
    return e[o], e_own[o]


def support_edges(support) -> np.ndarray:
    """Directed boundary edges f[E, 4] of a support polygon in (s, t); the unit square's for None.

    Raises ValueError for a support that is not polygonal (nothing to integrate over).
    """
    if support is None:
        return UNIT_SQUARE_EDGES.copy()
    if support.is_empty:
        return np.zeros((0, 4))
    return support_edges_many([support])[0]


def integrate_many(geoms, f, n: int) -> np.ndarray:
    """``quadrature.integrate_over`` of many geometries in one triangulation call: f[len(geoms), ...].

    f(st f[N, 2], index of each point's geometry i[N]) -> f[N, ...]; the same rule (constrained Delaunay
    triangles, n x n collapsed Gauss rule), summed per geometry.
    """
    from .quadrature import triangle_rule

    geoms = np.asarray(geoms, dtype=object)
    parts, own = shapely.get_parts(geoms, return_index=True)
    keep = (shapely.get_type_id(parts) == 3) & (shapely.area(parts) > 0)
    parts, own = parts[keep], own[keep]
    tris, j = shapely.get_parts(shapely.constrained_delaunay_triangles(parts), return_index=True)
    xy = shapely.get_coordinates(tris).reshape(-1, 4, 2)[:, :3]
    pts, w = triangle_rule(xy, n)
    owner = np.repeat(own[j], n * n)
    if not len(w):
        return np.zeros((len(geoms),) + np.shape(f(np.zeros((1, 2)), np.zeros(1, np.int64)))[1:])
    vals = f(pts, owner)
    out = np.zeros((len(geoms),) + vals.shape[1:])
    cnt = np.bincount(owner, minlength=len(geoms))
    pos = np.arange(len(w)) - np.repeat(np.cumsum(cnt) - cnt, cnt)  # points come grouped by geometry
    # zero-padded rows summed by one einsum: each geometry's sum in integrate_over's order, to the bit
    per = max(1, INTEGRATE_CHUNK // max(1, int(cnt.max()) * int(np.prod(vals.shape[1:]))))
    for g0 in range(0, len(geoms), per):  # chunks bound the padded block's memory
        sel = (owner >= g0) & (owner < g0 + per)
        W = np.zeros((min(per, len(geoms) - g0), int(cnt.max())))
        F = np.zeros(W.shape + vals.shape[1:])
        W[owner[sel] - g0, pos[sel]] = w[sel]
        F[owner[sel] - g0, pos[sel]] = vals[sel]
        out[g0 : g0 + len(W)] = np.einsum("gq,gq...->g...", W, F)
    return out


def fitted_weights_many(supports, q: int, boxes) -> np.ndarray:
    """``fitted_weights`` of many (support, box) pairs in a few array calls: f[len(supports), q*q]."""
    from .basis import legendre_2d
    from .quadrature import gauss_square

    sup = np.asarray(supports, dtype=object)
    bx = np.asarray(boxes, np.float64).reshape(-1, 4)  # (s0, s1, t0, t1)
    st, w = gauss_square(q)
    out = np.ones((len(sup), len(w)))
    if not len(sup):
        return out
    s0, s1, t0, t1 = bx.T
    rect = shapely.box(s0, t0, s1, t1)
    todo = np.nonzero(~shapely.contains(sup, rect))[0]  # a box inside: the moments of the whole box, the Gauss weights
    cell = shapely.intersection(sup[todo], rect[todo])
    out[todo] = 0.0
    live = ~shapely.is_empty(cell) & (shapely.area(cell) > 0)
    todo, cell = todo[live], cell[live]
    if not len(todo):
        return out

    def Lq(p, g):  # the box's own Legendre polynomials at points of the cell of pair todo[g]
        i = todo[g]
        return legendre_2d(q, (p[:, 0] - s0[i]) / (s1[i] - s0[i]), (p[:, 1] - t0[i]) / (t1[i] - t0[i]))

    b = integrate_many(cell, Lq, q + 1) / ((s1 - s0) * (t1 - t0))[todo, None]  # moments in the box's (s, t)
    A = (w[:, None] * legendre_2d(q, st[:, 0], st[:, 1])).T  # A[a, i] = w_i L_a(x_i)
    out[todo] = np.linalg.solve(np.broadcast_to(A, (len(todo),) + A.shape), b[..., None])[..., 0]
    return out


def fitted_weights(support, q: int, box=(0.0, 1.0, 0.0, 1.0)) -> np.ndarray:
    """Masked weights of the q x q Gauss nodes of ``box`` = (s0, s1, t0, t1) for the real support: f[q*q].

    Moment fitting: w_i m_i integrates every tensor polynomial of degree < q per axis exactly over the
    support's part in the box (the nodes are unisolvent for that space), where the fraction of each node's
    cell inside the support (``quadrature.mask_weights``) does not even integrate a constant exactly; 1 for a
    box inside the support. Weights can be negative or above 1 near the support's boundary.
    """
    return fitted_weights_many([support], q, [box])[0]


def support_projections(supports, k: int) -> np.ndarray:
    """``support_projection`` of many supports in a few array calls: f[len(supports), n2, n2]."""
    from .basis import legendre_2d

    n2 = k * k
    sup = np.asarray(supports, dtype=object)
    out = np.broadcast_to(np.eye(n2), (len(sup), n2, n2)).copy()
    real = np.nonzero([s is not None for s in sup])[0]
    todo = real[~shapely.contains(sup[real], shapely.box(0.0, 0.0, 1.0, 1.0))]  # else the orthonormal basis
    if not len(todo):
        return out

    def LL(st, g):
        L = legendre_2d(k, st[:, 0], st[:, 1])
        return L[:, :, None] * L[:, None, :]

    G = integrate_many(sup[todo], LL, 2 * k)
    m = G[:, :, 0]
    w, V = np.linalg.eigh(G)
    keep = w > PROJECTION_RCOND * w.max(axis=1, keepdims=True)
    nk = keep.sum(axis=1)  # eigh sorts ascending: the kept eigenvalues are the last nk
    P = np.zeros_like(G)
    for c in np.unique(nk):  # one product per count kept (at most n2), each as one support's
        g = nk == c
        Vk, wk = V[g][:, :, n2 - c :], w[g][:, n2 - c :]
        P[g] = (Vk / wk[:, None, :]) @ np.swapaxes(Vk, 1, 2)
    m0 = np.where(m[:, 0] > 0, m[:, 0], 1.0)
    P[:, 0] += (np.eye(n2)[0] - (m[:, None, :] @ P)[:, 0]) / m0[:, None]
    P[m[:, 0] <= 0] = 0.0
    out[todo] = P
    return out


def receive_rules(supports, k: int, q: int, projections=None) -> np.ndarray:
    """Per support, the matrix R f[n2, q*q] taking a function's values f_i at the q x q Gauss nodes of the unit
    square to the coefficients of its projection over the real support: R = P M, P = ``support_projections``,
    M[a, i] = int_S L_a l_i with l_i the nodes' Lagrange polynomials (tensor degree < q): f[len(supports), n2, Q].

    That is: interpolate the values by a tensor polynomial of degree < q per axis, project the interpolant
    exactly over S. Exact for every such f. The node weights of ``fitted_weights`` integrate only degree < q
    exactly, so w_i m_i L_a(x_i) f_i (the moment of L_a f, degree up to k + q - 2) is not exact even for a
    linear f at M3 (k = q = 3): measured 1.5 % L2 on a triangle, 15 % on a sliver. For a box inside the
    support M = (w_i L_a(x_i)), the square's Gauss projection. y_0 = sum_i M[0, i] f_i is the fitted
    weights' rule, so the received power stays the incident power of the same nodes. projections: the
    supports' ``support_projections`` where the caller has them (else computed).
    """
    from .basis import legendre_2d
    from .quadrature import gauss_square

    n2, Q = k * k, q * q
    st, w = gauss_square(q)
    sup = np.asarray(supports, dtype=object)
    out = np.broadcast_to((w[:, None] * legendre_2d(k, st[:, 0], st[:, 1])).T, (len(sup), n2, Q)).copy()
    real = np.nonzero([s is not None for s in sup])[0]
    todo = real[~shapely.contains(sup[real], shapely.box(0.0, 0.0, 1.0, 1.0))]
    if not len(todo):
        return out
    C = np.linalg.inv(legendre_2d(q, st[:, 0], st[:, 1]))  # l_i(x) = legendre_2d(q, x) @ C[:, i]

    def LL(p, g):
        return legendre_2d(k, p[:, 0], p[:, 1])[:, :, None] * (legendre_2d(q, p[:, 0], p[:, 1]) @ C)[:, None, :]

    M = integrate_many(sup[todo], LL, k + q)
    P = support_projections(sup[todo], k) if projections is None else np.asarray(projections)[todo]
    out[todo] = P @ M
    return out


def support_projection(support, k: int) -> np.ndarray:
    """f[n2, n2] mapping y_a = int_S L_a f (over the real support S, in the node's (s, t)) to the coefficients
    of f's L2 projection over S: G^-1 with G[a, b] = int_S L_a L_b (identity for None, the full square).

    A near-singular G (a sliver) is inverted on its well-determined part and the constant corrected, so
    that the projection's integral over S is y_0 exactly (the received power matches the incident power).
    """
    return support_projections([support], k)[0]


class SupportEdges:
    """Per-node support edges of a hierarchy, computed once per node and gathered per batch."""

    def __init__(self, hierarchy):
        self.h = hierarchy
        self.edges = np.zeros((0, 4, 4))  # f[nodes, E_cap, 4], zero-padded
        self.count = np.zeros(0, np.int64)  # real edges per node
        self.full = np.zeros(0, bool)  # node's support is its whole parallelogram
        self.done = np.zeros(0, bool)
        self.proj = np.zeros((0, hierarchy.n2, hierarchy.n2))  # support_projection per node
        self.rule = np.zeros((0, hierarchy.n2, hierarchy.Q))  # the receivers' projection rule per node
        self.m_q = np.ones((0, hierarchy.Q))  # fitted_weights per node (1 for full nodes)
        self.fit = np.zeros(0, bool)  # node uses fitted weights and the support projection
        self.fine = np.ones((0, 4 * hierarchy.Q))  # fine_masks per node
        self.fine_done = np.zeros(0, bool)

    def _ensure(self, idx: np.ndarray):
        n = self.h.size
        if len(self.done) < n:
            grow = n - len(self.done)
            self.edges = np.concatenate([self.edges, np.zeros((grow,) + self.edges.shape[1:])])
            self.count = np.concatenate([self.count, np.zeros(grow, np.int64)])
            self.full = np.concatenate([self.full, np.zeros(grow, bool)])
            self.done = np.concatenate([self.done, np.zeros(grow, bool)])
            self.proj = np.concatenate([self.proj, np.zeros((grow,) + self.proj.shape[1:])])
            self.rule = np.concatenate([self.rule, np.zeros((grow,) + self.rule.shape[1:])])
            self.m_q = np.concatenate([self.m_q, np.ones((grow,) + self.m_q.shape[1:])])
            self.fit = np.concatenate([self.fit, np.zeros(grow, bool)])
        new = np.unique(idx[~self.done[idx]])  # once per node, never per link: all new nodes in one pass
        if not len(new):
            return
        sup = np.empty(len(new), dtype=object)
        sup[:] = [self.h.support[int(i)] for i in new]
        full = shapely.is_missing(sup)
        self.done[new] = True
        self.full[new], self.fit[new], self.count[new] = full, False, 4
        self.edges[new] = 0.0
        self.edges[new, :4] = UNIT_SQUARE_EDGES
        self.proj[new] = np.eye(self.h.n2)
        self.m_q[new] = self.h.m_q[new]
        self.rule[new] = receive_rules([None], self.h.k, self.h.q)[0] * self.m_q[new][:, None, :]
        new, sup = new[~full], sup[~full]  # the rest: nodes with a real support
        if not len(new):
            return
        e, own = support_edges_many(sup)
        cnt = np.bincount(own, minlength=len(new))
        if len(cnt) and cnt.max() > self.edges.shape[1]:
            cap = edge_bucket(int(cnt.max()))
            self.edges = np.concatenate([self.edges, np.zeros((len(self.edges), cap - self.edges.shape[1], 4))], 1)
        self.edges[new] = 0.0
        self.edges[new[own], np.arange(len(own)) - np.repeat(np.cumsum(cnt) - cnt, cnt)] = e
        self.count[new] = cnt
        # masked input polygons (and their regular children); discontinuity pieces keep cell fractions
        fit = ~self.h.in_piece(new)
        self.fit[new] = fit
        if fit.any():
            self.proj[new[fit]] = support_projections(sup[fit], self.h.k)
            self.m_q[new[fit]] = fitted_weights_many(
                sup[fit], self.h.q, np.tile([0.0, 1.0, 0.0, 1.0], (int(fit.sum()), 1))
            )
            self.rule[new[fit]] = receive_rules(sup[fit], self.h.k, self.h.q, self.proj[new[fit]])

    def fine_masks(self, idx) -> np.ndarray:
        """f[len(idx), 4 * Q]: the weights of ``quadrature.fine_square``'s nodes (the q x q rule on each quarter)
        for each node's real support: ones for a full node, fitted weights for a masked input polygon, cell
        fractions (``quadrature.mask_weights_boxes``) for a discontinuity piece. Computed once per node."""
        from .quadrature import influence_cells

        idx = np.asarray(idx, np.int64)
        self._ensure(idx)
        Q = self.h.Q
        if len(self.fine) < len(self.done):
            grow = len(self.done) - len(self.fine)
            self.fine = np.concatenate([self.fine, np.ones((grow, 4 * Q))])
            self.fine_done = np.concatenate([self.fine_done, np.zeros(grow, bool)])
        new = np.unique(idx[~self.fine_done[idx] & ~self.full[idx]])  # full nodes keep their ones
        if len(new):
            sup = np.empty(len(new), dtype=object)
            sup[:] = [self.h.support[int(i)] for i in new]
            fit = self.fit[new]
            boxes = np.array([(0, 0.5, 0, 0.5), (0.5, 1, 0, 0.5), (0, 0.5, 0.5, 1), (0.5, 1, 0.5, 1)], float)
            nf = int(fit.sum())
            if nf:
                m = fitted_weights_many(np.repeat(sup[fit], 4), self.h.q, np.tile(boxes, (nf, 1)))
                self.fine[new[fit]] = m.reshape(nf, 4 * Q)
            if nf < len(new):  # the cells of influence of every quarter's nodes, as mask_weights_boxes
                cells = influence_cells(self.h.q)
                b = boxes[:, None]
                cs0, cs1 = (
                    b[..., 0] + (b[..., 1] - b[..., 0]) * cells[None, :, 0],
                    b[..., 0] + (b[..., 1] - b[..., 0]) * cells[None, :, 1],
                )
                ct0, ct1 = (
                    b[..., 2] + (b[..., 3] - b[..., 2]) * cells[None, :, 2],
                    b[..., 2] + (b[..., 3] - b[..., 2]) * cells[None, :, 3],
                )
                c = np.stack([cs0, cs1, ct0, ct1], axis=-1).reshape(-1, 4)
                rect = shapely.box(c[:, 0], c[:, 2], c[:, 1], c[:, 3])[None]
                inside = shapely.area(shapely.intersection(rect, sup[~fit][:, None]))
                self.fine[new[~fit]] = np.clip(inside / ((c[:, 1] - c[:, 0]) * (c[:, 3] - c[:, 2])), 0.0, 1.0)
            self.fine_done[new] = True
        return self.fine[idx]

    def is_full(self, idx) -> np.ndarray:
        """b[len(idx)]: the node's whole parallelogram is its support."""
        idx = np.asarray(idx, np.int64)
        self._ensure(idx)
        return self.full[idx]

    def gather(self, idx, minimum: int = 4) -> tuple[np.ndarray, np.ndarray]:
        """Edges f[len(idx), E, 4] and their validity f[len(idx), E] (1.0 / 0.0), E = edge_bucket of the
        largest count (at least ``minimum``)."""
        idx = np.asarray(idx, np.int64)
        self._ensure(idx)
        cnt = self.count[idx]
        E = edge_bucket(max(int(cnt.max()) if len(cnt) else 0, minimum))
        out = np.zeros((len(idx), E, 4))
        w = min(E, self.edges.shape[1])
        out[:, :w] = self.edges[idx, :w]
        ok = (np.arange(E)[None, :] < cnt[:, None]).astype(np.float64)
        return out, ok

    def fitted(self, idx) -> np.ndarray:
        """b[len(idx)]: the node's support is a masked input polygon (fitted weights, support projection)."""
        idx = np.asarray(idx, np.int64)
        self._ensure(idx)
        return self.fit[idx]

    def weights(self, idx) -> np.ndarray:
        """f[len(idx), Q]: ``fitted_weights`` of each node's quadrature nodes."""
        idx = np.asarray(idx, np.int64)
        self._ensure(idx)
        return self.m_q[idx]

    def projection(self, idx) -> np.ndarray:
        """f[len(idx), n2, n2]: ``support_projection`` of each node."""
        idx = np.asarray(idx, np.int64)
        self._ensure(idx)
        return self.proj[idx]

    def receive_rule(self, idx) -> np.ndarray:
        """f[len(idx), n2, Q]: each node's projection rule (``receive_rules`` for a masked input polygon; the
        q x q Gauss moments w_i m_i L_a(x_i) with its node weights for full nodes and discontinuity pieces,
        whose projection is the identity)."""
        idx = np.asarray(idx, np.int64)
        self._ensure(idx)
        return self.rule[idx]

    def bucket_of(self, idx) -> np.ndarray:
        """Edge bucket of each node: i[len(idx)] (to group a batch's links by padded size)."""
        idx = np.asarray(idx, np.int64)
        self._ensure(idx)
        c = self.count[idx]
        return np.maximum(4, 1 << np.maximum(0, np.ceil(np.log2(np.maximum(c, 1))).astype(np.int64)))
