"""The exact power onto masked supports (``polygon_power.link_power``) as jitted JAX kernels over tiles.

A link's rules have any number of nodes (a support's cells, whole or triangulated: 9 to several hundred), so a
batch padded per link to its largest rule would compile a shape per pair of rule sizes. Here every link's
nodes are cut into fixed-size **tiles** and the kernels see rows of tiles, whatever the rules:

- ``_lambert_tiles``: a row is ``TILE`` nodes of one patch and the other patch's support polygon (its
  boundary edges, padded to ``edge_rows``): sum_n w_n F(x_n -> polygon) phi(x_n), the Lambert term, over the
  emitter (phi at the node) or over the receiver (phi at the emitter point nearest to the node);
- ``_remainder_tiles``: a row is ``TILE`` receiver nodes x ``Y_TILE`` emitter nodes of one link:
  sum_x w_x int_tile (phi(y) - phi(y*)) G(x, y) dy, as G.phi(y) - phi(y*) sum G (``polygon_power._remainder``).

phi runs over the emitter's k x k basis functions (``legendre_2d``, without 1 / sqrt(A)): the kernels return
each basis function's power, f[rows, n2], and the host sums the rows of a link and contracts them with its
coefficients. The power is linear in them, and the power links' rows (``exact_power.pair_rows``) are exactly
these. Rows are called in ``pieces(n)`` (whole ``sharding.BLOCK`` blocks, the rest in one or two ``MIN_ROWS``
calls or one more block) and the Lambert rows
grouped by their polygon's edge count (4, 8, 16...): a solve compiles each kernel for two row counts (and a
few edge counts), whatever its rules. Padded nodes have weight 0, padded edges are masked, padded rows hold
two facing unit squares and are zeroed by ``valid``: they contribute exactly zero.

dtype: float64 in every solve, as ``power_kernel`` (the same reasons: the oracle compares the exact power with
the coefficients' to eps, and Lambert's arctan2 next to a shared edge loses digits): the calls switch JAX's
64-bit mode on for themselves only (``jax.enable_x64``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from . import padding, sharding
from .basis import legendre_2d
from .power_kernel import PIECES, UNIT, UNIT_R, angle, call_pieces, col, cross, dot, nearest, pieces, sub

__all__ = [
    "TILE", "Y_TILE", "MIN_ROWS", "MIN_EDGES", "PIECES", "rows", "pieces", "edge_rows",
    "basis_power",
]  # fmt: skip

TILE = 16  # nodes of a Lambert row, receiver nodes of a remainder row
Y_TILE = 48  # emitter nodes of a remainder row (a whole cell's 3 x 3 rule is 9 of them, a whole support's 144)
MIN_ROWS = 256  # the smallest padded row count: 256, then whole blocks
MIN_EDGES = 4  # the fewest padded edges: a whole or parallelogram support's 4 (pieces have 3 to 8)
MAX_ROWS = 16 * 1024  # remainder rows per host chunk: bounds the host's tile arrays (~25 MB)


def rows(n: int) -> int:
    """Padded row count of n rows (``padding.link_rows``: a few shapes per kernel)."""
    return padding.link_rows(n, sharding.BLOCK, MIN_ROWS)


def _call(kernel, n: int, *args, **static):
    """``power_kernel.call_pieces`` (whole blocks, then one or two ``MIN_ROWS`` calls) as float64."""
    return np.asarray(call_pieces(kernel, n, *args, **static), np.float64)


def edge_rows(n: int) -> int:
    """Padded edge count of polygons with up to n edges: a power of two, at least ``MIN_EDGES``."""
    return max(MIN_EDGES, 1 << max(0, int(n - 1).bit_length()))


def _frame(g):
    """(o, u, v, unit normal) of parallelograms g f[R, 3, 3], each a 3-tuple of f[R]."""
    o, u, v = (tuple(g[:, i, c] for c in range(3)) for i in range(3))
    n = cross(u, v)
    A = jnp.sqrt(dot(n, n))
    return o, u, v, tuple(c / A for c in n)


def _pts(o, u, v, st):
    """Points o + s u + t v at per-row nodes st f[R, N, 2]: f[R, N] x 3."""
    s, t = st[..., 0], st[..., 1]
    return tuple(oc[:, None] + s * uc[:, None] + t * vc[:, None] for oc, uc, vc in zip(o, u, v, strict=True))


def _pad_rows(valid, g, unit):
    return jnp.where(valid[:, None, None], g, jnp.asarray(unit, g.dtype))


def _lambert_tiles(a_geom, b_geom, st, w, edges, e_ok, near, valid, *, k):
    """Rows f[R, n2]: sum_n w_n F(x_n -> b's polygon) phi(.) over nodes st f[R, T, 2] (weights w f[R, T]) of
    patches a_geom f[R, 3, 3]; the polygon's directed edges a -> b f[R, E, 6] (3D, validity e_ok b[R, E]) on
    b_geom; phi at the node (``near`` false: a is the emitter) or at b's point nearest to it (``near``: b is the
    emitter)."""
    ao, au, av, an = _frame(_pad_rows(valid, a_geom, UNIT_R))
    bo, bu, bv, bn = _frame(_pad_rows(valid, b_geom, UNIT))
    x = _pts(ao, au, av, st)
    nn = col(an, 1)
    F = 0.0
    for j in range(edges.shape[1]):  # unrolled: a handful of edges, each a few f[R, T] ops
        ra = tuple(edges[:, j, c, None] - x[c] for c in range(3))
        rb = tuple(edges[:, j, 3 + c, None] - x[c] for c in range(3))
        kk = cross(ra, rb)
        kn = jnp.sqrt(dot(kk, kk))
        theta = angle(kn, dot(ra, rb))
        pos = (kn > 1e-300) & e_ok[:, j, None]  # a padded edge adds an exact zero (no fused rounding residue)
        F = F + theta * jnp.where(pos, dot(kk, nn) / jnp.where(pos, kn, 1.0), 0.0)
    F = jnp.abs(F) / (2 * np.pi)
    F = jnp.where(dot(sub(x, col(bo, 1)), col(bn, 1)) > 0, F, 0.0)  # a node in b's plane sends nothing
    ns, nt = nearest(x, bo, bu, bv)
    m = near[:, None]
    phi = legendre_2d(k, jnp.where(m, ns, st[..., 0]), jnp.where(m, nt, st[..., 1]), jnp)  # f[R, T, n2]
    out = jnp.einsum("rt,rta->ra", w * F, phi)
    return jnp.where(valid[:, None], out, 0.0)


def _remainder_tiles(r_geom, e_geom, x_st, x_w, y_st, y_w, valid, *, k):
    """Rows f[R, n2]: sum_x w_x sum_y w_y G(x, y) (phi(y) - phi(y*)) over receiver nodes x_st f[R, TX, 2] (weights
    x_w) and emitter nodes y_st f[R, TY, 2] (weights y_w, per unit area) of one link, y* the emitter point
    nearest to x; the cosines' (y - x).n as differences of heights over the receiver's origin."""
    ro, ru, rv, rn = _frame(_pad_rows(valid, r_geom, UNIT_R))
    eo, eu, ev, en = _frame(_pad_rows(valid, e_geom, UNIT))
    x, y = _pts(ro, ru, rv, x_st), _pts(eo, eu, ev, y_st)
    h = lambda p, n: dot(sub(p, col(ro, 1)), col(n, 1))  # noqa: E731
    cx = jnp.maximum(h(y, rn)[:, None, :] - h(x, rn)[:, :, None], 0.0)
    cy = jnp.maximum(h(x, en)[:, :, None] - h(y, en)[:, None, :], 0.0)
    r2 = sum((y[c][:, None, :] - x[c][:, :, None]) ** 2 for c in range(3))
    # r2 = 0 only where y = x, whose cosines are then exactly 0: G = 0 there
    G = cx * cy / jnp.maximum(r2, 1e-150) ** 2 * (y_w / np.pi)[:, None, :]  # f[R, TX, TY]
    phi_y = legendre_2d(k, y_st[..., 0], y_st[..., 1], jnp)  # f[R, TY, n2]
    phi_s = legendre_2d(k, *nearest(x, eo, eu, ev), jnp)  # phi(y*) f[R, TX, n2]
    # sum_x w_x (G.phi(y) - phi(y*) sum G): one weighted sum over x and one over y, no f[R, TX, TY, n2]
    out = jnp.einsum("rx,rxy,rya->ra", x_w, G, phi_y) - jnp.einsum("rx,rxa->ra", x_w * G.sum(axis=2), phi_s)
    return jnp.where(valid[:, None], out, 0.0)


def _tiles(st, w, size: int):
    """A rule st f[L, N, 2], w f[L, N] (padding at the end) cut into tiles: st f[L, nT, size, 2], w f[L, nT, size],
    and each link's count of tiles with a node i[L] (padded nodes at (0.5, 0.5), weight 0)."""
    L, N = w.shape
    nz = w != 0
    used = np.where(nz.any(axis=1), N - np.argmax(nz[:, ::-1], axis=1), 0)
    nT = max(1, -(-N // size))
    s = np.full((L, nT * size, 2), 0.5)
    ww = np.zeros((L, nT * size))
    s[:, :N], ww[:, :N] = st, w
    return s.reshape(L, nT, size, 2), ww.reshape(L, nT, size), -(-used // size)


def _sum_rows(vals, link, L: int) -> np.ndarray:
    """Rows vals f[R, n2] summed per link (link i[R] ascending): f[L, n2]."""
    out = np.zeros((L, vals.shape[1]))
    if len(link):
        u, start = np.unique(link, return_index=True)
        out[u] = np.add.reduceat(vals, start, axis=0)
    return out


def _edges3(geom, edges, eok):
    """Directed edges (s0, t0, s1, t1) f[L, E, 4] of supports on parallelograms geom, cut to the largest count
    (validity eok) and padded to ``edge_rows``: 3D endpoints f[L, E', 6] (padded edges at the origin, zero length)
    and their validity b[L, E']."""
    n = int(((eok > 0).any(axis=0)).nonzero()[0].max()) + 1 if (eok > 0).any() else 0
    E = edge_rows(max(n, 1))
    e, ok = np.zeros((len(geom), E, 4)), np.zeros((len(geom), E), bool)
    e[:, :n], ok[:, :n] = edges[:, :n], eok[:, :n] > 0
    to3 = lambda st: geom[:, None, 0] + st[..., 0, None] * geom[:, None, 1] + st[..., 1, None] * geom[:, None, 2]  # noqa: E731
    return np.concatenate([to3(e[..., :2]), to3(e[..., 2:])], axis=2), ok


def basis_power(r_geom, r_edges, r_eok, r_st, r_w, e_geom, e_edges, e_eok, e_st, e_w, k: int, big) -> np.ndarray:
    """Power of each emitter basis function (unit coefficient) into each receiver, both on their supports,
    unoccluded: f[L, n2] (no front test). Over the emitter, or over the receiver where ``big`` b[L]
    (``polygon_power.link_power``'s arguments and choice)."""
    L = len(r_geom)
    A = lambda g: np.linalg.norm(np.cross(g[:, 1], g[:, 2]), axis=1)  # noqa: E731
    A_r, A_e = A(r_geom), A(e_geom)
    big = np.asarray(big, bool)
    with jax.enable_x64(True):  # float64 whatever the process's setting (see the module docstring)
        lam = _lambert(r_geom, r_edges, r_eok, r_st, r_w, e_geom, e_edges, e_eok, e_st, e_w, k, big)
        rem = _remainder(r_geom, r_st, r_w, e_geom, e_st, e_w, k, np.nonzero(big)[0])
    P = np.where(big[:, None], (lam + A_e[:, None] * rem) * A_r[:, None], lam * A_e[:, None])
    return P / np.sqrt(A_e)[:, None] if L else P


def _lambert(r_geom, r_edges, r_eok, r_st, r_w, e_geom, e_edges, e_eok, e_st, e_w, k, big):
    """The Lambert rows of every link, summed: over the emitter's nodes (to the receiver's polygon), or where
    ``big`` over the receiver's (to the emitter's polygon, phi at the nearest point): f[L, n2].

    Rows in link order, each link's tiles in order; every row's inputs gathered once, straight into the
    padded arrays of its edge-count group (the same arrays, bit for bit, as gathering per side, concatenating
    and sorting by link)."""
    L, n2 = len(r_geom), k * k
    out = np.zeros((L, n2))
    if L == 0:
        return out
    # per side, only its links: the tiles of the rule whose nodes a row holds (side 0: the emitter's, side 1:
    # the receiver's) and the polygon it sees (the other patch's support edges)
    side = big.astype(np.int64)  # 0: over the emitter, 1: over the receiver
    by_side = [np.nonzero(side == sd)[0] for sd in (0, 1)]
    pos = np.zeros(L, np.int64)  # each link's row in its side's arrays
    for sel in by_side:
        pos[sel] = np.arange(len(sel))
    t_s = [_tiles(e_st[by_side[0]], e_w[by_side[0]], TILE), _tiles(r_st[by_side[1]], r_w[by_side[1]], TILE)]
    poly = [
        _edges3(r_geom[by_side[0]], r_edges[by_side[0]], r_eok[by_side[0]]),
        _edges3(e_geom[by_side[1]], e_edges[by_side[1]], e_eok[by_side[1]]),
    ]
    nt = np.zeros(L, np.int64)
    for sd, sel in enumerate(by_side):
        nt[sel] = t_s[sd][2]
    link = np.repeat(np.arange(L), nt)  # link-major, ascending
    tile = np.arange(len(link)) - np.repeat(np.cumsum(nt) - nt, nt)
    if len(link) == 0:
        return out
    sd_rows = side[link]
    E = max(p[0].shape[1] for p in poly)
    ok_rows = np.zeros((len(link), E), bool)
    rows_of = [np.nonzero(sd_rows == sd)[0] for sd in (0, 1)]
    for sd, g in enumerate(rows_of):
        ok_rows[g, : poly[sd][1].shape[1]] = poly[sd][1][pos[link[g]]]
    n_e = np.where(ok_rows.any(axis=1), E - np.argmax(ok_rows[:, ::-1], axis=1), 1)  # each row's polygon's edges
    bucket = np.array([edge_rows(n) for n in range(E + 1)])[n_e]
    vals = np.zeros((len(link), n2))
    for Eg in np.unique(bucket):  # rows by their own edge count: one or two calls
        g = np.nonzero(bucket == Eg)[0]
        lg, sg, tg = link[g], sd_rows[g], tile[g]
        R = sum(pieces(len(g)))
        a, b = np.zeros((R, 3, 3)), np.zeros((R, 3, 3))
        st, w = np.zeros((R, TILE, 2)), np.zeros((R, TILE))
        ed, eo, near = np.zeros((R, int(Eg), 6)), np.zeros((R, int(Eg)), bool), np.zeros(R, bool)
        for sd in (0, 1):  # gathered straight into the padded arrays, each side from its own
            m = np.nonzero(sg == sd)[0]
            if len(m) == 0:
                continue
            ls, ps, ts = lg[m], pos[lg[m]], tg[m]
            a[m] = (e_geom, r_geom)[sd][ls]
            b[m] = (r_geom, e_geom)[sd][ls]
            st[m], w[m] = t_s[sd][0][ps, ts], t_s[sd][1][ps, ts]
            ed[m] = poly[sd][0][ps, : int(Eg)]
        eo[: len(g)], near[: len(g)] = ok_rows[g, : int(Eg)], sg == 1
        valid = np.arange(R) < len(g)
        vals[g] = _call(_lambert_tiles, len(g), a, b, st, w, ed, eo, near, valid, k=int(k))
    return _sum_rows(vals, link, L)


def _remainder(r_geom, r_st, r_w, e_geom, e_st, e_w, k, sel):
    """sum_x w_x int_e (phi(y) - phi(y*)) G dy of links sel (the others 0): f[L, n2], in host chunks of links whose
    tiles number at most ``MAX_ROWS``."""
    L, n2 = len(r_geom), k * k
    out = np.zeros((L, n2))
    if len(sel) == 0:
        return out
    xs, xw, nx = _tiles(r_st[sel], r_w[sel], TILE)
    ys, yw, ny = _tiles(e_st[sel], e_w[sel], Y_TILE)
    per = nx * ny
    ends = np.cumsum(per)
    a = 0
    while a < len(sel):  # chunks of links: a few per batch
        b = max(a + 1, int(np.searchsorted(ends, (ends[a - 1] if a else 0) + MAX_ROWS, side="right")))
        c = np.arange(a, b)
        m = (np.arange(xs.shape[1])[None, :, None] < nx[c, None, None]) & (
            np.arange(ys.shape[1])[None, None, :] < ny[c, None, None]
        )
        li, xi, yi = np.nonzero(m)
        li = c[li]
        if len(li):  # gathered straight into the padded arrays (``_padded``'s, bit for bit)
            n = len(li)
            R = sum(pieces(n))
            args = [np.zeros((R,) + a.shape[1:]) for a in (r_geom[:1], e_geom[:1], xs[0, :1], xw[0, :1], ys[0, :1])]
            args.append(np.zeros((R,) + yw.shape[2:]))
            g = sel[li]
            args[0][:n], args[1][:n], args[2][:n] = r_geom[g], e_geom[g], xs[li, xi]
            args[3][:n], args[4][:n], args[5][:n] = xw[li, xi], ys[li, yi], yw[li, yi]
            valid = np.arange(R) < n
            vals = _call(_remainder_tiles, n, *args, valid, k=int(k))
            out[sel] += _sum_rows(vals, li, len(sel))
        a = b
    return out
