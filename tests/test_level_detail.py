"""The Galerkin mode's emitter-detail check (``exact_power.DETAIL_CHECK``): a partly occluded link from an inner
emitter delivers V(x) H_node(x), the emitter's function at its own level, so it is refused where that function
misses its leaves' light by more than ``level_tol`` (``exact_power.level_detail``). All float64.

References: ``level_detail`` by hand on an M1 node with one lit child (1.5) and on leaves pushed from their node
(0); the stored links of a Galerkin solve of a closed box with a floating block (so nothing can escape) against the
invariant the check enforces, which the old code breaks.
"""

from __future__ import annotations

import numpy as np
import pytest

import wavjax as wj
from wavjax import exact_power
from wavjax.basis import legendre_2d
from wavjax.galerkin import GalerkinSolver
from wavjax.hierarchy import Hierarchy
from wavjax.scene import Scene, Surface
from wavjax.scenes import box_faces

TOL = {"pushed": 1e-12}  # detail of leaves pushed from their node (rounding of the push and the leaf rule)


def _square(k: int) -> Hierarchy:
    floor = Surface(vertices=np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]), reflectance=(0.5,) * 3)
    lamp = Surface(vertices=np.array([[0.0, 0, 1], [0, 1, 1], [1, 1, 1], [1, 0, 1]]), emission=(1.0,) * 3)
    return Hierarchy(Scene([floor, lamp]), k, 3)


def test_level_detail_by_hand_float64(rng, x64):
    """M1: a node of value 1/4 over four children, one of value 1 and three dark, misses its leaves' light by
    (3/4 + 3 x 1/4) / 1 = 1.5 (exactly: constants on the leaves, a 3 x 3 rule); a leaf's detail is 0."""
    h = _square(1)
    root = int(h.roots[0])
    h.split_regular_many(np.array([root]))
    kids = h.children(root)
    L0 = float(legendre_2d(1, np.array([0.5]), np.array([0.5]))[0, 0])  # value = L0 * coefficient / sqrt(area)
    U = h.U  # the unshot function the check reads (the Galerkin mode's B)
    U[:] = 0.0
    U[kids[0], 0] = np.sqrt(h.area[kids[0]]) / L0
    U[root, 0] = 0.25 * np.sqrt(h.area[root]) / L0
    d = exact_power.level_detail(h, np.array([root, kids[0]]))
    assert np.allclose(d[0], 1.5, rtol=1e-13, atol=0) and np.all(d[1] == 0)
    tol = np.full(3, 1.49)
    refused = exact_power.detail_refused(h, np.array([root, root, kids[1]]), np.array([True, False, True]), tol)
    assert refused.tolist() == [True, False, False]  # unchecked links and leaf emitters are never refused


def test_level_detail_of_pushed_leaves_is_zero_float64(rng, x64):
    """M3: leaves whose coefficients the splits pushed down from the node carry the node's function exactly."""
    h = _square(3)
    root = int(h.roots[0])
    h.U[root] = rng.uniform(-0.3, 0.3, (9, 3))
    h.U[root, 0] = 2.0
    h.split_regular_many(np.array([root]))
    h.split_regular_many(h.children(root)[:2])
    d = exact_power.level_detail(h, np.array([root]))
    assert np.max(d) < TOL["pushed"]


def test_level_detail_of_many_nodes_at_once_float64(rng, x64):
    """M2: ``level_detail`` of several nodes at once (nested ones, leaves, repeats) equals the sum written per node
    over ``leaf_light.leaf_points`` (the definition), to 1e-13 relative: random unshot functions on three levels."""
    from wavjax import leaf_light

    h = _square(2)
    root = int(h.roots[0])
    h.split_regular_many(np.array([root]))
    kids = h.children(root)
    h.split_regular_many(kids[:2])
    grand = h.children(int(kids[0]))
    h.split_regular_many(grand[1:3])
    h.U[: h.size] = rng.uniform(-0.5, 1.0, (h.size, 4, 3))
    nodes = np.array([root, int(kids[0]), int(grand[1]), int(kids[3]), root, int(kids[1])])

    def by_node(n):
        if h.n_children[n] == 0:
            return np.zeros(3)
        y, w, u_leaf = leaf_light.leaf_points(h, n)
        o, u, v = h.origin[n], h.u[n], h.v[n]
        A = np.array([[u @ u, u @ v], [u @ v, v @ v]])
        s, t = np.linalg.solve(A, np.stack([(y - o) @ u, (y - o) @ v]))
        u_node = legendre_2d(h.k, s, t) @ h.U[n] / np.sqrt(h.area[n])
        return (np.abs(u_leaf - u_node).T @ w) / (np.abs(u_leaf).T @ w)

    ref = np.array([by_node(int(n)) for n in nodes])
    got = exact_power.level_detail(h, nodes)
    assert np.all(ref[[0, 1, 2, 4, 5]] > 0.1) and np.all(got[3] == 0)  # inner nodes miss random leaves; a leaf: 0
    np.testing.assert_allclose(got, ref, rtol=1e-13, atol=0)


def _closed_block() -> Scene:
    """A closed unit room (rho 0.7, the ceiling emitting) with a closed block floating above the floor: every ray
    from every surface ends on a front face, so nothing escapes (the floor's shadow gives its root detail)."""
    white = (0.7,) * 3
    faces = box_faces((0, 0, 0), (1, 1, 1), inward=True, prefix="", reflectance=white, skip=("top",))
    faces += box_faces(
        (0, 0, 0), (1, 1, 1), inward=True, prefix="", reflectance=white, emission=(1.0,) * 3, skip=_all_but("top")
    )
    faces += box_faces((0.3, 0.3, 0.05), (0.6, 0.6, 0.35), inward=False, prefix="blk_", reflectance=white)
    return Scene(faces, name="closed_block")


def _all_but(face: str) -> tuple[str, ...]:
    return tuple(f for f in ("bottom", "top", "south", "north", "west", "east") if f != face)


@pytest.mark.slow
@pytest.mark.parametrize("check", [True, False])
def test_detail_check_on_stored_links_float64(check, monkeypatch, x64):
    """float64, M2, eps 0.1: with the check, every stored partly occluded link from an inner emitter without exact
    power has level_detail within level_tol of the final pass (which saw the final B: it refined nothing); without
    it (the old code) such links keep detail above it (2.1 x level_tol, measured; escaped 2.3 % of the emitted
    power against 1.5 % with the check)."""
    monkeypatch.setattr(exact_power, "DETAIL_CHECK", check)
    cfg = wj.SolverConfig(method="galerkin", basis="M2", dtype="float64", eps=0.1, min_area=1e-2)
    s = GalerkinSolver(_closed_block(), cfg)
    sol = s.run()
    assert sol.stats["converged"] and sol.history[-1]["refined"] == 0
    h = s.h
    e = np.concatenate([sl.emitter for sl in s.links if sl.shooter_kind == "surface"])
    V = np.concatenate([sl.V_q for sl in s.links if sl.shooter_kind == "surface"])
    X = np.concatenate([sl.exact for sl in s.links if sl.shooter_kind == "surface"])
    partly = np.any(V < 1.0, axis=1) & np.any(V > 0.0, axis=1)  # wholly occluded links deliver nothing: unchecked
    sel = np.nonzero((h.n_children[e] > 0) & ~X & partly)[0]
    assert len(sel)
    leaving = h.power(h.roots, h.B).sum(axis=0) + s.light_unshot.sum(axis=0)
    tol = exact_power.level_tol(cfg.eps, s.emitted, leaving)
    nodes = np.unique(e[sel])
    h.U[: h.size] = h.B[: h.size]  # the oracle's emitter function in the last pass (run() zeroes U after it)
    worst = np.max(exact_power.level_detail(h, nodes) / tol)
    if check:
        assert worst <= 1.0
    else:
        assert worst > 1.0
