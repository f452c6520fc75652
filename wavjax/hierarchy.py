"""Struct-of-arrays patch trees for all surfaces, with regular 2x2 splits.

Node arrays grow by doubling; Python drives allocation, kernels see slices.
Every node carries its parallelogram (origin, u, v), radiosity B and unshot
radiosity U as n2 coefficients per colour, the masked weights of its real
support (quadrature nodes and testing points), and how it relates to its
parent: ``push_idx`` / ``pull_idx`` index a table of two-scale matrices, so
regular children and discontinuity pieces [HA04 3.2.4] share one push-pull,
and ``kind`` (a ``SplitKind``) says which of the two splits made it.

Memory as stored (``memory_bytes``), per node:
    geometry 9 floats + B and U (2 * 3 * n2 floats) + support moments (n2 floats)
    + quadrature and testing masks (Q + T floats) + 6 int32 (parent, first child, child count, surface,
    push, pull) ; plus every special push/pull matrix of discontinuity splits.
"""

from __future__ import annotations

import enum

import numpy as np
import shapely

from .basis import CHILD_OFFSETS, legendre, legendre_2d, push_matrices
from .footprints import Footprints, find_footprints, support_less_cut
from .geometry import Parallelogram, clean_polygonal, surface_parallelogram, to_local
from .quadrature import (
    N_TEST,
    gauss_1d,
    gauss_square,
    integrate_over,
    mask_weights,
    point_mask,
    support_masks,
    test_points,
)

__all__ = ["Hierarchy", "SplitKind"]


class SplitKind(enum.IntEnum):
    """How a node came from its parent (``Hierarchy.kind``, uint8)."""

    ROOT = 0  # a surface's root
    REGULAR = 1  # a quarter of a regular 2x2 split, with the regular two-scale pull
    MASKED = 2  # a quarter of a node with a polygonal input support: its pull projects over that support
    PIECE = 3  # a discontinuity piece [HA04 3.2.3], with special push and pull matrices


def polygon_moments(geoms, k: int) -> np.ndarray:
    """int_g L_i(s) L_j(t) ds dt (index i * k + j) of each polygonal geometry, exact: f[n, k*k].

    Green's theorem on every ring at once: int_g f = sum over edges of int F dt with F(s, t) = int_0^s f(x, t) dx,
    exteriors counter-clockwise and holes clockwise whatever their stored orientation; k Gauss points on an edge
    and k on [0, s] are exact for the degrees involved (2k - 1 along an edge). Lines and points add nothing.
    """
    geoms = np.asarray(geoms, dtype=object)
    out = np.zeros((len(geoms), k * k))
    parts, g_of = shapely.get_parts(geoms, return_index=True)
    poly = shapely.get_type_id(parts) == 3
    parts, g_of = parts[poly], g_of[poly]
    if not len(parts):
        return out
    rings, p_of = shapely.get_rings(parts, return_index=True)
    exterior = np.r_[True, p_of[1:] != p_of[:-1]]  # get_rings lists each polygon's exterior first
    xy, r_of = shapely.get_coordinates(rings, return_index=True)
    same = r_of[1:] == r_of[:-1]  # consecutive coordinates of one (closed) ring are its edges
    a, b, e_ring = xy[:-1][same], xy[1:][same], r_of[:-1][same]
    signed = np.bincount(e_ring, weights=a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1], minlength=len(rings))
    sense = np.where(exterior, 1.0, -1.0) * np.sign(signed)
    x, w = gauss_1d(k)
    s = a[:, 0, None] + x[None] * (b - a)[:, 0, None]  # [E, G] edge points
    t = a[:, 1, None] + x[None] * (b - a)[:, 1, None]
    F = s[..., None] * np.einsum("h,eghi->egi", w, legendre(k, s[..., None] * x))  # int_0^s L_i: [E, G, k]
    per_edge = np.einsum("g,egi,egj->eij", w, F, legendre(k, t)).reshape(-1, k * k)
    per_edge *= ((b - a)[:, 1] * sense[e_ring])[:, None]
    np.add.at(out, g_of[p_of[e_ring]], per_edge)
    return out


def _support_data(supports: list, k: int, q: int) -> list[tuple]:
    """(moments f[k*k], quadrature mask f[q*q], testing mask f[T], empty) of many supports in a few array calls.

    Exact moments by Green's theorem (``polygon_moments``) where the support is valid, else as
    ``_support_moments`` (its cleaned-copy fallback); masks exactly as ``mask_weights`` / ``point_mask``.
    """
    if not supports:
        return []
    arr = np.asarray(supports, dtype=object)
    area = shapely.area(arr)
    moments = polygon_moments(arr, k)
    moments[area <= 0] = 0.0
    for i in np.nonzero(~shapely.is_valid(arr) & (area > 0))[0]:
        moments[i] = _support_moments(supports[i], k)
    m_q, m_t = support_masks(arr, q, test_points(N_TEST))
    return list(zip(moments, m_q, m_t, area <= 1e-12, strict=True))


def _support_moments(support, k: int) -> np.ndarray:
    """int_support L_a(s, t) ds dt for a polygonal support, exact (triangulated, collapsed Gauss rule)."""
    if support.is_empty or support.area <= 0:
        return np.zeros(k * k)
    f = lambda st: legendre_2d(k, st[:, 0], st[:, 1])  # noqa: E731
    try:
        return integrate_over(support, f, k + 1)
    except shapely.errors.GEOSException:  # a nearly degenerate ring: triangulate a cleaned copy
        return integrate_over(shapely.make_valid(shapely.simplify(support, 1e-9)), f, k + 1)


def _masked_pulls(k: int, support, pieces) -> list[np.ndarray]:
    """Pull matrices of a regular split of a node whose real support is a polygon: f[n2, n2] per child.

    The parent's function is the L2 projection of its children's over the real support (not over the
    parallelogram, where the empty or cut children's functions would dilute it): b = G^-1 sum_c M_c b_c, with
    G^-1 from ``supports.support_projection`` (power over the support preserved exactly) and
    M_c[a, d] = 2 int_{S_c} L_a L^c_d (S_c the child's piece in the parent's (s, t); 2 = the ratio of the
    basis' scale factors).
    """
    from .supports import support_projection

    P = support_projection(support, k)
    L = lambda st: legendre_2d(k, st[:, 0], st[:, 1])  # noqa: E731
    out = []
    for (s0, t0), piece in zip(CHILD_OFFSETS, pieces, strict=True):
        if piece.is_empty or piece.area <= 1e-12:
            out.append(np.zeros((k * k, k * k)))
            continue
        Lc = lambda st, s0=s0, t0=t0: legendre_2d(k, 2 * st[:, 0] - 2 * s0, 2 * st[:, 1] - 2 * t0)  # noqa: E731
        M = 2.0 * integrate_over(piece, lambda st, Lc=Lc: L(st)[:, :, None] * Lc(st)[:, None, :], 2 * k)
        out.append(P @ M)
    return out


def _masked_pulls_many(k: int, supports, pieces) -> np.ndarray:
    """``_masked_pulls`` of many nodes in a few array calls: supports f[n], pieces [n, 4] -> f[n, 4, n2, n2]."""
    from .supports import integrate_many, support_projections

    n2 = k * k
    out = np.zeros((len(supports), 4, n2, n2))
    if not len(supports):
        return out
    P = support_projections(supports, k)
    flat = np.asarray(pieces, dtype=object).reshape(-1)
    live = np.nonzero(~shapely.is_empty(flat) & (shapely.area(flat) > 1e-12))[0]
    c_of = live % 4

    def LLc(st, g):  # L_a in the parent's (s, t) times the child's L^c_d
        L = legendre_2d(k, st[:, 0], st[:, 1])
        off = CHILD_OFFSETS[c_of[g]]
        Lc = legendre_2d(k, 2 * st[:, 0] - 2 * off[:, 0], 2 * st[:, 1] - 2 * off[:, 1])
        return L[:, :, None] * Lc[:, None, :]

    M = 2.0 * integrate_many(flat[live], LLc, 2 * k)
    out.reshape(-1, n2, n2)[live] = P[live // 4] @ M
    return out


_FLOAT_FIELDS = ("origin", "u", "v")


class Hierarchy:
    def __init__(self, scene, k: int, q: int, capacity: int = 1024, footprints: bool = False):
        self.k, self.q = k, q
        self.n2 = k * k
        self.Q = q * q
        self.T = N_TEST * N_TEST
        self.scene = scene
        self.size = 0
        self._alloc(capacity)
        # matrix tables: 0..3 regular push (pull = transpose), further entries from discontinuity splits
        reg = push_matrices(k)
        self.mats: list[np.ndarray] = [reg[c] for c in range(4)] + [reg[c].T.copy() for c in range(4)]
        self.special_bytes = 0
        self.support: list[shapely.Geometry | None] = []  # per node, in the node's own (s, t); None = full
        # node -> ((shooter, emitter node, V), ...): the node lies wholly lit (V = 1) or wholly in the umbra
        # (V = 0) of that emitter node and its descendants; set on discontinuity pieces, inherited by children
        self.known: dict[int, tuple] = {}
        self.roots = np.zeros(len(scene.surfaces), np.int64)
        self.exact = np.zeros(len(scene.surfaces), bool)
        # parts of surfaces closed off by objects standing on them neither receive nor emit (wavjax.footprints)
        self.footprints = find_footprints(scene) if footprints else Footprints((), len(scene.surfaces))
        self.real_area = self.footprints.visible_area(scene)
        st_q, self.w_q = gauss_square(q)
        self.L_q = legendre_2d(k, st_q[:, 0], st_q[:, 1])
        for i, surf in enumerate(scene.surfaces):
            par, exact = surface_parallelogram(surf)
            self.exact[i] = exact
            support = None
            if not exact:
                # the real polygon in the parallelogram's (s, t)
                m = np.stack([par.u, par.v], axis=1)
                st = np.linalg.lstsq(m, (surf.vertices - par.origin).T, rcond=None)[0].T
                support = shapely.Polygon(st)
            cut = self.footprints.cut(i)
            if cut is not None:
                support = support_less_cut(surf, par, support, cut)
            node = self.add(par, surface=i, parent=-1, push_idx=-1, pull_idx=-1, support=support, kind=SplitKind.ROOT)
            self.roots[i] = node
            self.B[node, 0] = surf.emission * np.sqrt(par.area)  # constant E over the patch
            self.U[node, 0] = self.B[node, 0]

    # -- allocation -------------------------------------------------------------------------------------
    def _alloc(self, cap: int):
        self.cap = cap
        n2 = self.n2
        self.origin = np.zeros((cap, 3))
        self.u = np.zeros((cap, 3))
        self.v = np.zeros((cap, 3))
        self.area = np.zeros(cap)
        self.B = np.zeros((cap, n2, 3))
        self.U = np.zeros((cap, n2, 3))
        self.m_q = np.ones((cap, self.Q))
        self.m_t = np.ones((cap, self.T))
        self.moment = np.zeros((cap, self.n2))  # int over the real support (node's s,t) of L_a: exact power
        self.parent = np.full(cap, -1, np.int64)
        self.first_child = np.full(cap, -1, np.int64)
        self.n_children = np.zeros(cap, np.int64)
        self.surface = np.zeros(cap, np.int64)
        self.level = np.zeros(cap, np.int64)
        self.push_idx = np.full(cap, -1, np.int64)
        self.pull_idx = np.full(cap, -1, np.int64)
        self.kind = np.zeros(cap, np.uint8)  # SplitKind
        self.empty = np.zeros(cap, bool)

    def _grow(self, need: int):
        if need <= self.cap:
            return
        cap = self.cap
        while cap < need:
            cap *= 2
        old = {name: getattr(self, name) for name in self._array_names()}
        self._alloc(cap)
        for name, arr in old.items():
            getattr(self, name)[: self.size] = arr[: self.size]

    @staticmethod
    def _array_names():
        return (
            "origin",
            "u",
            "v",
            "area",
            "B",
            "U",
            "m_q",
            "m_t",
            "moment",
            "parent",
            "first_child",
            "n_children",
            "surface",
            "level",
            "push_idx",
            "pull_idx",
            "kind",
            "empty",
        )

    def add(
        self,
        par: Parallelogram,
        *,
        surface: int,
        parent: int,
        push_idx: int,
        pull_idx: int,
        support,
        kind: SplitKind,
        data=None,
    ) -> int:
        """Append a node; data: its support's ``_support_data`` entry when already computed (a split's children
        are computed together)."""
        self._grow(self.size + 1)
        i = self.size
        self.size += 1
        self.origin[i], self.u[i], self.v[i] = par.origin, par.u, par.v
        self.area[i] = par.area
        self.surface[i] = surface
        self.parent[i] = parent
        self.level[i] = 0 if parent < 0 else self.level[parent] + 1
        self.push_idx[i], self.pull_idx[i] = push_idx, pull_idx
        self.kind[i] = kind
        self.support.append(support)
        self.moment[i] = 0.0
        self.moment[i, 0] = 1.0
        if support is not None and data is None:
            self.moment[i] = _support_moments(support, self.k)
            self.m_q[i] = mask_weights(support, (0.0, 1.0, 0.0, 1.0), self.q)
            self.m_t[i] = point_mask(support, test_points(N_TEST))
            self.empty[i] = support.area <= 1e-12
        elif support is not None:
            self.moment[i], self.m_q[i], self.m_t[i], self.empty[i] = data
        return i

    # -- structure --------------------------------------------------------------------------------------
    def par(self, i: int) -> Parallelogram:
        return Parallelogram(self.origin[i], self.u[i], self.v[i])

    def geom(self, idx: np.ndarray) -> np.ndarray:
        """f[len(idx), 3, 3] rows (origin, u, v)."""
        return np.stack([self.origin[idx], self.u[idx], self.v[idx]], axis=1)

    def is_leaf(self, i: int) -> bool:
        return self.n_children[i] == 0

    def children(self, i: int) -> np.ndarray:
        f = self.first_child[i]
        return np.arange(f, f + self.n_children[i]) if f >= 0 else np.zeros(0, np.int64)

    def split_regular(self, i: int) -> np.ndarray:
        """Split node i into its four quarters (if not already split); returns the children."""
        if self.n_children[i]:
            return self.children(i)
        par = self.par(i)
        support = self.support[i]
        first = self.size
        pulls = None
        if support is not None:
            boxes = [shapely.box(s0, t0, s0 + 0.5, t0 + 0.5) for s0, t0 in CHILD_OFFSETS]
            pieces = [shapely.intersection(support, b) for b in boxes]
            pieces = [p if p.geom_type in ("Polygon", "MultiPolygon") else clean_polygonal(p, 0.25) for p in pieces]
            if self.support_kind(i) == "masked":  # discontinuity pieces keep the regular pull
                pulls = _masked_pulls(self.k, support, pieces)
        child_supports = [None] * 4
        if support is not None:
            for c, (s0, t0) in enumerate(CHILD_OFFSETS):
                if pieces[c].area < 0.25 * (1 - 1e-12):
                    # to the child's own (s, t): scale by 2 around its corner
                    child_supports[c] = shapely.affinity.affine_transform(pieces[c], [2, 0, 0, 2, -2 * s0, -2 * t0])
        masked = [c for c in range(4) if child_supports[c] is not None]
        data = dict(zip(masked, _support_data([child_supports[c] for c in masked], self.k, self.q), strict=True))
        for c, (s0, t0) in enumerate(CHILD_OFFSETS):
            sub = par.sub(s0, s0 + 0.5, t0, t0 + 0.5)
            pull = 4 + c
            if pulls is not None:
                self.mats.append(pulls[c])
                self.special_bytes += pulls[c].nbytes
                pull = len(self.mats) - 1
            kind = SplitKind.REGULAR if pulls is None else SplitKind.MASKED
            self._add_child(i, sub, c, pull, child_supports[c], kind, data.get(c), self.mats[c])
        self.first_child[i] = first
        self.n_children[i] = 4
        return np.arange(first, first + 4)

    def split_regular_many(self, nodes) -> None:
        """``split_regular`` of many unsplit nodes, in order, with their supports' geometry in a few array calls:
        the same children, numbering (first + 4 n + c), supports, masks, moments and pull matrices as
        splitting them one after the other."""
        nodes = np.asarray(nodes, np.int64)
        n = len(nodes)
        if n == 0:
            return
        if len(np.unique(nodes)) < n or np.any(self.n_children[nodes] > 0):
            raise ValueError("split_regular_many: nodes must be distinct and not split yet")
        k, first = self.k, self.size
        sup = np.empty(n, dtype=object)
        sup[:] = [self.support[int(i)] for i in nodes]
        has = ~shapely.is_missing(sup)
        hm = np.nonzero(has)[0]
        boxes = shapely.box(
            CHILD_OFFSETS[:, 0], CHILD_OFFSETS[:, 1], CHILD_OFFSETS[:, 0] + 0.5, CHILD_OFFSETS[:, 1] + 0.5
        )
        pieces = shapely.intersection(sup[hm][:, None], boxes[None])  # [masked nodes, 4]
        bad = ~np.isin(shapely.get_type_id(pieces), (3, 6))
        for a, c in zip(*np.nonzero(bad), strict=True):  # lines or points left by the overlay (rare)
            pieces[a, c] = clean_polygonal(pieces[a, c], 0.25)
        # pulls that project over the support for masked input polygons; discontinuity pieces keep the regular one
        mk = ~self.in_piece(nodes[hm])
        pulls = _masked_pulls_many(k, sup[hm][mk], pieces[mk])  # [masked-kind nodes, 4, n2, n2]
        # children's supports in their own (s, t): scale by 2 around the child's corner, as split_regular
        cut = shapely.area(pieces) < 0.25 * (1 - 1e-12)
        ca, cc = np.nonzero(cut)
        child_sup = np.full((n, 4), None, dtype=object)
        if len(ca):
            g = pieces[ca, cc]
            _, own = shapely.get_coordinates(g, return_index=True)
            xoff, yoff = -2 * CHILD_OFFSETS[cc[own], 0], -2 * CHILD_OFFSETS[cc[own], 1]

            def scale(xy):  # affinity.affine_transform([2, 0, 0, 2, xoff, yoff])'s arithmetic, per piece
                x, y = xy.T
                return np.stack([2 * x + 0 * y + xoff, 0 * x + 2 * y + yoff]).T

            child_sup[hm[ca], cc] = shapely.transform(g, scale)
        flat = child_sup.ravel()
        sm = np.nonzero(~shapely.is_missing(flat))[0]
        data = _support_data(list(flat[sm]), k, self.q)
        # the children's arrays, numbered and computed as split_regular does
        self._grow(first + 4 * n)
        kids = first + np.arange(4 * n).reshape(n, 4)
        o, u, v = self.origin[nodes], self.u[nodes], self.v[nodes]
        hu, hv = 0.5 * u, 0.5 * v
        area = np.linalg.norm(np.cross(hu, hv), axis=1)
        pull = np.tile(4 + np.arange(4), (n, 1))
        kind = np.full((n, 4), SplitKind.REGULAR, np.uint8)
        if len(pulls):
            rows = hm[mk]
            pull[rows] = len(self.mats) + np.arange(4 * len(rows)).reshape(-1, 4)
            kind[rows] = SplitKind.MASKED
            self.mats.extend(pulls.reshape(-1, k * k, k * k))
            self.special_bytes += pulls.nbytes
        for c, (s0, t0) in enumerate(CHILD_OFFSETS):  # four quarters, each for all nodes at once
            kc = kids[:, c]
            self.origin[kc] = o + s0 * u + t0 * v
            self.u[kc], self.v[kc], self.area[kc] = hu, hv, area
            for X in (self.B, self.U):  # einsum for whole parallelograms, matmul for masked: one-by-one bits
                X[kc[~has]] = np.einsum("ab,nbc->nac", self.mats[c], X[nodes[~has]])
                X[kc[has]] = self.mats[c] @ X[nodes[has]]
            self.push_idx[kc], self.pull_idx[kc], self.kind[kc] = c, pull[:, c], kind[:, c]
        kf, par = kids.ravel(), np.repeat(nodes, 4)
        self.surface[kf], self.parent[kf], self.level[kf] = self.surface[par], par, self.level[par] + 1
        self.first_child[kf], self.n_children[kf], self.empty[kf] = -1, 0, False
        self.m_q[kf], self.m_t[kf] = 1.0, 1.0
        self.moment[kf] = 0.0
        self.moment[kf, 0] = 1.0
        if len(sm):
            moments, m_q, m_t, empty = (np.array(x) for x in zip(*data, strict=True))
            self.moment[kf[sm]], self.m_q[kf[sm]], self.m_t[kf[sm]], self.empty[kf[sm]] = moments, m_q, m_t, empty
        self.support.extend(flat)
        self.size = first + 4 * n
        self.first_child[nodes], self.n_children[nodes] = kids[:, 0], 4
        if self.known:  # sides known for a discontinuity piece hold for its quarters (a loop over such pieces only)
            keys = np.fromiter(self.known.keys(), np.int64, len(self.known))
            for a in np.nonzero(np.isin(nodes, keys))[0]:
                for j in kids[a]:
                    self.known[int(j)] = self.known[int(nodes[a])]

    def _add_child(self, i: int, sub, push: int, pull: int, support, kind, data, C: np.ndarray) -> int:
        """Append a child of node i with push matrix C: its B and U pushed from i's, i's known sides inherited."""
        j = self.add(
            sub,
            surface=self.surface[i],
            parent=i,
            push_idx=push,
            pull_idx=pull,
            support=support,
            kind=kind,
            data=data,
        )
        self.B[j] = C @ self.B[i]
        self.U[j] = C @ self.U[i]
        if i in self.known:
            self.known[j] = self.known[i]
        return j

    def split_pieces(self, i: int, pars, pieces, C: np.ndarray, D: np.ndarray) -> np.ndarray:
        """Split node i along a discontinuity into pieces [HA04 3.2.3-3.2.4].

        pars: per piece (origin f[2], u f[2], v f[2]) in node i's (s, t); pieces: shapely polygons
        in node i's (s, t) (the pieces' real supports); C, D: f[n, n2, n2] special push / pull.
        """
        par = self.par(i)
        first = self.size
        supports = []
        for (o2, u2, v2), piece in zip(pars, pieces, strict=True):
            ring = np.asarray(piece.exterior.coords)
            local = shapely.Polygon(to_local((o2, u2, v2), ring))
            if not local.is_valid:  # rounding in the map to local (s, t) can cross a pinched outline
                local = clean_polygonal(local)
            supports.append(None if abs(local.area - 1.0) <= 1e-9 else local)
        masked = [c for c, sup in enumerate(supports) if sup is not None]
        data = dict(zip(masked, _support_data([supports[c] for c in masked], self.k, self.q), strict=True))
        for c, (o2, u2, v2) in enumerate(pars):
            sub = Parallelogram(par.point(o2[0], o2[1]), u2[0] * par.u + u2[1] * par.v, v2[0] * par.u + v2[1] * par.v)
            push, pull = self.add_matrices(C[c], D[c])
            self._add_child(i, sub, push, pull, supports[c], SplitKind.PIECE, data.get(c), C[c])
        self.first_child[i] = first
        self.n_children[i] = len(pars)
        return np.arange(first, first + len(pars))

    def support_kind(self, i: int) -> str:
        """'full', 'piece' (a discontinuity piece or its descendant) or 'masked' (a non-parallelogram input)."""
        if self.support[i] is None:
            return "full"
        j = i
        while j >= 0:
            if self.kind[j] == SplitKind.PIECE:
                return "piece"
            j = self.parent[j]
        return "masked"

    def in_piece(self, idx) -> np.ndarray:
        """b[len(idx)]: the node is a discontinuity piece or a descendant of one (``support_kind`` 'piece' where
        it has a support), walking all the nodes' ancestors together, one level per step."""
        j = np.asarray(idx, np.int64).copy()
        out = np.zeros(len(j), bool)
        while True:
            live = j >= 0
            if not live.any():
                return out
            out[live] |= self.kind[j[live]] == SplitKind.PIECE
            j[live] = self.parent[j[live]]

    def add_matrices(self, push: np.ndarray, pull: np.ndarray) -> tuple[int, int]:
        """Register a special push/pull pair (discontinuity split); returns their table indices."""
        self.mats += [np.asarray(push, float), np.asarray(pull, float)]
        self.special_bytes += push.nbytes + pull.nbytes
        return len(self.mats) - 2, len(self.mats) - 1

    def leaves(self) -> np.ndarray:
        return np.nonzero(self.n_children[: self.size] == 0)[0]

    def descendants_by_level(self, roots: np.ndarray) -> list[np.ndarray]:
        """Nodes of the trees under ``roots``, grouped by depth (level 0 = roots)."""
        out = [np.asarray(roots, np.int64)]
        while True:
            cur = out[-1]
            cur = cur[self.n_children[cur] > 0]
            if len(cur) == 0:
                return out
            nc = self.n_children[cur]  # children of every node of the level at once, in node then child order
            out.append(np.repeat(self.first_child[cur] - np.cumsum(nc) + nc, nc) + np.arange(int(nc.sum())))

    # -- push-pull ----------------------------------------------------------------------------------------
    def push_pull(self, R: np.ndarray, roots: np.ndarray) -> np.ndarray:
        """Push the received coefficients R down to the leaves, pull them back up [CAH00].

        R: f[size, n2, 3] gathered at each node during a shot (zero where nothing arrived).
        Returns dB f[size, n2, 3], consistent at every level of the trees under ``roots``.
        """
        levels = self.descendants_by_level(roots)
        mats = np.stack(self.mats)
        acc = R.copy()
        for nodes in levels[1:]:
            acc[nodes] += np.einsum("nab,nbc->nac", mats[self.push_idx[nodes]], acc[self.parent[nodes]])
        dB = np.zeros_like(R)
        for nodes in levels:
            leaf = nodes[self.n_children[nodes] == 0]
            dB[leaf] = acc[leaf]
        for nodes in reversed(levels[1:]):
            contrib = np.einsum("nab,nbc->nac", mats[self.pull_idx[nodes]], dB[nodes])
            parents = self.parent[nodes]
            np.add.at(dB, parents, contrib)
        return dB

    # -- power --------------------------------------------------------------------------------------------
    def power(self, idx: np.ndarray, coeffs: np.ndarray) -> np.ndarray:
        """Power (W per channel) of each node's function over its real support, exactly: f[len(idx), 3].

        int_support sum_a c_a L_a / sqrt(A) dA = sqrt(A) sum_a c_a moment_a.
        """
        return np.sqrt(self.area[idx])[:, None] * np.einsum("na,nac->nc", self.moment[idx], coeffs[idx])

    def frame_in(self, kid: int, r: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Node kid's parallelogram (origin, u, v) in node r's (s, t) coordinates (least squares in r's plane)."""
        A = np.stack([self.u[r], self.v[r]], axis=1)
        o, u, v = (
            np.linalg.lstsq(A, x, rcond=None)[0] for x in (self.origin[kid] - self.origin[r], self.u[kid], self.v[kid])
        )
        return o, u, v

    @property
    def node_bytes(self) -> int:
        """The price of one node in ``memory_bytes``: frame, coefficients, samples, flags."""
        return 8 * (9 + 2 * 3 * self.n2 + self.n2 + self.Q + self.T) + 4 * 6

    def memory_bytes(self) -> int:
        return int(self.size * self.node_bytes + self.special_bytes)

    def memory_breakdown(self) -> dict:
        """Bytes by kind (``memory_bytes`` = nodes + special): ``nodes`` (every node at the per-node price,
        empty ones included), ``empty_nodes`` (their share of it), ``special`` (the special push/pull matrices),
        ``outlines``: the supports' vertices (16 bytes each, plus 4 per ring), which the nodes keep (as shapely
        polygons) but ``memory_bytes`` does not count, and ``n_special_splits`` (split nodes owning matrices)."""
        per_node = self.node_bytes
        outlines = 0
        for sup in self.support[: self.size]:
            if sup is None:
                continue
            for poly in shapely.get_parts(sup):
                rings = [poly.exterior, *poly.interiors] if poly.geom_type == "Polygon" else []
                outlines += sum(16 * (len(r.coords) - 1) + 4 for r in rings)
        kids = np.nonzero(self.kind[: self.size] == SplitKind.PIECE)[0]
        return {
            "nodes": int(self.size * per_node),
            "empty_nodes": int(np.count_nonzero(self.empty[: self.size]) * per_node),
            "special": int(self.special_bytes),
            "outlines": int(outlines),
            "n_special_splits": len(np.unique(self.parent[kids])),
        }
