"""Host-side fixed costs of the galerkin passes cut in array operations: the same numbers as the
per-pair code they replace. All float64; every comparison is bit for bit (assert_array_equal)."""

from __future__ import annotations

import numpy as np
import shapely

from wavjax import exact_power, polygon_power, polygon_power_kernel, power_kernel
from wavjax.hierarchy import Hierarchy
from wavjax.scene import Scene, Surface


def _tree():
    """A triangular floor split two levels (masked leaves), a face standing on it, a tilted face crossing it."""
    floor = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    face = np.array([[0.3, 0.1, 0.0], [0.3, 0.1, 0.4], [0.3, 0.6, 0.4], [0.3, 0.6, 0.0]])
    tilt = np.array([[0.1, 0.7, -0.1], [0.7, 0.1, -0.1], [0.8, 0.2, 0.3], [0.2, 0.8, 0.3]])
    h = Hierarchy(
        Scene([Surface(vertices=floor, emission=(1.0,) * 3), Surface(vertices=face), Surface(vertices=tilt)]), 3, 3
    )
    h.split_regular_many(h.roots[:1])
    h.split_regular_many(np.nonzero(h.parent[: h.size] == h.roots[0])[0])
    return h


def _in_front_per_pair(h, e, r, scale=None):
    """``exact_power.in_front`` as it was (every pair's geometry gathered and computed on its own)."""
    eg, rg = h.geom(e), h.geom(r)
    sg = eg if scale is None else h.geom(scale)
    corners = eg[:, None, 0] + np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float) @ eg[:, 1:]
    rn = np.cross(rg[:, 1], rg[:, 2])
    rn = rn / np.linalg.norm(rn, axis=1)[:, None]
    d = np.einsum("lvc,lc->lv", corners - rg[:, None, 0], rn)
    size = np.sqrt(np.linalg.norm(np.cross(sg[:, 1], sg[:, 2]), axis=1))[:, None]
    return np.all(d >= -1e-9 * size, axis=1)


def test_front_parts_equal_front_part_float64():
    """float64: ``front_parts`` of every floor node against each face (in front, crossing, behind and touching)
    has the coordinates of ``_front_part`` pair by pair, bit for bit, empty where it is empty."""
    h = _tree()
    nodes = np.nonzero(h.surface[: h.size] == 0)[0]
    recs = np.concatenate([np.full(len(nodes), h.roots[1]), np.full(len(nodes), h.roots[2])])
    nodes = np.concatenate([nodes, nodes])
    parts = polygon_power.front_parts(h, nodes, recs)
    kinds = set()
    for i, r, p in zip(nodes, recs, parts, strict=True):
        ref = polygon_power._front_part(h, int(i), int(r))
        assert p.is_empty == ref.is_empty
        np.testing.assert_array_equal(shapely.get_coordinates(p), shapely.get_coordinates(ref))
        kinds.add("empty" if ref.is_empty else "whole" if abs(ref.area - 1.0) < 1e-15 else "cut")
    assert kinds == {"empty", "whole", "cut"}


def test_in_front_per_distinct_node_equals_per_pair_float64():
    """float64: ``in_front`` (geometry once per distinct node) equals the per-pair formula on every pair of the
    tree's nodes, with and without ``scale``; both answers occur."""
    h = _tree()
    n = np.arange(h.size)
    e, r = np.repeat(n, h.size), np.tile(n, h.size)
    got = exact_power.in_front(h, e, r)
    np.testing.assert_array_equal(got, _in_front_per_pair(h, e, r))
    np.testing.assert_array_equal(exact_power.in_front(h, e, r, scale=r), _in_front_per_pair(h, e, r, scale=r))
    assert got.any() and not got.all()


def test_pieces_cover_rows_in_the_compiled_shapes():
    """``pieces(n)`` covers n rows in calls of ``MIN_ROWS`` rows or whole blocks (the shapes of ``rows``), never
    more rows than one call of ``rows(n)``."""
    B, m = polygon_power_kernel.sharding.BLOCK, polygon_power_kernel.MIN_ROWS
    for n in [1, 255, 256, 257, 511, 512, 513, 700, 1023, 1024, 1025, 1300, 1600, 2047, 2048, 5000]:
        p = polygon_power_kernel.pieces(n)
        assert sum(p) >= n and sum(p) <= polygon_power_kernel.rows(n), (n, p)
        assert all(x == m or x % B == 0 for x in p), (n, p)
    assert polygon_power_kernel.pieces(1300) == [1024, 256, 256]


def test_power_kernel_rows_in_pieces_equal_one_call_float64():
    """float64: ``power_kernel.link_power`` of 500 random facing pairs (its rows in pieces: 256 + 256) equals
    the kernels called once on the batch padded to ``rows(500)`` = 1,024 rows, bit for bit."""
    import jax

    from wavjax import sharding
    from wavjax.quadrature import fine_square

    rng = np.random.default_rng(5)
    L = 500
    r = np.zeros((L, 3, 3))
    r[:, 1], r[:, 2] = [0.3, 0, 0], [0, 0.3, 0]  # receivers in z = 0 facing up
    r[:, 0, :2] = rng.uniform(0, 1, (L, 2))
    e = np.zeros((L, 3, 3))
    e[:, 0] = np.c_[rng.uniform(0, 1, (L, 2)), rng.uniform(0.5, 1.5, L)]
    e[:, 1], e[:, 2] = [0, rng.uniform(0.1, 0.6), 0], [rng.uniform(0.1, 0.6), 0, 0]  # facing down
    e[:, 1, 1], e[:, 2, 0] = rng.uniform(0.1, 0.6, L), rng.uniform(0.1, 0.6, L)
    U = rng.uniform(0, 1, (L, 9, 3))
    st, w = fine_square(3)
    m = np.ones((L, len(w)))
    got = power_kernel.link_power(r, e, U, m, 3, st, w)
    assert power_kernel.pieces(L) == [256, 256] and np.isfinite(got).all()
    static = dict(k=3, st=tuple(map(tuple, st.tolist())), w=tuple(w.tolist()))
    R = power_kernel.rows(L)
    pad = lambda a: np.concatenate([a, np.zeros((R - L,) + a.shape[1:])])  # noqa: E731
    with jax.enable_x64(True):
        P, _ = sharding.call(
            power_kernel._emitter_side, pad(r), pad(e), pad(U), pad(m), np.arange(R) < L, None, **static
        )
    big = np.linalg.norm(np.cross(e[:, 1], e[:, 2]), axis=1) > np.linalg.norm(np.cross(r[:, 1], r[:, 2]), axis=1)
    np.testing.assert_array_equal(got[~big], np.asarray(P, np.float64)[:L][~big])
    assert (~big).sum() > 100
