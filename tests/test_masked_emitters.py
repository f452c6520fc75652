"""Masked (non-parallelogram) supports: the exact singular term over the real support polygon, the support
projection and the power bookkeeping of triangles, against brute force and energy conservation.

All tests run in float64. Kernel blocks vs a brute-force collapsed Gauss rule of order 100 on the triangle
(converged to ~1e-13), the full square given as a support polygon vs the unmasked kernel, padding (values
and gradients), the nearest support point vs shapely, and closed boxes whose walls or emitter are
triangles: the emitter's shot is delivered within 0.1 % (escaped / emitted) for M1, M2, M3.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import shapely
import shapely.ops
from conftest import tol
from test_kernels import _near_pairs, area_args

import wavjax as wj
from wavjax.basis import legendre_2d
from wavjax.kernels import _nearest_poly_st, area_link_kernel, transport_blocks
from wavjax.quadrature import gauss_1d, gauss_square, mask_weights
from wavjax.scene import Scene, Surface
from wavjax.scenes import box_faces, cornell_box
from wavjax.supports import (
    UNIT_SQUARE_EDGES,
    SupportEdges,
    edge_bucket,
    fitted_weights,
    integrate_many,
    receive_rules,
    support_edges,
    support_projections,
)

ARITH = tol("float64", "arith")
EDGE_KERNEL = tol("float64", "edge_kernel")
EDGE_PADDING = tol("float64", "edge_padding")
FEW_ULPS = tol("float64", "few_ulps")
FITTED_WEIGHTS = tol("float64", "fitted_weights")
GEOMETRY = tol("float64", "geometry")
OWN_PROJECTION = tol("float64", "own_projection")
PUSH_PULL_POWER = tol("float64", "push_pull_power")
RECEIVE_RULE = tol("float64", "receive_rule")
MASKED_RECEIVER_BLOCK = tol("float64", "masked_receiver_block")
SHOT_DELIVERY = tol("float64", "shot_delivery")
SHOT_DELIVERY_SHADOWED = tol("float64", "shot_delivery_shadowed")
TRIANGLE_LAMBERT = tol("float64", "triangle_lambert")


TRI = shapely.Polygon([(0, 0), (1, 0), (0, 1)])


def _padded(edges, E):
    out, ok = np.zeros((E, 4)), np.zeros(E)
    out[: len(edges)], ok[: len(edges)] = edges, 1.0
    return out, ok


def _tri_rule(n):
    """Collapsed (Duffy) Gauss rule on the triangle (0,0), (1,0), (0,1) of the unit square: st f[n*n, 2], w."""
    x, w = gauss_1d(n)
    u, v = np.meshgrid(x, x, indexing="ij")
    wu, wv = np.meshgrid(w, w, indexing="ij")
    return np.stack([u.ravel(), (v * (1 - u)).ravel()], 1), (wu * wv * (1 - u)).ravel()


def _brute_blocks(rec, emi, V_q, k, q, n=100):
    """K[a, b] = int_r int_tri phi_a phi_b G V: the receiver's q x q Gauss rule (as the kernel), the emitter's
    triangle by a collapsed rule of order n (100: within 1e-13 of 200): f[L, n2, n2]."""
    st_q, w_q = gauss_square(q)
    st_e, w_e = _tri_rule(n)
    out = []
    for (ro, ru, rv), (eo, eu, ev), V in zip(rec, emi, V_q, strict=True):
        nr, ne = np.cross(ru, rv), np.cross(eu, ev)
        A_r, A_e = np.linalg.norm(nr), np.linalg.norm(ne)
        nr, ne = nr / A_r, ne / A_e
        x = ro + st_q[:, :1] * ru + st_q[:, 1:] * rv
        y = eo + st_e[:, :1] * eu + st_e[:, 1:] * ev
        d = y[None] - x[:, None]
        r2 = np.sum(d * d, -1)
        G = np.maximum(d @ nr, 0) * np.maximum(-(d @ ne), 0) / (np.pi * r2 * r2)
        phi_r = legendre_2d(k, st_q[:, 0], st_q[:, 1]) / np.sqrt(A_r)
        phi_e = legendre_2d(k, st_e[:, 0], st_e[:, 1]) / np.sqrt(A_e)
        out.append(np.einsum("i,ia,ij,j,jb->ab", w_q * A_r * V, phi_r, G, w_e * A_e, phi_e))
    return np.array(out)


# --------------------------------------------------------------------------- kernels


@pytest.mark.parametrize("k", [1, 2, 3])
def test_full_square_as_support_polygon_equals_unmasked_kernel_float64(k, rng, x64):
    """The unit square's edges (and the same padded to 8 edges) give the unmasked results to 1e-12, for
    emitters flagged full and (rectangles, where both nearest-point rules agree) flagged masked; float64."""
    q, L = 3, 24
    rec, emi = _near_pairs(rng, L)
    U = rng.normal(size=(L, k * k, 3))
    rho = rng.uniform(0.2, 0.9, size=(L, 3))
    args = list(area_args(rec, emi, U, rho, q, "float64", V_q=rng.uniform(0, 1, size=(L, q * q))))
    ref = area_link_kernel(*args, k=k, q=q)
    K_ref = np.asarray(transport_blocks(args[0], args[1], args[5], args[7], args[9], args[11], k=k, q=q))
    for E in (4, 8):
        e, ok = _padded(UNIT_SQUARE_EDGES, E)
        edges, edge_ok = np.broadcast_to(e, (L, E, 4)).copy(), np.broadcast_to(ok, (L, E)).copy()
        for full in (1.0, 0.0):
            a = list(args)
            a[7] = np.full(L, full)
            out = area_link_kernel(*a, edges, edge_ok, k=k, q=q)
            for o, r in zip(out, ref, strict=True):
                np.testing.assert_allclose(np.asarray(o), np.asarray(r), rtol=0, atol=EDGE_KERNEL * np.abs(r).max())
            K = np.asarray(transport_blocks(a[0], a[1], a[5], a[7], a[9], a[11], edges, edge_ok, k=k, q=q))
            np.testing.assert_allclose(K, K_ref, rtol=0, atol=EDGE_KERNEL * np.abs(K_ref).max())


def _triangle_links(rng, L, q):
    rec, emi = _near_pairs(rng, L)
    V_q = rng.uniform(0.3, 1, size=(L, q * q))
    e, ok = _padded(support_edges(TRI), 4)
    m = np.tile(mask_weights(TRI, (0, 1, 0, 1), q), (L, 1))
    return rec, emi, V_q, np.tile(e, (L, 1, 1)), np.tile(ok, (L, 1)), m


@pytest.mark.parametrize("k", [1, 3])
def test_triangle_support_constant_column_matches_brute_force_float64(k, rng, x64):
    """A triangle emitter's constant column K[:, a, 0] (all a power comes from) equals a brute-force
    order-100 integral over the triangle to 1e-10 (relative to the column); without the support polygon
    (masked quadrature alone) it is off by more than 1e-3 on some link; float64."""
    q, L = 3, 24
    rec, emi, V_q, edges, edge_ok, m = _triangle_links(rng, L, q)
    ref = _brute_blocks(rec, emi, V_q, k, q)
    zero, valid = np.zeros(L), np.ones(L, bool)
    K = np.asarray(transport_blocks(rec, emi, m, zero, V_q, valid, edges, edge_ok, k=k, q=q))
    K_masked = np.asarray(transport_blocks(rec, emi, m, zero, V_q, valid, k=k, q=q))
    scale = np.abs(ref[:, :, 0]).max(axis=1)
    corners = (
        emi[:, 0, None]
        + np.array([0.0, 1.0, 0.0])[:, None] * emi[:, 1, None]
        + np.array([0.0, 0.0, 1.0])[:, None] * emi[:, 2, None]
    )
    n_r = np.cross(rec[:, 1], rec[:, 2])
    front = np.all(np.einsum("lvc,lc->lv", corners - rec[:, 0, None], n_r) >= 0, axis=1)
    # Lambert's formula holds where the triangle lies wholly in front of the receiver's plane (else the
    # kernel keeps the quadrature, as for parallelograms)
    lit = (scale > 1e-6 * scale.max()) & front
    assert lit.sum() >= L // 2
    err = np.abs(K[:, :, 0] - ref[:, :, 0]).max(axis=1)
    err_masked = np.abs(K_masked[:, :, 0] - ref[:, :, 0]).max(axis=1)
    assert np.max(err[lit] / scale[lit]) <= TRIANGLE_LAMBERT, np.max(err[lit] / scale[lit])
    assert np.max(err_masked[lit] / scale[lit]) > 1e-3


def test_padded_edges_contribute_nothing_values_and_gradients_float64(rng, x64):
    """Padded edges holding garbage (validity 0) change neither the blocks nor their gradients with respect
    to the emitter; the gradient with respect to the padded edges themselves is exactly zero; float64."""
    q, L, k = 3, 8, 2
    rec, emi, V_q, edges, edge_ok, m = _triangle_links(rng, L, q)
    e8, ok8 = np.zeros((L, 8, 4)), np.zeros((L, 8))
    e8[:, :4], ok8[:, :4] = edges, edge_ok
    junk = e8.copy()
    junk[:, 3:] = rng.normal(size=(L, 5, 4)) * 3.0  # padded rows: garbage
    zero, valid = np.zeros(L), np.ones(L, bool)

    def total(emi_, e_):
        return jnp.sum(transport_blocks(rec, emi_, m, zero, V_q, valid, e_, ok8, k=k, q=q) ** 2)

    K_pad = transport_blocks(rec, emi, m, zero, V_q, valid, e8, ok8, k=k, q=q)
    K_junk = transport_blocks(rec, emi, m, zero, V_q, valid, junk, ok8, k=k, q=q)
    K_4 = transport_blocks(rec, emi, m, zero, V_q, valid, edges, edge_ok, k=k, q=q)
    assert np.array_equal(np.asarray(K_pad), np.asarray(K_junk))
    np.testing.assert_allclose(np.asarray(K_pad), np.asarray(K_4), rtol=0, atol=EDGE_PADDING * np.abs(K_4).max())
    g_pad = jax.grad(total, argnums=(0, 1))(jnp.asarray(emi), jnp.asarray(e8))
    g_junk = jax.grad(total, argnums=(0, 1))(jnp.asarray(emi), jnp.asarray(junk))
    for g in g_pad + g_junk:
        assert np.all(np.isfinite(np.asarray(g)))
    assert np.array_equal(np.asarray(g_pad[0]), np.asarray(g_junk[0]))
    assert np.all(np.asarray(g_junk[1])[:, 3:] == 0.0)


def test_nearest_support_point_lies_on_the_support_and_is_nearest_float64(rng, x64):
    """For points whose nearest point of the parallelogram is outside the triangle (beyond its hypotenuse),
    the singular term's point is the triangle's nearest point (shapely), not the parallelogram's; float64."""
    P = 64
    st = rng.uniform(0.55, 1.3, size=(P, 2))  # beyond the hypotenuse s + t = 1, some outside the square
    h = rng.uniform(0.05, 0.5, size=P)
    eo = tuple(jnp.zeros(1) for _ in range(3))
    eu = (jnp.ones(1), jnp.zeros(1), jnp.zeros(1))
    ev = (jnp.zeros(1), jnp.ones(1), jnp.zeros(1))
    x = (jnp.asarray(st[:, :1]), jnp.asarray(st[:, 1:]), jnp.asarray(h[:, None]))
    e, ok = _padded(support_edges(TRI), 8)
    edges = [tuple(jnp.asarray(e[j, c : c + 1]) for c in range(4)) for j in range(8)]
    e_ok = [jnp.asarray(ok[j : j + 1] > 0) for j in range(8)]
    s, t = _nearest_poly_st(x, eo, eu, ev, edges, e_ok)
    got = np.concatenate([np.asarray(s), np.asarray(t)], axis=1)
    want = np.array([shapely.ops.nearest_points(TRI, shapely.Point(p))[0].coords[0] for p in st])
    np.testing.assert_allclose(got, want, atol=GEOMETRY)
    inside = rng.uniform(0.05, 0.45, size=(P, 2))  # inside the triangle: the projection itself
    x = (jnp.asarray(inside[:, :1]), jnp.asarray(inside[:, 1:]), jnp.asarray(h[:, None]))
    s, t = _nearest_poly_st(x, eo, eu, ev, edges, e_ok)
    np.testing.assert_allclose(np.concatenate([np.asarray(s), np.asarray(t)], 1), inside, atol=OWN_PROJECTION)


def test_support_edges_of_holes_and_multipolygons_give_exact_areas():
    """Edges of every ring (holes clockwise, all parts): the shoelace sum over them is the support's area."""
    ring = shapely.Polygon([(0, 0), (1, 0), (1, 1), (0, 1)], [[(0.3, 0.3), (0.6, 0.3), (0.6, 0.6), (0.3, 0.6)]])
    multi = shapely.MultiPolygon([TRI, shapely.box(0.7, 0.7, 0.9, 0.95)])
    for geom in (TRI, ring, multi, shapely.Polygon([(0, 0), (0, 1), (1, 0)])):  # the last one clockwise
        e = support_edges(geom)
        area = 0.5 * np.sum(e[:, 0] * e[:, 3] - e[:, 2] * e[:, 1])
        assert area == pytest.approx(geom.area, abs=FEW_ULPS)
    with pytest.raises(ValueError, match="support_edges"):
        support_edges(shapely.LineString([(0, 0), (1, 1)]))


def test_fitted_weights_integrate_tensor_polynomials_exactly_float64():
    """Moment-fitted node weights integrate every L_a (a < q*q) exactly over a triangle and over a piece of
    it in a quarter box (where cell fractions do not even integrate 1 exactly for q = 3); 1 on the full
    square; float64."""
    from wavjax.discontinuity.pushpull import integrate_over

    for q in (2, 3):
        st, w = gauss_square(q)
        m = fitted_weights(TRI, q)
        exact = integrate_over(TRI, lambda p, q=q: legendre_2d(q, p[:, 0], p[:, 1]), q + 1)
        np.testing.assert_allclose((w * m) @ legendre_2d(q, st[:, 0], st[:, 1]), exact, atol=FITTED_WEIGHTS)
        np.testing.assert_allclose(fitted_weights(shapely.box(0, 0, 1, 1), q), 1.0, atol=FITTED_WEIGHTS)
    q = 3
    st, w = gauss_square(q)
    assert abs(np.sum(w * mask_weights(TRI, (0, 1, 0, 1), q)) - 0.5) < ARITH  # fractions: the constant only
    box = (0.5, 1.0, 0.0, 0.5)
    piece = shapely.intersection(TRI, shapely.box(0.5, 0.0, 1.0, 0.5))
    m = fitted_weights(TRI, q, box)
    assert np.sum(w * m) == pytest.approx(piece.area / 0.25, abs=FITTED_WEIGHTS)


# --------------------------------------------------------------------------- hierarchy


@pytest.mark.parametrize("k", [1, 2, 3])
def test_pull_over_a_masked_support_preserves_power_float64(k, rng):
    """Received coefficients anywhere in a refined triangle's tree: after push-pull, the root's function has
    the power of the leaves (over the real support) to 1e-12; float64."""
    from wavjax.hierarchy import Hierarchy

    tri = Surface(vertices=[[0, 0, 0], [1, 0, 0], [0, 1, 0]], reflectance=(0.5,) * 3, emission=(1,) * 3, name="t")
    h = Hierarchy(Scene([tri]), k, 3)
    for node in [h.roots[0], *h.split_regular(h.roots[0])]:
        if not h.empty[node]:
            h.split_regular(node)
    R = np.zeros((h.size, k * k, 3))
    R[: h.size] = rng.normal(size=(h.size, k * k, 3))
    dB = h.push_pull(R, h.roots[[0]])
    leaves = h.leaves()
    P_leaves = h.power(leaves, dB).sum(axis=0)
    P_root = h.power(h.roots[[0]], dB)[0]
    scale = np.abs(h.power(leaves, dB)).sum(axis=0)  # the leaves' powers partly cancel (random signs)
    np.testing.assert_allclose(P_root, P_leaves, rtol=0, atol=PUSH_PULL_POWER * scale.max())


def test_support_edges_cache_gathers_padded_per_node_arrays():
    """Per-node edges gathered in one array: counts, padding, full flags, projections, receive rules."""
    from wavjax.hierarchy import Hierarchy

    tri = Surface(vertices=[[0, 0, 0], [1, 0, 0], [0, 1, 0]], reflectance=(0.5,) * 3, emission=(1,) * 3, name="t")
    sq = Surface(vertices=[[0, 0, 1], [0, 1, 1], [1, 1, 1], [1, 0, 1]], reflectance=(0.5,) * 3, name="s")
    h = Hierarchy(Scene([tri, sq]), 3, 3)
    kids = h.split_regular(h.roots[0])
    cache = SupportEdges(h)
    idx = np.concatenate([h.roots, kids])
    edges, ok = cache.gather(idx)
    counts = [3, 4] + [len(support_edges(h.support[c])) for c in kids]
    E = edge_bucket(max(counts))
    assert edges.shape == (len(idx), E, 4) and ok.shape == (len(idx), E)
    assert ok.sum(axis=1).tolist() == counts
    assert np.all(edges[ok == 0] == 0)
    assert cache.is_full(idx).tolist() == [h.support[i] is None for i in idx]
    np.testing.assert_array_equal(cache.projection(h.roots[[1]])[0], np.eye(9))
    st, w = gauss_square(3)
    W_q = (w[:, None] * legendre_2d(3, st[:, 0], st[:, 1])).T
    np.testing.assert_array_equal(cache.receive_rule(h.roots[[1]])[0], W_q)
    np.testing.assert_array_equal(cache.receive_rule(idx[:1])[0], receive_rules([h.support[int(idx[0])]], 3, 3)[0])


# --------------------------------------------------------------------------- masked receivers' projection

_RULE_SUPPORTS = [
    shapely.Polygon([(0, 0), (1, 0), (1, 1)]),  # a split quad's triangle on its square
    shapely.Polygon([(0, 0), (1, 0), (1, 1), (0, 0.6)]),  # a cut cell
    shapely.box(0, 0, 1, 1).difference(shapely.box(0.3, 0.3, 0.6, 0.7)),  # a footprint's hole
    None,  # the full square
]


def _gram(S, k):
    L = lambda p, g: legendre_2d(k, p[:, 0], p[:, 1])  # noqa: E731
    return integrate_many([S], lambda p, g: L(p, g)[:, :, None] * L(p, g)[:, None, :], 2 * k)[0]


@pytest.mark.parametrize("basis", ["M1", "M2", "M3"])
def test_receive_rules_project_the_node_spaces_polynomials_exactly_float64(basis, rng):
    """receive_rules (values at the q x q Gauss nodes -> projection over the real support) equals the exact
    projection P int_S L_a f of every tensor polynomial f of degree < q per axis, on a triangle, a cut cell, a
    holed square and the full square (relative to the largest coefficient, RECEIVE_RULE); float64. The node
    weights alone (w_i m_i L_a(x_i) f_i) are off by 1e-2 or more at M3 on the triangle."""
    cfg = wj.SolverConfig(basis=basis)
    k, q = cfg.k, cfg.q
    st, w = gauss_square(q)
    R = receive_rules(_RULE_SUPPORTS, k, q)
    P = support_projections(_RULE_SUPPORTS, k)
    assert R.shape == (len(_RULE_SUPPORTS), k * k, q * q)
    np.testing.assert_allclose(R[-1], (w[:, None] * legendre_2d(k, st[:, 0], st[:, 1])).T, rtol=0, atol=FEW_ULPS)
    worst_old = 0.0
    for _ in range(4):
        c = rng.normal(size=q * q)
        f = lambda p, c=c: legendre_2d(q, p[:, 0], p[:, 1]) @ c  # noqa: E731
        for j, S in enumerate(_RULE_SUPPORTS):
            SS = shapely.box(0, 0, 1, 1) if S is None else S
            y = integrate_many([SS], lambda p, g, f=f: legendre_2d(k, p[:, 0], p[:, 1]) * f(p)[:, None], k + q)[0]
            exact = P[j] @ y
            scale = np.abs(exact).max()
            np.testing.assert_allclose(R[j] @ f(st), exact, rtol=0, atol=RECEIVE_RULE * scale)
            if j == 0:
                m = fitted_weights(S, q)
                old = P[j] @ ((w[:, None] * legendre_2d(k, st[:, 0], st[:, 1])).T @ (m * f(st)))
                worst_old = max(worst_old, np.abs(old - exact).max() / scale)
    if basis == "M3":
        assert worst_old > 1e-2, worst_old  # what the rule replaces was not exact
    if basis == "M1":  # the constant's rule is the fitted weights' (at M1 the two rules agree)
        for j, S in enumerate(_RULE_SUPPORTS[:3]):
            np.testing.assert_allclose(R[j, 0], P[j, 0, 0] * w * fitted_weights(S, q), rtol=RECEIVE_RULE)


@pytest.mark.parametrize("basis", ["M1", "M2", "M3"])
def test_triangle_receivers_block_matches_the_exact_projection_over_the_triangle_float64(basis):
    """transport_blocks onto a receiver whose support is a triangle (its node's receive_rule) against the exact
    projection over the triangle of the irradiance of each emitter basis function (collapsed Gauss of order 16
    on the triangle, 24 x 24 Gauss on the emitter): relative L2 error over the triangle <= MASKED_RECEIVER_BLOCK
    for a 0.4 m emitter 1.5 m above the 1 m receiver (measured 4e-3 M1, 3e-3 M2, 6e-3 M3; the fitted-weights rule:
    6.7e-2 at M3) and 1/10 of that at 3 m; float64."""
    cfg = wj.SolverConfig(basis=basis)
    k, q = cfg.k, cfg.q
    S = _RULE_SUPPORTS[0]
    rec = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]])
    ro, ru, rv = rec
    A_r = 1.0
    Gm = _gram(S, k)
    P = support_projections([S], k)[0]
    R = receive_rules([S], k, q)
    for height, bound in ((1.5, MASKED_RECEIVER_BLOCK), (3.0, MASKED_RECEIVER_BLOCK / 10)):
        emi = np.array([[0.3, 0.6, height], [0.4, 0, 0], [0, -0.4, 0.0]])  # facing down
        eo, eu, ev = emi
        ne = np.cross(eu, ev)
        A_e = np.linalg.norm(ne)
        ne = ne / A_e
        st_e, w_e = gauss_square(24)
        y_e = eo + st_e[:, :1] * eu + st_e[:, 1:] * ev
        phi_e = legendre_2d(k, st_e[:, 0], st_e[:, 1]) / np.sqrt(A_e)

        def moments(p, g, y_e=y_e, ne=ne, A_e=A_e, phi_e=phi_e, w_e=w_e):
            x = ro + p[:, :1] * ru + p[:, 1:] * rv
            d = y_e[None] - x[:, None]
            r2 = np.sum(d * d, -1)
            G = np.maximum(d[..., 2], 0) * np.maximum(-(d @ ne), 0) / (np.pi * r2 * r2)
            h = G @ (w_e[:, None] * A_e * phi_e)  # int_e G phi_b at x: f[N, n2]
            return legendre_2d(k, p[:, 0], p[:, 1])[:, :, None] * h[:, None, :]

        K_ref = np.sqrt(A_r) * P @ integrate_many([S], moments, 16)[0]
        one = jnp.ones(1)
        K = transport_blocks(
            jnp.asarray(rec[None]),
            jnp.asarray(emi[None]),
            jnp.ones((1, q * q)),
            one,
            jnp.ones((1, q * q)),
            jnp.ones(1, bool),
            rec_proj=jnp.asarray(R),
            k=k,
            q=q,
        )
        E = np.asarray(K)[0] - K_ref
        err = np.sqrt(np.trace(E.T @ Gm @ E) / np.trace(K_ref.T @ Gm @ K_ref))
        assert err <= bound, (height, err)


# --------------------------------------------------------------------------- closed boxes


def _split(surf: Surface, emission=None) -> list[Surface]:
    v = surf.vertices
    E = surf.emission if emission is None else emission
    return [
        Surface(vertices=v[[0, 1, 2]], reflectance=surf.reflectance, emission=E, name=f"{surf.name}_a"),
        Surface(vertices=v[[0, 2, 3]], reflectance=surf.reflectance, emission=surf.emission, name=f"{surf.name}_b"),
    ]


def _box(triangle_walls: bool) -> Scene:
    """A closed 1 m box, rho 0.5, the ceiling split into two triangles of which one emits; the other walls
    triangles too (triangle_walls) or quads."""
    faces = box_faces((0, 0, 0), (1, 1, 1), inward=True, prefix="", reflectance=(0.5,) * 3)
    out = []
    for f in faces:
        if f.name == "top":
            out += _split(f, emission=(1.0, 1.0, 1.0))
        else:
            out += _split(f) if triangle_walls else [f]
    return Scene(out, name="box")


@pytest.mark.slow  # six solves, 20-35 s each on a shared 2-core machine (mostly compiling)
@pytest.mark.parametrize("triangle_walls", [False, True])
@pytest.mark.parametrize("basis", ["M1", "M2", "M3"])
def test_closed_box_delivers_the_triangle_emitters_shot_float64(basis, triangle_walls):
    """A triangle emitter's shot in a closed box (walls quads or triangles) is delivered to within 0.1 %
    (escaped / emitted) at the default eps; emitted = absorbed + unshot + escaped to the balance tolerance;
    float64."""
    cfg = wj.SolverConfig(basis=basis, dtype="float64", visibility="none", min_area=4e-3, max_shots=1)
    st = wj.solve(_box(triangle_walls), cfg).stats
    emitted = np.array(st["emitted_power"])
    escaped, absorbed, unshot = (np.array(st[key]) for key in ("escaped_power", "absorbed_power", "unshot_power"))
    assert np.all(np.abs(escaped) <= SHOT_DELIVERY * emitted), escaped / emitted
    np.testing.assert_allclose(absorbed + unshot, emitted, rtol=SHOT_DELIVERY)
    np.testing.assert_allclose(absorbed + unshot + escaped, emitted, rtol=tol("float64", "balance"))


def _triangle_box(emitter: str) -> Scene:
    """A closed 1 m box, rho 0.5, every face split along a diagonal into triangles ``<face>_a``, ``<face>_b``,
    of which the one named ``emitter`` emits."""
    faces = box_faces((0, 0, 0), (1, 1, 1), inward=True, prefix="", reflectance=(0.5,) * 3)
    out = []
    for f in faces:
        for tag, idx in (("a", [0, 1, 2]), ("b", [0, 2, 3])):
            E = (1.0,) * 3 if f"{f.name}_{tag}" == emitter else (0.0,) * 3
            out.append(Surface(vertices=f.vertices[idx], reflectance=f.reflectance, emission=E, name=f"{f.name}_{tag}"))
    return Scene(out, name="box")


@pytest.mark.slow  # six solves, 20-35 s each on a shared 2-core machine (mostly compiling)
@pytest.mark.parametrize("emitter", ["bottom_b", "west_a"])
@pytest.mark.parametrize("basis", ["M1", "M2", "M3"])
def test_closed_box_of_triangles_delivers_a_floor_or_wall_triangles_shot_float64(basis, emitter):
    """Triangles whose minimal enclosing parallelograms could reach past a wall they meet (a sheared one
    lost 5.5 % of these shots, M1) live on their face's square: the shot is delivered within 0.1 %
    (escaped / emitted) at the default eps; float64."""
    cfg = wj.SolverConfig(basis=basis, dtype="float64", visibility="none", min_area=4e-3, max_shots=1)
    st = wj.solve(_triangle_box(emitter), cfg).stats
    emitted, escaped = np.array(st["emitted_power"]), np.array(st["escaped_power"])
    assert np.all(np.abs(escaped) <= SHOT_DELIVERY * emitted), escaped / emitted


def _received_by_face(sol) -> dict[str, np.ndarray]:
    """Power received (W, RGB) per face of a Cornell box solution, a face's triangles ``x_a``, ``x_b`` summed."""
    h, out = sol.hierarchy, {}
    for j, s in enumerate(sol.scene.surfaces):
        if s.is_emitter:
            continue
        nodes = np.concatenate(h.descendants_by_level(h.roots[[j]]))
        leaves = nodes[h.n_children[nodes] == 0]
        face = s.name[:-2] if s.name.endswith(("_a", "_b")) else s.name
        rho = np.where(s.reflectance > 0, s.reflectance, 1.0)
        out[face] = out.get(face, 0.0) + h.power(leaves, h.B).sum(axis=0) / rho
    return out


@pytest.mark.slow  # two Cornell box solves with ray visibility, 30-80 s each on a shared 2-core machine
def test_cornell_box_of_triangles_matches_the_quad_built_box_float64():
    """The light's shots in the Cornell box split into triangles and in the one built from its quads: every
    face receives the same power within the oracle's tolerance (eps times the emitted power), and both
    deliver all of it within 0.3 % (ray visibility, blocks casting shadows); float64."""
    eps = 0.03
    cfg = wj.SolverConfig(basis="M1", dtype="float64", eps=eps, min_area=4e-3)
    tri = wj.solve(cornell_box(True), cfg.replace(max_shots=2))  # light_a, then light_b
    quad = wj.solve(cornell_box(False), cfg.replace(max_shots=1))
    assert [h["shooter"] for h in tri.history] == ["light_a", "light_b"]
    emitted = np.array(quad.stats["emitted_power"])
    np.testing.assert_allclose(tri.stats["emitted_power"], emitted, rtol=ARITH)
    P_tri, P_quad = _received_by_face(tri), _received_by_face(quad)
    assert set(P_tri) == set(P_quad)
    diff = np.array([P_tri[f] - P_quad[f] for f in P_quad])
    assert np.all(np.abs(diff) <= eps * emitted), (np.abs(diff) / emitted).max()
    for sol in (tri, quad):
        assert np.all(np.abs(sol.stats["escaped_power"]) <= SHOT_DELIVERY_SHADOWED * emitted), sol.stats[
            "escaped_power"
        ]


def test_cornell_box_generator_is_closed_and_oriented():
    """Both variants: the same total area and emitted power; the light faces down, every room face into the
    room and every block face out of its block."""
    tri, quad = cornell_box(True), cornell_box(False)
    area = lambda sc: sum(s.area for s in sc.surfaces)  # noqa: E731
    assert area(tri) == pytest.approx(area(quad), rel=GEOMETRY)
    assert len(tri.surfaces) == 40 and len(quad.surfaces) == 21
    light = [s for s in tri.surfaces if s.is_emitter]
    assert [s.name for s in light] == ["light_a", "light_b"]
    assert all(np.allclose(s.normal, [0, -1, 0]) for s in light)
    centre = np.array([0.278, 0.2744, 0.2796])
    for s in tri.surfaces:
        c = s.vertices.mean(axis=0)
        if s.name.startswith(("short", "tall")):
            continue
        assert (centre - c) @ s.normal > 0, s.name
    with pytest.raises(ValueError, match="scale"):
        cornell_box(scale=-1.0)


def test_visibility_points_of_masked_nodes_lie_inside_their_support_and_match_the_per_node_rule_float64():
    """``Solver._inside_st`` (vectorised over nodes, kept by node) gives every masked node's visibility
    sample positions exactly as the per-node rule it replaced: points inside the real support kept, points
    outside moved to the nearest point of the support shrunk by 1e-4 of its size; float64, to 1e-15 (the
    same GEOS calls)."""
    from wavjax.solver import Solver

    s = Solver(_triangle_box("bottom_b"), wj.SolverConfig(basis="M2", dtype="float64", visibility="none"))
    h = s.h
    roots = h.roots.copy()
    h.split_regular_many(roots)
    h.split_regular_many(np.setdiff1d(np.arange(h.size), roots)[::3])
    masked = np.array([i for i in range(h.size) if h.support[i] is not None and not h.support[i].is_empty])
    assert len(masked) > 20
    st = np.concatenate([s.st_q, 0.5 + (s.st_t - 0.5) * (1.0 - 2e-4)])

    def per_node(i):
        sup = h.support[i]
        out = st.copy()
        outside = ~shapely.intersects_xy(sup, st[:, 0], st[:, 1])
        if outside.any():
            inner = shapely.buffer(sup, -1e-4 * np.sqrt(max(sup.area, 1e-300)))
            target = inner if not inner.is_empty else sup
            out[outside] = shapely.get_coordinates(shapely.shortest_line(target, shapely.points(st[outside])))[0::2]
        return out

    empty = [i for i in range(h.size) if h.support[i] is not None and h.support[i].is_empty]
    assert len(empty)  # children wholly outside their triangle: their positions stay as they are
    np.testing.assert_array_equal(s._inside_st(np.array(empty), st), np.broadcast_to(st, (len(empty),) + st.shape))
    first = masked[::2][::-1]  # out of order, then everything with repeats (half already made)
    got_first = s._inside_st(first, st)
    got = s._inside_st(np.concatenate([masked, masked[:5]]), st)
    want = np.stack([per_node(int(i)) for i in masked])
    np.testing.assert_allclose(got[: len(masked)], want, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(got[len(masked) :], want[:5])
    np.testing.assert_array_equal(got_first, np.stack([per_node(int(i)) for i in first]))
    moved = np.any(want != st[None], axis=2)
    assert moved.any() and (~moved).any()  # both kinds of point occur
    for i, pts in zip(masked, want, strict=True):
        assert np.all(shapely.intersects_xy(h.support[i], pts[:, 0], pts[:, 1]))
