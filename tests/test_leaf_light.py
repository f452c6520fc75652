"""wavjax.leaf_light: the leaves' light over the node's function at receiver points, and what it fixes.

float64. The ratio against Lambert's exact point-to-polygon form factor per leaf (constant M1 leaves, so the
leaves' irradiance at x is sum_i u_i F(x -> leaf_i) exactly), on a square and on a triangle emitter (masked
leaves, one child empty); leaf emitters give exactly 1. The slow test: the triangle Cornell box's first wall
shot (back_b, ray visibility with 64 samples, blocks casting shadows) is delivered within the shadowed-shot
tolerance, where it lost 5.0 % before (the partly occluded links from the wall's root carried the root's average light).
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import tol

import wavjax as wj
from wavjax.convergence import ConvergenceWarning
from wavjax.energy import lambert_form_factor
from wavjax.leaf_light import leaf_ratio
from wavjax.scene import Scene, Surface
from wavjax.scenes import cornell_box
from wavjax.solver import Solver

# the ratio's relative error with leaf_light's 3 x 3 Gauss points per leaf (leaves 0.5 wide, a unit emitter), at
# distance 1 and at distance >= 0.5: measured 1.9e-5 and 1.6e-4 (the rule's error on the kernel, which the ratio
# keeps; 4 x 4 points gave 1e-6 and 8e-6 at 1.8x the cost)
LEAF_RATIO_FAR = 5e-5
LEAF_RATIO_NEAR = 5e-4
SHOT_DELIVERY_SHADOWED = tol("float64", "shot_delivery_shadowed")


def _pair(triangle: bool) -> Solver:
    em = [[0, 0, 0], [1, 0, 0], [0, 1, 0]] if triangle else [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]
    rec = [[-0.5, -0.5, 1.0], [-0.5, 1.5, 1.0], [1.5, 1.5, 1.0], [1.5, -0.5, 1.0]]  # facing down
    scene = Scene(
        [
            Surface(np.array(em, float), emission=np.ones(3), name="emitter"),
            Surface(np.array(rec, float), name="receiver"),
        ]
    )
    return Solver(scene, wj.SolverConfig(basis="M1", dtype="float64", visibility="none"))


def _leaf_polygon(h, n) -> np.ndarray:
    """The leaf's real support in 3D: f[V, 3]."""
    sup = h.support[int(n)]
    st = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float) if sup is None else np.asarray(sup.exterior.coords)[:-1]
    return h.origin[n] + st[:, :1] * h.u[n] + st[:, 1:] * h.v[n]


@pytest.mark.parametrize("triangle", [False, True])
def test_leaf_ratio_is_the_leaves_irradiance_over_the_nodes_float64(triangle, rng, x64):
    """float64: rho(x) = sum_i u_i F(x -> leaf_i) / (u_node F(x -> node)) per channel to LEAF_RATIO_*, with
    leaves holding different constants and the node their area-weighted mean (the pull)."""
    sv = _pair(triangle)
    h = sv.h
    root = int(h.roots[0])
    kids = h.split_regular(root)
    kids = kids[~h.empty[kids]]
    L0 = 1.0  # M1: the basis function is 1 / sqrt(area)
    u = rng.uniform(0.2, 2.0, (len(kids), 3))
    h.U[kids, 0] = u * np.sqrt(h.area[kids])[:, None] / L0
    polys = [_leaf_polygon(h, c) for c in kids]
    areas = np.array([0.5 * np.abs(np.cross(p[1:-1] - p[0], p[2:] - p[0]).sum(0)[2]) for p in polys])
    u_node = (areas[:, None] * u).sum(0) / areas.sum()
    h.U[root, 0] = u_node * np.sqrt(h.area[root]) / L0
    x = np.concatenate([rng.uniform(-0.5, 1.5, (12, 2)), np.full((12, 1), 1.0)], axis=1)
    x[:4, 2] = rng.uniform(0.5, 0.9, 4)  # some closer points (still >= 0.5 away)
    n_r = np.array([0.0, 0.0, -1.0])
    got = leaf_ratio(h, np.array([root]), x[None], n_r[None], np.array([[0.0, 0.0, 1.0]]))[0]
    F = np.stack([lambert_form_factor(x, n_r, p) for p in polys], axis=1)  # f[P, leaves]
    ref = (F @ u) / (F.sum(1, keepdims=True) * u_node)
    np.testing.assert_allclose(got[4:], ref[4:], rtol=LEAF_RATIO_FAR)
    np.testing.assert_allclose(got[:4], ref[:4], rtol=LEAF_RATIO_NEAR)
    assert np.abs(ref - 1).max() > 1e-2  # the leaves' light differs from the node's where the test looks


def test_leaf_ratio_of_leaf_emitters_is_one(x64):
    """A leaf emitter's own function is its light: rho = 1 exactly."""
    sv = _pair(False)
    h = sv.h
    x = np.array([[[0.3, 0.4, 1.0], [0.9, 0.1, 1.0]]])
    got = leaf_ratio(h, h.roots[:1], x, np.array([[0.0, 0.0, -1.0]]), np.array([[0.0, 0.0, 1.0]]))
    np.testing.assert_array_equal(got, np.ones((1, 2, 3)))


@pytest.mark.slow  # three shots of the Cornell box with ray visibility, 64 samples: 5-10 min on a shared 2-core machine
def test_cornell_box_of_triangles_delivers_the_back_walls_shot_float64():
    """Triangle Cornell box, M1, float64, default eps and min_area, ray visibility with 64 samples per query:
    the first three shots (the light's two triangles, then the back wall's back_b, lit unevenly and shadowed by
    both blocks) each deliver their power within SHOT_DELIVERY_SHADOWED. The room is closed, so the Monte Carlo
    reference of each shot (wavjax.energy_occluded) lands all of it: the power shot is the reference. Measured
    0.006 %, 0.10 %, 0.13 % lost; back_b lost 5.04 % before leaf_light (its partly occluded links from the
    wall's root carried the root's average light). At the default 16 samples back_b loses 0.85 %: the visible
    fraction's sampling error on the triangle wall (0.56 % of the shot against a brute-force V), not pinned here."""
    cfg = wj.SolverConfig(basis="M1", dtype="float64", max_shots=3, samples=64)
    with pytest.warns(ConvergenceWarning, match="max_shots"):
        sol = wj.solve(cornell_box(True), cfg)
    assert [s["shooter"] for s in sol.history] == ["light_a", "light_b", "back_b"]
    for s in sol.history:
        P, D = np.array(s["shot_power"]), np.array(s["delivered"])
        assert np.all(np.abs(P - D) <= SHOT_DELIVERY_SHADOWED * P), (s["shooter"], (P - D) / P)
