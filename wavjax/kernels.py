"""Jitted pure kernels on padded batches of links: transport, oracle samples.

Shapes: L links (padded to a bucket size, ``valid`` marks real lanes), Q = q*q
quadrature nodes, F = 4*q*q fine emitter nodes, T testing points, n2 = k*k
basis functions, 3 colour channels. A patch is ``geom: f[L, 3, 3]`` =
(origin, u, v); its area is |u x v| and its normal u x v / |u x v|.

For a link from emitter patch e (unshot coefficients U) to receiver patch r,
with V_i the fraction of e visible from receiver point x_i [HA04 3.1]:

    H_i   = sum_j w_j A_e m_j G(x_i, y_j) u(y_j)        irradiance at x_i (unoccluded)
    dR_a  = rho_r sqrt(A_r) sum_i w_i L_a(x_i) V_i H_i   received coefficients
    G     = max(cos_x, 0) max(cos_y, 0) / (pi |x - y|^2)

Padded lanes contribute exactly zero (to values and gradients): every
division goes through a double ``where``.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from .basis import legendre_2d, legendre_terms
from .padding import bucket
from .quadrature import N_TEST, fine_square, gauss_square, test_points

__all__ = [
    "area_link_kernel",
    "point_link_kernel",
    "transport_blocks",
    "bucket",
    "far_field",
    "FAR_RATIO",
    "N_TEST",
]


# A link is far-field when its patches' centres are more than FAR_RATIO * (diam_r + diam_e) apart; those use
# the kernels' ``near=False`` variant (plain Gauss product quadrature, no Lambert subtraction). Measured in
# float64 on 20,000 random facing pairs, M3, q = 3 (benchmarks/README.md, "far-field criterion"): at a ratio
# of 2 or more the far blocks differ from the subtracted ones by at most 2.1e-5 (relative Frobenius norm),
# below the q = 3 rule's own error against a q = 10 reference (median 3.9e-5 at ratios 2-2.5); at 1.5-2 by
# up to 3.8e-4.
FAR_RATIO = 2.0


def far_field(rec: np.ndarray, emi: np.ndarray, ratio: float = FAR_RATIO) -> np.ndarray:
    """Host-side: which links rec, emi f[L,3,3] (origin, u, v) may skip the singularity subtraction: b[L]."""
    rec, emi = np.asarray(rec, np.float64), np.asarray(emi, np.float64)

    def centre_diam(g):
        c = g[:, 0] + 0.5 * (g[:, 1] + g[:, 2])
        d = np.maximum(np.linalg.norm(g[:, 1] + g[:, 2], axis=1), np.linalg.norm(g[:, 1] - g[:, 2], axis=1))
        return c, d

    (cr, dr), (ce, de) = centre_diam(rec), centre_diam(emi)
    return np.linalg.norm(cr - ce, axis=1) > ratio * (dr + de)


def _frame(geom):
    o, u, v = geom[:, 0], geom[:, 1], geom[:, 2]
    n = jnp.cross(u, v)
    area = _safe_norm(n[:, 0], n[:, 1], n[:, 2])  # zero-padded lanes: finite gradients
    safe = jnp.where(area > 0, area, 1.0)
    return o, u, v, n / safe[:, None], area


def _points(o, u, v, st):
    """Points of the patches at reference nodes: f[L, P, 3]."""
    st = jnp.asarray(st, dtype=o.dtype)
    return o[:, None, :] + st[None, :, 0, None] * u[:, None, :] + st[None, :, 1, None] * v[:, None, :]


def _safe_norm(a0, a1, a2):
    """|a| with a zero (and finite) gradient at a = 0 (double where)."""
    n2 = a0 * a0 + a1 * a1 + a2 * a2
    pos = n2 > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, n2, 1.0)), 0.0)


def _lambert(x, nx, eo, eu, ev, en, A_e):
    """Lambert's form factor on row-major arrays (x f[L,P,3]; nx, eo, eu, ev, en f[L,3]): F f[L,P], ok b[L,P].

    The same as ``_lambert_c`` (which the kernels use), for callers and tests holding [L, ..., 3] arrays.
    """
    col = lambda a: tuple(a[:, i] for i in range(3))  # noqa: E731
    F, ok = _lambert_c(tuple(x[..., i].T for i in range(3)), col(nx), col(eo), col(eu), col(ev), col(en), A_e)
    return F.T, ok.T


# ---------------------------------------------------------------------------------------------------------------
# Component layout: a 3-vector field is a tuple of three arrays with the links (lanes) as the *last* axis:
# per-node arrays f[P, L], per-pair arrays f[S, P, L] (emitter node, receiver point, link), per-channel arrays
# f[P, 3, L]. Elementwise code vectorises over L; the emitter contraction is one 2D matmul
# L_e^T [n2, S] @ [S, P*L] and the receiver's W_q [n2, P] @ [P, n2*L] (no length-3 minor axes, no einsum over
# them). Every stage runs under ``_barrier`` so that XLA CPU neither recomputes it in its consumers nor emits
# it in a consumer's reshaped shape; a call is ~25 large fusions and two matmuls instead of ~600 small ops.


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _frame_c(geom):
    """origin, u, v, unit normal (component tuples of f[L]) and area f[L] of each patch geom f[L,3,3]."""
    g = geom.reshape(geom.shape[0], 9)
    o, u, v = (tuple(g[:, 3 * r + i] for i in range(3)) for r in range(3))
    n = _cross(u, v)
    area = _safe_norm(*n)  # zero-padded lanes: finite gradients
    safe = jnp.where(area > 0, area, 1.0)
    return o, u, v, tuple(c / safe for c in n), area


def _atan2_pos(y, x):
    """atan2(y, x) for y >= 0. float32: a vectorisable polynomial (Cephes atanf, error ~1e-7), float64 jnp.arctan2."""
    if y.dtype != jnp.float32:
        return jnp.arctan2(y, x)
    ax = jnp.abs(x)
    hi = jnp.maximum(y, ax)
    t = jnp.minimum(y, ax) / jnp.where(hi > 0, hi, 1.0)  # in [0, 1]
    big = t > 0.41421356  # tan(pi / 8): reduce to |t| <= tan(pi / 8)
    t = jnp.where(big, (t - 1.0) / (t + 1.0), t)
    z = t * t
    a = (((8.05374449538e-2 * z - 1.38776856032e-1) * z + 1.99777106478e-1) * z - 3.33329491539e-1) * z * t + t
    a = jnp.where(big, a + np.pi / 4, a)
    a = jnp.where(y > ax, np.pi / 2 - a, a)
    return jnp.where(x < 0, np.pi - a, a)


def _lambert_c(x, nx, eo, eu, ev, en, A_e):
    """Point-to-parallelogram form factor by Lambert's contour formula, and where it is valid: f[P,L], b[P,L].

    x: receiver points f[P,L] on the receiver's plane, its normal nx f[L] (component tuples); emitter
    eo, eu, ev, en f[L]. Valid where the whole emitter is in front of the receiver's plane and the point
    is in front of the emitter (height above its plane > 1e-6 sqrt(A_e), so no corner is near the point);
    elsewhere the caller keeps quadrature. Written per edge on f[P, L] arrays (a sum over a small stacked
    axis becomes a slow matrix-vector product on the CPU).
    """
    cor = [eo, tuple(eo[i] + eu[i] for i in range(3)), tuple(eo[i] + eu[i] + ev[i] for i in range(3))]
    cor.append(tuple(eo[i] + ev[i] for i in range(3)))  # CCW seen from the front
    size = jnp.sqrt(A_e)
    # the receiver points share one plane: the whole emitter is in front of it or not, per link
    in_front = None
    for c in cor:
        f = _dot(tuple(c[i] - x[i][0] for i in range(3)), nx) >= -1e-7 * size
        in_front = f if in_front is None else in_front & f
    height = _dot(tuple(x[i] - eo[i][None] for i in range(3)), tuple(c[None] for c in en))
    ok = in_front[None] & (height > 1e-6 * size[None])
    r = [tuple(c[i][None] - x[i] for i in range(3)) for c in cor]  # corner - x: f[P, L]
    n = tuple(c[None] for c in nx)
    F = 0.0
    for j in range(4):
        a, b = r[j], r[(j + 1) % 4]
        k = _cross(a, b)
        kn = _safe_norm(*k)
        # arctan2 at (0, 0) has an undefined gradient: kn = 0 only for x on an edge's line, in the
        # emitter's plane, which is never ok
        theta = _atan2_pos(kn, jnp.where(kn > 0, _dot(a, b), 1.0))
        good = kn > 1e-30
        F = F - theta * jnp.where(good, _dot(k, n) / jnp.where(good, kn, 1.0), 0.0)
    return jnp.where(ok, F / (2 * np.pi), 0.0), ok


def _nearest_st(x, eo, eu, ev):
    """(s, t) of the emitter point nearest to each x (clamped projection): f[P, L] each."""
    d = tuple(x[i] - eo[i][None] for i in range(3))
    uu, uv, vv = _dot(eu, eu), _dot(eu, ev), _dot(ev, ev)
    du, dv = _dot(d, tuple(c[None] for c in eu)), _dot(d, tuple(c[None] for c in ev))
    det = uu * vv - uv * uv
    det = jnp.where(det > 0, det, 1.0)[None]
    s = jnp.clip((vv[None] * du - uv[None] * dv) / det, 0.0, 1.0)
    t = jnp.clip((uu[None] * dv - uv[None] * du) / det, 0.0, 1.0)
    return s, t


def _barrier(fn, args, valid):
    """fn(*args) (a tuple or array of floats), computed in a ``lax.cond`` whose predicate is only known at run
    time (always true).

    A fusion barrier: XLA CPU recomputes an elementwise chain inside every consumer fusion that broadcasts
    its result (the per-point singularity terms once per basis function, the pair kernel once per basis
    row), and emits a fusion whose output a consumer reshapes (merging two minor dimensions for a matmul)
    with a delinearised index that does not vectorise (measured 6x slower); a branch's results are
    materialised in their own shape. ``jax.lax.optimization_barrier`` does not stop CPU fusion; a one-trip
    while loop does, but copies a zero initial value into every output first (27 copies, ~1 ms per 4096-link
    call). Derivatives go through fn itself (custom_jvp: no derivative is taken through the cond).
    """

    @jax.custom_jvp
    def run(flag, *args):
        def zero(*a):
            return jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), jax.eval_shape(fn, *a))

        return jax.lax.cond(flag, fn, zero, *args)

    @run.defjvp
    def _(primals, tangents):
        return jax.jvp(fn, primals[1:], tangents[1:])

    return run(jnp.sum(valid.astype(jnp.int32)) >= 0, *args)


def _pair_geometry(st_r, st_e, rec, emi, *per_node):
    """Everything per link and per node that the pair kernel needs, lanes last (run under ``_barrier``).

    Receiver nodes at st_r f[P,2] as offsets r_i = x_i - ro f[P, L]; emitter nodes at st_e f[S,2] relative to
    the receiver's origin, Y_j = y_j - ro f[S, L] (component tuples). Both patches are planar, so the
    cosines of G separate: cos_x(i, j) |x - y| = n_r . (y_j - x_i) = n_r . Y_j =: a_j (the emitter node's
    height over the receiver's plane) and cos_y(i, j) |x - y| = n_e . (x_i - eo) =: b_i, clamped at 0
    (a receiver point behind the emitter, an emitter node behind the receiver gets nothing). Then frames
    (rn, A_r, eo, eu, ev, en, A_e, ro) and the transposes of the per-node arrays per_node f[L, N] -> f[N, L].
    """
    ro, ru, rv, rn, A_r = _frame_c(rec)
    eo, eu, ev, en, A_e = _frame_c(emi)
    s, t = st_r[:, 0, None], st_r[:, 1, None]
    r = tuple(s * ru[i][None] + t * rv[i][None] for i in range(3))
    D = tuple(eo[i] - ro[i] for i in range(3))
    s, t = st_e[:, 0, None], st_e[:, 1, None]
    Y = tuple(D[i][None] + s * eu[i][None] + t * ev[i][None] for i in range(3))
    a = jnp.maximum(_dot(Y, tuple(n[None] for n in rn)), 0.0)
    b = jnp.maximum(_dot(tuple(r[i] - D[i][None] for i in range(3)), tuple(n[None] for n in en)), 0.0)
    return (r, Y, a, b, rn, A_r, eo, eu, ev, en, A_e, ro) + tuple(_transposed(x) for x in per_node)


def _emitter_rows(r, Y, a, A_r, A_e, m_e, w):
    """G(x_i, y_j) / b_i times the emitter's node weight over sqrt(A_e), at every pair: f[S, P, L].

    = a_j w_j m_j sqrt(A_e) / (pi |Y_j - r_i|^4), zero where the points touch (|x - y|^2 below
    1e-12 max(A_r, A_e): a contact point, not a transfer). Contracted with the emitter's basis at its nodes
    (L_e^T [n2, S] @ [S, P*L]) it gives b_i^-1 int_e G phi_b for every receiver point (phi_b = L_b / sqrt(A_e)).
    """
    floor2 = 1e-12 * jnp.maximum(A_r, A_e)
    sA = jnp.sqrt(A_e)
    aw = a * (w[:, None] * (A_e / jnp.where(sA > 0, sA, 1.0))[None] * m_e)  # f[S, L]
    d = tuple(Y[i][:, None, :] - r[i][None, :, :] for i in range(3))  # f[S, P, L]
    r2 = _dot(d, d)
    ok = r2 > floor2[None, None]
    r2s = jnp.where(ok, r2, 1.0)
    return jnp.where(ok, aw[:, None, :] / (jnp.pi * r2s * r2s), 0.0)


def _lambert_terms(r, ro, rn, eo, eu, ev, en, A_e, emi_full):
    """Singularity subtraction data at receiver points ro + r f[P, L] (run under ``_barrier``): Lambert's
    F / sqrt(A_e) where it applies (else 0), that mask (the emitter's whole parallelogram emits and
    Lambert's formula is valid, see ``_lambert_c``) as a float, and (s, t) of the nearest emitter point."""
    x = tuple(ro[i][None] + r[i] for i in range(3))
    F, ok = _lambert_c(x, rn, eo, eu, ev, en, A_e)
    s, t = _nearest_st(x, eo, eu, ev)
    sA = jnp.sqrt(A_e)
    ok = ok & (emi_full > 0)[None]
    return jnp.where(ok, F / jnp.where(sA > 0, sA, 1.0)[None], 0.0), ok.astype(F.dtype), s, t


def _lambert_poly_c(x, nx, eo, eu, ev, en, A_e, edges, e_ok):
    """Point-to-polygon form factor by Lambert's contour formula over the support's directed edges, and where
    it is valid: f[P,L], b[P,L].

    As ``_lambert_c``, on the real support instead of the whole parallelogram: edges is a list over E of
    (s0, t0, s1, t1) f[L] in the emitter's (s, t), e_ok a list of b[L] (padded edges contribute exactly
    zero). A corner is eo + s u + t v in the order of ``_lambert_c``'s corners, so the unit square's edges
    give its result bit for bit.
    """
    pt = lambda s, t: tuple(eo[i] + s * eu[i] + t * ev[i] for i in range(3))  # noqa: E731
    size = jnp.sqrt(A_e)
    in_front = None
    for (s0, t0, _, _), ok_j in zip(edges, e_ok, strict=True):
        c = pt(s0, t0)
        f = (_dot(tuple(c[i] - x[i][0] for i in range(3)), nx) >= -1e-7 * size) | ~ok_j
        in_front = f if in_front is None else in_front & f
    height = _dot(tuple(x[i] - eo[i][None] for i in range(3)), tuple(c[None] for c in en))
    ok = in_front[None] & (height > 1e-6 * size[None])
    n = tuple(c[None] for c in nx)
    F = 0.0
    for (s0, t0, s1, t1), ok_j in zip(edges, e_ok, strict=True):
        c0, c1 = pt(s0, t0), pt(s1, t1)
        a = tuple(c0[i][None] - x[i] for i in range(3))
        b = tuple(c1[i][None] - x[i] for i in range(3))
        k = _cross(a, b)
        kn = _safe_norm(*k)
        theta = _atan2_pos(kn, jnp.where(kn > 0, _dot(a, b), 1.0))
        good = (kn > 1e-30) & ok_j[None]
        F = F - theta * jnp.where(good, _dot(k, n) / jnp.where(good, kn, 1.0), 0.0)
    return jnp.where(ok, F / (2 * np.pi), 0.0), ok


def _nearest_poly_st(x, eo, eu, ev, edges, e_ok):
    """(s, t) of the support point nearest to each x: f[P, L] each (edges, e_ok as ``_lambert_poly_c``).

    The projection of x on the emitter's plane where it lies inside the support (even-odd crossings), else
    the nearest point of the support's boundary in the plane's own metric: a point of the real support,
    so the remainder's integrand vanishes where G peaks even when the parallelogram's nearest point is
    outside the support.
    """
    d = tuple(x[i] - eo[i][None] for i in range(3))
    uu, uv, vv = _dot(eu, eu)[None], _dot(eu, ev)[None], _dot(ev, ev)[None]
    du, dv = _dot(d, tuple(c[None] for c in eu)), _dot(d, tuple(c[None] for c in ev))
    det = uu * vv - uv * uv
    det = jnp.where(det > 0, det, 1.0)
    sp, tp = (vv * du - uv * dv) / det, (uu * dv - uv * du) / det
    inside = jnp.zeros(sp.shape, bool)
    best = jnp.full(sp.shape, jnp.inf, sp.dtype)
    bs, bt = sp, tp
    for (s0, t0, s1, t1), ok_j in zip(edges, e_ok, strict=True):
        s0, t0, s1, t1, ok_j = s0[None], t0[None], s1[None], t1[None], ok_j[None]
        es, et = s1 - s0, t1 - t0
        cross = ok_j & ((t0 > tp) != (t1 > tp))
        s_x = s0 + (tp - t0) * es / jnp.where(cross, et, 1.0)
        inside = inside ^ (cross & (sp < s_x))
        ps, pt = sp - s0, tp - t0
        l2 = es * es * uu + 2.0 * es * et * uv + et * et * vv
        tau = jnp.clip((ps * es * uu + (ps * et + pt * es) * uv + pt * et * vv) / jnp.where(l2 > 0, l2, 1.0), 0, 1)
        qs, qt = s0 + tau * es, t0 + tau * et
        ds, dt = sp - qs, tp - qt
        d2 = ds * ds * uu + 2.0 * ds * dt * uv + dt * dt * vv
        better = ok_j & (d2 < best)
        best = jnp.where(better, d2, best)
        bs, bt = jnp.where(better, qs, bs), jnp.where(better, qt, bt)
    return jnp.where(inside, sp, bs), jnp.where(inside, tp, bt)


def _lambert_poly_terms(r, ro, rn, eo, eu, ev, en, A_e, emi_full, edges_t):
    """``_lambert_terms`` over each emitter's real support polygon (run under ``_barrier``).

    edges_t f[5E, L]: per edge rows (s0, t0, s1, t1, valid). Lambert's F over the support, valid on every
    lane where the formula applies; the nearest point is the clamped projection where the whole
    parallelogram emits (as ``_lambert_terms``) and the nearest support point elsewhere.
    """
    E = edges_t.shape[0] // 5
    edges = [tuple(edges_t[5 * j + c] for c in range(4)) for j in range(E)]
    e_ok = [edges_t[5 * j + 4] > 0 for j in range(E)]
    x = tuple(ro[i][None] + r[i] for i in range(3))
    F, ok = _lambert_poly_c(x, rn, eo, eu, ev, en, A_e, edges, e_ok)
    s, t = _nearest_st(x, eo, eu, ev)
    sp, tp = _nearest_poly_st(x, eo, eu, ev, edges, e_ok)
    full = (emi_full > 0)[None]
    s, t = jnp.where(full, s, sp), jnp.where(full, t, tp)
    sA = jnp.sqrt(A_e)
    return jnp.where(ok, F / jnp.where(sA > 0, sA, 1.0)[None], 0.0), ok.astype(F.dtype), s, t


def _edges_t(emi_edges, emi_edge_valid):
    """Support edges f[L,E,4] and validity f[L,E] as rows f[5E, L] (lanes last, see ``_transposed``)."""
    L, E = emi_edge_valid.shape
    rows = jnp.concatenate([emi_edges, emi_edge_valid[..., None].astype(emi_edges.dtype)], axis=-1)
    return _transposed(rows.reshape(L, 5 * E))


def _corrected(inner, b, Fs, ok, s, t, k):
    """int_e G phi_b at receiver points, with the singularity subtraction where ok: one f[P, L] per b.

    inner f[n2, P, L] = b_i^-1 int_e G phi_b by quadrature (``_emitter_rows``), b f[P, L], (Fs, ok, s, t)
    from ``_lambert_terms``. With y* the emitter point nearest to x and F = int_e G exactly (Lambert),
        int G phi_b = phi_b(y*) F + int G (phi_b - phi_b(y*)):
    the remainder's integrand vanishes where G is near-singular (adjacent and touching patches) and, for the
    constant phi_0 = 1 / sqrt(A_e), is exactly zero: row 0 becomes Lambert's F / sqrt(A_e).
    """
    cw = jnp.where(ok > 0, Fs - b * inner[0], 0.0)
    Ls = _basis_rows(k, s, t)
    return [b * inner[j] + (cw if Ls[j] is None else Ls[j] * cw) for j in range(k * k)]


def _apply_lanes(Pt, y, n2):
    """Per-lane matrix product out[a] = sum_i P[l, a, i] y[i]: Pt f[n2*N, L] (row a*N + i), y f[N, ..., L]
    -> f[n2, ..., L]."""
    ex = (None,) * (y.ndim - 2)
    N = Pt.shape[0] // n2
    return jnp.stack([_rowsum([Pt[a * N + i][ex] * y[i] for i in range(N)]) for a in range(n2)])


def _singular_terms(near, r, ro, rn, eo, eu, ev, en, A_e, emi_full, emi_edges, emi_edge_valid, valid):
    """The singularity subtraction's data for ``_corrected`` (empty for the far-field variant): over the real
    support polygons when given, else over the parallelogram of full emitters only."""
    if not near:
        return ()
    if emi_edges is None:
        return _barrier(_lambert_terms, (r, ro, rn, eo, eu, ev, en, A_e, emi_full), valid)
    edges_t = _edges_t(emi_edges, emi_edge_valid)
    return _barrier(_lambert_poly_terms, (r, ro, rn, eo, eu, ev, en, A_e, emi_full, edges_t), valid)


def _evaluate(coeffs, Lt):
    """sum_a Lt[t, a] coeffs[l, a, c] -> f[L, T, 3] as one 2D matmul."""
    L, n2, C = coeffs.shape
    out = jnp.swapaxes(coeffs, 1, 2).reshape(L * C, n2) @ Lt.T
    return jnp.swapaxes(out.reshape(L, C, -1), 1, 2)


def _project(VH, w, Lq):
    """sum_i w_i L_a(i) VH[l, i, c] -> f[L, n2, 3] as one 2D matmul."""
    L, Q, C = VH.shape
    out = jnp.swapaxes(VH, 1, 2).reshape(L * C, Q) @ (w[:, None] * Lq)
    return jnp.swapaxes(out.reshape(L, C, -1), 1, 2)


def _consts(k: int, q: int, dtype):
    st_q, w_q = gauss_square(q)
    st_f, w_f = fine_square(q)
    st_t = test_points(N_TEST)
    as_ = lambda a: jnp.asarray(a, dtype=dtype)  # noqa: E731
    return dict(
        st_q=as_(st_q),
        w_q=as_(w_q),
        st_f=as_(st_f),
        w_f=as_(w_f),
        st_t=as_(st_t),
        L_q=as_(legendre_2d(k, st_q[:, 0], st_q[:, 1])),
        L_f=as_(legendre_2d(k, st_f[:, 0], st_f[:, 1])),
        L_t=as_(legendre_2d(k, st_t[:, 0], st_t[:, 1])),
        W_q=as_((w_q[:, None] * legendre_2d(k, st_q[:, 0], st_q[:, 1])).T),  # receiver projection f[n2, Q]
    )


def _rms(diff, mask):
    """Masked RMS over testing points of the largest channel: diff f[L,T,3], mask f[L,T] -> f[L]."""
    m = jnp.sum(mask, axis=1)
    ms = jnp.where(m > 0, m, 1.0)
    mean2 = jnp.sum(mask[..., None] * diff * diff, axis=1) / ms[:, None]
    mean2 = jnp.max(mean2, axis=-1)
    pos = mean2 > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, mean2, 1.0)), 0.0)


@partial(jax.jit, static_argnames=("k", "q", "near"))
def area_link_kernel(
    rec,
    emi,
    U,
    rho,
    m_rec,
    m_emi,
    m_emi_fine,
    emi_full,
    m_test,
    V_q,
    V_t,
    valid,
    emi_edges=None,
    emi_edge_valid=None,
    rec_proj=None,
    *,
    k: int,
    q: int,
    near: bool = True,
):
    """Transport and oracle for area-to-area links.

    rec, emi: f[L,3,3] receiver / emitter patches; U: f[L,n2,3] emitter unshot
    coefficients; rho: f[L,3]; m_rec, m_emi: f[L,Q] masked weights of receiver
    (real support, for power) and emitter (only the real part emits);
    m_emi_fine: f[L,F]; emi_full: f[L] 1 where the emitter's whole parallelogram
    emits; m_test: f[L,T] testing points inside the receiver's
    support; V_q: f[L,Q], V_t: f[L,T] visible fractions of the emitter (or one per colour channel,
    f[L,Q,3] and f[L,T,3]: the exact backend's for emitters whose channels of U differ); valid: b[L].
    emi_edges f[L,E,4], emi_edge_valid f[L,E]: the emitter's real support as directed edges in its (s, t)
    (``supports.SupportEdges``); with them the singularity subtraction runs on every lane, over the real
    support (``_lambert_poly_terms``); without them only where emi_full (over the parallelogram).
    rec_proj f[L,n2,Q]: the receivers' projection rules (``supports.receive_rules``, per node
    ``SupportEdges.receive_rule``); with it the received coefficients are sum_i R[a, i] V_i H_i, the
    projection over the receiver's real support of the interpolant of V H at its nodes, whose power is rho
    P_inc (masked weights m_rec).
    ``near=False`` is the far-field variant: plain Gauss product quadrature, no
    singularity subtraction (for links whose patches are far apart relative to
    their sizes, see ``far_field``).

    Returns dR f[L,n2,3] (coefficients received), err_rec f[L] and err_emi f[L]
    (oracle: the RMS radiosity error over the testing points, from the receiver's
    projection and from the emitter's quadrature), P_inc f[L,3]
    (power incident on the receiver's real support).

    Layout: the receiver's Q quadrature and T testing points are one point set (P = Q + T), the emitter's
    coarse (Q) and fine (F) nodes one node set; the pair kernel is evaluated once per (node, point) pair in
    two batches (coarse nodes x all points, fine nodes x testing points), contracted with the emitter's basis
    by one 2D matmul each, corrected per point (``_corrected``), and H = sum_b U_b int_e G phi_b per channel.
    Arrays are f[P, 3, L] (channels in the middle, links last).
    """
    c = _consts(k, q, rec.dtype)
    Q, T, Fn = c["st_q"].shape[0], c["st_t"].shape[0], c["st_f"].shape[0]
    n2, L, P = k * k, rec.shape[0], Q + T
    st_r = jnp.concatenate([c["st_q"], c["st_t"]])
    st_e = jnp.concatenate([c["st_q"], c["st_f"]])
    chan = V_q.ndim == 3  # one V per colour channel, V_q f[L, Q, 3] and V_t f[L, T, 3]
    per_node = (m_emi, m_emi_fine, m_rec, m_test, V_q.reshape(L, -1), V_t.reshape(L, -1), U.reshape(L, n2 * 3), rho)
    g = _barrier(_pair_geometry, (st_r, st_e, rec, emi) + per_node, valid)
    r, Y, a, b, rn, A_r, eo, eu, ev, en, A_e, ro, m_e, m_ef, m_r, mt, Vq, Vt, Ut, rho_t = g

    def part(tpl, s):
        return tuple(x[s] for x in tpl)

    head, tail = slice(0, Q), slice(Q, None)
    G_q = _barrier(_emitter_rows, (r, part(Y, head), a[head], A_r, A_e, m_e, c["w_q"]), valid)  # f[Q, P, L]
    G_f = _barrier(_emitter_rows, (part(r, tail), part(Y, tail), a[tail], A_r, A_e, m_ef, c["w_f"]), valid)
    inner_q = (c["L_q"].T @ G_q.reshape(Q, P * L)).reshape(n2, P, L)  # b_i^-1 int_e G phi_b, coarse nodes
    inner_f = (c["L_f"].T @ G_f.reshape(Fn, T * L)).reshape(n2, T, L)  # fine nodes, testing points
    U_t = Ut.reshape(n2, 3, L)

    def irradiance(inner_q, inner_f, b, U_t, *lt):
        if lt:
            X_q = _corrected(inner_q, b, *lt, k)
            X_f = _corrected(inner_f, b[tail], *(x[tail] for x in lt), k)
        else:
            X_q = [b * inner_q[j] for j in range(n2)]
            X_f = [b[tail] * inner_f[j] for j in range(n2)]
        H = _rowsum([X_q[j][:, None, :] * U_t[j][None] for j in range(n2)])  # f[P, 3, L]
        H_tf = _rowsum([X_f[j][:, None, :] * U_t[j][None] for j in range(n2)])  # f[T, 3, L]
        return H, H_tf

    lt = _singular_terms(near, r, ro, rn, eo, eu, ev, en, A_e, emi_full, emi_edges, emi_edge_valid, valid)
    H, H_tf = _barrier(irradiance, (inner_q, inner_f, b, U_t) + tuple(lt), valid)
    H_q, H_t = H[head], H[tail]

    vmask = valid.astype(rec.dtype)
    rho_c = rho_t.reshape(3, L)
    if chan:
        VH_q = (Vq.reshape(Q, 3, L) * vmask[None, None]) * H_q
    else:
        VH_q = (Vq * vmask[None])[:, None, :] * H_q  # f[Q, 3, L]
    sA_r = jnp.sqrt(A_r)
    if rec_proj is None:
        dR = (c["W_q"] @ VH_q.reshape(Q, 3 * L)).reshape(n2, 3, L) * (rho_c * sA_r[None])[None]  # f[n2, 3, L]
    else:  # the projection over the real support by each receiver's rule: sum_i R[a, i] V_i H_i
        dR = _apply_lanes(_transposed(rec_proj.reshape(L, n2 * Q)), VH_q, n2) * (rho_c * sA_r[None])[None]
    wA = (c["w_q"][:, None] * A_r[None]) * m_r
    P_inc = _rowsum([wA[i][None] * VH_q[i] for i in range(Q)])  # f[3, L]
    sA_r_safe = jnp.where(sA_r > 0, sA_r, 1.0)
    B_rec = (c["L_t"] @ dR.reshape(n2, 3 * L)).reshape(T, 3, L) / sA_r_safe[None, None]
    if chan:
        Vr = (Vt.reshape(T, 3, L) * vmask[None, None]) * rho_c[None]
    else:
        Vr = (Vt * vmask[None])[:, None, :] * rho_c[None]  # f[T, 3, L]
    B_coarse = Vr * H_t
    B_fine = Vr * H_tf
    err_rec = _rms_c(B_coarse - B_rec, mt) * vmask
    err_emi = _rms_c(B_fine - B_coarse, mt) * vmask
    dR = _barrier(lambda x: x, (dR,), valid)  # a transposed read of a fusion's output is not vectorised
    return jnp.transpose(dR, (2, 0, 1)), err_rec, err_emi, P_inc.T


def _rms_c(diff, mask):
    """Masked RMS over testing points of the largest channel: diff f[T,3,L], mask f[T,L] -> f[L]."""
    T = mask.shape[0]
    m = _rowsum([mask[t] for t in range(T)])
    ms = jnp.where(m > 0, m, 1.0)
    s2 = _rowsum([mask[t][None] * diff[t] * diff[t] for t in range(T)]) / ms[None]  # f[3, L]
    mean2 = jnp.maximum(jnp.maximum(s2[0], s2[1]), s2[2])
    pos = mean2 > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, mean2, 1.0)), 0.0)


def _rowsum(rows):
    """Sum of a list of arrays by unrolled adds (a jnp.sum over a small stacked axis goes to a YNNPACK
    reduce on the CPU, measured 10-15x slower)."""
    acc = rows[0]
    for r in rows[1:]:
        acc = acc + r
    return acc


@partial(jax.jit, static_argnames=("k", "q"))
def point_link_kernel(
    rec, light, I, rho, m_rec, m_test, V_q, V_t, valid, st_x=None, V_x=None, m_x=None, *, k: int, q: int
):
    """Transport and oracle for point-light-to-area links.

    rec: f[L,3,3]; light: f[L,3] positions; I: f[L,3] intensities (W/sr);
    V_q f[L,Q], V_t f[L,T]: 0/1 visibility of the light. Irradiance
    H(x) = I max(cos_x, 0) / |x - p|^2. Returns dR, err_rec, P_inc as
    ``area_link_kernel`` (no emitter error: a point cannot be refined).
    Optional extra testing point per link: st_x f[L,2] (the foot of the light on the
    patch, where a close light's irradiance peaks between the regular testing points),
    its visibility V_x f[L] and mask m_x f[L].
    """
    c = _consts(k, q, rec.dtype)
    ro, ru, rv, rn, A_r = _frame(rec)
    vmask = valid.astype(rec.dtype)
    floor2 = 1e-30 * jnp.maximum(A_r, 1e-30)  # a point light can be very close: only exact contact is cut

    def irradiance(x):
        d = light[:, None, :] - x
        r2 = jnp.sum(d * d, axis=-1)
        ok = r2 > floor2[:, None]
        r2s = jnp.where(ok, r2, 1.0)
        cos = jnp.maximum(jnp.einsum("lpc,lc->lp", d, rn), 0.0)
        g = jnp.where(ok, cos / (r2s * jnp.sqrt(r2s)), 0.0)
        return g[..., None] * I[:, None, :]

    H_q = irradiance(_points(ro, ru, rv, c["st_q"]))
    H_t = irradiance(_points(ro, ru, rv, c["st_t"]))
    VH_q = (V_q * vmask[:, None])[..., None] * H_q
    dR = rho[:, None, :] * jnp.sqrt(A_r)[:, None, None] * _project(VH_q, c["w_q"], c["L_q"])
    dR = dR.at[:, 0, :].set(point_constant(ro, ru, rv, rn, A_r, light, I, rho, H_q, V_q, vmask, c["w_q"]))
    P_inc = jnp.einsum("i,li,lic->lc", c["w_q"], A_r[:, None] * m_rec, VH_q)
    sA_r = jnp.sqrt(A_r)
    sA_r_safe = jnp.where(sA_r > 0, sA_r, 1.0)
    B_rec = _evaluate(dR, c["L_t"]) / sA_r_safe[:, None, None]
    B_dir = rho[:, None, :] * (V_t * vmask[:, None])[..., None] * H_t
    diff, mask = B_dir - B_rec, m_test
    if st_x is not None:
        x_x = ro + st_x[:, 0:1] * ru + st_x[:, 1:2] * rv
        B_dir_x = rho * (V_x * vmask)[:, None] * irradiance(x_x[:, None, :])[:, 0]
        B_rec_x = jnp.einsum("la,lac->lc", legendre_2d(k, st_x[:, 0], st_x[:, 1], xp=jnp), dR) / sA_r_safe[:, None]
        diff = jnp.concatenate([diff, (B_dir_x - B_rec_x)[:, None]], axis=1)
        mask = jnp.concatenate([mask, m_x[:, None]], axis=1)
    err_rec = _rms(diff, mask) * vmask
    return dR, err_rec, P_inc


def point_constant(ro, ru, rv, rn, A_r, light, I, rho, H_q, V_q, vmask, w_q):
    """Constant coefficient of the received light from a point light, exactly: f[L, 3].

    int_r phi_0 I cos_x / |x - p|^2 dA = I Omega / sqrt(A_r), Omega the solid angle of the parallelogram
    (two triangles, Van Oosterom & Strackee), times the visible fraction of the quadrature's irradiance.
    Quadrature alone misses a close light's spike between its nodes (a light 1e-6 above a plane).
    """
    cor = [ro, ro + ru, ro + ru + rv, ro + rv]
    r = [c - light for c in cor]
    nr = [_safe_norm(x[:, 0], x[:, 1], x[:, 2]) for x in r]
    dot = lambda a, b: jnp.sum(a * b, axis=-1)  # noqa: E731

    def tri(i, j, k):
        num = dot(r[i], jnp.cross(r[j], r[k]))
        den = nr[i] * nr[j] * nr[k] + dot(r[i], r[j]) * nr[k] + dot(r[i], r[k]) * nr[j] + dot(r[j], r[k]) * nr[i]
        return 2.0 * jnp.arctan2(num, den)

    omega = jnp.abs(tri(0, 1, 2) + tri(0, 2, 3))
    front = dot(light - ro, rn) > 0
    sI = jnp.sum(I, axis=-1)
    g = jnp.sum(H_q, axis=-1) / jnp.where(sI != 0, sI, 1.0)[:, None]  # cos / r^2 at the nodes: f[L, Q]
    wg = jnp.sum(w_q[None] * g, axis=1)
    wgv = jnp.sum(w_q[None] * g * V_q, axis=1)
    frac = jnp.where(wg > 0, wgv / jnp.where(wg > 0, wg, 1.0), jnp.sum(w_q[None] * V_q, axis=1))
    sA = jnp.sqrt(A_r)
    scale = jnp.where(front & (sA > 0), omega * frac / jnp.where(sA > 0, sA, 1.0), 0.0) * vmask
    return rho * I * scale[:, None]


def _transposed(a):
    """a.T f[N, L] for a f[L, N], row-major in memory: a product with the identity (exact).

    A plain ``a.T`` becomes a column-major layout of the same buffer (XLA's layout assignment), read with
    a stride in the inner loop of every consumer fusion, which stops its vectorisation (the G fusion was
    4x slower; float32, 4096 links).
    """
    eye = jnp.eye(a.shape[1], dtype=a.dtype)
    return jax.lax.dot_general(eye, a, (((1,), (1,)), ((), ())), precision=jax.lax.Precision.HIGHEST)


def _basis_rows(k, s, t):
    """legendre_2d at s, t f[P, L], one f[P, L] array per basis function (index i*k + j)."""
    ls, lt = legendre_terms(k, s), legendre_terms(k, t)
    mul = lambda a, b: a if b is None else (b if a is None else a * b)  # noqa: E731
    return [mul(a, b) for a in ls for b in lt]  # None: the constant 1


@partial(jax.jit, static_argnames=("k", "q", "near"))
def transport_blocks(
    rec,
    emi,
    m_emi,
    emi_full,
    V_q,
    valid,
    emi_edges=None,
    emi_edge_valid=None,
    rec_proj=None,
    *,
    k: int,
    q: int,
    near: bool = True,
):
    """Transport blocks without rho: K[l, a, b] = int_r int_e phi_a phi_b G V: f[L,n2,n2].

    The receiver's rho multiplies them; used by frozen transport and benchmarks.
    ``near=False``: the far-field variant (plain Gauss product quadrature, see ``far_field``).
    emi_edges, emi_edge_valid: the emitters' real supports, rec_proj f[L,n2,Q] the receivers' projection
    rules, as in ``area_link_kernel`` (the rules carry the receivers' node weights).

    The pair kernel G / b_i at every (emitter node, receiver point) pair (``_emitter_rows``, f[S, P, L]),
    one matmul L_q^T [n2, S] @ [S, P*L] for the emitter's side, the singularity subtraction per point
    (``_corrected``), then the receiver's W_q [n2, P] @ [P, n2*L] and one transpose to K[l, a, b].
    """
    c = _consts(k, q, rec.dtype)
    g = _barrier(_pair_geometry, (c["st_q"], c["st_q"], rec, emi, m_emi, V_q), valid)
    r, Y, a, b, rn, A_r, eo, eu, ev, en, A_e, ro, m_e, V = g
    P, L = r[0].shape
    S, n2 = Y[0].shape[0], k * k
    G = _barrier(_emitter_rows, (r, Y, a, A_r, A_e, m_e, c["w_q"]), valid)  # f[S, P, L]
    inner = (c["L_q"].T @ G.reshape(S, P * L)).reshape(n2, P, L)  # b_i^-1 int_e G phi_b
    wr = (jnp.sqrt(A_r) * valid.astype(rec.dtype))[None] * V  # (w_i A_r / sqrt(A_r) V_i) / w_i: f[P, L]

    def rows(inner, b, wr, *lt):
        X = _corrected(inner, b, *lt, k) if lt else [b * inner[j] for j in range(n2)]
        return jnp.stack(X, axis=1) * wr[:, None]  # f[P, b, L]

    lt = _singular_terms(near, r, ro, rn, eo, eu, ev, en, A_e, emi_full, emi_edges, emi_edge_valid, valid)
    X = _barrier(rows, (inner, b, wr) + tuple(lt), valid)
    if rec_proj is None:
        K = _barrier(lambda W, X: (W @ X.reshape(P, n2 * L)).reshape(n2, n2, L), (c["W_q"], X), valid)  # f[a, b, L]
    else:  # each receiver's projection rule over its real support, in place of W_q
        K = _barrier(lambda Rt, X: _apply_lanes(Rt, X, n2), (_transposed(rec_proj.reshape(L, n2 * P)), X), valid)
    return jnp.transpose(K, (2, 0, 1))  # K[l, a, b]: a plain transpose of a materialised [a, b, L] is fast


def host(x) -> np.ndarray:
    return np.asarray(jax.device_get(x))
