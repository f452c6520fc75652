"""The exact power of unoccluded area links (``energy.area_link_power``) as jitted JAX kernels.

The oracle's power checks evaluate Lambert's contour formula at every fine emitter node of every checked
link, and at every receiver node of the links whose emitter is the larger patch. As numpy einsums on the
host that dominates a closed room's solve; here the same arithmetic runs in two pure kernels, called
in blocks through ``wavjax.sharding.call``:

- ``_emitter_side``: every link, the integral over the emitter U(y) F(y -> receiver) and both front tests;
- ``_receiver_side``: only the links integrated over the receiver (the emitter is larger and unmasked),
  compacted on the host: U(y*) F(x -> emitter) + int_e (U - U(y*)) G, y* the emitter point nearest to x.

A batch is padded to ``rows(n)`` links (``MIN_ROWS``, one ``sharding.BLOCK``, or whole blocks), so a
solve compiles each kernel for at most two shapes per quadrature rule (static, with
the order k) and channel count; padded lanes hold a unit square facing a unit square and their outputs
are zeroed by ``valid`` before they are sliced off.

dtype: float64. The power checks compare the power a link's coefficients hold with the exact power to a
relative accuracy of eps (down to 1e-3) and feed ``exact_power``, which sets the power links' rows from
these values; Lambert's formula at a node next to the receiver's edge loses digits in arctan2 of nearly
parallel corner vectors, so the host's float64 is kept, in float32 solves too: ``link_power`` switches
JAX's 64-bit mode on for its own calls only (``jax.enable_x64``, thread-local), whatever the process set.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from . import padding, sharding
from .basis import legendre_2d

__all__ = ["MIN_ROWS", "PIECES", "rows", "pieces", "call_pieces", "link_power", "atan_unit", "angle"]

MIN_ROWS = padding.SMALL_ROWS  # the smallest padded batch (see ``padding.link_rows``)


def rows(n: int) -> int:
    """Padded rows of a batch of n links: ``MIN_ROWS`` (at most a block), one block, or whole blocks (two
    shapes per kernel, rule and channel count; each compilation costs more than many padded calls)."""
    return padding.link_rows(n, sharding.BLOCK, MIN_ROWS)


PIECES = 2  # the most ``MIN_ROWS`` calls a batch's last partial block is made in (``pieces``)


def pieces(n: int) -> list[int]:
    """Padded rows of the calls a batch of n rows is made in: its whole ``sharding.BLOCK`` blocks in one call, then
    the rest in up to ``PIECES`` calls of ``MIN_ROWS`` rows (else one more block): the two compiled shapes of
    ``rows(n)`` with less padding. For the float64 power kernels a row's result is the same bits in either shape
    (captured calls rerun at 1,024, 256 and 64 rows: tests/test_fixed_costs.py)."""
    B = sharding.BLOCK
    full, rest = divmod(int(n), B)
    out = [full * B] if full else []
    if rest:
        m = -(-rest // MIN_ROWS)
        out += [MIN_ROWS] * m if m <= PIECES and m * MIN_ROWS < B else [B]
    return out or [MIN_ROWS]


def call_pieces(kernel, n: int, *args, **static):
    """sharding.call of a kernel on arrays (None: an optional argument left out) padded to sum(pieces(n)) rows,
    piece after piece: each output's first n rows (float64 numpy; a tuple where the kernel returns several)."""
    outs, a = [], 0
    for p in pieces(n):
        res = sharding.call(kernel, *[None if x is None else x[a : a + p] for x in args], **static)
        outs.append(tuple(np.asarray(r) for r in res) if isinstance(res, tuple) else (np.asarray(res),))
        a += p
    cat = tuple(np.concatenate(o)[:n] for o in zip(*outs, strict=True))
    return cat if len(cat) > 1 else cat[0]


# A 3-vector is a tuple of three arrays (no length-3 minor axis: XLA CPU vectorises over the links then).
def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def sub(a, b):
    return tuple(x - y for x, y in zip(a, b, strict=True))


def col(a, *ax):
    """A per-link vector f[L] components as f[L, 1, ...] (ax new axes) to broadcast over nodes."""
    return tuple(c[(slice(None),) + (None,) * len(ax)] for c in a)


def _corners(o, u, v):
    ou = tuple(a + b for a, b in zip(o, u, strict=True))
    return [o, ou, tuple(a + b for a, b in zip(ou, v, strict=True)), tuple(a + b for a, b in zip(o, v, strict=True))]


# Cephes' atan (S. L. Moshier): a degree 4 / 5 rational in z = r^2 on |r| <= 0.66, and pi/4 + atan((r - 1) / (r + 1))
# above; peak relative error 1.8e-16 in IEEE double (Cephes' own figure)
_ATAN_P = (-8.750608600031904122785e-1, -1.615753718733365076637e1, -7.500855792314704667340e1,
           -1.228866684490136173410e2, -6.485021904942025371773e1)  # fmt: skip
_ATAN_Q = (2.485846490142306297962e1, 1.650270098316988542046e2, 4.328810604912902668951e2,
           4.853903996359136964868e2, 1.945506571482613964425e2)  # fmt: skip
_PIO4_LO = 0.5 * 6.123233995736765886130e-17  # pi/4 - float64(pi/4)


def atan_unit(r):
    """arctan(r) for |r| <= 1 (float64: within 1 ulp of numpy's arctan, tests/test_polygon_power_kernel.py),
    as multiply-adds and two divisions that XLA CPU vectorises: its float64 ``arctan`` is a scalar call
    inside a fusion (~45 ns an element in the Lambert rows, 70 % of their run time; this ~2 ns)."""
    a = jnp.abs(r)
    hi = a > 0.66
    x = jnp.where(hi, (a - 1.0) / (a + 1.0), a)
    z = x * x
    P, Q = _ATAN_P, _ATAN_Q
    p = (((P[0] * z + P[1]) * z + P[2]) * z + P[3]) * z + P[4]
    q = ((((z + Q[0]) * z + Q[1]) * z + Q[2]) * z + Q[3]) * z + Q[4]
    t = x * (z * p / q) + x
    t = jnp.where(hi, (np.pi / 4 + _PIO4_LO) + t, t)
    return jnp.where(r < 0, -t, t)


def angle(y, x):
    """arctan2(y, x) for y >= 0, in [0, pi], by one arctan of a ratio of magnitude at most 1 (``atan_unit``): XLA
    CPU's float64 arctan2 and arctan are scalar calls inside a fusion, ``atan_unit`` vectorises (every power check
    0.78-0.84x, benchmarks/bench_power_angle_ab.py). Within 1 ulp of arctan2 plus the ratio's rounding, not bit for
    bit (tests/test_power_kernel.py, tests/test_polygon_power_kernel.py); 0 where both are 0."""
    flat = jnp.abs(x) >= y
    num, den = jnp.where(flat, y, x), jnp.where(flat, x, y)
    t = atan_unit(num / jnp.where(den == 0, 1.0, den))
    return jnp.where(flat, jnp.where(x >= 0, t, np.pi + t), 0.5 * np.pi - t)


def _lambert_rows(x, corners, n):
    """Form factor from points x (f[L,N] each) with normals n (f[L]) to polygons corners (f[L] each): f[L,N]."""
    V = len(corners)
    r = [sub(col(c, 1), x) for c in corners]
    nn = col(n, 1)
    F = 0.0
    for j in range(V):
        a, b = r[j], r[(j + 1) % V]
        k = cross(a, b)
        kn = jnp.sqrt(dot(k, k))
        theta = angle(kn, dot(a, b))
        pos = kn > 1e-300
        F = F + theta * jnp.where(pos, dot(k, nn) / jnp.where(pos, kn, 1.0), 0.0)
    return jnp.abs(F) / (2 * np.pi)


def _u_at(s, t, U, U_kids, k, size):
    """Unshot radiosity at emitter points (s, t f[L,N]) from U f[L,n2,3] (or the children's U_kids
    f[L,4,n2,3], the distribution U averages): f[L,N,3]."""
    if U_kids is None:
        return jnp.einsum("lna,lac->lnc", legendre_2d(k, s, t, jnp), U) / size[:, None, None]
    qs, qt = (s >= 0.5).astype(jnp.int32), (t >= 0.5).astype(jnp.int32)
    Ls = legendre_2d(
        k, jnp.clip(2.0 * s - qs.astype(s.dtype), 0.0, 1.0), jnp.clip(2.0 * t - qt.astype(t.dtype), 0.0, 1.0), jnp
    )
    quad = qs + 2 * qt
    onehot = (quad[..., None] == jnp.arange(4, dtype=jnp.int32)).astype(
        U.dtype
    )  # f[L, N, 4]: exact selection of one child
    Uq = jnp.einsum("lnq,lna,lqac->lnc", onehot, Ls, U_kids)
    return Uq / (0.5 * size[:, None, None])


def nearest(x, o, u, v):
    """(s, t) of the point of each parallelogram (o, u, v) nearest to x (f[L,N] each), clamped: f[L,N] x 2."""
    d = sub(x, col(o, 1))
    uu, uv, vv = (dot(a, b)[:, None] for a, b in ((u, u), (u, v), (v, v)))
    du, dv = dot(d, col(u, 1)), dot(d, col(v, 1))
    det = uu * vv - uv * uv
    return jnp.clip((vv * du - uv * dv) / det, 0.0, 1.0), jnp.clip((uu * dv - uv * du) / det, 0.0, 1.0)


UNIT = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # a padded lane's emitter (z = 0, up)
UNIT_R = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])  # ... and receiver (z = 1, down)


def _frames(r_geom, e_geom, valid):
    """Both patches' (o, u, v, unit normal, area); padded lanes hold two facing unit squares (finite values)."""
    v3 = valid[:, None, None]
    out = []
    for g, pad in ((r_geom, UNIT_R), (e_geom, UNIT)):
        g = jnp.where(v3, g, jnp.asarray(pad, g.dtype))
        o, u, v = (tuple(g[:, i, c] for c in range(3)) for i in range(3))
        n = cross(u, v)
        A = jnp.sqrt(dot(n, n))
        out.append((o, u, v, tuple(c / A for c in n), A))
    return out


def _pts(o, u, v, st):
    """Points o + s u + t v at the nodes st f[N,2] of each patch: f[L,N] x 3."""
    s, t = st[None, :, 0], st[None, :, 1]
    return tuple(oc[:, None] + s * uc[:, None] + t * vc[:, None] for oc, uc, vc in zip(o, u, v, strict=True))


def _rule(st, w, dtype):
    return jnp.asarray(np.array(st), dtype), jnp.asarray(np.array(w), dtype)


def _emitter_side(r_geom, e_geom, U_e, m_fine, valid, U_kids=None, *, k, st, w):
    """(P f[B,3] by the emitter integral int_e U(y) F(y -> r), front b[B]: both patches in front of each
    other's plane)."""
    st, w = _rule(st, w, r_geom.dtype)
    (ro, ru, rv, rn, _), (eo, eu, ev, en, A_e) = _frames(r_geom, e_geom, valid)
    rc, ec = _corners(ro, ru, rv), _corners(eo, eu, ev)
    size = jnp.sqrt(A_e)
    r_front = jnp.all(jnp.stack([dot(sub(c, eo), en) for c in rc]) >= -1e-9 * size, axis=0)
    e_front = jnp.all(jnp.stack([dot(sub(c, ro), rn) for c in ec]) >= -1e-9 * size, axis=0)
    y = _pts(eo, eu, ev, st)
    L = size.shape[0]
    s, t = (jnp.broadcast_to(st[None, :, i], (L, st.shape[0])) for i in range(2))
    u_y = _u_at(s, t, U_e, U_kids, k, size)
    F = _lambert_rows(y, rc, en)
    F = jnp.where(dot(sub(y, col(ro, 1)), col(rn, 1)) > 0, F, 0.0)  # a node in r's plane sends nothing
    P = jnp.einsum("lf,lfc->lc", w[None] * m_fine * F, u_y) * A_e[:, None]
    return jnp.where(valid[:, None], P, 0.0), r_front & e_front & valid


def _receiver_side(r_geom, e_geom, U_e, valid, U_kids=None, *, k, st, w):
    """P f[B,3] by the receiver integral int_r U(y*) F(x -> e) + int_e (U(y) - U(y*)) G(x, y), y* the emitter
    point nearest to x (unmasked emitters)."""
    st, w = _rule(st, w, r_geom.dtype)
    (ro, ru, rv, rn, A_r), (eo, eu, ev, en, A_e) = _frames(r_geom, e_geom, valid)
    size = jnp.sqrt(A_e)
    L = size.shape[0]
    y, x = _pts(eo, eu, ev, st), _pts(ro, ru, rv, st)
    s, t = (jnp.broadcast_to(st[None, :, i], (L, st.shape[0])) for i in range(2))
    u_y = _u_at(s, t, U_e, U_kids, k, size)  # f[L, Y, 3]
    Fx = _lambert_rows(x, _corners(eo, eu, ev), rn)
    Fx = jnp.where(dot(sub(x, col(eo, 1)), col(en, 1)) > 0, Fx, 0.0)
    u_s = _u_at(*nearest(x, eo, eu, ev), U_e, U_kids, k, size)  # U(y*) f[L, X, 3]
    dxy = tuple(yc[:, None, :] - xc[:, :, None] for yc, xc in zip(y, x, strict=True))  # f[L, X, Y] x 3
    r2 = dot(dxy, dxy)
    cx = jnp.maximum(dot(dxy, col(rn, 1, 2)), 0.0)
    cy = jnp.maximum(-dot(dxy, col(en, 1, 2)), 0.0)
    G = jnp.where(r2 > 0, cx * cy / (np.pi * jnp.where(r2 > 0, r2, 1.0) ** 2), 0.0) * w[None, None, :]
    # int_e (U(y) - U(y*)) G per channel, as G.U(y) - U(y*) sum G: two contractions instead of f[L,X,Y,3]
    rem = (jnp.einsum("lxy,lyc->lxc", G, u_y) - u_s * jnp.sum(G, axis=2)[..., None]) * A_e[:, None, None]
    P = jnp.einsum("x,lxc->lc", w, Fx[..., None] * u_s + rem) * A_r[:, None]
    return jnp.where(valid[:, None], P, 0.0)


def _padded(n: int, *arrays):
    """The arrays (None passed through) as float64 with zero rows to ``sum(pieces(n))``, and the valid mask."""
    R = sum(pieces(n))
    out = []
    for a in arrays:
        if a is None:
            out.append(None)
            continue
        p = np.zeros((R,) + np.shape(a)[1:])
        p[:n] = a
        out.append(p)
    return out, np.arange(R) < n


# links whose emitter is the larger patch (whole support) integrated over the receiver (``_receiver_side``); False:
# every link over the emitter (diagnostics: the emitter-side rule's powers from one source sum to its area exactly)
RECEIVER_SIDE = True


def link_power(r_geom, e_geom, U_e, m_fine, k: int, st_f, w_f, U_kids=None) -> np.ndarray:
    """``energy.area_link_power`` by the kernels (same arguments, same result): f[L, C], NaN where not front.

    U_e f[L, n2, C] (and U_kids f[L, 4, n2, C]): any number C of channels, each computed alike (C = n2 with
    U the identity gives the power of each basis function, ``exact_power.power_rows``)."""
    L = len(r_geom)
    if L == 0:
        return np.zeros((0, 3))
    r_geom, e_geom = np.asarray(r_geom, np.float64), np.asarray(e_geom, np.float64)
    m_fine = np.asarray(m_fine, np.float64)
    static = dict(k=int(k), st=tuple(map(tuple, np.asarray(st_f, np.float64).tolist())),
                  w=tuple(np.asarray(w_f, np.float64).tolist()))  # fmt: skip
    with jax.enable_x64(True):  # float64 whatever the process's setting (see the module docstring)
        return _link_power(r_geom, e_geom, U_e, m_fine, U_kids, static)


def _link_power(r_geom, e_geom, U_e, m_fine, U_kids, static):
    L = len(r_geom)
    (rg, eg, U, m, Uk), valid = _padded(L, r_geom, e_geom, U_e, m_fine, U_kids)
    P, front = call_pieces(_emitter_side, L, rg, eg, U, m, valid, Uk, **static)
    P, front = np.array(P, np.float64), np.asarray(front)
    # the links integrated over the receiver: the emitter is the larger patch and its support whole
    A = lambda g: np.linalg.norm(np.cross(g[:, 1], g[:, 2]), axis=1)  # noqa: E731
    big = np.nonzero((A(e_geom) > A(r_geom)) & np.all(m_fine >= 1.0, axis=1) & RECEIVER_SIDE)[0]
    if len(big):
        Uk_b = None if U_kids is None else np.asarray(U_kids)[big]
        (rg, eg, U, Uk), valid = _padded(len(big), r_geom[big], e_geom[big], np.asarray(U_e)[big], Uk_b)
        P[big] = call_pieces(_receiver_side, len(big), rg, eg, U, valid, Uk, **static)
    return np.where(front[:, None], P, np.nan)
