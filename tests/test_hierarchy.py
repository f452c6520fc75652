"""Patch trees (wavjax.hierarchy): regular splits, push-pull on a hand-built tree, power, memory (numpy float64).

The push-pull reference is computed independently: the function every node
receives is evaluated pointwise at the leaves (sum over its ancestors), and
every inner node's result is the Gauss projection of its leaves' functions.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import tol

from wavjax.basis import BASES, legendre_2d
from wavjax.geometry import to_st
from wavjax.hierarchy import Hierarchy
from wavjax.scene import PointLight, Scene, Surface

FITTED_PARALLELOGRAM = tol("float64", "fitted_parallelogram")
PUSH_PULL_POWER = tol("float64", "push_pull_power")


TS = tol("float64", "two_scale")


def square_scene(size=2.0, emission=0.0):
    s = Surface([[0, 0, 0], [size, 0, 0], [size, size, 0], [0, size, 0]], emission=emission, name="sq")
    return Scene([s], [PointLight((1.0, 1.0, 1.0), 1.0, name="lamp")])


def hand_built_tree(k):
    """root -> 4 children; child 1 -> 4 grandchildren. Returns (hierarchy, root, children, grandchildren)."""
    h = Hierarchy(square_scene(), k, q=3)
    root = int(h.roots[0])
    kids = h.split_regular(root)
    grand = h.split_regular(int(kids[1]))
    return h, root, kids, grand


def evaluate(h, node, pts):
    """Function of B-like coefficients ``c`` of ``node`` at world points: returns a callable on coefficient arrays."""
    st = to_st(h.par(node), pts)
    L = legendre_2d(h.k, st[:, 0], st[:, 1]) / np.sqrt(h.area[node])
    return lambda c: L @ c


@pytest.mark.parametrize("k", sorted(BASES.values()))
def test_split_regular_children_tile_the_parent_float64(k):
    h, root, kids, grand = hand_built_tree(k)
    assert h.size == 9
    assert h.area[kids].sum() == pytest.approx(h.area[root], rel=TS)
    assert h.area[grand].sum() == pytest.approx(h.area[kids[1]], rel=TS)
    assert np.all(h.parent[kids] == root) and np.all(h.parent[grand] == kids[1])
    assert np.all(h.level[grand] == 2)
    assert sorted(h.leaves().tolist()) == sorted([int(kids[0]), int(kids[2]), int(kids[3])] + grand.tolist())
    # splitting again returns the same children, allocates nothing
    assert np.array_equal(h.split_regular(root), kids) and h.size == 9
    levels = h.descendants_by_level(h.roots)
    assert [len(lv) for lv in levels] == [1, 4, 4]


@pytest.mark.parametrize("k", sorted(BASES.values()))
def test_push_pull_on_hand_built_tree_float64(k, rng):
    h, root, kids, grand = hand_built_tree(k)
    n2 = k * k
    R = np.zeros((h.size, n2, 3))
    R[root] = rng.normal(size=(n2, 3))
    R[kids[1]] = rng.normal(size=(n2, 3))
    R[grand[2]] = rng.normal(size=(n2, 3))
    R[kids[3]] = rng.normal(size=(n2, 3))
    dB = h.push_pull(R, h.roots)

    # leaves: the sum of the functions received by the leaf and all its ancestors, pointwise
    uv = rng.uniform(0.02, 0.98, size=(30, 2))
    for leaf in h.leaves():
        pts = h.par(int(leaf)).point(uv[:, 0], uv[:, 1])
        expect = np.zeros((len(pts), 3))
        node = int(leaf)
        while node >= 0:
            expect += evaluate(h, node, pts)(R[node])
            node = int(h.parent[node])
        got = evaluate(h, int(leaf), pts)(dB[leaf])
        np.testing.assert_allclose(got, expect, rtol=0, atol=TS * 10 * np.abs(R).max())

    # inner nodes: the L2 projection of their leaves' function (Gauss over every leaf)
    from wavjax.quadrature import gauss_square

    st, w = gauss_square(k + 1)
    for inner in (root, int(kids[1])):
        proj = np.zeros((n2, 3))
        stack = [inner]
        while stack:
            n = stack.pop()
            if h.n_children[n]:
                stack += h.children(n).tolist()
                continue
            pts = h.par(n).point(st[:, 0], st[:, 1])
            f_leaf = evaluate(h, n, pts)(dB[n])
            phi_inner = evaluate(h, inner, pts)(np.eye(n2))
            proj += h.area[n] * np.einsum("q,qa,qc->ac", w, phi_inner, f_leaf)
        np.testing.assert_allclose(dB[inner], proj, rtol=0, atol=TS * 10 * np.abs(R).max())


@pytest.mark.parametrize("k", [1, 3])
def test_push_pull_preserves_power_float64(k, rng):
    """Power received anywhere in the tree = power of the leaves afterwards = power at the root."""
    h, root, kids, grand = hand_built_tree(k)
    R = rng.normal(size=(h.size, k * k, 3))
    dB = h.push_pull(R, h.roots)
    P_in = h.power(np.arange(h.size), R).sum(axis=0)
    np.testing.assert_allclose(h.power(h.leaves(), dB).sum(axis=0), P_in, rtol=PUSH_PULL_POWER)
    np.testing.assert_allclose(h.power(np.array([root]), dB)[0], P_in, rtol=PUSH_PULL_POWER)


def test_roots_carry_the_emission_and_power_is_exitance_times_area_float64():
    h = Hierarchy(square_scene(size=2.0, emission=3.0), 3, q=3)
    root = int(h.roots[0])
    np.testing.assert_allclose(h.B[root, 0], 3.0 * 2.0, rtol=TS)  # E sqrt(A)
    assert np.all(h.B[root, 1:] == 0)
    np.testing.assert_allclose(h.power(np.array([root]), h.B)[0], 3.0 * 4.0, rtol=TS)
    kids = h.split_regular(root)
    np.testing.assert_allclose(h.power(kids, h.B).sum(axis=0), 12.0, rtol=TS)


def test_masked_triangle_support_float64():
    """A triangle lives on a parallelogram of twice its area; its support masks the weights."""
    tri = Surface([[0, 0, 0], [2, 0, 0], [0, 2, 0]], emission=1.0, name="tri")
    h = Hierarchy(Scene([tri]), 2, q=3)
    root = int(h.roots[0])
    assert not h.exact[0]
    assert h.area[root] == pytest.approx(4.0, rel=FITTED_PARALLELOGRAM)
    assert h.support[root].area == pytest.approx(0.5, rel=FITTED_PARALLELOGRAM)  # in (s, t) of the parallelogram
    assert np.all((h.m_q[root] >= 0) & (h.m_q[root] <= 1)) and np.any(h.m_q[root] < 1)
    kids = h.split_regular(root)
    # the hypotenuse is a diagonal of the parallelogram: one quarter full, two cut, one empty
    assert h.empty[kids].sum() == 1
    full = [h.support[int(c)] is None for c in kids]
    assert sum(full) == 1
    # supports in each child's own (s, t): a quarter of the parent's parameter area each
    areas = [1.0 if h.support[int(c)] is None else h.support[int(c)].area for c in kids]
    assert 0.25 * sum(areas) == pytest.approx(0.5, rel=FITTED_PARALLELOGRAM)


def test_memory_bytes_formula():
    h, *_ = hand_built_tree(3)
    per_node = 8 * (9 + 2 * 3 * 9 + 9 + h.Q + h.T) + 4 * 6  # geometry, B and U, support moments, masks
    assert h.memory_bytes() == h.size * per_node
    push, pull = np.eye(9), np.eye(9)
    h.add_matrices(push, pull)
    assert h.memory_bytes() == h.size * per_node + push.nbytes + pull.nbytes


def test_growth_keeps_data():
    h = Hierarchy(square_scene(), 1, q=2, capacity=2)
    root = int(h.roots[0])
    h.B[root] = 7.0
    kids = h.split_regular(root)
    assert h.cap >= 5 and h.B[root, 0, 0] == 7.0
    np.testing.assert_allclose(h.B[kids, 0, 0], 7.0 / 2.0, rtol=TS)  # constant 7/sqrt(A) on each quarter
