"""Clusters of input surfaces: a bounding-volume hierarchy, and the first links made between clusters.

Without clusters the first links join every pair of surfaces that face each other, so a scene of n
polygons starts with about n^2 links and n^2 shaft tests even where walls separate the two surfaces
(rooms side by side). Here the first links are made top-down on a BVH over the surfaces [Smits et al.
1994, Sillion 1995]: a link between two clusters is either proved to carry no energy, and dropped
with nothing below it examined, or replaced by links between their children (the larger cluster is
split), down to pairs of single surfaces, which become the usual root-to-root links of the oracle.

The bound on a cluster link's transfer is conservative and exact: zero, when one convex surface of
either cluster blocks every segment between the two clusters' boxes (all 64 segments between their
corners cross its plane inside it; the set of crossing points of all segments is the convex hull of
those 64). A blocked link transfers nothing, so dropping it changes neither the radiosity nor the
energy balance; a link that cannot be proved blocked is refined, never approximated, so the
solution equals the unclustered one.

Blockers of a cluster (``BVH.shell``): its convex surfaces with the whole cluster box in front of them
(the walls of a closed room), at most SHELL per cluster, those covering most of the box's cross-section
first; a surface whose plane holds another surface of the cluster facing the other way (two sides of a
thin wall) is not one. A cluster's shell walls also block for every cluster below it (the sub-box is
in front of them too), so ``cluster_pairs`` tests each cluster link against the INHERITED candidates of
each end (``BVH.inherited``: its own shell, then its ancestors', nearest first): once the larger cluster
of a link is split, the child that lost the wall still has it. A cluster link is tested only when at
least MIN_TESTED surface pairs lie below it (below that, refining costs less than testing).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["BVH", "build_bvh", "cluster_pairs", "shooter_receivers", "SHELL"]

SHELL = 6  # blocker candidates kept per cluster (a box-shaped room has 6 walls)
INHERITED = 6  # blocker candidates per cluster link end in cluster_pairs: its own shell, then its ancestors'
MIN_TESTED = 64  # surface pairs below a cluster link for it to be tested (below, refining is cheaper)
_CORNERS = np.array([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)], float)


@dataclass
class BVH:
    """Binary tree over surfaces, struct of arrays over M nodes (node 0 the root).

    lo, hi: f[M, 3] node boxes; left, right: i[M] children (-1 at a leaf); first, count: i[M] the node's
    surfaces are order[first : first + count]; shell: i[M, SHELL] blocker surfaces (-1 none); inherited:
    i[M, INHERITED] the shell followed by the ancestors' shell surfaces (``_inherit``; None: shell only)."""

    lo: np.ndarray
    hi: np.ndarray
    left: np.ndarray
    right: np.ndarray
    first: np.ndarray
    count: np.ndarray
    order: np.ndarray
    shell: np.ndarray
    inherited: np.ndarray | None = None

    @property
    def leaf_surface(self) -> np.ndarray:
        """Surface of each leaf node, -1 at internal nodes."""
        return np.where(self.left < 0, self.order[np.minimum(self.first, len(self.order) - 1)], -1)


def _range_reduce(ufunc, a: np.ndarray, first: np.ndarray, count: np.ndarray) -> np.ndarray:
    """ufunc over a[first_i : first_i + count_i] for every i (ranges may nest), count_i >= 1."""
    pad = np.concatenate([a, a[-1:]])  # reduceat needs every end index to be a valid index
    idx = np.stack([first, first + count], axis=1).ravel()
    return ufunc.reduceat(pad, idx, axis=0)[0::2]


def build_bvh(verts: np.ndarray, normals: np.ndarray, areas: np.ndarray, tol: float) -> BVH:
    """Median-split BVH over surfaces, one level of splits at a time (array operations per level).

    verts: f[n, V, 3] vertices padded by repeating the last one; normals: f[n, 3]; areas: f[n]."""
    n = len(verts)
    if n == 0:
        raise ValueError("build_bvh: no surfaces")
    s_lo, s_hi = verts.min(axis=1), verts.max(axis=1)
    cen = 0.5 * (s_lo + s_hi)
    order = np.arange(n)
    M = 2 * n - 1  # a full binary tree with n leaves
    first, count = np.zeros(M, np.int64), np.zeros(M, np.int64)
    left, right = np.full(M, -1), np.full(M, -1)
    count[0], size = n, 1
    level = np.array([0])  # nodes to split at this level
    while len(level):
        level = level[count[level] > 1]
        if not len(level):
            break
        f, c = first[level], count[level]
        # longest axis of each node's centroid box, then sort each node's range along it
        axis = np.argmax(_range_reduce(np.maximum, cen[order], f, c) - _range_reduce(np.minimum, cen[order], f, c), 1)
        seg = np.repeat(np.arange(len(level)), c)
        pos = np.arange(c.sum()) - np.repeat(np.cumsum(c) - c, c) + np.repeat(f, c)
        o = np.lexsort((cen[order[pos], axis[seg]], seg))
        order[pos] = order[pos[o]]
        kids = size + 2 * np.arange(len(level))
        half = c // 2
        first[kids], count[kids] = f, half
        first[kids + 1], count[kids + 1] = f + half, c - half
        left[level], right[level] = kids, kids + 1
        size += 2 * len(level)
        level = np.concatenate([kids, kids + 1])
    lo = _range_reduce(np.minimum, s_lo[order], first, count)
    hi = _range_reduce(np.maximum, s_hi[order], first, count)
    bvh = BVH(lo, hi, left, right, first, count, order, np.full((M, SHELL), -1))
    bvh.shell = _shells(bvh, verts, normals, areas, tol)
    bvh.inherited = _inherit(bvh, INHERITED)
    return bvh


def _inherit(bvh: BVH, width: int) -> np.ndarray:
    """Per node, its own shell surfaces followed by its ancestors' (nearest first), duplicates removed, at most
    ``width``: i[M, width] (-1 none). An ancestor's shell has the ancestor's box, hence this node's, in front."""
    M = len(bvh.left)
    out = np.full((M, width), -1)
    w0 = min(width, SHELL)
    out[:, :w0] = bvh.shell[:, :w0]
    level = np.array([0])
    while len(level):
        level = level[bvh.left[level] >= 0]
        if not len(level):
            break
        kids = np.concatenate([bvh.left[level], bvh.right[level]])
        cand = np.concatenate([bvh.shell[kids], out[np.concatenate([level, level])]], axis=1)  # [m, SHELL + width]
        dup = cand < 0
        for j in range(1, cand.shape[1]):  # a loop over slots, not nodes
            dup[:, j] |= np.any(cand[:, :j] == cand[:, j : j + 1], axis=1)
        o = np.argsort(dup, axis=1, kind="stable")[:, :width]
        out[kids] = np.where(np.take_along_axis(dup, o, 1), -1, np.take_along_axis(cand, o, 1))
        level = kids
    return out


def _convex(verts: np.ndarray, normals: np.ndarray, tol: float) -> np.ndarray:
    """Whether each (padded) polygon is convex: every turn has the same sign about its normal."""
    e = np.roll(verts, -1, axis=1) - verts
    turn = np.einsum("nvc,nc->nv", np.cross(e, np.roll(e, -1, axis=1)), normals)
    return np.all(turn >= -tol * tol, axis=1) | np.all(turn <= tol * tol, axis=1)


def _shells(bvh: BVH, verts, normals, areas, tol: float) -> np.ndarray:
    """Per node, the SHELL convex surfaces that have the whole node box in front of them, and no coplanar
    surface of the node facing the other way, covering most of the box's cross-section first."""
    M = len(bvh.first)
    node = np.repeat(np.arange(M), bvh.count)
    surf = bvh.order[np.arange(bvh.count.sum()) - np.repeat(np.cumsum(bvh.count) - bvh.count, bvh.count) +
                     np.repeat(bvh.first, bvh.count)]  # fmt: skip
    off = np.einsum("nc,nc->n", normals, verts[:, 0])
    corners = bvh.lo[:, None] + _CORNERS[None] * (bvh.hi - bvh.lo)[:, None]  # [M, 8, 3]
    d = np.einsum("pkc,pc->pk", corners[node], normals[surf]) - off[surf][:, None]
    ok = np.all(d >= -tol, axis=1) & _convex(verts, normals, tol)[surf] & (areas[surf] > 0)
    # coplanar back faces: a member lying in the candidate's plane with its normal opposite
    cand = np.nonzero(ok)[0]
    if len(cand):
        # for each candidate, the members of the same node (a node's members are contiguous in `node`)
        start = (np.cumsum(bvh.count) - bvh.count)[node[cand]]
        cnt = bvh.count[node[cand]]
        rows = np.repeat(cand, cnt)
        members = surf[np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt) + np.repeat(start, cnt)]
        c_s = surf[rows]
        ext = np.einsum("rvc,rc->rv", verts[members], normals[c_s]) - off[c_s][:, None]
        back = (np.abs(ext).max(axis=1) <= tol) & (np.einsum("rc,rc->r", normals[members], normals[c_s]) < 0)
        bad = np.zeros(len(node), bool)
        np.logical_or.at(bad, rows, back)
        ok &= ~bad
    out = np.full((M, SHELL), -1)
    idx = np.nonzero(ok)[0]
    if len(idx):
        # rank by the share of the node box's cross-section the surface covers (a room's end wall first)
        ext = bvh.hi[node[idx]] - bvh.lo[node[idx]]
        cross = np.abs(normals[surf[idx]]) * ext[:, [1, 0, 0]] * ext[:, [2, 2, 1]]
        cover = areas[surf[idx]] / np.maximum(cross.sum(axis=1), 1e-300)
        o = idx[np.lexsort((-cover, node[idx]))]
        g = node[o]
        rank = np.arange(len(o)) - np.searchsorted(g, g)
        keep = rank < SHELL
        out[g[keep], rank[keep]] = surf[o[keep]]
    return out


def blocked(bvh: BVH, a: np.ndarray, b: np.ndarray, verts, normals, tol: float, shells=None) -> np.ndarray:
    """Whether a shell surface of cluster a or of cluster b blocks every segment between the two boxes
    (shells: i[M, S] the candidates per node, default ``bvh.shell``)."""
    shells = bvh.shell if shells is None else shells
    L = len(a)
    if L == 0:
        return np.zeros(0, bool)
    ca = bvh.lo[a][:, None] + _CORNERS[None] * (bvh.hi[a] - bvh.lo[a])[:, None]  # [L, 8, 3]
    cb = bvh.lo[b][:, None] + _CORNERS[None] * (bvh.hi[b] - bvh.lo[b])[:, None]
    out = np.zeros(L, bool)
    for own, near, far, far_lo, far_hi in ((shells[a], ca, cb, bvh.lo[b], bvh.hi[b]),
                                           (shells[b], cb, ca, bvh.lo[a], bvh.hi[a])):  # fmt: skip
        for j in range(own.shape[1]):  # a loop over candidate slots, not over links
            s = own[:, j]
            live = np.nonzero((s >= 0) & ~out)[0]
            if not len(live):
                continue
            n, V = normals[s[live]], verts[s[live]]
            off = np.einsum("lc,lc->l", n, V[:, 0])
            # the far box wholly behind the plane: its corner farthest along n (support function) is
            c, half = 0.5 * (far_lo[live] + far_hi[live]), 0.5 * (far_hi[live] - far_lo[live])
            behind = np.einsum("lc,lc->l", n, c) + np.einsum("lc,lc->l", np.abs(n), half) - off < -tol
            live, n, V, off = live[behind], n[behind], V[behind], off[behind]
            if not len(live):
                continue
            xn, xf = near[live], far[live]
            dn = np.einsum("lkc,lc->lk", xn, n) - off[:, None]  # >= -tol by construction
            df = np.einsum("lkc,lc->lk", xf, n) - off[:, None]  # < -tol
            t = dn[:, :, None] / (dn[:, :, None] - df[:, None, :])  # [l, 8 near, 8 far]
            x = (xn[:, :, None] + t[..., None] * (xf[:, None] - xn[:, :, None])).reshape(len(live), 64, 3)
            e = np.roll(V, -1, axis=1) - V  # edges; padded vertices give zero edges (no constraint)
            m = np.cross(n[:, None], e)  # in-plane edge normals, inward for counter-clockwise vertices
            lhs = np.einsum("lvc,lpc->lpv", m, x) - np.einsum("lvc,lvc->lv", m, V)[:, None]
            inside = lhs >= -tol * np.linalg.norm(m, axis=-1)[:, None]
            out[live] |= np.all(inside, axis=(1, 2))
    return out


def _all_pairs(bvh: BVH, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every ordered pair of distinct surfaces (s in cluster a, r in cluster b), for each (a, b), as arrays."""
    ca, cb = bvh.count[a], bvh.count[b]
    m = ca * cb
    link = np.repeat(np.arange(len(a)), m)
    k = np.arange(m.sum()) - np.repeat(np.cumsum(m) - m, m)  # position inside the link's ca x cb block
    s = bvh.order[bvh.first[a][link] + k // cb[link]]
    r = bvh.order[bvh.first[b][link] + k % cb[link]]
    keep = s != r  # a self link's diagonal
    return s[keep], r[keep]


def cluster_pairs(bvh: BVH, verts, normals, tol: float) -> tuple[np.ndarray, np.ndarray, dict]:
    """Ordered pairs of distinct surfaces (s, r) that no shell blocker separates, found top-down from the
    root's self link, each cluster link tested against the inherited blockers of both ends (``bvh.inherited``,
    else ``bvh.shell``); returns (s, r) and counts: cluster links tested, dropped as blocked."""
    leaf = bvh.left < 0
    diag = np.linalg.norm(bvh.hi - bvh.lo, axis=1)
    a = b = np.zeros(1, np.int64)
    out_s, out_r = [], []
    stats = {"cluster_links": 0, "blocked": 0, "surface_pairs": 0}  # cluster links tested, found blocked
    shells = bvh.shell if bvh.inherited is None else bvh.inherited
    while len(a):
        # a cluster link with fewer than MIN_TESTED surface pairs below: all of them at once, untested
        small = bvh.count[a] * bvh.count[b] < MIN_TESTED
        ps, pr = _all_pairs(bvh, a[small], b[small])
        out_s.append(ps)
        out_r.append(pr)
        a, b = a[~small], b[~small]
        same = a == b
        sa = a[same & ~leaf[a]]  # a self link: all four pairs of children
        kids = [(bvh.left[sa], bvh.left[sa]), (bvh.right[sa], bvh.right[sa]), (bvh.left[sa], bvh.right[sa]),
                (bvh.right[sa], bvh.left[sa])]  # fmt: skip
        d = ~same
        a, b = a[d], b[d]
        stats["cluster_links"] += len(a)
        blk = blocked(bvh, a, b, verts, normals, tol, shells)
        stats["blocked"] += int(blk.sum())
        a, b = a[~blk], b[~blk]
        both = leaf[a] & leaf[b]
        out_s.append(bvh.leaf_surface[a[both]])
        out_r.append(bvh.leaf_surface[b[both]])
        a, b = a[~both], b[~both]
        split_a = ~leaf[a] & (leaf[b] | (diag[a] >= diag[b]))
        ea, eb = a[split_a], b[split_a]
        fa, fb = a[~split_a], b[~split_a]
        kids += [(bvh.left[ea], eb), (bvh.right[ea], eb), (fa, bvh.left[fb]), (fa, bvh.right[fb])]
        a = np.concatenate([k[0] for k in kids])
        b = np.concatenate([k[1] for k in kids])
    s = np.concatenate(out_s)
    r = np.concatenate(out_r)
    stats["surface_pairs"] = len(s)
    o = np.lexsort((r, s))
    return s[o], r[o], stats


def shooter_receivers(bvh: BVH, shooter: int, verts, normals, tol: float, blockers: bool = False):
    """b[n]: the surfaces that no shell blocker separates from surface ``shooter`` (itself included), found
    top-down on the BVH with the shooter's leaf fixed on the emitting side: a blocked cluster is dropped with
    nothing below it examined, so a shot in one closed room of many looks at O(log n) clusters of the others.
    The same test as ``cluster_pairs``, down to single surfaces. blockers: also return the shell surfaces
    of the dropped clusters (i[B]): every segment from the shooter into a dropped cluster crosses one of
    them, so a ray from the shooter first hits a kept surface or one of these."""
    n = len(bvh.order)
    if not 0 <= shooter < n:
        raise ValueError(f"shooter_receivers: shooter {shooter} is not a surface index (0..{n - 1})")
    leaf = bvh.left < 0
    me = np.nonzero(leaf & (bvh.leaf_surface == shooter))[0][:1]
    out = np.zeros(n, bool)
    b = np.zeros(1, np.int64)
    walls = []
    while len(b):
        small = leaf[b]
        s = b[small]
        if len(s):  # every surface below the small clusters, as one array
            c = bvh.count[s]
            out[bvh.order[np.arange(c.sum()) - np.repeat(np.cumsum(c) - c, c) + np.repeat(bvh.first[s], c)]] = True
        b = b[~small]
        blk = blocked(bvh, np.repeat(me, len(b)), b, verts, normals, tol)
        walls.append(bvh.shell[b[blk]].ravel())
        b = b[~blk]
        b = np.concatenate([bvh.left[b], bvh.right[b]])
    if not blockers:
        return out
    w = np.concatenate(walls)
    return out, np.unique(w[w >= 0])
