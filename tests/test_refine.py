"""Array-native refinement (wavjax.refine) against the per-link loop it replaces (numpy float64).

The same refused links on two copies of one hierarchy: the array version must create the same nodes
(same numbering, geometry and pushed coefficients to float64 rounding) and return the same child links
in the same order, for full parallelograms, a masked support (a triangle) and a discontinuity dict.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
from conftest import tol

from wavjax import refine
from wavjax.hierarchy import Hierarchy
from wavjax.scene import Scene, Surface

FIELDS = ("origin", "u", "v", "area", "B", "U", "m_q", "m_t", "moment", "parent", "first_child", "n_children")
FIELDS += ("surface", "level", "push_idx", "pull_idx", "empty")
BATCHED = tol("float64", "child_links_batched")


def _scene():
    quad = Surface([[0, 0, 0], [2, 0, 0], [2, 2, 0], [0, 2, 0]], emission=(1.0, 2.0, 3.0), name="quad")
    tri = Surface([[0, 0, 1], [0, 2, 1], [2, 0, 1]], reflectance=(0.5,) * 3, name="tri")  # faces down, masked
    wall = Surface([[0, 0, 0], [0, 0, 1], [2, 0, 1], [2, 0, 0]], reflectance=(0.3,) * 3, name="wall")
    return Scene([quad, tri, wall])


def _tree(k: int) -> Hierarchy:
    h = Hierarchy(_scene(), k, q=3)
    rng = np.random.default_rng(k)
    h.B[: h.size] = rng.normal(size=(h.size, h.n2, 3))
    h.U[: h.size] = rng.normal(size=(h.size, h.n2, 3))
    for root in h.roots:  # one level everywhere, a second under the first child
        kids = h.split_regular(int(root))
        h.split_regular(int(kids[0]))
    return h


@pytest.mark.parametrize("k", [1, 3])
def test_child_links_match_the_per_link_loop_float64(k):
    h0 = _tree(k)
    rng = np.random.default_rng(10 + k)
    nodes = np.arange(h0.size)
    L = 60
    e_b, r_b = rng.choice(nodes, L), rng.choice(nodes, L)  # repeats: a node refused by several links
    split_r = rng.random(L) < 0.4
    split_e = ~split_r & (rng.random(L) < 0.5)
    for leaf in h0.leaves()[h0.surface[h0.leaves()] == 0]:  # known sides, inherited by the quarters
        h0.known[int(leaf)] = (("s", -1, 1.0),)
    ha, hb = copy.deepcopy(h0), copy.deepcopy(h0)
    li = int(np.nonzero(split_r)[0][1])  # one receiver split "along a discontinuity": its pieces from the dict
    disc = {li: np.array([0, 1], np.int64)}
    ea, ra = refine.child_links(ha, e_b, r_b, split_e, split_r, disc)
    eb, rb = refine.child_links_per_link(hb, e_b, r_b, split_e, split_r, disc)
    assert ha.size == hb.size > h0.size
    np.testing.assert_array_equal(ea, eb)
    np.testing.assert_array_equal(ra, rb)
    for f in FIELDS:
        np.testing.assert_allclose(getattr(ha, f)[: ha.size], getattr(hb, f)[: hb.size], rtol=BATCHED, atol=BATCHED)
    assert [s is None for s in ha.support] == [s is None for s in hb.support]
    n_known = len(h0.known)
    assert ha.known == hb.known and len(ha.known) > n_known


def test_descendants_by_level_in_node_then_child_order_float64():
    h = _tree(2)
    for roots in (h.roots, h.roots[::-1], h.roots[1:2]):
        levels = h.descendants_by_level(roots)
        expect = [np.asarray(roots)]
        while True:
            cur = expect[-1][h.n_children[expect[-1]] > 0]
            if not len(cur):
                break
            expect.append(np.concatenate([h.children(int(c)) for c in cur]))
        assert len(levels) == len(expect)
        for a, b in zip(levels, expect, strict=True):
            np.testing.assert_array_equal(a, b)


def test_has_support_follows_new_nodes():
    h = _tree(1)
    flags = refine.has_support(h, np.arange(h.size))
    np.testing.assert_array_equal(flags, [s is not None for s in h.support])
    refine.split_nodes(h, h.leaves())  # the cache grows with the hierarchy
    np.testing.assert_array_equal(refine.has_support(h, np.arange(h.size)), [s is not None for s in h.support])
