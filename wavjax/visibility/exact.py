"""Exact visibility of polygonal emitters (backprojection) and exact 0/1 point-light visibility, in JAX.

From a receiver point x the visible part of a planar convex emitter polygon E is E minus the
union of the shadows S_j: each candidate occluder triangle, clipped to the pyramid from x over
a box around E and to the front of E's plane, projected from x onto that plane. Its form
factor is Lambert's contour integral over the boundary of E \\ U S_j, which is made of

* the pieces of E's edges not covered by any shadow, and
* the pieces of the shadows' edges strictly inside E and not covered by another shadow,
  reversed (the visible part lies on their right),

so no polygon is ever built: every edge is cut into covered and uncovered intervals by
the other polygons (a convex polygon meets a line in one interval) and the uncovered
intervals' contour terms are summed. Coincident edges (two triangles of one quad, the
silhouette edges of a box, a shadow flush with E's edge) are counted once by a tie rule:
an edge piece lying on another polygon's edge with the opposite direction is interior to
the union, with the same direction only the lowest-indexed copy is kept. E is first clipped
to the half-space in front of x's tangent plane, which gives the clamped-cosine kernel.

``visible_form_factors`` is the jitted kernel over padded (query, point, occluder) arrays;
``area_fraction``, ``visible_form_factor`` and ``point_fraction`` are numpy entry points.
V(x) = F_visible / F_unoccluded: the kernel-weighted fraction of the emitter seen from x,
the same quantity the ray backend samples.
"""

from __future__ import annotations

import time
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import shapely

from .. import sharding
from ..padding import bucket, buckets
from ..scene import plane_frame
from .candidates import LinkCandidates

__all__ = [
    "visible_form_factors",
    "visible_form_factor",
    "area_fraction",
    "weighted_integrals",
    "point_fraction",
    "points_blocked",
    "convex_pieces",
    "MAX_OCCLUDERS",
]

# Candidate occluders per query handled by the jitted kernel; links with more go to the shapely
# reference (counted): the kernel's work grows with the square of this number.
MAX_OCCLUDERS = 64
# Relative tolerances (x the emitter box's diameter) of the coincident-edge and strict-inside tests,
# above the rounding of projected vertices, per dtype.
RTOL = {np.dtype(np.float64): 1e-9, np.dtype(np.float32): 1e-4}
BOX_MARGIN = 0.05  # the clipping box around the emitter, relative to its diameter
OCC_CAP = 8  # a triangle clipped by 5 planes has at most 8 vertices: no overflow possible


# --------------------------------------------------------------------------- the kernel, per component
# Vectors are tuples of component arrays whose last axis is the batch of receiver points (B): the
# same computation written on [..., 3] / [..., 2] arrays under vmap ran 20-40x slower (small minor
# dimensions), as the ray kernel found (DESIGN.md section 6).


def _dot(a, b):
    return sum(ai * bi for ai, bi in zip(a, b, strict=True))


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _where(c, a, b):
    return tuple(jnp.where(c, ai, bi) for ai, bi in zip(a, b, strict=True))


def _clip(A, B, ok, N, off):
    """Clip a convex polygon given as directed edges A -> B (component tuples of f[S, ..., B], ok b[S, ..., B])
    to N . y > off (N components and off broadcast against [..., B]): S + 1 edges out.

    Edges keep their part inside (end points inside are copied bit for bit, so triangles sharing a
    vertex keep sharing it) and the closing edge, exit point -> entry point, is appended. Also
    returns where the crossings were not one exit and one entry (only rounding on a nearly
    degenerate polygon does that: those points go to the reference)."""
    ga, gb = _dot(A, N) - off, _dot(B, N) - off
    ina, inb = ga > 0, gb > 0
    crossing = ina != inb
    t = jnp.where(crossing, ga / jnp.where(crossing, ga - gb, 1.0), 0.0)
    X = tuple(a + t * (b - a) for a, b in zip(A, B, strict=True))
    ext, ent = ok & ina & ~inb, ok & ~ina & inb
    A2, B2 = _where(ent, X, A), _where(ext, X, B)
    ok2 = ok & (ina | inb)
    ne, nn = jnp.sum(ext, axis=0), jnp.sum(ent, axis=0)
    A2 = tuple(
        jnp.concatenate([a, jnp.sum(jnp.where(ext, xi, 0.0), axis=0)[None]]) for xi, a in zip(X, A2, strict=True)
    )
    B2 = tuple(
        jnp.concatenate([b, jnp.sum(jnp.where(ent, xi, 0.0), axis=0)[None]]) for xi, b in zip(X, B2, strict=True)
    )
    ok2 = jnp.concatenate([ok2, ((ne == 1) & (nn == 1))[None]])
    return A2, B2, ok2, (ne > 1) | (nn > 1) | (ne != nn)


def _orient(A, B, ok, tiny):
    """2D edges made counter-clockwise (reversed where the signed area is negative): A, D = B - A,
    valid where not degenerate, and twice the signed area (reduced over the slot axis 0)."""
    area2 = jnp.sum(jnp.where(ok, A[0] * B[1] - B[0] * A[1], 0.0), axis=0)
    ccw = area2[None] > 0
    A2 = _where(ccw, A, B)
    D = tuple(jnp.where(ccw, b - a, a - b) for a, b in zip(A, B, strict=True))
    return A2, D, ok & (D[0] * D[0] + D[1] * D[1] > tiny), area2


def _free_pieces(lo, hi, act):
    """The uncovered runs of [0, 1] under the active intervals (lo, hi) f[Ne, M, B]: starts p0, ends p1
    f[Ne, M + 1, B] and which runs are real.

    A run starts at 0 or at an interval's end that no other interval strictly covers, and ends at
    the nearest interval start at or after it (or 1); equal starts count once (the lowest index).
    Pairwise comparisons instead of a sort: XLA's CPU sort of these short rows cost 80 % of the kernel."""
    zeros = jnp.zeros_like(lo[:, :1])
    s = jnp.concatenate([zeros, hi], axis=1)[:, :, None]  # [Ne, M + 1, 1, B]
    s_ok = jnp.concatenate([jnp.ones_like(act[:, :1]), act], axis=1)
    lk, hk, ak = lo[:, None], hi[:, None], act[:, None]  # [Ne, 1, M, B]
    covered = jnp.any(ak & (lk < s) & (s < hk), axis=2)
    end = jnp.min(jnp.where(ak & (lk >= s), lk, 1.0), axis=2)
    s = s[:, :, 0]
    n = s.shape[1]
    earlier = (jnp.arange(n)[None, :] < jnp.arange(n)[:, None])[None, :, :, None]  # [1, i, i', 1]: i' < i
    dup = jnp.any(earlier & s_ok[:, None] & (s[:, None] == s[:, :, None]), axis=2)
    return s, end, s_ok & ~covered & ~dup & (end > s)


def _batch(x, n, c, e1, e2, m, Eu, Ev, nE, tris, tv, rtol, active, Cw=None, wcap=None):
    """Visible and unoccluded form factors and ok, f[B] each, for a batch of B receiver points.

    x, n, c, e1, e2, m: component tuples of f[B] (point, unit normal, emitter frame with e1 x e2 = m);
    Eu, Ev f[K, B]: convex emitter polygon in the frame, first nE i[B] vertices; tris: [vertex][component]
    f[C, B]; tv b[C, B]. Cw f[D+1, D+1, B]: monomial coefficients of an emitter weight f in the frame
    (``weighted``); with it the weighted integrals int_vis f G and int_E' f G follow (two more f[B])."""
    dt = x[0].dtype
    K, Bn = Eu.shape
    C = tv.shape[0]
    xr = tuple(a - b for a, b in zip(x, c, strict=True))
    kk = jnp.arange(K)[:, None]
    valid_v = kk < nE[None]
    lo_u = jnp.min(jnp.where(valid_v, Eu, jnp.inf), axis=0)
    hi_u = jnp.max(jnp.where(valid_v, Eu, -jnp.inf), axis=0)
    lo_v = jnp.min(jnp.where(valid_v, Ev, jnp.inf), axis=0)
    hi_v = jnp.max(jnp.where(valid_v, Ev, -jnp.inf), axis=0)
    anyv = nE > 0
    lo_u, hi_u, lo_v, hi_v = (jnp.where(anyv, a, 0.0) for a in (lo_u, hi_u, lo_v, hi_v))
    diam = jnp.sqrt((hi_u - lo_u) ** 2 + (hi_v - lo_v) ** 2)
    mg = BOX_MARGIN * diam + jnp.where(anyv, 0.0, 1.0)
    lo_u, hi_u, lo_v, hi_v = lo_u - mg, hi_u + mg, lo_v - mg, hi_v + mg
    diam = diam * (1 + 2 * BOX_MARGIN) + jnp.where(anyv, 0.0, 1.0)
    tol = rtol * diam
    tiny = (tol * 1e-3) ** 2
    delta = _dot(m, xr)
    front = anyv & (delta > rtol * 1e-3 * (diam + jnp.sqrt(_dot(xr, xr))))

    # E' = E in front of x's tangent plane: n . (c + u e1 + v e2 - x) > 0
    i0 = jnp.arange(K)[:, None]
    nxt = jnp.where(i0 + 1 < nE[None], i0 + 1, 0)
    EA = (Eu, Ev)
    EB = (jnp.take_along_axis(Eu, nxt, axis=0), jnp.take_along_axis(Ev, nxt, axis=0))
    Nt = (_dot(n, e1), _dot(n, e2))
    EA, EB, Eok, bad_e = _clip(EA, EB, i0 < nE[None], Nt, _dot(n, xr))
    EA, ED, Eok, _ = _orient(EA, EB, Eok & front[None], tiny)

    # shadows: clip each triangle to the pyramid from x over the box and to the front of E's plane
    box = [(lo_u, lo_v), (hi_u, lo_v), (hi_u, hi_v), (lo_u, hi_v)]
    b3 = [tuple(bu * a + bv * b for a, b in zip(e1, e2, strict=True)) for bu, bv in box]  # relative to c
    bc = tuple(0.25 * sum(b[i] for b in b3) for i in range(3))
    y = [tuple(tris[v][i] - c[i][None] for i in range(3)) for v in range(3)]  # [vertex] -> comps f[C, B]
    TA = tuple(jnp.stack([y[0][i], y[1][i], y[2][i]]) for i in range(3))  # f[S, C, B], S = 3 .. 8
    TB = tuple(jnp.stack([y[1][i], y[2][i], y[0][i]]) for i in range(3))
    Tok = jnp.ones((3, C, Bn), bool)
    bad = jnp.zeros((C, Bn), bool)
    for k in range(4):
        N = _cross(
            tuple(a - b for a, b in zip(b3[k], xr, strict=True)),
            tuple(a - b for a, b in zip(b3[(k + 1) % 4], xr, strict=True)),
        )
        flip = _dot(N, tuple(a - b for a, b in zip(bc, xr, strict=True))) < 0
        N = tuple(jnp.where(flip, -a, a) for a in N)
        TA, TB, Tok, bk = _clip(TA, TB, Tok, tuple(a[None] for a in N), _dot(N, xr)[None])
        bad = bad | bk
    TA, TB, Tok, bk = _clip(TA, TB, Tok, tuple(a[None] for a in m), jnp.zeros((), dt))
    bad = bad | bk
    # an occluder whose plane passes through x is seen edge-on: it blocks nothing
    te1 = tuple(tris[1][i] - tris[0][i] for i in range(3))
    te2 = tuple(tris[2][i] - tris[0][i] for i in range(3))
    tn = _cross(te1, te2)
    dx0 = tuple(x[i][None] - tris[0][i] for i in range(3))
    hx = _dot(tn, dx0)
    edge_on = jnp.abs(hx) <= rtol * 1e-3 * jnp.sqrt(_dot(tn, tn)) * (diam + jnp.sqrt(_dot(dx0, dx0)))
    occ_ok = tv & ~edge_on & front[None]
    # central projection onto E's plane: y = x + s (b - x), s = (delta - m.y) / delta in (0, 1]
    sdelta = jnp.where(front, delta, 1.0)

    def project(P):
        s = (delta - _dot(P, m)) / sdelta
        s = jnp.where(s > 1e-30, s, 1e-30)
        b = tuple(xi + (pi - xi) / s for pi, xi in zip(P, xr, strict=True))
        # inside the pyramid the projection lies in the box: clipping only removes rounding
        return jnp.clip(_dot(b, e1), lo_u, hi_u), jnp.clip(_dot(b, e2), lo_v, hi_v)

    SA, SD, Sok, sarea = _orient(project(TA), project(TB), Tok & occ_ok[None], tiny)
    Sok = Sok & (jnp.abs(sarea) > tol * tol)[None]
    # status: 0 exact, 1 more shadows reach the box than `active` (rerun wider), 2 degenerate clip (reference)
    status = jnp.where(front & (bad_e | jnp.any(bad & occ_ok, axis=0)), 2, 0)
    if active < C:
        live = jnp.any(Sok, axis=0)  # [C, B]
        # only the shadows that reach the box take part: the first `active` of them (in candidate order,
        # which the tie rule needs to be the same for every edge), the cost grows with their square;
        # picked by rank with one-hot sums (an argsort here is an XLA CPU sort, slow on short rows)
        rank = jnp.cumsum(live, axis=0) - 1
        onehot = live[None] & (rank[None] == jnp.arange(active)[:, None, None])  # [active, C, B]
        pick_f = lambda a: jnp.sum(jnp.where(onehot[None], a[:, None], 0.0), axis=2)  # noqa: E731
        SA, SD = tuple(pick_f(a) for a in SA), tuple(pick_f(a) for a in SD)
        Sok = jnp.any(onehot[None] & Sok[:, None], axis=2)
        status = jnp.where((status == 0) & (jnp.sum(live, axis=0) > active), 1, status)
        C = active

    # all polygons k: 0 = E', 1..C = shadows; edge slots f; flattened edges e = k * W + f
    W = max(OCC_CAP, K + 1)
    padE = lambda a, fill: jnp.concatenate([a, jnp.full((W - (K + 1),) + a.shape[1:], fill, a.dtype)])  # noqa: E731
    padS = lambda a, fill: jnp.concatenate([a, jnp.full((W - OCC_CAP,) + a.shape[1:], fill, a.dtype)])  # noqa: E731
    # [K1, W, B]
    pA = tuple(
        jnp.concatenate([padE(ea, 0.0)[None], jnp.moveaxis(padS(sa, 0.0), 0, 1)]) for ea, sa in zip(EA, SA, strict=True)
    )
    pD = tuple(
        jnp.concatenate([padE(ed, 0.0)[None], jnp.moveaxis(padS(sd, 0.0), 0, 1)]) for ed, sd in zip(ED, SD, strict=True)
    )
    pV = jnp.concatenate([padE(Eok, False)[None], jnp.moveaxis(padS(Sok, False), 0, 1)])
    K1 = C + 1
    Ne = K1 * W
    eA = tuple(a.reshape(Ne, Bn) for a in pA)
    eD = tuple(a.reshape(Ne, Bn) for a in pD)
    eV = pV.reshape(Ne, Bn)
    eid = jnp.repeat(jnp.arange(K1), W)[:, None]

    dlen = jnp.sqrt(eD[0] ** 2 + eD[1] ** 2)
    dsafe = jnp.where(eV, dlen, 1.0)
    fl = dsafe.reshape(K1, W, Bn)[None]  # [1, K1, W, B]
    fA = tuple(a[None] for a in pA)
    fD = tuple(a[None] for a in pD)
    fV = pV[None]
    gA = tuple(a[:, None, None] for a in eA)  # [Ne, 1, 1, B]
    gD = tuple(a[:, None, None] for a in eD)

    # strict interval of edge e inside polygon k: all alpha + t beta > 0 over k's edges f
    rel = (gA[0] - fA[0], gA[1] - fA[1])
    alpha = (fD[0] * rel[1] - fD[1] * rel[0]) / fl  # [Ne, K1, W, B]
    beta = (fD[0] * gD[1] - fD[1] * gD[0]) / fl
    nz = jnp.abs(beta) > tiny
    root = -alpha / jnp.where(nz, beta, 1.0)
    s_lo = jnp.clip(jnp.max(jnp.where(fV & nz & (beta > 0), root, -jnp.inf), axis=2), 0.0, 1.0)  # [Ne, K1, B]
    s_hi = jnp.clip(jnp.min(jnp.where(fV & nz & (beta < 0), root, jnp.inf), axis=2), 0.0, 1.0)
    never = fV & ~nz & (alpha <= 0)

    # collinear overlaps of edge e with k's edges, split by direction
    gl = dsafe[:, None, None]
    dA = (gD[0] * (-rel[1]) - gD[1] * (-rel[0])) / gl
    relB = (fA[0] + fD[0] - gA[0], fA[1] + fD[1] - gA[1])
    dB = (gD[0] * relB[1] - gD[1] * relB[0]) / gl
    coll = fV & (jnp.abs(dA) <= tol) & (jnp.abs(dB) <= tol)
    d2 = gl * gl
    tA = (-rel[0] * gD[0] - rel[1] * gD[1]) / d2
    tB = (relB[0] * gD[0] + relB[1] * gD[1]) / d2
    c_lo = jnp.clip(jnp.minimum(tA, tB), 0.0, 1.0)
    c_hi = jnp.clip(jnp.maximum(tA, tB), 0.0, 1.0)
    same = fD[0] * gD[0] + fD[1] * gD[1] > 0

    def union(mask):
        lo = jnp.min(jnp.where(mask, c_lo, 1.0), axis=2)
        hi = jnp.max(jnp.where(mask, c_hi, 0.0), axis=2)
        return lo, hi, jnp.any(mask, axis=2) & (lo < hi)

    # an edge on k's boundary is not inside k (no tolerance otherwise: no band of wrong coverage)
    s_ok = ~jnp.any(never | coll, axis=2) & jnp.any(fV, axis=2) & (s_lo < s_hi)
    cs_lo, cs_hi, cs_ok = union(coll & same)
    co_lo, co_hi, co_ok = union(coll & ~same)

    # which intervals cover edge e of polygon j: shadows k != j; E' bounds the shadows' edges
    j = eid[:, :, None]  # [Ne, 1, 1]
    k = jnp.arange(K1)[None, :, None]
    other = (k >= 1) & (k != j)
    use_s = other & s_ok
    use_cs = other & cs_ok & ((j == 0) | (k < j))
    use_co = other & co_ok & (j >= 1)
    in_lo, in_hi, in_ok = s_lo[:, 0], s_hi[:, 0], s_ok[:, 0]  # [Ne, B]
    shadow_edge = jnp.broadcast_to(eid >= 1, (Ne, Bn))
    cut1_hi = jnp.where(in_ok, in_lo, 1.0)  # [0, lo0] and [hi0, 1] are outside E'
    cut2_lo = jnp.where(in_ok, in_hi, 1.0)
    zeros = jnp.zeros_like(in_lo)
    ones = jnp.ones_like(in_lo)
    # one interval per polygon k: strictly inside and collinear exclude each other (s_ok), and an edge
    # overlapping edges of k in both directions only happens on a degenerate polygon (the reference)
    both = use_cs & use_co
    status = jnp.where((status == 0) & jnp.any(both & eV[:, None], axis=(0, 1)), 2, status)
    k_lo = jnp.where(use_s, s_lo, jnp.where(use_cs, cs_lo, co_lo))
    k_hi = jnp.where(use_s, s_hi, jnp.where(use_cs, cs_hi, co_hi))
    lo = jnp.concatenate([k_lo, zeros[:, None], cut2_lo[:, None]], axis=1)  # [Ne, K1 + 2, B]
    hi = jnp.concatenate([k_hi, cut1_hi[:, None], ones[:, None]], axis=1)
    act = jnp.concatenate([use_s | use_cs | use_co, shadow_edge[:, None], shadow_edge[:, None]], axis=1)
    act = act & (lo < hi)

    p0, p1, free_piece = _free_pieces(lo, hi, act)

    # contour terms: theta(t) = angle between R and R + t D seen from x, one plane normal per edge
    R = tuple(eA[0] * a[None] + eA[1] * b[None] - xi[None] for a, b, xi in zip(e1, e2, xr, strict=True))  # [Ne, B]
    D3 = tuple(eD[0] * a[None] + eD[1] * b[None] for a, b in zip(e1, e2, strict=True))
    cr = _cross(D3, R)
    crn = jnp.sqrt(_dot(cr, cr))
    ok_c = eV & (crn > 0)
    ncos = jnp.where(ok_c, _dot(cr, tuple(a[None] for a in n)) / jnp.where(ok_c, crn, 1.0), 0.0)
    RR = _dot(R, R)[:, None]
    RD = _dot(R, D3)[:, None]
    DD = _dot(D3, D3)[:, None]
    # the angle subtended by the piece p -> q: atan2((q - p) |R x D|, (R + p D) . (R + q D))
    dtheta = jnp.arctan2((p1 - p0) * crn[:, None], RR + (p0 + p1) * RD + p0 * p1 * DD)
    sign = jnp.where(shadow_edge, -1.0, 1.0).astype(dt)
    vis = jnp.sum(jnp.where(ok_c, sign * ncos * jnp.sum(jnp.where(free_piece, dtheta, 0.0), axis=1), 0.0), axis=0)
    full = jnp.arctan2(crn, RR[:, 0] + RD[:, 0])
    unocc = jnp.sum(jnp.where(ok_c & ~shadow_edge, ncos * full, 0.0), axis=0)
    inv = 1.0 / (2.0 * np.pi)
    if Cw is None:
        return jnp.where(front, vis * inv, 0.0), jnp.where(front, unocc * inv, 0.0), status
    w_vis, w_free, over = _weighted(
        eA, eD, eV, p0, p1, free_piece, shadow_edge, ok_c, xr, n, e1, e2, m, delta, front, Cw, W, wcap
    )
    # 3: more live free pieces than the weighted pass's wcap slots (rerun uncompacted)
    status = jnp.where((status == 0) & over, 3, status)
    return jnp.where(front, vis * inv, 0.0), jnp.where(front, unocc * inv, 0.0), w_vis, w_free, status


# sub-intervals x Gauss nodes per boundary piece of the weighted integrals (1e-14 against brute force)
W_PARTS, W_NODES = 3, 12


def _weighted(eA, eD, eV, p0, p1, free_piece, shadow_edge, ok_c, xr, n, e1, e2, m, delta, front, Cw, W, wcap):
    """int_vis f G and int_E' f G (``weighted.piece_terms``) over the free pieces and E'\'s edges: f[B] each,
    and whether the free pieces overflowed ``wcap`` b[B] (then the sums are wrong: rerun with wcap None).

    The free piece slots f[Ne, M + 1] are almost all dead (a few dozen live of hundreds): with ``wcap`` the
    live ones are gathered, in slot order, into wcap slots per point before the Gauss nodes run."""
    from . import weighted as wt

    Ne, M1, Bn = p0.shape
    fu, fv = _dot(xr, e1), _dot(xr, e2)
    h = jnp.where(front, delta, 1.0)
    Nt = (_dot(n, e1), _dot(n, e2))
    nm = _dot(n, m)
    chans = [Cw] if Cw.ndim == 3 else [Cw[ch] for ch in range(Cw.shape[0])]  # one weight, or one per channel
    D1 = Cw.shape[-2]
    Bcs = [wt.shift_monomials([[C[i, j] for j in range(D1)] for i in range(D1)], fu, fv, xp=jnp) for C in chans]
    sign = jnp.where(shadow_edge, -1.0, 1.0)
    # visible: every free piece; unoccluded: E'\'s edges whole. One flat set of pieces [Np, B].
    use_v = free_piece & eV[:, None] & ok_c[:, None]
    a0 = tuple(
        jnp.where(use_v, a[:, None] + p0 * d[:, None], 0.0).reshape(Ne * M1, Bn) for a, d in zip(eA, eD, strict=True)
    )
    a1 = tuple(
        jnp.where(use_v, a[:, None] + p1 * d[:, None], 0.0).reshape(Ne * M1, Bn) for a, d in zip(eA, eD, strict=True)
    )
    sv = jnp.broadcast_to(sign[:, None], (Ne, M1, Bn)).reshape(Ne * M1, Bn)
    lv = use_v.reshape(Ne * M1, Bn)
    overflow = jnp.zeros((Bn,), bool)
    use_f = eV & ~shadow_edge
    if wcap is not None and wcap < Ne * M1:
        # gather: slot j takes the (j + 1)-th live piece (cum: live pieces up to and including each slot)
        cum = jnp.cumsum(lv.astype(jnp.int32), axis=0)  # [Ne * M1, B]
        overflow = cum[-1] > wcap
        idx = jnp.sum(cum[None] <= jnp.arange(wcap, dtype=jnp.int32)[:, None, None], axis=1)  # [wcap, B]
        got = idx < Ne * M1
        idx = jnp.minimum(idx, Ne * M1 - 1)
        take = lambda a: jnp.take_along_axis(a, idx, axis=0)  # noqa: E731
        a0, a1 = tuple(take(a) for a in a0), tuple(take(a) for a in a1)
        sv, lv = take(sv), take(lv) & got
        # E' is polygon 0: only its first W edge slots can hold E'\'s edges
        eA, eD, use_f = tuple(a[:W] for a in eA), tuple(a[:W] for a in eD), use_f[:W]
    use_f0 = use_f
    b0 = tuple(jnp.where(use_f0, a, 0.0) for a in eA)
    b1 = tuple(jnp.where(use_f0, a + d, 0.0) for a, d in zip(eA, eD, strict=True))
    foot = (fu, fv)
    P0 = tuple(jnp.concatenate([q, r]) - f[None] for q, r, f in zip(a0, b0, foot, strict=True))
    P1 = tuple(jnp.concatenate([q, r]) - f[None] for q, r, f in zip(a1, b1, foot, strict=True))
    live = jnp.concatenate([lv, use_f0])
    P1 = tuple(jnp.where(live, q, r) for q, r in zip(P1, P0, strict=True))  # dead pieces: zero length, zero term
    sg = jnp.concatenate([sv, jnp.ones_like(use_f0, dtype=sv.dtype)])
    nv = lv.shape[0]
    w_vis, w_free = [], []
    for terms in _piece_terms_scan(P0, P1, h[None], Nt, nm, Bcs):  # the pieces' geometry shared by the channels
        w_vis.append(jnp.where(front, jnp.sum(jnp.where(live[:nv], sg[:nv] * terms[:nv], 0.0), axis=0), 0.0))
        w_free.append(jnp.where(front, jnp.sum(jnp.where(live[nv:], terms[nv:], 0.0), axis=0), 0.0))
    if Cw.ndim == 3:
        return w_vis[0], w_free[0], overflow & front
    return jnp.stack(w_vis, axis=-1), jnp.stack(w_free, axis=-1), overflow & front  # f[B, channels]


def _piece_terms_scan(P0, P1, h, Nt, nm, Bs):
    """``weighted.piece_terms`` with its Gauss nodes in a fori_loop (a small graph to compile), for each
    weight's shifted monomials in Bs: a list of arrays, one per weight."""
    from . import weighted as wt

    D = len(Bs[0]) - 1
    Dx, Dy = P1[0] - P0[0], P1[1] - P0[1]
    L2 = Dx * Dx + Dy * Dy
    Ls = jnp.sqrt(jnp.where(L2 > 0, L2, 1.0))
    tx, ty = Dx / Ls, Dy / Ls
    dsg = P0[0] * ty - P0[1] * tx
    s0 = P0[0] * tx + P0[1] * ty
    s1 = s0 + Ls
    ad = jnp.abs(dsg)
    live = (L2 > 0) & (ad > 1e-15 * (Ls + jnp.abs(s0) + jnp.abs(s1)))
    ads = jnp.where(live, ad, 1.0)
    nx, ny = (P0[0] - s0 * tx) / ads, (P0[1] - s0 * ty) / ads
    sg0 = jnp.where(live, jnp.arcsinh(s0 / ads), 0.0)
    sg1 = jnp.where(live, jnp.arcsinh(s1 / ads), 0.0)
    orient = jnp.where(nx * ty - ny * tx > 0, 1.0, -1.0)
    xi, wi = np.polynomial.legendre.leggauss(W_NODES)
    loc = np.concatenate([(p + 0.5 * (xi + 1.0)) / W_PARTS for p in range(W_PARTS)])
    wts = np.tile(wi, W_PARTS)
    dt = P0[0].dtype
    loc_j, wts_j = jnp.asarray(loc, dt), jnp.asarray(wts, dt)
    width = sg1 - sg0

    def body(j, totals):
        sg = sg0 + width * loc_j[j]
        ch = jnp.cosh(sg)
        th = jnp.tanh(sg)
        cw, sw = nx / ch + th * tx, ny / ch + th * ty
        Hk = wt.radial_moments(ads * ch / h, D + 2, jnp)
        a = Nt[0] * cw + Nt[1] * sw
        cpow, spow = [jnp.ones_like(cw)], [jnp.ones_like(sw)]
        for _ in range(D):
            cpow.append(cpow[-1] * cw)
            spow.append(spow[-1] * sw)
        out = []
        for B, total in zip(Bs, totals, strict=True):
            phi = jnp.zeros_like(sg)
            hd = jnp.ones_like(h)
            for d in range(D + 1):
                g = sum(B[i][d - i] * cpow[i] * spow[d - i] for i in range(d + 1))
                phi = phi + g * hd * (a * Hk[d + 2] - nm * Hk[d + 1])
                hd = hd * h
            out.append(total + wts_j[j] * phi / ch)
        return tuple(out)

    totals = jax.lax.fori_loop(0, len(loc), body, tuple(jnp.zeros_like(sg0) for _ in Bs))
    return [jnp.where(live, orient * 0.5 * width / W_PARTS * t, 0.0) for t in totals]


# Points per step of the kernel's inner loop: the largest temporaries ([edges, polygons, edges, points])
# then stay in cache; the whole batch at once was memory-bound (20 MB per intermediate), 10x slower.
LANES = 64


@partial(jax.jit, static_argnames=("rtol", "active"))
def _vff_flat(x, n, frame, E, nE, tris, tv, rtol: float, active: int):
    """Flat batch (a multiple of LANES): x, n f[B, 3]; frame f[B, 4, 3]; E f[B, K, 2]; nE i[B];
    tris f[B, C, 3, 3]; tv b[B, C] -> f[B], f[B], status i[B] (see _batch); at most ``active``
    shadows per point take part."""

    def step(args):
        x, n, frame, E, nE, tris, tv = args
        comp = lambda a: tuple(a[:, i] for i in range(3))  # noqa: E731
        fr = jnp.moveaxis(frame, 0, -1)  # [4, 3, b]
        c, e1, e2, m = (tuple(fr[r, i] for i in range(3)) for r in range(4))
        Et = jnp.moveaxis(E, 0, -1)  # [K, 2, b]
        tt = jnp.moveaxis(tris, 0, -1)  # [C, 3, 3, b]
        tr = [tuple(tt[:, v, i] for i in range(3)) for v in range(3)]
        return _batch(comp(x), comp(n), c, e1, e2, m, Et[:, 0], Et[:, 1], nE, tr, tv.T, rtol, active)

    Bn = x.shape[0]
    lanes = min(LANES, Bn)
    split = lambda a: a.reshape((Bn // lanes, lanes) + a.shape[1:])  # noqa: E731
    out = jax.lax.map(step, tuple(split(a) for a in (x, n, frame, E, nE, tris, tv)))
    return tuple(o.reshape(Bn) for o in out)


@partial(jax.jit, static_argnames=("rtol", "active", "wcap"))
def _vff_flat_w(x, n, frame, E, nE, tris, tv, Cw, rtol: float, active: int, wcap: int | None = None):
    """``_vff_flat`` with emitter weights Cw f[B, D+1, D+1] (monomials in the frame): F_vis, F_free,
    W_vis, W_free f[B] and status i[B]; with Cw f[B, nch, D+1, D+1] (one weight per colour channel)
    W_vis, W_free are f[B, nch] (3: more than ``wcap`` live free pieces, see ``_weighted``; None:
    every piece slot, uncompacted)."""

    def step(args):
        x, n, frame, E, nE, tris, tv, Cw = args
        comp = lambda a: tuple(a[:, i] for i in range(3))  # noqa: E731
        fr = jnp.moveaxis(frame, 0, -1)
        c, e1, e2, m = (tuple(fr[r, i] for i in range(3)) for r in range(4))
        Et = jnp.moveaxis(E, 0, -1)
        tt = jnp.moveaxis(tris, 0, -1)
        tr = [tuple(tt[:, v, i] for i in range(3)) for v in range(3)]
        Cb = jnp.moveaxis(Cw, 0, -1)
        return _batch(comp(x), comp(n), c, e1, e2, m, Et[:, 0], Et[:, 1], nE, tr, tv.T, rtol, active, Cb, wcap)

    Bn = x.shape[0]
    lanes = min(LANES, Bn)
    split = lambda a: a.reshape((Bn // lanes, lanes) + a.shape[1:])  # noqa: E731
    out = jax.lax.map(step, tuple(split(a) for a in (x, n, frame, E, nE, tris, tv, Cw)))
    return tuple(o.reshape((Bn,) + o.shape[2:]) for o in out)  # W_vis, W_free f[B, channels] per channel


def visible_form_factors(x, n, frame, E, nE, tris, tri_valid):
    """Visible and unoccluded form factors, exact: (F_vis, F_free) f[Q, P] each, and ok b[Q, P].

    x f[Q, P, 3] receiver points, n f[Q, 3] their unit normals; frame f[Q, 4, 3] rows (c, e1, e2, m)
    of each emitter's plane (e1 x e2 = m, its unit front normal); E f[Q, K, 2] convex emitter
    polygons in that frame, counter-clockwise, first nE i[Q] vertices valid; tris f[Q, C, 3, 3]
    candidate occluders with tri_valid b[Q, C]. Padded queries (nE = 0) and padded occluders give
    exactly zero and nothing. ok is False where a clip met a nearly degenerate polygon whose
    rounding gave more than one exit or entry: those points need the shapely reference. dtype: that of x."""
    dt = np.asarray(x).dtype
    a = [np.asarray(v) for v in (x, n, frame, E)]
    return _run_kernel(*a, np.asarray(nE), np.asarray(tris), np.asarray(tri_valid), dt)


# --------------------------------------------------------------------------- numpy entry points


def _triangles(poly) -> list:
    """Constrained Delaunay triangles of a polygon (holes allowed), as shapely polygons.

    A ring GEOS cannot triangulate (a zero-width spike, an edge doubling back, a self-touching ring) is
    triangulated as the polygonal parts of its valid form, which cover the same area.
    """
    try:
        return list(shapely.get_parts(shapely.constrained_delaunay_triangles(poly)))
    except shapely.errors.GEOSException:
        parts = [q for g in shapely.get_parts(shapely.make_valid(poly)) for q in shapely.get_parts(g)]
        polys = [q for q in parts if q.geom_type == "Polygon" and q.area > 0]
        return [t for q in polys for t in shapely.get_parts(shapely.constrained_delaunay_triangles(q))]


def convex_pieces(poly2d: np.ndarray) -> list[np.ndarray]:
    """A simple polygon f[k, 2] as counter-clockwise convex pieces: itself if convex, else triangles."""
    p = np.asarray(poly2d, np.float64)
    area2 = np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1])
    if area2 < 0:
        p = p[::-1]
    d = np.roll(p, -1, axis=0) - p
    turns = d[:, 0] * np.roll(d[:, 1], -1) - d[:, 1] * np.roll(d[:, 0], -1)
    if np.all(turns >= -1e-12 * np.max(np.abs(d)) ** 2):
        return [p]
    out = []
    for t in _triangles(shapely.Polygon(p)):
        q = np.asarray(t.exterior.coords)[:-1]
        if np.sum(q[:, 0] * np.roll(q[:, 1], -1) - np.roll(q[:, 0], -1) * q[:, 1]) < 0:
            q = q[::-1]
        out.append(q)
    return out


_MIN_CAND = 16  # the numpy entry points pad candidates to at least this: one compiled shape for small sets


def _dtype():
    return np.float64 if jax.config.jax_enable_x64 else np.float32


def visible_form_factor(points, normal, polygon, occluders) -> np.ndarray:
    """Form factor from points f[N, 3] (unit normals f[N, 3] or f[3]) to the visible part of a planar
    polygon f[k, 3] (front: counter-clockwise side; convex or not) through occluder triangles
    f[T, 3, 3]: f[N]. Same quantity as ``reference.exact.visible_form_factor``, from the kernel."""
    F_vis, _ = _polygon_queries(points, normal, polygon, occluders)
    return F_vis


def _frame_pieces(poly, c, e1, e2, m):
    """An emitter polygon f[n, 3] in its frame (centre c, axes e1, e2, normal m) as convex pieces padded to one
    vertex count: (E f[pieces, K, 2], vertex counts nE i[pieces], frame f[4, 3])."""
    pieces = convex_pieces(np.stack([(poly - c) @ e1, (poly - c) @ e2], axis=1))
    E = np.zeros((len(pieces), bucket(max(len(p) for p in pieces), 4), 2))
    for i, p in enumerate(pieces):  # a loop over the polygon's convex pieces
        E[i, : len(p)] = p
    return E, np.array([len(p) for p in pieces]), np.stack([c, e1, e2, m])


def weighted_integrals(points, normal, polygon, occluders, C):
    """int_vis f G and int f G (G = cos_x cos_y / r^2, front of x's tangent plane) from points f[N, 3]
    (normals f[N, 3] or f[3]) over a planar polygon f[k, 3] through occluder triangles f[T, 3, 3], the
    weight f given by monomials C f[D+1, D+1] in ``weighted``'s frame of the polygon: f[N] twice, from
    the kernel (``weighted.visible_weighted_integral`` is the numpy reference). With one weight per colour
    channel, C f[nch, D+1, D+1]: f[N, nch] twice, from one pass (the pieces' geometry shared)."""
    from . import weighted as wt

    x = np.asarray(points, np.float64).reshape(-1, 3)
    nrm = np.broadcast_to(np.asarray(normal, np.float64), x.shape)
    poly = np.asarray(polygon, np.float64)
    tris = np.asarray(occluders, np.float64).reshape(-1, 3, 3)
    c, e1, e2, m = wt._frame(poly)
    E, nE, frame = _frame_pieces(poly, c, e1, e2, m)
    dt = _dtype()
    N, Pc = len(x), len(E)
    T = bucket(max(1, len(tris)), _MIN_CAND)
    tp = np.zeros((T, 3, 3))
    tp[: len(tris)] = tris
    Np = bucket(N, 8)
    xp = np.zeros((Np, 3))
    xp[:N] = x
    npad = np.zeros((Np, 3))
    npad[:N] = nrm
    npad[N:] = [0.0, 0.0, 1.0]
    Q = Np * Pc
    out = _run_kernel(
        np.repeat(xp[:, None, :], Pc, axis=1).reshape(Q, 1, 3),
        np.repeat(npad[:, None, :], Pc, axis=1).reshape(Q, 3),
        np.broadcast_to(frame, (Q, 4, 3)),
        np.tile(E, (Np, 1, 1)),
        np.tile(nE, Np),
        np.broadcast_to(tp, (Q, T, 3, 3)),
        np.broadcast_to(np.arange(T) < len(tris), (Q, T)),
        dt,
        Cw=np.broadcast_to(np.asarray(C, np.float64), (Q,) + np.shape(C)),
    )
    ch = np.shape(C)[:-2]  # () or (nch,)
    W_vis = np.asarray(out[2], np.float64).reshape((Np, Pc) + ch).sum(axis=1)[:N]
    W_free = np.asarray(out[3], np.float64).reshape((Np, Pc) + ch).sum(axis=1)[:N]
    ok = np.asarray(out[4]).reshape(Np, Pc).all(axis=1)[:N]
    occ = _nondegenerate(tris)
    Cs = np.asarray(C, np.float64).reshape((-1,) + np.shape(C)[-2:])
    for i in np.nonzero(~ok)[0]:  # degenerate clips: the numpy reference
        wv = [wt.visible_weighted_integral(x[i], nrm[i], poly, occ, Cc) for Cc in Cs]
        wf = [wt.weighted_integral(x[i], nrm[i], poly, Cc) for Cc in Cs]
        W_vis[i], W_free[i] = (np.array(w).reshape(ch) for w in (wv, wf))
    return W_vis, W_free


def _polygon_queries(points, normal, polygon, occluders):
    x = np.asarray(points, np.float64).reshape(-1, 3)
    nrm = np.broadcast_to(np.asarray(normal, np.float64), x.shape)
    poly = np.asarray(polygon, np.float64)
    tris = np.asarray(occluders, np.float64).reshape(-1, 3, 3)
    nn = np.zeros(3)
    for i in range(len(poly)):
        nn += np.cross(poly[i], poly[(i + 1) % len(poly)])
    m = nn / np.linalg.norm(nn)
    c = poly.mean(axis=0)
    e1, e2 = plane_frame(m)
    E, nE, frame = _frame_pieces(poly, c, e1, e2, m)
    F_vis, F_free, ok = _query_points(x, nrm, frame, E, nE, tris)
    if not ok.all():
        F_vis[~ok], F_free[~ok] = reference_form_factors(x[~ok], nrm[~ok], poly, tris)
    return F_vis, F_free


def _query_points(x, nrm, frame, E, nE, tris):
    """Every point against every convex piece E f[Pc, K, 2] of one emitter, all occluders: f[N] twice."""
    dt = _dtype()
    N, Pc = len(x), len(E)
    T = bucket(max(1, len(tris)), _MIN_CAND)
    tp = np.zeros((T, 3, 3))
    tp[: len(tris)] = tris
    tv = np.arange(T) < len(tris)
    Np = bucket(N, 8)
    xp = np.zeros((Np, 3))
    xp[:N] = x
    npad = np.zeros((Np, 3))
    npad[:N] = nrm
    npad[N:] = [0.0, 0.0, 1.0]
    # the receiver normal is per point: one point per query row
    qx = np.repeat(xp[:, None, :], Pc, axis=1).reshape(Np * Pc, 1, 3)
    qn = np.repeat(npad[:, None, :], Pc, axis=1).reshape(Np * Pc, 3)
    qE = np.tile(E, (Np, 1, 1))
    qnE = np.tile(nE, Np)
    qf = np.broadcast_to(frame, (Np * Pc, 4, 3))
    qt = np.broadcast_to(tp, (Np * Pc, T, 3, 3))
    qv = np.broadcast_to(tv, (Np * Pc, T))
    a, b, ok = visible_form_factors(
        qx.astype(dt), qn.astype(dt), qf.astype(dt), qE.astype(dt), qnE, qt.astype(dt), np.asarray(qv)
    )
    F_vis = np.asarray(a, np.float64).reshape(Np, Pc).sum(axis=1)[:N]
    F_free = np.asarray(b, np.float64).reshape(Np, Pc).sum(axis=1)[:N]
    return F_vis, F_free, np.asarray(ok).reshape(Np, Pc).all(axis=1)[:N]


def area_fraction(points, emitters, occluders, *, samples: int | None = None, normals=None) -> np.ndarray:
    """Exact kernel-weighted fraction of each emitter parallelogram visible from points[i]: f[N].

    points f[N, 3]; emitters f[N, 3, 3] rows (origin, u, v), front u x v; occluders f[T, 3, 3];
    normals f[N, 3] receiver normals (default: facing the emitter's centre, an unclipped kernel).
    ``samples`` is accepted for the backends' common signature and ignored: nothing is sampled.
    Where nothing of the emitter reaches x (behind it, or behind x's tangent plane) the fraction is 1."""
    x = np.asarray(points, np.float64).reshape(-1, 3)
    em = np.asarray(emitters, np.float64).reshape(-1, 3, 3)
    if normals is None:
        d = em[:, 0] + 0.5 * (em[:, 1] + em[:, 2]) - x
        normals = d / np.linalg.norm(d, axis=1, keepdims=True)
    nrm = np.asarray(normals, np.float64).reshape(-1, 3)
    F_vis, F_free = _parallelogram_queries(x[:, None, :], nrm, em, np.asarray(occluders, np.float64).reshape(-1, 3, 3))
    return _ratio(F_vis[:, 0], F_free[:, 0])


def _ratio(F_vis, F_free):
    """V = F_vis / F_free; 1 where nothing of the emitter reaches the point (the kernel is zero there)."""
    pos = F_free > 0
    # the clip only removes rounding: 0 <= F_vis <= F_free holds exactly for the exact integrals
    return np.where(pos, np.clip(F_vis / np.where(pos, F_free, 1.0), 0.0, 1.0), 1.0)


def parallelogram_frames(em: np.ndarray):
    """frame f[L, 4, 3] (centre, e1, e2, m) and counter-clockwise polygons f[L, 4, 2] of parallelograms (o, u, v)."""
    o, u, v = em[:, 0], em[:, 1], em[:, 2]
    m = np.cross(u, v)
    m = m / np.linalg.norm(m, axis=1, keepdims=True)
    e1 = u / np.linalg.norm(u, axis=1, keepdims=True)
    e2 = np.cross(m, e1)
    c = o + 0.5 * (u + v)
    verts = np.stack([o, o + u, o + u + v, o + v], axis=1) - c[:, None]
    E = np.stack([np.einsum("lki,li->lk", verts, e1), np.einsum("lki,li->lk", verts, e2)], axis=-1)
    return np.stack([c, e1, e2, m], axis=1), E


def _parallelogram_queries(x, nrm, em, tris):
    """x f[L, P, 3], nrm f[L, 3], em f[L, 3, 3], all L queries sharing tris f[T, 3, 3]: (F_vis, F_free) f[L, P]."""
    dt = _dtype()
    L = len(x)
    Lp = bucket(L, 8)
    frame, E = parallelogram_frames(em)
    T = bucket(max(1, len(tris)), _MIN_CAND)
    tp = np.zeros((T, 3, 3))
    tp[: len(tris)] = tris
    pad = lambda a, fill=0.0: np.concatenate([a, np.full((Lp - L,) + a.shape[1:], fill)])  # noqa: E731
    frame_p = pad(frame)
    frame_p[L:] = np.eye(3)[[0, 0, 1, 2]]
    n_p = pad(nrm)
    n_p[L:] = [0.0, 0.0, 1.0]
    nE = np.where(np.arange(Lp) < L, 4, 0)
    a, b, ok = visible_form_factors(
        pad(x).astype(dt),
        n_p.astype(dt),
        frame_p.astype(dt),
        pad(E).astype(dt),
        nE,
        np.broadcast_to(tp, (Lp, T, 3, 3)).astype(dt),
        np.broadcast_to(np.arange(T) < len(tris), (Lp, T)),
    )
    F_vis, F_free, ok = np.asarray(a, np.float64)[:L], np.asarray(b, np.float64)[:L], np.asarray(ok)[:L]
    for li, pi in zip(*np.nonzero(~ok), strict=True):
        o, u, v = em[li]
        poly = np.stack([o, o + u, o + u + v, o + v])
        F_vis[li, pi], F_free[li, pi] = (
            f[0] for f in reference_form_factors(x[li, pi : pi + 1], nrm[li : li + 1], poly, tris)
        )
    return F_vis, F_free


def reference_form_factors(x, nrm, polygon, tris):
    """The shapely reference (``reference.exact``) for points the kernel cannot take: (F_vis, F_free) f[N]."""
    from ..reference import exact as ref

    occ = _nondegenerate(tris)
    return ref.visible_form_factor(x, nrm, polygon, occ), ref.point_polygon_form_factor(x, nrm, polygon)


def _nondegenerate(tris) -> list[np.ndarray]:
    """Triangles f[T, 3, 3] of non-zero area, as the reference's list of polygons (it refuses degenerate ones)."""
    tris = np.asarray(tris, np.float64).reshape(-1, 3, 3)
    area = np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1)
    size = np.max(np.ptp(tris.reshape(-1, 3), axis=0)) if len(tris) else 1.0
    return [t for t, a in zip(tris, area, strict=True) if a > 1e-10 * size**2]


# --------------------------------------------------------------------------- point lights


@jax.jit
def _blocked(x, p, tris, tv):
    """x f[L, P, 3] -> p f[L, 3] crosses one of tris f[L, C, 3, 3] (tv b[L, C]): b[L, P].

    The segment must cross a triangle's plane strictly between its end points (relative tolerance)
    and meet the closed triangle: a ray through the diagonal of a quad is blocked by both halves."""
    v0 = tris[:, None, :, 0]  # [L, 1, C, 3]
    e1 = tris[:, None, :, 1] - v0
    e2 = tris[:, None, :, 2] - v0
    tn = jnp.cross(e1, e2)
    xx = x[:, :, None, :]
    pp = p[:, None, None, :]
    hx = jnp.sum(tn * (xx - v0), axis=-1)
    hp = jnp.sum(tn * (pp - v0), axis=-1)
    scale = jnp.sqrt(jnp.sum(tn * tn, axis=-1)) * jnp.sqrt(jnp.sum((pp - xx) ** 2, axis=-1))
    rt = 1e-12 if x.dtype == jnp.float64 else 1e-6
    crosses = ((hx > rt * scale) & (hp < -rt * scale)) | ((hx < -rt * scale) & (hp > rt * scale))
    den = jnp.where(crosses, hx - hp, 1.0)
    t = hx / den
    q = xx + t[..., None] * (pp - xx) - v0
    # barycentric coordinates of q in the triangle's plane
    d00 = jnp.sum(e1 * e1, -1)
    d01 = jnp.sum(e1 * e2, -1)
    d11 = jnp.sum(e2 * e2, -1)
    d20 = jnp.sum(q * e1, -1)
    d21 = jnp.sum(q * e2, -1)
    det = d00 * d11 - d01 * d01
    ok = crosses & (det > 0)
    dsafe = jnp.where(ok, det, 1.0)
    bu = (d11 * d20 - d01 * d21) / dsafe
    bv = (d00 * d21 - d01 * d20) / dsafe
    inside = (bu >= 0) & (bv >= 0) & (bu + bv <= 1)
    return jnp.any(ok & inside & tv[:, None, :], axis=-1)


def points_blocked(x, p, tris, tv) -> np.ndarray:
    """Exact segment test, padded arrays: x f[L, P, 3], p f[L, 3], tris f[L, C, 3, 3], tv b[L, C] -> b[L, P]."""
    dt = _dtype()
    return np.asarray(sharding.call(_blocked, x.astype(dt), p.astype(dt), tris.astype(dt), np.asarray(tv)))


def point_fraction(points, light, occluders) -> np.ndarray:
    """1 where the segment points[i] -> light crosses no occluder triangle f[T, 3, 3], else 0: f[N]."""
    x = np.asarray(points, np.float64).reshape(-1, 3)
    tris = np.asarray(occluders, np.float64).reshape(-1, 3, 3)
    if len(x) == 0 or len(tris) == 0:
        return np.ones(len(x))
    T = bucket(len(tris), 2)
    tp = np.zeros((1, T, 3, 3))
    tp[0, : len(tris)] = tris
    tv = (np.arange(T) < len(tris))[None]
    b = points_blocked(x[None], np.asarray(light, np.float64).reshape(1, 3), tp, tv)[0]
    return np.where(b, 0.0, 1.0)


# --------------------------------------------------------------------------- the solver's side

# Points per kernel call: full calls, and the size the remainder is padded to (two shapes to compile).
CALL_POINTS = (2048, 256)
# Shadows per point the first pass handles (those reaching the emitter's box, in candidate order);
# points with more are done again with every candidate. The interval work grows with its square.
# (A counting pass with tiers of 0, 1, 2 and 4 slots saved 8 % of a figure2_area solve and tripled
# its compile time.)
ACTIVE = 4
# Live free pieces per point the weighted pass gathers (``_weighted``); points with more are done again
# with every piece slot (status 3). None: no compaction (every slot; the reference of the A/B runs).
WCAP = 32
# Weigh V by the emitter's unshot radiosity where it is not constant (False: the plain fraction, for A/B runs).
WEIGHT_UNSHOT = True
# One V per colour channel for emitters whose channels of U differ in shape (False: the summed weight's V
# for every channel, for A/B runs). Only where the solver asks for it (``solver_fill(channels=True)``).
CHANNEL_V = True


class SolverState:
    """Per-solve state of the exact backend: convex pieces of emitter nodes, counters."""

    def __init__(self):
        self.pieces: dict[int, list[np.ndarray]] = {}
        self.fallback_links = 0  # links whose candidates exceed MAX_OCCLUDERS: shapely reference
        self.fallback_points = 0  # points the kernel flagged (degenerate clip): shapely reference
        self.kernel_points = 0
        self.kernel_seconds = 0.0  # wall time in kernel calls with packing and read-back (compile too, when cold)
        self.weighted_points = 0  # points of emitters with non-constant unshot radiosity: V weighted by it
        self.weighted_plain = 0  # of those, where int_E U G <= 0 or the ratio left [0, 1]: the plain V kept
        self.channel_points = 0  # points of emitters whose channels of U differ in shape: one V per channel
        self.channel_grey = 0  # channel values there where int_E U_c G <= 0 or the ratio left [0, 1]: summed V

    def stats(self) -> dict:
        return {
            "exact_fallbacks": self.fallback_links + self.fallback_points,
            "exact_fallback_links": self.fallback_links,
            "exact_fallback_points": self.fallback_points,
            "exact_kernel_points": self.kernel_points,
            "exact_kernel_seconds": self.kernel_seconds,
            "exact_weighted_points": self.weighted_points,
            "exact_weighted_plain": self.weighted_plain,
            "exact_channel_points": self.channel_points,
            "exact_channel_grey": self.channel_grey,
        }


def _node_frame(solver, e: int):
    """Plane frame (c, e1, e2, m) of emitter node e and its convex pieces in it (counter-clockwise)."""
    h = solver.h
    m = solver.normals[h.surface[e]]
    e1, e2 = plane_frame(m)
    o, u, v = h.origin[e], h.u[e], h.v[e]
    c = o + 0.5 * (u + v)
    st = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float) if h.support[e] is None else None
    state = solver.vis_state
    pieces = state.pieces.get(e)
    if pieces is None:
        if st is None:
            sup = h.support[e]
            geoms = getattr(sup, "geoms", [sup])
            pieces = []
            for g in geoms:
                if g.geom_type != "Polygon" or g.area <= 0:
                    continue
                ring = np.asarray(g.exterior.coords)[:-1]
                y = o + ring[:, :1] * u + ring[:, 1:] * v - c
                poly2 = np.stack([y @ e1, y @ e2], axis=1)
                if len(g.interiors):  # a support with holes: triangulated
                    y3 = [
                        o + np.asarray(t.exterior.coords)[:-1, :1] * u + np.asarray(t.exterior.coords)[:-1, 1:] * v - c
                        for t in _triangles(g)
                    ]
                    pieces += [convex_pieces(np.stack([q @ e1, q @ e2], axis=1))[0] for q in y3]
                else:
                    pieces += convex_pieces(poly2)
        else:
            y = o + st[:, :1] * u + st[:, 1:] * v - c
            pieces = convex_pieces(np.stack([y @ e1, y @ e2], axis=1))
        state.pieces[e] = pieces
    return np.stack([c, e1, e2, m]), pieces


def _run_kernel(x, n, frame, E, nE, tris, tv, dt, compiled=None, Cw=None):
    """The kernel on Q queries of P points each: (F_vis, F_free) f[Q, P], ok b[Q, P] (False: degenerate
    clip, the caller asks the reference). Points whose box more than ACTIVE shadows reach are done
    again with every candidate. ``compiled``: the solver's ahead-of-time cache (compile time apart).
    With emitter weights Cw f[Q, D+1, D+1]: (F_vis, F_free, W_vis, W_free, ok); with one weight per
    channel, Cw f[Q, nch, D+1, D+1], W_vis and W_free are f[Q, P, nch]. Weighted points whose live pieces
    overflow WCAP slots (status 3) are done again over every slot."""
    Q, P = x.shape[:2]
    C = tris.shape[1]
    xf = x.reshape(Q * P, 3)
    q_of = np.repeat(np.arange(Q), P)
    data = (n, frame, E, nE, tris, tv) + (() if Cw is None else (Cw,))
    wcap = WCAP if Cw is not None else None
    out = _run_points(xf, q_of, data, dt, min(C, ACTIVE), compiled, wcap)
    status = out[-1]
    wide = np.nonzero(status == 1)[0]
    if len(wide):
        again = _run_points(xf[wide], q_of[wide], data, dt, C, compiled, wcap)
        for o, a in zip(out, again, strict=True):
            o[wide] = a
    if wcap is not None:  # weighted points whose live pieces overflowed the compacted slots: every slot
        over = np.nonzero(status == 3)[0]
        if len(over):
            act = np.where(np.isin(over, wide), C, min(C, ACTIVE))
            for a_ in np.unique(act):
                sel = over[act == a_]
                again = _run_points(xf[sel], q_of[sel], data, dt, int(a_), compiled, None)
                for o, a in zip(out, again, strict=True):
                    o[sel] = a
    return tuple(o.reshape((Q, P) + o.shape[1:]) for o in out[:-1]) + ((status == 0).reshape(Q, P),)


def _run_points(xf, q_of, data, dt, active: int, compiled, wcap=None):
    """Flat points xf f[B, 3] of queries q_of i[B], in calls of two fixed sizes (a few compiles)."""
    n, frame, E, nE, tris, tv = data[:6]
    Cw = data[6] if len(data) > 6 else None
    fn = _vff_flat if Cw is None else _vff_flat_w
    Bn = len(xf)
    nch = () if Cw is None or Cw.ndim == 3 else Cw.shape[1:2]  # per-channel weights: W f[B, nch]
    out = [np.zeros(Bn), np.zeros(Bn)] + ([] if Cw is None else [np.zeros((Bn,) + nch)] * 2)
    out = [np.array(o) for o in out] + [np.zeros(Bn, np.int64)]
    static = dict(rtol=RTOL[np.dtype(dt)], active=active)
    if Cw is not None:
        static["wcap"] = wcap
    start = 0
    while start < Bn:
        size = CALL_POINTS[0] if Bn - start >= CALL_POINTS[0] else CALL_POINTS[1]
        stop = min(Bn, start + size)
        r = stop - start
        q = np.zeros(size, np.int64)
        q[:r] = q_of[start:stop]
        xx = np.zeros((size, 3))
        xx[:r] = xf[start:stop]
        nn, ff, ee, ne, tt, vv = n[q], frame[q], E[q], nE[q].copy(), tris[q], tv[q].copy()
        ne[r:] = 0  # padded lanes: no emitter, no occluder, exactly zero
        vv[r:] = False
        args = (xx.astype(dt), nn.astype(dt), ff.astype(dt), ee.astype(dt), ne, tt.astype(dt), vv)
        if Cw is not None:
            args = args + (Cw[q].astype(dt),)
        res = sharding.call(fn, *args, **static) if compiled is None else compiled(fn, args, static)
        for o, v in zip(out, res, strict=True):
            o[start:stop] = np.asarray(v)[:r]
        start = stop
    return out


def _queries(solver, e_nodes):
    """One kernel query per (link, convex piece of its emitter node): link rows i[Qn], frames f[Qn, 4, 3],
    pieces [f[k, 2]]. Full parallelograms (the common case) are built vectorised."""
    h = solver.h
    full = np.fromiter((h.support[int(e)] is None for e in e_nodes), bool, len(e_nodes))
    rows = [np.nonzero(full)[0]]
    em = h.geom(e_nodes[full])
    m = solver.normals[h.surface[e_nodes[full]]]
    fr, E = parallelogram_frames(em)
    # the parallelogram's own frame has its normal along u x v; the surface's front decides the orientation
    flip = np.sum(fr[:, 3] * m, axis=1) < 0
    fr[flip, 2] *= -1.0
    fr[flip, 3] *= -1.0
    E[flip, :, 1] *= -1.0
    E[flip] = E[flip, ::-1]
    frames = [fr]
    polys = list(E)
    for j in np.nonzero(~full)[0]:
        frame, pieces = _node_frame(solver, int(e_nodes[j]))
        rows.append(np.full(len(pieces), j))
        frames.append(np.broadcast_to(frame, (len(pieces), 4, 3)))
        polys += pieces
    return np.concatenate(rows), np.concatenate(frames), polys


def _padded_candidates(solver, links, per_link, counts, C: int):
    """Candidate triangles of each link padded to C: f[n, C, 3, 3], b[n, C]."""
    idx, tv = per_link.padded(links, C)
    return np.where(tv[..., None, None], solver.tris[idx], 0.0), tv


def _unshot_coefficients(solver, e_nodes, channels: bool = False):
    """Channel-summed unshot coefficients f[L, n2] of emitter nodes and which are not constant b[L]
    (M1, or only the constant coefficient: the plain V is exact); with ``channels``, also the coefficients
    per channel f[L, n2, 3] and which nodes need one V per channel b[L]: some channel is not constant and
    the channels are not proportional (proportional channels share one V: the summed weight's)."""
    U = solver.h.U[np.asarray(e_nodes, np.int64)]
    coef = U.sum(axis=-1)
    varying = np.any(coef[:, 1:] != 0.0, axis=1) & WEIGHT_UNSHOT
    if not channels:
        return coef, varying
    coloured = np.any(U[:, 1:] != 0.0, axis=(1, 2)) & ~_proportional(U) & WEIGHT_UNSHOT & CHANNEL_V
    return coef, varying & ~coloured, U, coloured


def _proportional(U) -> np.ndarray:
    """Whether the channels of coefficients U f[L, n2, 3] are multiples of one function: b[L] (to 1e-12
    of the largest coefficient; a grey scene's channels are equal, so exactly)."""
    s = U.sum(axis=-1)
    ss = np.einsum("la,la->l", s, s)
    a = np.einsum("lac,la->lc", U, s) / np.where(ss > 0, ss, 1.0)[:, None]
    res = np.max(np.abs(U - a[:, None, :] * s[..., None]), axis=(1, 2))
    big = np.max(np.abs(U), axis=(1, 2))
    return np.where(ss > 0, res <= 1e-12 * big, big == 0.0)


def _node_monomials(solver, e: int, coef, frame):
    """Monomials (``weighted``) of node e's unshot radiosity in the plane frame (c, e1, e2, m)."""
    from . import weighted as wt

    h = solver.h
    c, e1, e2, _ = frame
    return wt.legendre_monomials(solver.k, coef, h.origin[e], h.u[e], h.v[e], c, e1, e2)


def _row_monomials(solver, e_rows, coef_rows, frames):
    """Monomials of the emitter nodes e_rows i[n] (unshot coefficients coef_rows f[n, n2], plane frames
    f[n, 4, 3]) per query row: computed once per distinct node (its rows share its frame), then gathered."""
    from . import weighted as wt

    h = solver.h
    ue, first, inv = np.unique(np.asarray(e_rows, np.int64), return_index=True, return_inverse=True)
    fr = frames[first]
    Cu = wt.legendre_monomials_many(
        solver.k, coef_rows[first], h.origin[ue], h.u[ue], h.v[ue], fr[:, 0], fr[:, 1], fr[:, 2]
    )
    return Cu[inv.ravel()]


def _weighted_ratio(state, plain, w_vis, w_free):
    """V = int_vis U G / int U G where that is a fraction, else the plain (unweighted) V (counted)."""
    pos = w_free > 0
    r = w_vis / np.where(pos, w_free, 1.0)
    # the exact ratio lies in [0, 1] for U >= 0; rounding of the contour sums allows 1e-9 beyond
    good = pos & (r >= -1e-9) & (r <= 1.0 + 1e-9)
    state.weighted_points += w_vis.size
    state.weighted_plain += int(np.sum(~good))
    return np.where(good, np.clip(r, 0.0, 1.0), plain)


def _reference_weighted(solver, e: int, coef, x, nrm, poly3, cand):
    """int_vis U G and int U G from the numpy reference at points x f[N, 3] (normal nrm f[3]) over poly3;
    coef f[n2] (f[N] twice) or per channel f[n2, 3] (f[N, 3] twice)."""
    from . import weighted as wt

    coef = np.asarray(coef)
    if coef.ndim == 2:
        out = [_reference_weighted(solver, e, coef[:, ch], x, nrm, poly3, cand) for ch in range(coef.shape[1])]
        return np.stack([o[0] for o in out], axis=-1), np.stack([o[1] for o in out], axis=-1)
    C = _node_monomials(solver, e, coef, wt._frame(poly3))
    occ = _nondegenerate(cand)
    wv = np.array([wt.visible_weighted_integral(xi, nrm, poly3, occ, C) for xi in x])
    wf = np.array([wt.weighted_integral(xi, nrm, poly3, C) for xi in x])
    return wv, wf


def _channel_ratio(state, grey, w_vis, w_free):
    """One V per channel, V_c = int_vis U_c G / int U_c G f[..., 3], where that is a fraction; elsewhere the
    summed weight's V, grey f[...] (counted, except channels with no light: int U_c G = 0 = int_vis U_c G)."""
    pos = w_free > 0
    r = w_vis / np.where(pos, w_free, 1.0)
    good = pos & (r >= -1e-9) & (r <= 1.0 + 1e-9)
    state.channel_points += grey.size
    state.channel_grey += int(np.sum(~good & ~((w_free == 0.0) & (w_vis == 0.0))))
    return np.where(good, np.clip(r, 0.0, 1.0), grey[..., None])


def solver_fill(solver, V, x, e_idx, r_idx, need, per_link, counts, light_pos, channels: bool = False):
    """V[need] = exact visible fractions: F_visible / F_unoccluded per receiver point (0/1 for a point light);
    for an emitter whose unshot radiosity U is not constant, int_vis U G / int U G (U summed over channels).

    ``channels``: also return one V per colour channel f[L, P, 3] (None when no link needs it): for emitters
    whose channels of U differ in shape (not proportional), V_c = int_vis U_c G / int U_c G, and V[need] of
    those links the summed weight's V; every other row is V repeated, and V itself is what it is without
    ``channels`` for every other link, bit for bit."""
    per_link = LinkCandidates.of(per_link)
    h = solver.h
    state = solver.vis_state
    dt = np.float64 if solver.dtype == np.float64 else np.float32
    nrm = solver.normals[h.surface[r_idx]]
    big = need[counts[need] > MAX_OCCLUDERS]
    small = need[counts[need] <= MAX_OCCLUDERS]
    width = buckets(counts[small], 2)
    P = x.shape[1]
    channels = channels and light_pos is None
    vc_links, vc_vals = [], []  # links with one V per channel, and those V f[n, P, 3]
    for C in np.unique(width):
        links = small[width == C]
        tris, tv = _padded_candidates(solver, links, per_link, counts, int(C))
        state.kernel_points += len(links) * P
        if light_pos is not None:
            for i in range(0, len(links), 256):
                sl = slice(i, i + 256)
                n = len(links[sl])
                Lp = bucket(n, 8)
                xx = np.zeros((Lp, P, 3))
                xx[:n] = x[links[sl]]
                tt = np.zeros((Lp, int(C), 3, 3))
                tt[:n] = tris[sl]
                vv = np.zeros((Lp, int(C)), bool)
                vv[:n] = tv[sl]
                b = points_blocked(xx, np.broadcast_to(light_pos, (Lp, 3)).copy(), tt, vv)[:n]
                V[links[sl]] = np.where(b, 0.0, 1.0)
            continue
        rows, frames, polys = _queries(solver, e_idx[links])
        K = bucket(max(len(p) for p in polys), 4)
        E = np.zeros((len(polys), K, 2))
        nE = np.array([len(p) for p in polys])
        for kk in np.unique(nE):  # pieces of equal vertex count in one assignment
            sel = np.nonzero(nE == kk)[0]
            E[sel, :kk] = np.stack([polys[q] for q in sel])
        if channels:
            coef, varying, coef_c, coloured = _unshot_coefficients(solver, e_idx[links], True)
        else:
            coef, varying = _unshot_coefficients(solver, e_idx[links])
            coef_c, coloured = None, np.zeros(len(links), bool)
        wrow, crow = varying[rows], coloured[rows]
        t0 = time.perf_counter()
        if not wrow.any() and not crow.any():
            F_vis, F_free, ok = _run_kernel(x[links[rows]], nrm[links[rows]], frames, E, nE, tris[rows], tv[rows], dt)
        else:  # emitters with non-constant unshot radiosity: the weighted kernel on their rows
            nr = len(rows)
            F_vis, F_free, ok = np.zeros((nr, P)), np.zeros((nr, P)), np.ones((nr, P), bool)
            W_vis, W_free = np.zeros((nr, P)), np.zeros((nr, P))
            ip, iw, ic = np.nonzero(~wrow & ~crow)[0], np.nonzero(wrow)[0], np.nonzero(crow)[0]
            if len(ip):
                lr = links[rows[ip]]
                F_vis[ip], F_free[ip], ok[ip] = _run_kernel(
                    x[lr], nrm[lr], frames[ip], E[ip], nE[ip], tris[rows[ip]], tv[rows[ip]], dt
                )
            if len(iw):
                Cq = _row_monomials(solver, e_idx[links[rows[iw]]], coef[rows[iw]], frames[iw])
                lr = links[rows[iw]]
                F_vis[iw], F_free[iw], W_vis[iw], W_free[iw], ok[iw] = _run_kernel(
                    x[lr], nrm[lr], frames[iw], E[iw], nE[iw], tris[rows[iw]], tv[rows[iw]], dt, Cw=Cq
                )
            if len(ic):  # one weight per channel, one pass: f[n, 3, D+1, D+1]
                nch = coef_c.shape[-1]
                cc = np.moveaxis(coef_c[rows[ic]], -1, 1).reshape(len(ic) * nch, -1)
                Cq = _row_monomials(
                    solver, np.repeat(e_idx[links[rows[ic]]], nch), cc, np.repeat(frames[ic], nch, axis=0)
                )
                Cq = Cq.reshape((len(ic), nch) + Cq.shape[1:])
                lr = links[rows[ic]]
                F_vis[ic], F_free[ic], Wc_vis, Wc_free, ok[ic] = _run_kernel(
                    x[lr], nrm[lr], frames[ic], E[ic], nE[ic], tris[rows[ic]], tv[rows[ic]], dt, Cw=Cq
                )
        state.kernel_seconds += time.perf_counter() - t0
        for q, pi in zip(*np.nonzero(~ok), strict=True):  # degenerate clips: the reference at those points
            li = links[rows[q]]
            fq = frames[q]
            pq = polys[q]
            span2 = float(np.max(np.sum((pq[:, None] - pq[None]) ** 2, axis=-1)))
            area2 = abs(float(np.sum(pq[:, 0] * np.roll(pq[:, 1], -1) - np.roll(pq[:, 0], -1) * pq[:, 1])))
            if area2 <= 1e-14 * span2 or span2 == 0.0:  # a piece of zero area sends nothing
                F_vis[q, pi], F_free[q, pi] = 0.0, 0.0
                if crow[q]:
                    j = np.searchsorted(ic, q)
                    Wc_vis[j, pi], Wc_free[j, pi] = 0.0, 0.0
                state.fallback_points += 1
                continue
            poly3 = fq[0] + pq[:, :1] * fq[1] + pq[:, 1:] * fq[2]
            cand = solver.tris[per_link[li]]
            a, b = reference_form_factors(x[li, pi : pi + 1], nrm[li : li + 1], poly3, cand)
            F_vis[q, pi], F_free[q, pi] = a[0], b[0]
            if wrow[q]:
                wv, wf = _reference_weighted(
                    solver, int(e_idx[li]), coef[rows[q]], x[li, pi : pi + 1], nrm[li], poly3, cand
                )
                W_vis[q, pi], W_free[q, pi] = wv[0], wf[0]
            if crow[q]:
                wv, wf = _reference_weighted(
                    solver, int(e_idx[li]), coef_c[rows[q]], x[li, pi : pi + 1], nrm[li], poly3, cand
                )
                j = np.searchsorted(ic, q)
                Wc_vis[j, pi], Wc_free[j, pi] = wv[0], wf[0]
            state.fallback_points += 1
        vis = np.zeros((len(links), P))
        free = np.zeros((len(links), P))
        np.add.at(vis, rows, F_vis)
        np.add.at(free, rows, F_free)
        V[links] = _ratio(vis, free)
        if wrow.any():
            wl = np.nonzero(varying)[0]
            wvis = np.zeros((len(links), P))
            wfree = np.zeros((len(links), P))
            np.add.at(wvis, rows, W_vis)
            np.add.at(wfree, rows, W_free)
            V[links[wl]] = _weighted_ratio(state, V[links[wl]], wvis[wl], wfree[wl])
        if crow.any():
            cl = np.nonzero(coloured)[0]
            wvis = np.zeros((len(links), P, nch))
            wfree = np.zeros((len(links), P, nch))
            np.add.at(wvis, rows[ic], Wc_vis)
            np.add.at(wfree, rows[ic], Wc_free)
            _channel_links(state, V, links[cl], coef[cl], wvis[cl], wfree[cl], vc_links, vc_vals)
    for li in big:  # more candidates than the kernel takes: the shapely reference, exact and slow
        state.fallback_links += 1
        cand = solver.tris[per_link[li]]
        if light_pos is not None:
            from ..reference import exact as ref

            V[li] = ref.point_visibility(x[li], light_pos, _nondegenerate(cand))
            continue
        frame, pieces = _node_frame(solver, int(e_idx[li]))
        if channels:
            coef, varying, coef_c, coloured = _unshot_coefficients(solver, e_idx[li : li + 1], True)
        else:
            coef, varying = _unshot_coefficients(solver, e_idx[li : li + 1])
            coloured = np.zeros(1, bool)
        vis = np.zeros(P)
        free = np.zeros(P)
        wvis = np.zeros(P) if not coloured[0] else np.zeros((P, 3))
        wfree = np.zeros_like(wvis)
        for p in pieces:
            poly3 = frame[0] + p[:, :1] * frame[1] + p[:, 1:] * frame[2]
            a, b = reference_form_factors(x[li], np.broadcast_to(nrm[li], (P, 3)), poly3, cand)
            vis += a
            free += b
            if varying[0] or coloured[0]:
                cf = coef_c[0] if coloured[0] else coef[0]
                wv, wf = _reference_weighted(solver, int(e_idx[li]), cf, x[li], nrm[li], poly3, cand)
                wvis += wv
                wfree += wf
        V[li] = _ratio(vis, free)
        if varying[0]:
            V[li] = _weighted_ratio(state, V[li], wvis, wfree)
        if coloured[0]:
            _channel_links(state, V, np.array([li]), coef, wvis[None], wfree[None], vc_links, vc_vals)
    if not vc_links:
        return None
    Vc = np.repeat(V[..., None], 3, axis=-1)
    Vc[np.concatenate(vc_links)] = np.concatenate(vc_vals)
    return Vc


def _channel_links(state, V, links, coef, w_vis, w_free, out_links, out_vals) -> None:
    """Links whose channels need their own V (w_vis, w_free f[n, P, 3] per channel): V[links] the summed
    weight's V (the plain one where the summed U is constant), and their V per channel appended to out_vals."""
    grey = V[links]
    vs = np.any(coef[:, 1:] != 0.0, axis=1)  # the summed U is not constant: weighted by it
    if vs.any():
        grey[vs] = _weighted_ratio(state, grey[vs], w_vis[vs].sum(axis=-1), w_free[vs].sum(axis=-1))
    V[links] = grey
    out_links.append(links)
    out_vals.append(_channel_ratio(state, grey, w_vis, w_free))
