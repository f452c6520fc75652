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

from .basis import legendre_2d
from .quadrature import fine_square, gauss_square, test_points

__all__ = [
    "area_link_kernel",
    "point_link_kernel",
    "transport_blocks",
    "bucket",
    "far_field",
    "FAR_RATIO",
    "N_TEST",
]

N_TEST = 5  # testing points per axis (5 x 5 including the boundary)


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


def bucket(n: int, minimum: int = 16) -> int:
    """Padded batch size: the next power of two (so a run compiles each kernel a few times)."""
    return max(minimum, 1 << max(0, int(n - 1).bit_length()))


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
# Component layout: a 3-vector field is a tuple of three arrays with the links (lanes) as the *last* axis of
# per-point arrays (f[P, L]) and per-pair arrays laid out f[P, L, S]: elementwise code vectorises over L, the
# emitter contraction is one 2D matmul [P*L, S] @ [S, n2] and the receiver one [a, P] @ [P, L*n2] (no transposes
# of big arrays, no length-3 axes, no einsum over them).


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


def _points_pl(o, u, v, st):
    """Points at reference nodes st f[P,2], lanes last: component tuple of f[P, L]."""
    s, t = st[:, 0, None], st[:, 1, None]
    return tuple(o[i][None, :] + s * u[i][None, :] + t * v[i][None, :] for i in range(3))


def _points_lp(o, u, v, st):
    """The same points, nodes last: component tuple of f[L, S]."""
    s, t = st[None, :, 0], st[None, :, 1]
    return tuple(o[i][:, None] + u[i][:, None] * s + v[i][:, None] * t for i in range(3))


def _kernel_G_c(x, nx, y, ny, floor2):
    """Point-to-point kernel G: receiver points x f[P,L], emitter points y f[L,S] (component tuples),
    normals f[L] -> f[P, L, S]."""
    d = tuple(y[i][None, :, :] - x[i][:, :, None] for i in range(3))
    r2 = _dot(d, d)
    cx = jnp.maximum(_dot(d, tuple(c[None, :, None] for c in nx)), 0.0)
    cy = jnp.maximum(-_dot(d, tuple(c[None, :, None] for c in ny)), 0.0)
    ok = r2 > floor2[None, :, None]
    r2s = jnp.where(ok, r2, 1.0)
    return jnp.where(ok, cx * cy / (jnp.pi * r2s * r2s), 0.0)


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


def _materialised(fn, args, valid):
    """fn(*args) (a tuple of float arrays), computed in a while loop that runs once (its trip count is not
    known when compiling).

    A fusion barrier: XLA recomputes a long elementwise chain inside every consumer fusion that broadcasts
    its result (the per-point singularity terms, once per basis function: 9x for M3, and this chain is
    the longest in the kernel); a loop's results are materialised. ``jax.lax.optimization_barrier`` does
    not stop CPU fusion. Derivatives go through fn itself (custom_jvp: a while loop with a traced trip
    count has no reverse mode).
    """

    @jax.custom_jvp
    def run(trips, *args):
        init = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), jax.eval_shape(fn, *args))
        return jax.lax.fori_loop(0, trips, lambda i, _: fn(*args), init)

    @run.defjvp
    def _(primals, tangents):
        return jax.jvp(fn, primals[1:], tangents[1:])

    return run(1 + (jnp.sum(valid.astype(jnp.int32)) < 0).astype(jnp.int32), *args)  # 1 trip at run time


def _near_terms_rows(x, rn, eo, eu, ev, en, A_e, emi_full, k, valid):
    """``_near_terms`` with the basis at the nearest point as one f[P, L] array per basis function (None for
    the constant L_0 = 1)."""

    def terms(x, rn, eo, eu, ev, en, A_e, emi_full):
        F, ok = _lambert_c(x, rn, eo, eu, ev, en, A_e)
        s, t = _nearest_st(x, eo, eu, ev)
        return F, (ok & (emi_full > 0)[None]).astype(F.dtype), s, t

    F, ok, s, t = _materialised(terms, (x, rn, eo, eu, ev, en, A_e, emi_full), valid)
    return F, ok > 0, _basis_rows(k, s, t)


def _near_terms(x, rn, eo, eu, ev, en, A_e, emi_full, k, valid):
    """Singularity subtraction data at receiver points x f[P,L]: Lambert's F f[P,L], where it applies
    b[P,L] (valid, and the emitter's whole parallelogram emits) and the basis at the nearest emitter point
    f[P,L,n2]."""

    def terms(x, rn, eo, eu, ev, en, A_e, emi_full):
        F, ok = _lambert_c(x, rn, eo, eu, ev, en, A_e)
        s, t = _nearest_st(x, eo, eu, ev)
        return F, (ok & (emi_full > 0)[None]).astype(F.dtype), s, t

    F, ok, s, t = _materialised(terms, (x, rn, eo, eu, ev, en, A_e, emi_full), valid)
    return F, ok > 0, legendre_2d(k, s, t, xp=jnp)


def _irradiance(x, rn, y, en, we, u, floor2, near):
    """Unoccluded irradiance at receiver points x f[P,L] from emitter nodes y f[L,S]: H f[P, L, 3].

    we f[L,S]: node weights times A_e and the emitter mask; u f[L,S,3]: the emitter's radiosity at its
    nodes. With ``near = (F, ok, Ls, U_s)`` (U_s = U / sqrt(A_e) f[L,n2,3]), where ok, the singularity
    subtraction
        H = u(y*) F + sum_j we_j G_j (u_j - u(y*))
    (y* the emitter point nearest to x, F Lambert's exact int G): the remainder vanishes where G is
    near-singular (adjacent and touching patches), and is exactly zero for a constant emitter.
    """
    G = _kernel_G_c(x, rn, y, en, floor2) * we[None]  # f[P, L, S]
    S = G.shape[-1]
    if near is None:
        return _rowsum([G[:, :, j, None] * u[None, :, j] for j in range(S)])
    F, ok, Ls, U_s = near
    u_star = jnp.where(ok[..., None], _rowsum([Ls[..., b, None] * U_s[None, :, b] for b in range(Ls.shape[-1])]), 0.0)
    return F[..., None] * u_star + _rowsum([G[:, :, j, None] * (u[None, :, j] - u_star) for j in range(S)])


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


def _rms_c(diff, mask):
    """Masked RMS over testing points of the largest channel: diff f[T,L,3], mask f[T,L] -> f[L]."""
    m = _rowsum([mask[t] for t in range(mask.shape[0])])
    ms = jnp.where(m > 0, m, 1.0)
    s2 = _rowsum([mask[t, :, None] * diff[t] * diff[t] for t in range(mask.shape[0])]) / ms[:, None]
    mean2 = jnp.maximum(jnp.maximum(s2[:, 0], s2[:, 1]), s2[:, 2])
    pos = mean2 > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, mean2, 1.0)), 0.0)


@partial(jax.jit, static_argnames=("k", "q", "near"))
def area_link_kernel(
    rec, emi, U, rho, m_rec, m_emi, m_emi_fine, emi_full, m_test, V_q, V_t, valid, *, k: int, q: int, near: bool = True
):
    """Transport and oracle for area-to-area links.

    rec, emi: f[L,3,3] receiver / emitter patches; U: f[L,n2,3] emitter unshot
    coefficients; rho: f[L,3]; m_rec, m_emi: f[L,Q] masked weights of receiver
    (real support, for power) and emitter (only the real part emits);
    m_emi_fine: f[L,F]; emi_full: f[L] 1 where the emitter's whole parallelogram
    emits; m_test: f[L,T] testing points inside the receiver's
    support; V_q: f[L,Q], V_t: f[L,T] visible fractions of the emitter; valid: b[L].
    ``near=False`` is the far-field variant: plain Gauss product quadrature, no
    singularity subtraction (for links whose patches are far apart relative to
    their sizes, see ``far_field``).

    Returns dR f[L,n2,3] (coefficients received), err_rec f[L] and err_emi f[L]
    (oracle: the RMS radiosity error over the testing points, from the receiver's
    projection and from the emitter's quadrature), P_inc f[L,3]
    (power incident on the receiver's real support).
    """
    c = _consts(k, q, rec.dtype)
    ro, ru, rv, rn, A_r = _frame_c(rec)
    eo, eu, ev, en, A_e = _frame_c(emi)
    floor2 = 1e-12 * jnp.maximum(A_r, A_e)  # |x - y|^2 below this is a contact point, not a transfer
    sA_e = jnp.sqrt(A_e)
    sA_e_safe = jnp.where(sA_e > 0, sA_e, 1.0)
    vmask = valid.astype(rec.dtype)
    L = rec.shape[0]

    x_q = _points_pl(ro, ru, rv, c["st_q"])  # f[Q, L]
    x_t = _points_pl(ro, ru, rv, c["st_t"])  # f[T, L]
    y_q = _points_lp(eo, eu, ev, c["st_q"])  # f[L, Q]
    y_f = _points_lp(eo, eu, ev, c["st_f"])  # f[L, F]
    we_q = c["w_q"][None] * A_e[:, None] * m_emi  # f[L, Q]
    we_f = c["w_f"][None] * A_e[:, None] * m_emi_fine
    U_s = U / sA_e_safe[:, None, None]  # phi_b = L_b / sqrt(A_e)
    n2 = U.shape[1]
    Ut = jnp.swapaxes(U_s, 0, 1).reshape(n2, L * 3)
    u_q = (c["L_q"] @ Ut).reshape(-1, L, 3).swapaxes(0, 1)  # emitter radiosity at its nodes: f[L, Q, 3]
    u_f = (c["L_f"] @ Ut).reshape(-1, L, 3).swapaxes(0, 1)
    near_q = near_t = None
    if near:
        near_q = _near_terms(x_q, rn, eo, eu, ev, en, A_e, emi_full, k, valid) + (U_s,)
        near_t = _near_terms(x_t, rn, eo, eu, ev, en, A_e, emi_full, k, valid) + (U_s,)
    H_q = _irradiance(x_q, rn, y_q, en, we_q, u_q, floor2, near_q)  # f[Q, L, 3]
    H_t = _irradiance(x_t, rn, y_q, en, we_q, u_q, floor2, near_t)  # f[T, L, 3]
    H_tf = _irradiance(x_t, rn, y_f, en, we_f, u_f, floor2, near_t)

    VH_q = (V_q.T * vmask[None])[..., None] * H_q  # f[Q, L, 3]
    sA_r = jnp.sqrt(A_r)
    dRt = (c["W_q"] @ VH_q.reshape(VH_q.shape[0], -1)).reshape(-1, L, 3) * (rho * sA_r[:, None])[None]  # f[n2, L, 3]
    wA = (c["w_q"][:, None] * A_r[None]) * m_rec.T
    P_inc = _rowsum([wA[i, :, None] * VH_q[i] for i in range(VH_q.shape[0])])

    sA_r_safe = jnp.where(sA_r > 0, sA_r, 1.0)
    B_rec = (c["L_t"] @ dRt.reshape(n2, -1)).reshape(-1, L, 3) / sA_r_safe[None, :, None]  # f[T, L, 3]
    Vt = (V_t.T * vmask[None])[..., None] * rho[None]
    B_coarse = Vt * H_t
    B_fine = Vt * H_tf
    mt = m_test.T
    err_rec = _rms_c(B_coarse - B_rec, mt) * vmask
    err_emi = _rms_c(B_fine - B_coarse, mt) * vmask
    return jnp.swapaxes(dRt, 0, 1), err_rec, err_emi, P_inc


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


def _materialised_geometry(rec, emi, valid, st_r, st_e, *per_node):
    """Frames, receiver points f[P, L] and emitter points f[S, L] at reference nodes st_r, st_e, and the
    transposes of the per-node arrays per_node f[L, *] (f[*, L]), materialised.

    Left to fusion, the frames' normalisation and the points are recomputed in every per-pair consumer from
    the stride-9 ``geom`` arrays, and a transposed operand read in a fusion's inner loop stops its
    vectorisation (the kernels' largest fusions were then 3-10x slower; float32, 4096 links).
    """

    def geometry(st_r, st_e, rec, emi, *per_node):  # constants as arguments: fn may close over no tracer
        ro, ru, rv, rn, A_r = _frame_c(rec)
        eo, eu, ev, en, A_e = _frame_c(emi)
        pts = _points_pl(ro, ru, rv, st_r), _points_pl(eo, eu, ev, st_e)
        return pts + (rn, A_r, eo, eu, ev, en, A_e) + tuple(_transposed(a) for a in per_node)

    return _materialised(geometry, (st_r, st_e, rec, emi) + per_node, valid)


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
    ys, yt = 2.0 * s - 1.0, 2.0 * t - 1.0
    ls = [None, np.sqrt(3.0) * ys, np.sqrt(5.0) * (1.5 * ys * ys - 0.5)][:k]
    lt = [None, np.sqrt(3.0) * yt, np.sqrt(5.0) * (1.5 * yt * yt - 0.5)][:k]
    mul = lambda a, b: a if b is None else (b if a is None else a * b)  # noqa: E731
    return [mul(a, b) for a in ls for b in lt]  # None: the constant 1


@partial(jax.jit, static_argnames=("k", "q", "near"))
def transport_blocks(rec, emi, m_emi, emi_full, V_q, valid, *, k: int, q: int, near: bool = True):
    """Transport blocks without rho: K[l, a, b] = int_r int_e phi_a phi_b G V: f[L,n2,n2].

    The receiver's rho multiplies them; used by frozen transport and benchmarks.
    ``near=False``: the far-field variant (plain Gauss product quadrature, see ``far_field``).

    Every array has the links last. Per receiver point p: G f[S, L] and the emitter contraction
    L_q^T [n2, S] @ [S, L] = int_e G phi_b f[b, L] (row b = 0 is int_e G, the singularity subtraction's
    constant term, for free) and the subtraction's rows; then the receiver's W_q [n2, P] @ [P, b*L]; one
    transpose to K[l, a, b] at the end.
    """
    c = _consts(k, q, rec.dtype)
    geo = _materialised_geometry(rec, emi, valid, c["st_q"], c["st_q"], m_emi, V_q)
    x, y, rn, A_r, eo, eu, ev, en, A_e, m_e, V = geo
    floor2 = 1e-12 * jnp.maximum(A_r, A_e)
    sA = jnp.sqrt(A_e)
    sA = jnp.where(sA > 0, sA, 1.0)
    we = c["w_q"][:, None] * (A_e / sA)[None] * m_e  # f[S, L]; phi_b = L_b / sqrt(A_e)
    P, L = x[0].shape
    n2 = k * k
    wr = (jnp.sqrt(A_r) * valid.astype(rec.dtype))[None] * V  # (w_i A_r / sqrt(A_r) V_i) / w_i: f[P, L]
    if near:
        F, okF, Ls = _near_terms_rows(x, rn, eo, eu, ev, en, A_e, emi_full, k, valid)
    X = []
    for p in range(P):
        # one receiver point at a time: every fusion's shape is the 2D f[S, L] (a G f[S, P, L] reshaped to
        # [S, P*L] for the matmul was emitted 6x slower: its loop delinearises the merged minor index)
        d = tuple(y[i] - x[i][p][None] for i in range(3))  # f[S, L]
        r2 = _dot(d, d)
        cx = jnp.maximum(_dot(d, tuple(a[None] for a in rn)), 0.0)
        cy = jnp.maximum(-_dot(d, tuple(a[None] for a in en)), 0.0)
        ok = r2 > floor2[None]
        r2s = jnp.where(ok, r2, 1.0)
        G = jnp.where(ok, cx * cy / (jnp.pi * r2s * r2s), 0.0) * we  # f[S, L]
        inner = c["L_q"].T @ G  # int_e G phi_b: f[b, L]
        if near:
            # singularity subtraction: int G phi_b = phi_b(y*) F + int G (phi_b - phi_b(y*)), y* the nearest
            # point; L_0 = 1: inner[0] = int_e G
            Fp = F[p] / sA
            cw = jnp.where(okF[p], Fp - inner[0], 0.0)
            rows = [jnp.where(okF[p], Fp, inner[0])] + [inner[b] + Ls[b][p] * cw for b in range(1, n2)]
            X.append(jnp.stack(rows) * wr[p][None])
        else:
            X.append(inner * wr[p][None])
    K = c["W_q"] @ jnp.stack(X).reshape(P, n2 * L)  # f[a, b * L] (one 2D matmul)
    return jnp.transpose(K.reshape(n2, n2, L), (2, 0, 1))  # K[l, a, b]


def host(x) -> np.ndarray:
    return np.asarray(jax.device_get(x))
