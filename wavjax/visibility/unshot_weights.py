"""Emitter sample weights for the visible fraction: the light the emitter sends, not its area.

The transport multiplies the unoccluded emitter integral by V(x), the fraction of the emitter seen from x.
Weighing the emitter's visibility samples by area (times the point-to-point kernel) counts the parts that
emit nothing as light: an emitter node whose dark part is what the occluder hides (the floor under a box
standing on it, the ceiling behind a light panel hung below it) loses that part twice, once in its unshot
radiosity U and again in V. In a closed room with a box on the floor this lost 6 % of every floor and
ceiling shot. Here each sample is weighted by U(y) at that point, from the leaves under the node (the finest
distribution, whose mean the node's own coefficients hold), summed over channels and clipped at zero (M2/M3
lobes); a node whose samples all carry no light keeps the area weights.
"""

from __future__ import annotations

import numpy as np

from ..basis import legendre_2d

__all__ = ["leaf_values", "sample_weights"]


def _st(p, o, u, v):
    """(s, t) of the points p f[M,3] in parallelograms (o, u, v f[M,3]): f[M,2]."""
    d = p - o
    uu, uv, vv = np.einsum("mc,mc->m", u, u), np.einsum("mc,mc->m", u, v), np.einsum("mc,mc->m", v, v)
    du, dv = np.einsum("mc,mc->m", d, u), np.einsum("mc,mc->m", d, v)
    det = np.where(uu * vv - uv * uv > 0, uu * vv - uv * uv, 1.0)
    return np.stack([(vv * du - uv * dv) / det, (uu * dv - uv * du) / det], axis=1)


def leaf_values(h, node: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Unshot radiosity U at the points p f[M,3] lying on the nodes node i[M], from the leaf under each node
    that contains the point (the child whose parallelogram contains it, else the nearest): f[M, 3]."""
    cur = np.asarray(node, np.int64).copy()
    while True:
        inner = np.nonzero(h.n_children[cur] > 0)[0]
        if len(inner) == 0:
            break
        nc = int(h.n_children[cur[inner]].max())
        best = np.full(len(inner), np.inf)
        pick = h.first_child[cur[inner]].copy()
        for c in range(nc):  # children per node (4 for a regular split): a loop over the tree's fan-out
            has = c < h.n_children[cur[inner]]
            ch = np.where(has, h.first_child[cur[inner]] + c, 0)
            st = _st(p[inner], h.origin[ch], h.u[ch], h.v[ch])
            out = np.max(np.maximum(np.maximum(-st, st - 1.0), 0.0), axis=1)  # 0 inside the parallelogram
            out = np.where(has & ~h.empty[ch], out, np.inf)
            better = out < best - 1e-12
            best = np.where(better, out, best)
            pick = np.where(better, ch, pick)
        cur[inner] = pick
    st = np.clip(_st(p, h.origin[cur], h.u[cur], h.v[cur]), 0.0, 1.0)
    L = legendre_2d(h.k, st[:, 0], st[:, 1])  # f[M, n2]
    return np.einsum("ma,mac->mc", L, h.U[cur]) / np.sqrt(h.area[cur])[:, None]


def sample_weights(solver, e_idx: np.ndarray, st: np.ndarray, mask) -> np.ndarray:
    """Visibility sample weights f[L, S] of the emitter nodes e_idx i[L] at samples st f[S, 2] (or per link,
    f[L, S, 2]): mask(e) f[S] times the unshot radiosity there (channels summed, clipped at zero); area
    weights where that is all zero. Computed once per distinct emitter node of the batch."""
    h = solver.h
    ue, first, inv = np.unique(np.asarray(e_idx, np.int64), return_index=True, return_inverse=True)
    st = np.asarray(st)
    st_u = st[None] if st.ndim == 2 else st[first]  # f[U or 1, S, 2]
    p = h.origin[ue, None] + st_u[..., 0, None] * h.u[ue, None] + st_u[..., 1, None] * h.v[ue, None]
    S = st.shape[-2]
    u = leaf_values(h, np.repeat(ue, S), p.reshape(-1, 3)).reshape(len(ue), S, 3)
    m = np.stack([np.asarray(mask(int(e)), np.float64) for e in ue])
    w = m * np.maximum(u.sum(axis=-1), 0.0)
    w = np.where(w.sum(axis=1, keepdims=True) > 0, w, m)
    return w[inv]
