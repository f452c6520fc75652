"""Power links of inner emitters whose leaves cross or lie behind the receiver's plane, and the Galerkin solve
of the MGF Cornell box that they used to stop with a NaN residual.

An emitter link accepted while its emitter was a leaf (a floor crossing the plane of a block's side face: the
clipped polygon rule) keeps its exact power after the emitter is split; its power links are then the leaves
under it, some of them crossing that plane or wholly behind it, where Lambert's formula has no value.
References: a brute-force emitter integral of the point-to-polygon Lambert term over the floor's part in front
of the face (``test_polygon_power._brute``) and the closed box's energy balance.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
import shapely
from test_polygon_power import _brute

import wavjax as wj
from wavjax import exact_power, refine
from wavjax.convergence import ConvergenceWarning
from wavjax.hierarchy import Hierarchy
from wavjax.scene import Scene, Surface
from wavjax.supports import SupportEdges

SCENES = Path(__file__).resolve().parent.parent / "configs" / "scenes"
# a face standing on the floor at x = 0.3, facing -x: the floor's part x < 0.3 lies in front of it
FACE = np.array([[0.3, 0.1, 0.0], [0.3, 0.1, 0.4], [0.3, 0.6, 0.4], [0.3, 0.6, 0.0]])
SQUARE_FLOOR = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
TRIANGLE_FLOOR = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])


@pytest.mark.parametrize("floor", ["square", "triangle"])
def test_leaves_crossing_or_behind_the_receivers_plane_float64(floor, x64):
    """float64, M3: the floor's root split twice (16 leaves: in front of the face, crossing its plane, behind
    it), the power links of the exact link floor root -> face (``exact_power.current``) have finite rows,
    exactly zero for the leaves behind the plane, and a uniform floor's leaves deliver the brute-force power
    of the floor's part in front of the face within 5e-3 (the crossing-plane tolerance of
    test_polygon_power). Whole leaves that cross or lie behind take the clipped polygon rule (POLY_LEAF),
    masked ones POLY; Lambert's formula on the whole leaf (LEAF) gave NaN rows there."""
    k, q = 3, 3
    verts = SQUARE_FLOOR if floor == "square" else TRIANGLE_FLOOR
    scene = Scene([Surface(vertices=verts, reflectance=(0.5,) * 3, emission=(1.0,) * 3), Surface(vertices=FACE)])
    h = Hierarchy(scene, k, q)
    root_e, root_r = int(h.roots[0]), int(h.roots[1])
    h.split_regular_many(np.array([root_e]))
    kids = np.array([c for c in range(h.size) if h.surface[c] == 0 and c != root_e and not h.empty[c]])
    h.split_regular_many(kids)
    src, rec, rule = exact_power.current(h, np.array([root_e]), np.array([root_r]))
    assert len(src) == (16 if floor == "square" else 10) and np.all(rec == root_r)
    corners_x = h.geom(src)[:, 0, 0][:, None] + np.array([0, 1, 0, 1])[None] * h.geom(src)[:, 1, 0][:, None]
    corners_x = corners_x + np.array([0, 0, 1, 1])[None] * h.geom(src)[:, 2, 0][:, None]
    behind, front = corners_x.min(axis=1) >= 0.3 - 1e-12, corners_x.max(axis=1) <= 0.3 + 1e-12
    assert behind.any() and front.any() and (~behind & ~front).any()  # all three kinds of leaves
    masked = refine.has_support(h, src)
    want = np.where(masked, exact_power.POLY, np.where(front, exact_power.LEAF, exact_power.POLY_LEAF))
    np.testing.assert_array_equal(rule, want)
    rows = exact_power.power_rows(h, src, rec, rule, k, q, SupportEdges(h))
    assert np.isfinite(rows).all()
    assert np.all(rows[behind] == 0.0)
    # a uniform floor, B = 1: constant coefficient sqrt(A) on every leaf
    U = np.zeros((len(src), k * k, 3))
    U[:, 0, :] = np.sqrt(h.area[src])[:, None]
    got = np.einsum("ma,mac->c", rows, U) * np.sqrt(h.area[root_r]) * h.moment[root_r, 0]
    eg, rg = h.geom(np.array([root_e]))[0], h.geom(np.array([root_r]))[0]
    g = np.array([eg[1, 0], eg[2, 0]])  # x = o_x + g . (s, t) on the floor's node
    p0 = g * (0.3 - eg[0, 0]) / (g @ g)
    d, inward = np.array([-g[1], g[0]]) / np.linalg.norm(g), -g / np.linalg.norm(g)
    part = shapely.Polygon([p0 - 9 * d, p0 + 9 * d, p0 + 9 * d + 9 * inward, p0 - 9 * d + 9 * inward])  # x <= 0.3
    sup = h.support[root_e]
    esup = (shapely.box(0, 0, 1, 1) if sup is None else sup).intersection(part)
    U_root = np.zeros((k * k, 3))
    U_root[0] = np.sqrt(h.area[root_e])
    ref = _brute(rg, h.support[root_r], eg, esup, U_root, k)
    assert np.all(np.abs(got - ref) <= 5e-3 * np.abs(ref).max()), (got - ref) / np.abs(ref).max()


@pytest.mark.slow
def test_cornell_box_mgf_galerkin_runs_every_pass_with_a_finite_residual_float32():
    """float32, M1, eps 0.1, min_area 0.04 (the coarsest setting that stopped after 2 passes with residual
    NaN: 82 of its power links had NaN rows): every pass's linear residual is finite and below the float32
    tolerance, B is finite, the refine / solve loop converges, and the balance holds: absorbed + escaped =
    emitted within 1e-4 (float32 sums), with what the closed box books as escaped between 0 and 5 % of the
    emission (measured 1.9-2.7 % per channel: the kernel's q x q rule on links that are not exact)."""
    scene = wj.load_scene(SCENES / "cornell_box.mgf")
    cfg = wj.SolverConfig(method="galerkin", basis="M1", eps=1e-1, min_area=4e-2, dtype="float32")
    with warnings.catch_warnings():
        warnings.simplefilter("error", ConvergenceWarning)
        sol = wj.solve(scene, cfg)
    s = sol.stats
    res = [p["residual"] for p in sol.history]
    assert s["converged"] and s["stop_reason"] == "tolerance" and s["passes"] >= 3, (s["stop_reason"], res)
    assert np.all(np.isfinite(res)) and max(res) <= 1e-4, res
    h = sol.hierarchy
    assert np.isfinite(h.B[: h.size]).all()
    em, ab, esc = (np.asarray(s[f"{k}_power"]) for k in ("emitted", "absorbed", "escaped"))
    assert np.all(np.abs(em - ab - esc) <= 1e-4 * em), (em - ab - esc) / em
    assert np.all((esc >= 0) & (esc <= 0.05 * em)), esc / em


def test_galerkin_raises_on_a_non_finite_linear_solve_float64(monkeypatch, x64):
    """float64: a linear solve that comes back with a NaN residual stops the Galerkin solve with a
    FloatingPointError naming the scene and the pass, not a truncated solution flagged only as unconverged."""
    from wavjax.transport import FrozenTransport

    lamp = Surface(vertices=np.array([[0.0, 0, 1], [0, 1, 1], [1, 1, 1], [1, 0, 1]]), emission=(1.0,) * 3)
    floor = Surface(vertices=SQUARE_FLOOR, reflectance=(0.5,) * 3)
    good = FrozenTransport.solve_residual

    def nan_residual(self):
        X, _, B = good(self)
        return X, float("nan"), B

    monkeypatch.setattr(FrozenTransport, "solve_residual", nan_residual)
    cfg = wj.SolverConfig(method="galerkin", basis="M1", eps=0.5, min_area=0.2, dtype="float64")
    with pytest.raises(FloatingPointError, match="pass 1's linear solve gave residual nan"):
        wj.solve(Scene([lamp, floor], name="two_squares"), cfg)


def test_frozen_power_link_with_no_defined_power_raises_float64(x64):
    """float64: a power link whose rule has no value (Lambert's formula on a whole leaf lying behind the
    receiver's plane) makes ``exact_power.frozen`` raise FloatingPointError naming the pair, instead of
    handing the frozen transport a NaN row."""
    from types import SimpleNamespace

    scene = Scene([Surface(vertices=SQUARE_FLOOR, emission=(1.0,) * 3), Surface(vertices=FACE)])
    h = Hierarchy(scene, 1, 2)
    root_e, root_r = int(h.roots[0]), int(h.roots[1])
    h.split_regular_many(np.array([root_e]))
    kids = np.array([c for c in range(h.size) if h.surface[c] == 0 and c != root_e])
    far = int(kids[np.argmax(h.geom(kids)[:, 0, 0] + 0.5 * (h.geom(kids)[:, 1, 0] + h.geom(kids)[:, 2, 0]))])
    shot = SimpleNamespace(
        receiver=np.array([root_r]),
        exact=np.array([True]),
        power_emitter=np.array([far]),
        power_receiver=np.array([root_r]),
        power_rule=np.array([exact_power.LEAF], np.uint8),
    )
    with pytest.raises(FloatingPointError, match=f"source node {far} -> receiver node {root_r}, rule 1"):
        exact_power.frozen(h, [shot], 1, 2, np.float64)
    shot.power_rule = exact_power.rule_for(h, shot.power_emitter, shot.power_receiver, True)  # POLY_LEAF: zero
    _, _, _, _, K = exact_power.frozen(h, [shot], 1, 2, np.float64)
    assert shot.power_rule[0] == exact_power.POLY_LEAF and np.all(K == 0.0)
