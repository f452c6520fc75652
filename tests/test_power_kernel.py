"""The power kernels (wavjax.power_kernel) against energy's numpy reference, float64 throughout."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from wavjax import energy, power_kernel, sharding
from wavjax.quadrature import fine_square, gauss_square

REL = 1e-12  # kernel vs the numpy reference, relative to each link's largest channel (float64)


def _links(rng, L: int):
    """L random facing parallelogram pairs (emitter near z = 0 facing up, receiver near z = 1 facing down),
    a quarter of them touching (receiver a wall standing on the emitter's edge), an eighth of the receivers
    tilted partly behind the emitter's plane, sizes either way round (both integration sides)."""
    e_o = np.c_[rng.uniform(-1, 1, (L, 2)), rng.uniform(-0.1, 0.1, L)]
    e_u = np.c_[rng.uniform(0.3, 1.5, L), rng.uniform(-0.2, 0.2, L), np.zeros(L)]  # u x v points up
    e_v = np.c_[rng.uniform(-0.2, 0.2, L), rng.uniform(0.3, 1.5, L), np.zeros(L)]
    r_o = e_o + np.c_[rng.uniform(-0.5, 0.5, (L, 2)), rng.uniform(0.3, 1.2, L)]
    r_v = np.c_[rng.uniform(0.05, 2.0, L), rng.uniform(-0.02, 0.02, L), rng.uniform(-0.05, 0.05, L)]
    r_u = np.c_[rng.uniform(-0.02, 0.02, L), rng.uniform(0.05, 2.0, L), np.zeros(L)]
    touch = np.arange(L) % 4 == 1  # a wall on the emitter's v edge, leaning over it: shares that edge
    r_o[touch] = e_o[touch]
    r_u[touch] = e_v[touch]
    r_v[touch] = np.c_[rng.uniform(0.05, 0.3, touch.sum()), np.zeros(touch.sum()), rng.uniform(0.3, 1.0, touch.sum())]
    behind = np.arange(L) % 8 == 3  # dips below the emitter's plane
    r_o[behind, 2] = e_o[behind, 2] + 0.2
    r_v[behind] = np.c_[rng.uniform(0.5, 1.0, behind.sum()), np.zeros(behind.sum()), -np.ones(behind.sum())]
    r = np.stack([r_o, r_u, r_v], axis=1)
    # facing each other: receiver normal u x v points down for the non-touching ones
    flip = np.einsum("lc,lc->l", np.cross(r[:, 1], r[:, 2]), e_o - r_o + np.c_[e_u + e_v] / 2) < 0
    r[flip, 1], r[flip, 2] = r[flip, 2].copy(), r[flip, 1].copy()
    return r, np.stack([e_o, e_u, e_v], axis=1), touch, behind


def _close(a, b):
    assert np.array_equal(np.isnan(a), np.isnan(b))
    a, b = np.nan_to_num(a), np.nan_to_num(b)
    scale = np.maximum(np.abs(a).max(axis=1, keepdims=True), 1e-300)
    return float(np.max(np.abs(a - b) / scale))


@pytest.mark.parametrize("rule", ["fine", "gauss"])
@pytest.mark.parametrize("kids", [False, True])
def test_kernel_matches_numpy_float64(rule, kids):
    """Random links, touching ones, masked emitters, children's U, receivers behind the plane (NaN): float64."""
    rng = np.random.default_rng(1)
    L, k = 300, 3
    r, e, touch, behind = _links(rng, L)
    st, w = fine_square(3) if rule == "fine" else gauss_square(3)
    U = rng.uniform(0.0, 1.0, (L, k * k, 3))
    U_kids = rng.uniform(0.0, 1.0, (L, 4, k * k, 3)) if kids else None
    m = np.ones((L, len(st)))
    m[::3] = rng.uniform(0.0, 1.0, (len(m[::3]), len(st)))  # a third of the emitters masked
    ref = energy._area_link_power_numpy(r, e, U, m, k, st, w, U_kids)
    got = energy.area_link_power(r, e, U, m, k, st, w, U_kids)
    assert np.isnan(ref[behind]).all() and np.isfinite(ref[touch]).all()  # the cases are there
    big = np.linalg.norm(np.cross(e[:, 1], e[:, 2]), axis=1) > np.linalg.norm(np.cross(r[:, 1], r[:, 2]), axis=1)
    assert 0 < (big & np.all(m >= 1, axis=1)).sum() < L  # both integration sides are exercised
    assert _close(ref, got) <= REL


def test_padding_and_blocks_float64(monkeypatch):
    """A batch over several blocks equals the reference; a link's power does not depend on the batch it is in,
    and padded lanes, whatever they hold, come out exactly zero (float64)."""
    rng = np.random.default_rng(2)
    L, k = 300, 2
    r, e, _, _ = _links(rng, L)
    st, w = fine_square(2)
    U = rng.uniform(0.0, 1.0, (L, k * k, 3))
    m = np.ones((L, len(st)))
    ref = energy._area_link_power_numpy(r, e, U, m, k, st, w)
    monkeypatch.setattr(sharding, "BLOCK", 128)
    assert power_kernel.rows(L) == 384 and power_kernel.rows(5) == 128  # three blocks; one small batch
    many = energy.area_link_power(r, e, U, m, k, st, w)
    assert _close(ref, many) <= REL
    few = energy.area_link_power(r[:5], e[:5], U[:5], m[:5], k, st, w)  # a block with 5 real rows
    assert _close(many[:5], few) <= REL
    # the kernel itself: rows past the valid ones hold other links' data and still contribute nothing
    static = dict(k=k, st=tuple(map(tuple, st.tolist())), w=tuple(w.tolist()))
    valid = np.arange(128) < 100
    with jax.enable_x64(True):
        P, front = power_kernel._emitter_side(r[:128], e[:128], U[:128], m[:128], valid, **static)
        Pr = power_kernel._receiver_side(r[:128], e[:128], U[:128], valid, **static)
    P, front, Pr = np.asarray(P), np.asarray(front), np.asarray(Pr)
    assert P.dtype == np.float64 and np.all(P[100:] == 0.0) and not front[100:].any() and np.all(Pr[100:] == 0.0)


def test_float64_without_process_x64():
    """With JAX's 64-bit mode off (a float32 process) the powers are still computed in float64."""
    rng = np.random.default_rng(3)
    L, k = 40, 3
    r, e, _, _ = _links(rng, L)
    st, w = fine_square(3)
    U = rng.uniform(0.0, 1.0, (L, k * k, 3))
    m = np.ones((L, len(st)))
    ref = energy._area_link_power_numpy(r, e, U, m, k, st, w)
    with jax.enable_x64(False):
        got = energy.area_link_power(r, e, U, m, k, st, w)
    assert got.dtype == np.float64 and _close(ref, got) <= REL


def test_empty_batch():
    st, w = fine_square(2)
    assert energy.area_link_power(np.zeros((0, 3, 3)), np.zeros((0, 3, 3)), np.zeros((0, 1, 3)), np.zeros((0, 16)),
                                  1, st, w).shape == (0, 3)  # fmt: skip


def test_any_channel_count_float64():
    """U with n2 channels (the identity: each basis function's power, as exact_power.power_rows asks) equals
    the reference channel by channel (float64)."""
    rng = np.random.default_rng(4)
    L, k = 50, 3
    r, e, _, _ = _links(rng, L)
    st, w = fine_square(3)
    U = np.broadcast_to(np.eye(k * k), (L, k * k, k * k))
    m = np.ones((L, len(st)))
    ref = energy._area_link_power_numpy(r, e, U, m, k, st, w)
    got = energy.area_link_power(r, e, U, m, k, st, w)
    assert got.shape == (L, k * k) and _close(ref, got) <= REL


def test_leaves_under_matches_the_tree_walk():
    """refine.leaves_under: per node, the non-empty leaves of descendants_by_level in the same order (int64)."""
    from wavjax import refine
    from wavjax.hierarchy import Hierarchy
    from wavjax.scene import Scene, Surface

    quad = Surface([[0, 0, 0], [2, 0, 0], [2, 2, 0], [0, 2, 0]], emission=(1.0, 2.0, 3.0), name="quad")
    tri = Surface([[0, 0, 1], [0, 2, 1], [2, 0, 1]], reflectance=(0.5,) * 3, name="tri")  # masked: empty kids
    h = Hierarchy(Scene([quad, tri]), 2, q=3)
    for root in h.roots:  # uneven depths: two levels under the first child, three under a grandchild
        kids = h.split_regular(int(root))
        grand = h.split_regular(int(kids[0]))
        h.split_regular(int(grand[-1]))
    assert h.empty[: h.size].any()
    nodes = np.array([h.roots[0], h.roots[1], h.roots[0], h.first_child[h.roots[1]], h.size - 1], np.int64)
    count, leaves = refine.leaves_under(h, nodes)
    walk = []
    for n in nodes:
        under = np.concatenate(h.descendants_by_level(np.array([n])))
        walk.append(under[(h.n_children[under] == 0) & ~h.empty[under]])
    np.testing.assert_array_equal(count, [len(w) for w in walk])
    np.testing.assert_array_equal(leaves, np.concatenate(walk))


def test_atan_unit_within_an_ulp_float64(x64):
    """float64: ``power_kernel.atan_unit`` (Cephes' rational arctan, ``angle``'s arctan in every Lambert row)
    against numpy's arctan on [-1, 1] (random, a fine grid, the branch point 0.66 and the ends, subnormals): within
    1 ulp (measured: 1 ulp, 88 % bit for bit)."""
    import jax.numpy as jnp

    rng = np.random.default_rng(7)
    r = np.concatenate([rng.uniform(-1, 1, 200_000), np.linspace(-1, 1, 20_001),
                        [0.0, 1.0, -1.0, 0.66, np.nextafter(0.66, 1), -0.66, 1e-300, 5e-324, 1e-10]])  # fmt: skip
    got = np.asarray(jax.jit(power_kernel.atan_unit)(jnp.asarray(r)))
    ref = np.arctan(r)
    assert got.dtype == np.float64
    assert np.all(np.abs(got - ref) <= np.spacing(np.abs(ref)))


def test_angle_is_arctan2_within_an_ulp_float64(rng, x64):
    """float64: ``power_kernel.angle`` (one arctan of a ratio <= 1, the kernels' Lambert angle) against numpy's
    arctan2 on y >= 0: random magnitudes over 12 decades, both signs of x, and the edges (y = 0 with x of either
    sign, x = 0, both 0, |x| = y): within 1e-14 relative (measured: 1 ulp, 2.2e-16), exact at the edges."""
    import jax.numpy as jnp

    n = 20_000
    y = np.abs(rng.normal(size=n)) * 10.0 ** rng.uniform(-6, 6, n)
    x = rng.normal(size=n) * 10.0 ** rng.uniform(-6, 6, n)
    edge_y = np.array([0.0, 0.0, 0.0, 1.0, 2.5, 2.5, 1e-300, 3.0])
    edge_x = np.array([0.0, 1.0, -1.0, 0.0, 2.5, -2.5, -1.0, 1e-300])
    y, x = np.concatenate([y, edge_y]), np.concatenate([x, edge_x])
    got = np.asarray(jax.jit(power_kernel.angle)(jnp.asarray(y), jnp.asarray(x)))
    ref = np.arctan2(y, x)
    assert got.dtype == np.float64
    np.testing.assert_allclose(got, ref, rtol=1e-14, atol=0)
    np.testing.assert_array_equal(got[-len(edge_y) : -2], ref[-len(edge_y) : -2])
