"""Jitted link kernels (wavjax.kernels) against exact references.

Lambert's formula in the kernel vs wavjax.reference.exact.point_polygon_form_factor
(float64 and float32), transport of a constant emitter vs the exact point form
factor at the kernel's own Gauss nodes and vs the closed-form parallel and
perpendicular rectangle form factors, higher emitter functions vs a brute-force
high-order Gauss rule, point-light links vs the exact irradiance, reciprocity,
and padding: valid=False lanes contribute exactly zero and nothing is NaN/inf.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import tol

from wavjax.basis import BASES, legendre_2d
from wavjax.kernels import (
    FAR_RATIO,
    N_TEST,
    _lambert,
    _transposed,
    area_link_kernel,
    bucket,
    far_field,
    point_link_kernel,
    transport_blocks,
)
from wavjax.quadrature import fine_square, gauss_square
from wavjax.reference.exact import (
    direct_irradiance_point,
    ff_parallel_rectangles,
    ff_perpendicular_rectangles,
    point_polygon_form_factor,
)

DENORMAL_FLOOR = tol("float64", "denormal_floor")
FAR_FIELD = tol("float64", "far_field")
FEW_ULPS = tol("float64", "few_ulps")
PADDED_BATCH = tol("float64", "padded_batch")

T = N_TEST * N_TEST
DT = {"float64": np.float64, "float32": np.float32}

# (origin, u, v) rows. PAR_*: two unit squares facing each other at distance 1;
# PERP_*: unit squares sharing the edge x = z = 0 in a 90-degree wedge.
PAR_REC = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])  # normal +z
PAR_EMI = np.array([[0.0, 0, 1], [0, 1, 0], [1, 0, 0]])  # normal -z
PERP_EMI = np.array([[0.0, 0, 0], [0, 1, 0], [0, 0, 1]])  # in x = 0, normal +x


def corners(g):
    o, u, v = g
    return np.stack([o, o + u, o + u + v, o + v])


def normal(g):
    n = np.cross(g[1], g[2])
    return n / np.linalg.norm(n)


def area_args(rec, emi, U, rho, q, dtype, valid=None, V_q=None):
    """Arguments of area_link_kernel for full supports and full visibility (V_q optional)."""
    L = len(rec)
    Q, Fq = q * q, 4 * q * q
    d = DT[dtype]
    valid = np.ones(L, bool) if valid is None else valid
    V_q = np.ones((L, Q)) if V_q is None else V_q
    one = lambda *s: np.ones(s, d)  # noqa: E731
    return (
        np.asarray(rec, d),
        np.asarray(emi, d),
        np.asarray(U, d),
        np.asarray(rho, d),
        one(L, Q),
        one(L, Q),
        one(L, Fq),
        one(L),
        one(L, T),
        np.asarray(V_q, d),
        one(L, T),
        valid,
    )


def constant_U(emi, E, k):
    """Unshot coefficients of a constant exitance E over each emitter: f[L, k*k, 3]."""
    A = np.linalg.norm(np.cross(emi[:, 1], emi[:, 2]), axis=-1)
    U = np.zeros((len(emi), k * k, 3))
    U[:, 0, :] = E * np.sqrt(A)[:, None]
    return U


# --------------------------------------------------------------------------- Lambert's formula


def _random_front_links(rng, n_links=8, n_pts=16):
    """Random emitters and receiver points strictly in front of them whose tangent planes hold the whole emitter."""
    geo, xs, ns = [], [], []
    while len(geo) < n_links:
        g = np.stack([rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)])
        if np.linalg.norm(np.cross(g[1], g[2])) < 0.3:
            continue
        en = normal(g)
        c = corners(g)
        x = c.mean(axis=0) + rng.uniform(0.5, 2.0) * en + rng.normal(size=(n_pts, 3)) * 0.7
        # receiver normal: towards the emitter's centre, tilted a little
        nx = c.mean(axis=0) - x.mean(axis=0) + 0.2 * rng.normal(size=3)
        nx /= np.linalg.norm(nx)
        if not np.all(((x - g[0]) @ en) > 0.05) or not np.all((c[None] - x[:, None]) @ nx > 0.05):
            continue
        geo.append(g)
        xs.append(x)
        ns.append(nx)
    return np.array(geo), np.array(xs), np.array(ns)


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_kernel_lambert_matches_exact_point_polygon_form_factor(dtype, rng, x64):
    geo, x, nx = _random_front_links(rng)
    d = DT[dtype]
    eo, eu, ev = (jnp.asarray(geo[:, i], d) for i in range(3))
    en = jnp.asarray(np.stack([normal(g) for g in geo]), d)
    A = jnp.asarray(np.linalg.norm(np.cross(geo[:, 1], geo[:, 2]), axis=-1), d)
    F, ok = _lambert(jnp.asarray(x, d), jnp.asarray(nx, d), eo, eu, ev, en, A)
    assert F.dtype == d
    assert bool(np.all(ok))
    ref = np.stack([point_polygon_form_factor(x[i], nx[i], corners(geo[i])) for i in range(len(geo))])
    np.testing.assert_allclose(np.asarray(F, np.float64), ref, rtol=tol(dtype, "lambert"), atol=0)


def test_kernel_lambert_declines_where_the_emitter_straddles_the_tangent_plane_float64(x64):
    """Receiver tangent plane cutting the emitter, or a point behind it: ok = False and F = 0 (quadrature is kept)."""
    g = PAR_EMI
    x = np.array([[[0.5, 0.5, 0.0], [0.5, 0.5, 2.0], [0.5, 0.5, 1.0]]])  # plane through the middle; behind; on it
    nx = np.array([[1.0, 0.0, 0.0]])
    eo, eu, ev = (jnp.asarray(g[None, i]) for i in range(3))
    F, ok = _lambert(jnp.asarray(x), jnp.asarray(nx), eo, eu, ev, jnp.asarray(normal(g)[None]), jnp.asarray([1.0]))
    assert not np.any(np.asarray(ok))
    assert np.all(np.asarray(F) == 0.0)


# --------------------------------------------------------------------------- area transport


@pytest.mark.parametrize("k", sorted(BASES.values()))
def test_area_link_constant_emitter_vs_exact_form_factor_at_nodes_float64(k, x64):
    """dR_a = rho sqrt(A_r) sum_i w_i L_a(x_i) E F(x_i), F exact (Lambert) at the receiver's Gauss nodes."""
    q = 3
    # link 1: facing squares; link 2: the perpendicular emitter, receiver moved off the shared edge
    rec = np.stack([PAR_REC, PAR_REC + [[0.2, 0.1, 0], [0, 0, 0], [0, 0, 0]]])
    emi = np.stack([PAR_EMI, PERP_EMI])
    E, rho = 2.0, np.array([[0.5, 0.25, 0.75]] * 2)
    dR, _, _, P_inc = area_link_kernel(*area_args(rec, emi, constant_U(emi, E, k), rho, q, "float64"), k=k, q=q)
    st, w = gauss_square(q)
    La = legendre_2d(k, st[:, 0], st[:, 1])
    for li in range(2):
        x = rec[li, 0] + st[:, :1] * rec[li, 1] + st[:, 1:] * rec[li, 2]
        F = point_polygon_form_factor(x, normal(rec[li]), corners(emi[li]))
        A_r = np.linalg.norm(np.cross(rec[li, 1], rec[li, 2]))
        ref = np.einsum("i,ia->a", w * F * E * np.sqrt(A_r), La)[:, None] * rho[li][None, :]
        np.testing.assert_allclose(np.asarray(dR[li]), ref, rtol=tol("float64", "lambert"), atol=FEW_ULPS)
        P_ref = A_r * np.dot(w, F) * E
        np.testing.assert_allclose(np.asarray(P_inc[li]), np.full(3, P_ref), rtol=tol("float64", "lambert"))


@pytest.mark.parametrize(
    "emi, ref",
    [(PAR_EMI, ff_parallel_rectangles(1, 1, 1)), (PERP_EMI, ff_perpendicular_rectangles(1, 1, 1))],
    ids=["parallel", "perpendicular"],
)
def test_area_link_power_vs_closed_form_rectangles_float64(emi, ref, x64):
    """Received / emitted power of one link at 8 x 8 Gauss points = the closed-form form factor.

    Unit squares; parallel at distance 1 to 1e-9, perpendicular (log singularity at the shared edge,
    one un-refined link) to 1e-3: the solver tests reach 1e-4 there by refinement.
    """
    q, k = 8, 1
    _, _, _, P_inc = area_link_kernel(
        *area_args(PAR_REC[None], emi[None], constant_U(emi[None], 1.0, k), np.full((1, 3), 0.5), q, "float64"),
        k=k,
        q=q,
    )
    rtol = 1e-9 if emi is PAR_EMI else 1e-3
    np.testing.assert_allclose(np.asarray(P_inc[0]), ref, rtol=rtol)


def _brute_block(rec, emi, k, q_ref):
    """K[a, b] = int_r int_e phi_a phi_b G by a q_ref x q_ref Gauss rule on both patches (numpy float64)."""
    st, w = gauss_square(q_ref)
    L = legendre_2d(k, st[:, 0], st[:, 1])
    x = rec[0] + st[:, :1] * rec[1] + st[:, 1:] * rec[2]
    y = emi[0] + st[:, :1] * emi[1] + st[:, 1:] * emi[2]
    A_r, A_e = (np.linalg.norm(np.cross(g[1], g[2])) for g in (rec, emi))
    d = y[None] - x[:, None]
    r2 = np.sum(d * d, axis=-1)
    G = np.maximum(d @ normal(rec), 0) * np.maximum(-(d @ normal(emi)), 0) / (np.pi * r2 * r2)
    return np.einsum("i,j,ij,ia,jb->ab", w * A_r, w * A_e, G, L, L) / np.sqrt(A_r * A_e)


@pytest.mark.parametrize("k", [2, 3])
def test_transport_blocks_vs_brute_force_gauss_float64(k, x64):
    """Well-separated skewed patches: K at 8 x 8 points vs a 16 x 16 brute-force rule (rel. 1e-6)."""
    rec = np.array([[0.0, 0, 0], [1.0, 0.2, 0], [0.3, 0.8, 0]])
    emi = np.array([[0.1, 0.2, 1.5], [0.0, 0.9, 0.1], [0.7, 0.1, 0.0]])  # normal points down
    assert normal(emi)[2] < 0
    q = 8
    K = transport_blocks(
        rec[None], emi[None], np.ones((1, q * q)), np.ones(1), np.ones((1, q * q)), np.ones(1, bool), k=k, q=q
    )
    ref = _brute_block(rec, emi, k, 16)
    np.testing.assert_allclose(
        np.asarray(K[0]), ref, rtol=0, atol=tol("float64", "kernel_quadrature") * np.abs(ref).max()
    )


def test_transport_blocks_reciprocity_float64(x64):
    """G is symmetric: K_{r<-e}[a, b] = K_{e<-r}[b, a] (8 x 8 points, 1e-6 of the largest entry)."""
    k, q = 3, 8
    rec = np.array([[0.0, 0, 0], [1.0, 0.2, 0], [0.3, 0.8, 0]])
    emi = np.array([[0.1, 0.2, 1.5], [0.0, 0.9, 0.1], [0.7, 0.1, 0.0]])
    one = (np.ones((2, q * q)), np.ones(2), np.ones((2, q * q)), np.ones(2, bool))
    K = np.asarray(transport_blocks(np.stack([rec, emi]), np.stack([emi, rec]), *one, k=k, q=q))
    np.testing.assert_allclose(K[0], K[1].T, rtol=0, atol=tol("float64", "kernel_quadrature") * np.abs(K).max())


def test_transport_blocks_apply_visibility_and_mask_float64(x64):
    """V_q scales each receiver node's contribution: V = 0 gives 0, V = 1/2 halves K (exactly)."""
    k, q = 3, 3
    rec, emi = PAR_REC[None], PAR_EMI[None]
    args = (np.ones((1, q * q)), np.ones(1))
    full = np.asarray(transport_blocks(rec, emi, *args, np.ones((1, q * q)), np.ones(1, bool), k=k, q=q))
    half = np.asarray(transport_blocks(rec, emi, *args, np.full((1, q * q), 0.5), np.ones(1, bool), k=k, q=q))
    none = np.asarray(transport_blocks(rec, emi, *args, np.zeros((1, q * q)), np.ones(1, bool), k=k, q=q))
    np.testing.assert_allclose(half, 0.5 * full, rtol=tol("float64", "two_scale"))
    assert np.all(none == 0.0)


# --------------------------------------------------------------------------- point lights


@pytest.mark.parametrize("dtype", ["float64", "float32"])
@pytest.mark.parametrize("k", [1, 3])
def test_point_link_vs_exact_irradiance_at_nodes(k, dtype, x64):
    """dR_a = rho sqrt(A_r) sum_i w_i L_a(x_i) H(x_i), H = I cos / r^2 from the exact reference, for a >= 1;
    the constant coefficient is exact (the light's solid angle): rho / sqrt(A_r) times the integral of H,
    here by a 40 x 40 Gauss rule (the lights are a patch size away: converged far below the tolerance)."""
    q = 3
    d = DT[dtype]
    rec = np.stack([PAR_REC, np.array([[1.0, -1, 0], [0.5, 0, 0], [0, 0.5, 0]])])
    light = np.array([[0.3, 0.4, 1.0], [0.0, 0.0, 2.0]])
    I = np.array([[10.0, 5.0, 1.0], [3.0, 3.0, 3.0]])
    rho = np.array([[0.5, 0.5, 0.5], [0.2, 0.4, 0.6]])
    L, Q = 2, q * q
    dR, err, P_inc = point_link_kernel(
        *(
            np.asarray(a, d)
            for a in (rec, light, I, rho, np.ones((L, Q)), np.ones((L, T)), np.ones((L, Q)), np.ones((L, T)))
        ),
        np.ones(L, bool),
        k=k,
        q=q,
    )
    assert dR.dtype == d
    st, w = gauss_square(q)
    La = legendre_2d(k, st[:, 0], st[:, 1])
    rt = 1e-12 if dtype == "float64" else tol("float32", "lambert")
    for li in range(L):
        x = rec[li, 0] + st[:, :1] * rec[li, 1] + st[:, 1:] * rec[li, 2]
        H = direct_irradiance_point(x, normal(rec[li]), light[li], I[li])  # f[Q, 3]
        A_r = np.linalg.norm(np.cross(rec[li, 1], rec[li, 2]))
        ref = rho[li][None] * np.sqrt(A_r) * np.einsum("i,ia,ic->ac", w, La, H)
        st_f, w_f = gauss_square(40)
        x_f = rec[li, 0] + st_f[:, :1] * rec[li, 1] + st_f[:, 1:] * rec[li, 2]
        H_f = direct_irradiance_point(x_f, normal(rec[li]), light[li], I[li])
        ref[0] = rho[li] * np.sqrt(A_r) * (w_f @ H_f)  # phi_0 = 1 / sqrt(A_r): rho A_r mean(H) / sqrt(A_r)
        np.testing.assert_allclose(np.asarray(dR[li], np.float64), ref, rtol=rt, atol=rt * np.abs(ref).max())
        np.testing.assert_allclose(np.asarray(P_inc[li], np.float64), A_r * w @ H, rtol=rt)
    assert np.all(np.isfinite(np.asarray(err)))


# --------------------------------------------------------------------------- padding, contact, gradients


def _padded_batch(k, q, fill, rng):
    """Two real links (facing squares; perpendicular squares sharing an edge) + 6 padded lanes."""
    n = bucket(2, minimum=8)
    rec = np.zeros((n, 3, 3))
    emi = np.zeros((n, 3, 3))
    rec[:2] = PAR_REC
    emi[0], emi[1] = PAR_EMI, PERP_EMI
    U = np.zeros((n, k * k, 3))
    U[:2] = rng.normal(size=(2, k * k, 3))
    rho = np.full((n, 3), 0.5)
    if fill == "garbage":
        rec[2:] = rng.normal(size=(n - 2, 3, 3)) * 10
        emi[2:] = rng.normal(size=(n - 2, 3, 3)) * 10
        U[2:] = rng.normal(size=(n - 2, k * k, 3)) * 1e3
        rho[2:] = rng.uniform(size=(n - 2, 3))
    elif fill == "coincident":  # padded lanes duplicating a real link exactly
        rec[2:], emi[2:], U[2:] = rec[0], emi[0], U[0]
    valid = np.arange(n) < 2
    return rec, emi, U, rho, valid


@pytest.mark.parametrize("fill", ["zeros", "garbage", "coincident"])
@pytest.mark.parametrize("k", [1, 3])
def test_padded_lanes_contribute_exactly_zero_float64(k, fill, rng, x64):
    q = 3
    rec, emi, U, rho, valid = _padded_batch(k, q, fill, rng)
    V_q = rng.uniform(size=(len(rec), q * q))
    out = area_link_kernel(*area_args(rec, emi, U, rho, q, "float64", valid=valid, V_q=V_q), k=k, q=q)
    ref = area_link_kernel(*area_args(rec[:2], emi[:2], U[:2], rho[:2], q, "float64", V_q=V_q[:2]), k=k, q=q)
    for o, r in zip(out, ref, strict=True):
        o = np.asarray(o)
        assert np.all(np.isfinite(o))
        assert np.all(o[2:] == 0.0)
        np.testing.assert_allclose(o[:2], np.asarray(r), rtol=PADDED_BATCH, atol=DENORMAL_FLOOR)
    K = np.asarray(transport_blocks(rec, emi, np.ones((len(rec), q * q)), np.ones(len(rec)), V_q, valid, k=k, q=q))
    assert np.all(np.isfinite(K)) and np.all(K[2:] == 0.0)
    light = np.where(valid[:, None], [[0.5, 0.5, 1.0]], rng.normal(size=(len(rec), 3)) if fill == "garbage" else 0.0)
    pt = point_link_kernel(
        rec,
        light,
        U[:, 0],
        rho,
        np.ones((len(rec), q * q)),
        np.ones((len(rec), T)),
        V_q,
        np.ones((len(rec), T)),
        valid,
        k=k,
        q=q,
    )
    for o in pt:
        o = np.asarray(o)
        assert np.all(np.isfinite(o)) and np.all(o[2:] == 0.0)


CONTACT = {
    # receiver PAR_REC (z = 0, normal +z) against emitters touching it
    "shared_edge_perpendicular": PERP_EMI,
    "shared_edge_coplanar": np.array([[1.0, 0, 0], [1, 0, 0], [0, 1, 0]]),
    "corner_touching": np.array([[1.0, 1, 0], [0, 1, 0], [0, 0, 1]]),  # in x = 1 ... touches the corner (1, 1, 0)
    "same_patch": PAR_REC,
    "facing_at_zero_distance": np.array([[0.0, 0, 0], [0, 1, 0], [1, 0, 0]]),  # same square, facing down
    "tilted_through_edge": np.array([[0.0, 0, 0], [0, 1, 0], [-0.3, 0, 1]]),
}


@pytest.mark.parametrize("dtype", ["float64", "float32"])
@pytest.mark.parametrize("case", sorted(CONTACT))
def test_adjacent_and_touching_patches_stay_finite(case, dtype, rng, x64):
    k, q = 3, 3
    emi = CONTACT[case][None]
    U = rng.normal(size=(1, k * k, 3))
    out = area_link_kernel(*area_args(PAR_REC[None], emi, U, np.full((1, 3), 0.5), q, dtype), k=k, q=q)
    for o in out:
        assert np.all(np.isfinite(np.asarray(o))), case
    K = transport_blocks(
        *(np.asarray(a, DT[dtype]) for a in (PAR_REC[None], emi, np.ones((1, q * q)), np.ones(1), np.ones((1, q * q)))),
        np.ones(1, bool),
        k=k,
        q=q,
    )
    assert np.all(np.isfinite(np.asarray(K))), case
    # a point light on the receiver's edge or corner
    for p in ([0.5, 0.0, 0.0], [0.0, 0.0, 0.0], [0.5, 0.5, 0.0]):
        pt = point_link_kernel(
            *(
                np.asarray(a, DT[dtype])
                for a in (
                    PAR_REC[None],
                    [p],
                    [[1.0] * 3],
                    [[0.5] * 3],
                    np.ones((1, q * q)),
                    np.ones((1, T)),
                    np.ones((1, q * q)),
                    np.ones((1, T)),
                )
            ),
            np.ones(1, bool),
            k=k,
            q=q,
        )
        for o in pt:
            assert np.all(np.isfinite(np.asarray(o))), (case, p)


def _loss(rec, emi, U, rho, valid, k, q):
    args = area_args(
        np.zeros(rec.shape), np.zeros(emi.shape), np.zeros(U.shape), np.zeros(rho.shape), q, "float64", valid=valid
    )
    dR, er, ee, P = area_link_kernel(rec, emi, U, rho, *args[4:], k=k, q=q)
    return jnp.sum(dR) + jnp.sum(er) + jnp.sum(ee) + jnp.sum(P)


@pytest.mark.parametrize("fill", ["zeros", "garbage"])
def test_grad_wrt_unshot_and_rho_through_padded_lanes_is_finite_and_zero_there_float64(fill, rng, x64):
    k, q = 3, 3
    rec, emi, U, rho, valid = _padded_batch(k, q, fill, rng)
    gU, grho = jax.grad(_loss, argnums=(2, 3))(rec, emi, U, rho, valid, k, q)
    for g in (gU, grho):
        g = np.asarray(g)
        assert np.all(np.isfinite(g))
        assert np.all(g[2:] == 0.0)
    assert np.any(np.asarray(gU)[:2] != 0.0)


def test_grad_wrt_geometry_with_zero_padding_and_contact_is_finite_float64(rng, x64):
    k, q = 3, 3
    rec, emi, U, rho, valid = _padded_batch(k, q, "zeros", rng)  # lane 1: perpendicular squares sharing an edge
    grec, gemi = jax.grad(_loss, argnums=(0, 1))(rec, emi, U, rho, valid, k, q)
    assert np.all(np.isfinite(np.asarray(grec))) and np.all(np.isfinite(np.asarray(gemi)))
    assert np.all(np.asarray(grec)[2:] == 0.0) and np.all(np.asarray(gemi)[2:] == 0.0)


def test_bucket_sizes():
    assert [bucket(n) for n in (0, 1, 16, 17, 100, 1024, 1025)] == [16, 16, 16, 32, 128, 1024, 2048]
    assert bucket(3, minimum=8) == 8


def test_fine_rule_is_the_emitter_children_rule():
    """The oracle's fine emitter rule: the q x q rule on each quarter (what an emitter split would use)."""
    st_f, w_f = fine_square(3)
    st, w = gauss_square(3)
    np.testing.assert_allclose(st_f[:9], 0.5 * st, atol=tol("float64", "quadrature"))
    np.testing.assert_allclose(w_f[:9], 0.25 * w, atol=tol("float64", "quadrature"))


# --------------------------------------------------------------------------- far-field variant


def _separated_pairs(rng, n, ratio_lo, ratio_hi):
    """Random facing parallelograms: receiver in z = 0 (normal +z), emitter tilted up to ~70 degrees from facing
    down, centres ratio * (diam_r + diam_e) apart with ratio log-uniform in [ratio_lo, ratio_hi]."""

    def para(scale):
        a, b = rng.uniform(0.3, 1.0, (2, n)) * scale
        ang, sk = rng.uniform(0, 2 * np.pi, n), rng.uniform(-0.4, 0.4, n)
        u = np.stack([a * np.cos(ang), a * np.sin(ang), 0 * a], 1)
        v = np.stack([b * np.cos(ang + np.pi / 2 + sk), b * np.sin(ang + np.pi / 2 + sk), 0 * b], 1)
        return u, v

    ur, vr = para(1.0)
    ue, ve = para(np.exp(rng.uniform(np.log(0.2), np.log(3), n)))
    axis = np.concatenate([rng.normal(size=(n, 2)), np.zeros((n, 1))], 1)
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    th = np.pi - rng.uniform(0, 1.2, n)
    c, s_ = np.cos(th)[:, None], np.sin(th)[:, None]
    rot = lambda w: w * c + np.cross(axis, w) * s_ + axis * np.sum(axis * w, 1, keepdims=True) * (1 - c)  # noqa: E731
    ue, ve = rot(ue), rot(ve)
    diam = lambda u, v: np.maximum(np.linalg.norm(u + v, axis=1), np.linalg.norm(u - v, axis=1))  # noqa: E731
    ratio = np.exp(rng.uniform(np.log(ratio_lo), np.log(ratio_hi), n))
    d = np.concatenate([0.5 * rng.normal(size=(n, 2)), np.ones((n, 1))], 1)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ce = d * (ratio * (diam(ur, vr) + diam(ue, ve)))[:, None]
    return np.stack([-(ur + vr) / 2, ur, vr], 1), np.stack([ce - (ue + ve) / 2, ue, ve], 1)


def test_far_field_criterion_separates_by_centre_distance_over_diameters():
    rec = np.array([PAR_REC, PAR_REC])
    emi = np.array([PAR_EMI, PAR_EMI])
    diam = np.sqrt(2.0)  # unit squares
    emi[0, 0, 2] = FAR_RATIO * 2 * diam * 0.99  # centres 0.99 x the threshold apart (same x, y)
    emi[1, 0, 2] = FAR_RATIO * 2 * diam * 1.01
    assert far_field(rec, emi).tolist() == [False, True]
    assert not far_field(PAR_REC[None], PERP_EMI[None])[0]  # touching: near


@pytest.mark.parametrize("k", sorted(BASES.values()))
def test_far_field_blocks_match_subtracted_beyond_the_criterion_float64(k, rng, x64):
    """Beyond FAR_RATIO the far-field (plain Gauss) blocks equal the singularity-subtracted ones to 1e-4
    (relative Frobenius norm per link, float64), the bound FAR_RATIO was chosen by."""
    q, n = 3, 4000
    rec, emi = _separated_pairs(rng, n, FAR_RATIO * 1.0001, 3 * FAR_RATIO)
    assert np.all(far_field(rec, emi))
    one, full, valid = np.ones((n, q * q)), np.ones(n), np.ones(n, bool)
    Kn = np.asarray(transport_blocks(rec, emi, one, full, one, valid, k=k, q=q))
    Kf = np.asarray(transport_blocks(rec, emi, one, full, one, valid, k=k, q=q, near=False))
    nrm = lambda a: np.linalg.norm(a.reshape(n, -1), axis=1)  # noqa: E731
    live = nrm(Kn) > 0
    assert live.mean() > 0.9
    assert np.max(nrm(Kf - Kn)[live] / nrm(Kn)[live]) < FAR_FIELD
    # the same links through area_link_kernel: received coefficients and incident power
    U = rng.normal(size=(n, k * k, 3))
    U[:, 0] = np.abs(U[:, 0]) + 3.0
    args = area_args(rec, emi, U, np.full((n, 3), 0.5), q, "float64")
    near = area_link_kernel(*args, k=k, q=q)
    far = area_link_kernel(*args, k=k, q=q, near=False)
    for i in (0, 3):  # dR, P_inc
        a, b = np.asarray(far[i]).reshape(n, -1), np.asarray(near[i]).reshape(n, -1)
        scale = np.linalg.norm(b, axis=1)
        ok = scale > 0
        assert np.max(np.linalg.norm(a - b, axis=1)[ok] / scale[ok]) < FAR_FIELD


@pytest.mark.parametrize("dtype", ["float64", "float32"])
@pytest.mark.parametrize("case", sorted(CONTACT))
def test_far_field_variant_stays_finite_and_zero_on_padding(case, dtype, rng, x64):
    """The far variant is only routed far links, but must not produce NaN/inf for contact either, and padded
    lanes give exactly zero."""
    k, q = 3, 3
    rec = np.stack([PAR_REC, PAR_REC, np.zeros((3, 3))])
    emi = np.stack([CONTACT[case], PAR_EMI, np.zeros((3, 3))])
    U = rng.normal(size=(3, k * k, 3))
    valid = np.array([True, True, False])
    out = area_link_kernel(*area_args(rec, emi, U, np.full((3, 3), 0.5), q, dtype, valid=valid), k=k, q=q, near=False)
    for o in out:
        o = np.asarray(o)
        assert np.all(np.isfinite(o)) and np.all(o[2:] == 0.0), case
    d = DT[dtype]
    K = np.asarray(
        transport_blocks(
            *(np.asarray(a, d) for a in (rec, emi, np.ones((3, q * q)), np.ones(3), np.ones((3, q * q)))),
            valid,
            k=k,
            q=q,
            near=False,
        )
    )
    assert np.all(np.isfinite(K)) and np.all(K[2:] == 0.0), case


def test_transposed_is_exact_float32(rng):
    """_transposed (identity product, row-major result) equals a.T bit for bit, float32."""
    a = (rng.normal(size=(37, 9)) * 10.0 ** rng.integers(-20, 20, size=(37, 9))).astype(np.float32)
    assert np.array_equal(np.asarray(_transposed(jnp.asarray(a))), a.T)


def _near_pairs(rng, L):
    """Near-field pairs (none far-field): floor receivers; a wall (half touching along an edge), a parallel
    patch facing down 0.3-2 sizes above, or a tilted patch nearby."""
    rec, emi = np.zeros((L, 3, 3)), np.zeros((L, 3, 3))
    for i in range(L):
        h = rng.choice([0.05, 0.2])
        rec[i] = [[0.0 if i % 6 == 0 else rng.uniform(0, 2 * h), rng.uniform(0, 1), 0], [h, 0, 0], [0, h, 0]]
        o = rec[i, 0] + [rng.uniform(-h, h), rng.uniform(-h, h), 0]
        if i % 3 == 0:
            emi[i] = [[0, o[1], rng.uniform(0, h)], [0, h, 0], [0, 0, h]]  # normal +x
        elif i % 3 == 1:
            emi[i] = [o + [0, 0, rng.uniform(0.3, 2) * h], [0, h, 0], [h, 0, 0]]  # normal -z
        else:
            a = rng.uniform(0.3, 1.2)
            emi[i] = [o + [0, 0, rng.uniform(0.5, 2) * h], [0, h, 0], [h * np.cos(a), 0, -h * np.sin(a)]]
    assert not np.any(far_field(rec, emi))
    return rec, emi


@pytest.mark.parametrize("dtype", ["float64", "float32"])
@pytest.mark.parametrize("k", sorted(BASES.values()))
def test_transport_blocks_match_area_link_transport_on_near_field_pairs(k, dtype, rng, x64):
    """rho K @ U (transport_blocks) = dR (area_link_kernel) on near-field pairs, with partial emitter masks
    and visibility; both finite; dtype as parametrised."""
    q, L = 3, 24
    rec, emi = _near_pairs(rng, L)
    U = rng.normal(size=(L, k * k, 3))
    rho = rng.uniform(0.2, 0.9, size=(L, 3))
    V_q = rng.uniform(0, 1, size=(L, q * q))
    args = list(area_args(rec, emi, U, rho, q, dtype, V_q=V_q))
    d = DT[dtype]
    args[5] = (rng.uniform(size=(L, q * q)) > 0.2).astype(d)  # m_emi
    args[7] = (np.arange(L) % 4 != 0).astype(d)  # emi_full: some emitters only partly emit
    dR, er, ee, P = area_link_kernel(*args, k=k, q=q)
    K = transport_blocks(args[0], args[1], args[5], args[7], args[9], args[11], k=k, q=q)
    for o in (dR, er, ee, P, K):
        assert np.all(np.isfinite(np.asarray(o)))
    ref = np.asarray(rho, d)[:, None, :] * np.einsum("lab,lbc->lac", np.asarray(K), np.asarray(U, d))
    scale = np.max(np.abs(ref))
    assert np.max(np.abs(np.asarray(dR) - ref)) <= (1e-5 if dtype == "float32" else 1e-12) * scale
