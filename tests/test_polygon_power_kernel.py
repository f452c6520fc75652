"""The jitted exact power onto masked supports (wavjax.polygon_power_kernel) against the numpy reference
``polygon_power.link_power``, float64 throughout: random facing parallelograms carrying random supports
(triangles, pentagons, squares with a hole, two-part supports, whole squares) on their own rules."""

from __future__ import annotations

import jax
import numpy as np
import pytest
import shapely
from test_power_kernel import _links

from wavjax import exact_power, polygon_power, sharding
from wavjax import polygon_power_kernel as pk
from wavjax.supports import support_edges

REL = 1e-12  # kernel vs the numpy reference, relative to each link's largest channel (float64)
UNIT = shapely.box(0.0, 0.0, 1.0, 1.0)


def _support(rng, kind: int):
    """A support in the unit square (s, t): whole, a random triangle, a pentagon, a square with a hole, two parts."""
    if kind == 0:
        return UNIT
    if kind == 1:
        while True:
            tri = shapely.Polygon(rng.uniform(0, 1, (3, 2)))
            if tri.area > 0.02:
                return tri
    if kind == 2:
        a, b, c = rng.uniform(0.2, 0.9, 3)
        return shapely.Polygon([(0, 0), (1, 0), (1, a), (b, 1), (0, c)])
    if kind == 3:
        return UNIT.difference(shapely.box(0.3, 0.3, 0.3 + rng.uniform(0.1, 0.5), 0.7))
    return shapely.union(shapely.box(0, 0, 0.4, 0.5), shapely.Polygon([(0.6, 0.2), (1, 0.2), (0.8, 0.9)]))


def _batch(rng, L: int, q: int):
    """Links of random facing patches (test_power_kernel's, touching and behind ones included) with random
    supports and their ``polygon_power`` rules, padded as ``node_link_power`` gathers them."""
    r, e, touch, behind = _links(rng, L)
    sup_r = [_support(rng, i % 5) for i in range(L)]
    sup_e = [_support(rng, (i // 5 + 2) % 5) for i in range(L)]

    def edges(sups):
        ee = [support_edges(s) for s in sups]
        E = max(len(x) for x in ee)
        out, ok = np.zeros((len(sups), E, 4)), np.zeros((len(sups), E))
        for i, x in enumerate(ee):  # a loop over the test's supports
            out[i, : len(x)], ok[i, : len(x)] = x, 1.0
        return out, ok

    (rs, rw), (es, ew) = (polygon_power.gather_rule(polygon_power._support_rules(s, q)) for s in (sup_r, sup_e))
    (re, rok), (ee, eok) = edges(sup_r), edges(sup_e)
    return (r, re, rok, rs, rw, e, ee, eok, es, ew), touch, behind


def _close(a, b) -> float:
    assert np.array_equal(np.isnan(a), np.isnan(b))
    a, b = np.nan_to_num(a), np.nan_to_num(b)
    return float(np.max(np.abs(a - b) / np.maximum(np.abs(a).max(axis=1, keepdims=True), 1e-300)))


@pytest.mark.parametrize("k", [1, 3])
def test_kernel_matches_numpy_float64(k):
    """float64: random supports both ways round (over the emitter and, a larger emitter, over the receiver),
    touching patches, receivers behind the emitter's plane (NaN), clipped emitters (e_cut), three channels of
    any sign and the identity's n2 channels (each basis function, as exact_power.pair_rows asks): within 1e-12
    of the numpy reference per link."""
    rng = np.random.default_rng(11)
    L, q = 120, 3
    args, touch, behind = _batch(rng, L, q)
    cut = np.arange(L) % 7 == 5
    front, big = polygon_power._sides(*(args[i] for i in (0, 1, 2, 4, 5, 6, 7, 9)), cut)
    assert 0 < big.sum() < front.sum() < L and not front[behind & ~cut].any()  # every case is there
    for U in (rng.uniform(-0.5, 1.0, (L, k * k, 3)), np.broadcast_to(np.eye(k * k), (L, k * k, k * k))):
        ref = polygon_power.link_power(*args, U, k, cut)
        got = polygon_power.kernel_link_power(*args, U, k, cut)
        assert got.dtype == np.float64 and np.isfinite(got[touch & front]).all()
        assert _close(ref, got) <= REL


def test_float64_in_a_float32_process_and_any_chunking(monkeypatch):
    """With JAX's 64-bit mode off the kernels still compute in float64, and host chunks of the remainder rows
    (``MAX_ROWS``) and blocks of ``sharding.call`` change nothing but rounding (float64)."""
    rng = np.random.default_rng(12)
    L, k, q = 60, 2, 3
    args, _, _ = _batch(rng, L, q)
    U = rng.uniform(0.0, 1.0, (L, k * k, 3))
    ref = polygon_power.link_power(*args, U, k)
    with jax.enable_x64(False):
        got = polygon_power.kernel_link_power(*args, U, k)
    assert got.dtype == np.float64 and _close(ref, got) <= REL
    monkeypatch.setattr(pk, "MAX_ROWS", 50)
    monkeypatch.setattr(sharding, "BLOCK", 64)
    assert _close(ref, polygon_power.kernel_link_power(*args, U, k)) <= REL


def test_padded_rows_nodes_and_edges_are_exact_zeros_float64():
    """float64: rows past the valid ones (holding real data) come out exactly zero; a tile's padded nodes
    (weight 0) and padded edges (invalid) contribute exactly zero whatever they hold: a row with garbage there
    equals, bit for bit, the row with clean padding."""
    rng = np.random.default_rng(13)
    R, k = 64, 3
    r, e, _, _ = _links(rng, R)
    st, w = rng.uniform(0, 1, (R, pk.TILE, 2)), rng.uniform(0.1, 1.0, (R, pk.TILE))
    w[:, 10:] = 0.0
    corners = np.stack([r[:, 0], r[:, 0] + r[:, 1], r[:, 0] + r[:, 1] + r[:, 2], r[:, 0] + r[:, 2]], axis=1)
    edges = np.zeros((R, 8, 6))
    edges[:, :4, :3], edges[:, :4, 3:] = corners, np.roll(corners, -1, axis=1)  # the receiver's boundary
    edges[:, 4:] = rng.uniform(-1, 1, (R, 4, 6))  # invalid edges holding garbage
    ok = np.broadcast_to(np.arange(8)[None, :] < 4, (R, 8)).copy()
    near = np.arange(R) % 2 == 0
    valid = np.arange(R) < 40
    clean_st, clean_e = st.copy(), edges.copy()
    clean_st[:, 10:] = 0.5
    clean_e[:, 4:] = np.tile(r[:, None, 0], (1, 4, 2))  # zero length at the origin, as the host pads
    ys, yw = rng.uniform(0, 1, (R, pk.Y_TILE, 2)), rng.uniform(0.1, 1.0, (R, pk.Y_TILE))
    yw[:, 30:] = 0.0
    clean_ys = ys.copy()
    clean_ys[:, 30:] = 0.5
    with jax.enable_x64(True):
        lam_k, rem_k = (jax.jit(f, static_argnames="k") for f in (pk._lambert_tiles, pk._remainder_tiles))
        lam = [np.asarray(lam_k(e, r, s, w, ed, ok, near, valid, k=k)) for s, ed in ((st, edges), (clean_st, clean_e))]
        rem = [np.asarray(rem_k(r, e, s, w, y, yw, valid, k=k)) for s, y in ((st, ys), (clean_st, clean_ys))]
    for got, clean in (lam, rem):
        assert got.dtype == np.float64 and np.all(got[40:] == 0.0) and np.abs(got[:40]).min(axis=1).max() > 0
        assert np.array_equal(got, clean)


def test_pair_rows_by_the_kernel_equal_numpy_float64(monkeypatch):
    """float64: exact_power's rows of masked power links (POLY apart and crossing the receiver's plane, the
    clipped rule; POLY_LEAF) through node_link_power's kernel path equal its numpy path to 1e-12 (the kernels
    are used from ``JIT_WORK`` node pairs: here on every batch)."""
    from wavjax.hierarchy import Hierarchy
    from wavjax.scene import Scene, Surface
    from wavjax.supports import SupportEdges

    k, q = 3, 3
    floor = Surface(vertices=np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]), reflectance=(0.5,) * 3, emission=(1.0,) * 3)
    face = np.array([[0.3, 0.1, 0.0], [0.3, 0.1, 0.4], [0.3, 0.6, 0.4], [0.3, 0.6, 0.0]])
    ceiling = np.array([[0.0, 0, 0.8], [0, 1, 0.8], [1, 0, 0.8]])
    top = np.array([[0.0, 0, 0.9], [0, 1, 0.9], [1, 1, 0.9], [1, 0, 0.9]])
    h = Hierarchy(
        Scene(
            [floor, Surface(vertices=face, reflectance=(0.5,) * 3), Surface(vertices=ceiling), Surface(vertices=top)]
        ),
        k,
        q,
    )
    for root in h.roots[:3]:
        h.split_regular(int(root))
    se = SupportEdges(h)
    nodes = np.arange(h.size)
    src, rec = np.meshgrid(nodes, nodes, indexing="ij")
    src, rec = src.ravel(), rec.ravel()
    keep = (h.surface[src] != h.surface[rec]) & ~h.empty[src] & ~h.empty[rec]
    src, rec = src[keep], rec[keep]
    rule = np.where(np.arange(len(src)) % 3 == 0, exact_power.POLY_LEAF, exact_power.POLY).astype(np.uint8)
    assert polygon_power.crosses_plane(h, se, src, rec).any()
    monkeypatch.setattr(polygon_power, "JIT_WORK", 0)  # the kernels on every batch, however small
    got = exact_power._pair_rows(h, se, src, rec, rule, q)
    monkeypatch.setattr(polygon_power, "JIT", False)
    ref = exact_power._pair_rows(h, se, src, rec, rule, q)
    assert np.isfinite(ref).any(axis=1).sum() > len(src) // 3
    assert _close(ref, got) <= REL
