"""The Galerkin passes' visibility queries of a batch's new links in one backend call for every emitter
surface (``galerkin.BATCH_VISIBILITY``), against the reference path (one ``Solver._visibility`` call per
emitter surface): the same visible fractions, bit for bit (float32 ray backend, the solve's dtype), on the MGF
Cornell box's root links and their children (two blocks occlude, the supports of six surfaces are masked)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import shapely

import wavjax as wj
from wavjax import polygon_power
from wavjax.galerkin import GalerkinSolver
from wavjax.hierarchy import Hierarchy
from wavjax.solver import Solver

SCENES = Path(__file__).resolve().parent.parent / "configs" / "scenes"


def _links(solver):
    """Root links between facing surfaces and the links of every root's children to the other roots."""
    area, _ = solver._initial_links()
    e, r = area.e, area.r
    h = solver.h
    solver._split(np.unique(r))
    kids = np.nonzero(h.parent[: h.size] >= 0)[0]
    rec = np.repeat(kids, len(h.roots))
    emi = np.tile(h.roots, len(kids))
    keep = h.surface[emi] != h.surface[rec]
    return np.concatenate([e, emi[keep]]), np.concatenate([r, rec[keep]])


def test_batched_visibility_equals_one_query_per_emitter_surface_float32():
    """float32 (the ray kernel's dtype), M2: every link's V row of the batched query equals its surface's own
    query exactly, with occluded, partly visible and culled links among them."""
    scene = wj.load_scene(SCENES / "cornell_box.mgf")
    cfg = wj.SolverConfig(method="galerkin", basis="M2", eps=0.1, min_area=1e-2, dtype="float32")
    solver = GalerkinSolver(scene, cfg)
    e, r = _links(solver)
    es = solver.h.surface[e]
    got = solver.query_visibility(e, r, es)
    want = np.zeros_like(got)
    for s in np.unique(es):
        sel = es == s
        want[sel] = Solver._visibility(solver, e[sel], r[sel], int(s))
    assert len(e) > 1500 and np.unique(es).size > 10
    assert (want < 1).any() and (want == 0).any() and (want == 1).all(axis=1).any()  # every kind of link
    np.testing.assert_array_equal(got, want)


def test_whole_rule_is_the_shapely_rule_of_the_unit_square_float64():
    """float64: a whole node's polygon rule (``polygon_power.whole_rule``, shared, read-only) is the
    ``_support_rule`` of the unit square, bit for bit, for q = 3 and 4; ``node_rule`` of a whole node returns it
    and of a masked node its own support's rule."""
    tri = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    sq = np.array([[0.0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]])
    scene = wj.Scene([wj.Surface(vertices=tri, emission=(1.0,) * 3), wj.Surface(vertices=sq)])
    for q in (3, 4):
        st, w = polygon_power.whole_rule(q)
        st0, w0 = polygon_power._support_rule(shapely.box(0.0, 0.0, 1.0, 1.0), q)
        np.testing.assert_array_equal(st, st0)
        np.testing.assert_array_equal(w, w0)
        assert not st.flags.writeable and not w.flags.writeable
        assert abs(w.sum() - 1.0) < 1e-14
        h = Hierarchy(scene, 3, q)
        t_root, s_root = int(h.roots[0]), int(h.roots[1])
        polygon_power._node_rules(h, np.array([t_root, s_root]), q)
        assert polygon_power.node_rule(h, s_root, q)[1] is w
        st_t, w_t = polygon_power.node_rule(h, t_root, q)
        st1, w1 = polygon_power._support_rule(h.support[t_root], q)
        np.testing.assert_array_equal(st_t, st1)
        np.testing.assert_array_equal(w_t, w1)
        assert abs(w_t.sum() - 0.5) < 1e-12  # the triangle's half of its parallelogram
