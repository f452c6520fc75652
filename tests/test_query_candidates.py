"""The per-link candidate occluders a visibility query hands its backend (``Solver.link_candidates``, one array
pass over (link, candidate) entries) and the ray backend's row pieces, against the per-pair loops they replaced.

Reference (numpy float64 boxes, integer indices: exact): for each link, the shaft candidates of its surface pair
(``Solver._pair_candidates``, cached per pair) whose triangle boxes meet the link's box (the emitter node's and
receiver node's corners), in the pair's order, as the per-pair loop of ``query_visibility`` made them. Links
are random pairs of nodes (roots, children, grandchildren) of a 120-polygon part of the office room.
The ray test: V of a query with the links of each candidate width in power-of-two row pieces
(``padding.row_pieces``) equals V with each width in one padded call (float32 kernel, bit for bit).
"""

from __future__ import annotations

import numpy as np
import pytest

import wavjax as wj
from wavjax import solver as solver_mod
from wavjax.scenes.office import office_room
from wavjax.solver import Solver
from wavjax.visibility import backends, culling
from wavjax.visibility.candidates import LinkCandidates

UNIT = np.array([[0, 0], [1, 0], [0, 1], [1, 1]], float)


@pytest.fixture(scope="module")
def setup():
    surfs = list(office_room().surfaces)[:120]
    scene = wj.Scene(surfs, [wj.PointLight((1.0, 1.0, 2.5), (10.0,) * 3, name="light")])
    sol = Solver(scene, wj.SolverConfig(eps=0.1, min_area=0.1))
    h = sol.h
    rng = np.random.default_rng(5)
    nodes = {}  # surface -> its nodes (root, its children, one child's children)
    for s in range(len(surfs)):
        root = int(h.roots[s])
        kids = h.split_regular(root) if s % 3 else np.zeros(0, np.int64)
        grand = h.split_regular(int(kids[0])) if len(kids) and s % 2 else np.zeros(0, np.int64)
        nodes[s] = np.concatenate([[root], kids, grand]).astype(np.int64)
    s = rng.integers(0, len(surfs), 900)
    r = rng.integers(0, len(surfs), 900)
    s, r = s[s != r], r[s != r]
    e = np.array([rng.choice(nodes[i]) for i in s.tolist()])
    rr = np.array([rng.choice(nodes[i]) for i in r.tolist()])
    return sol, surfs, s, e, rr


def reference(sol, surfs, s, e, r):
    """Each link's candidates by the per-pair loop (boxes by float64 corners)."""
    h = sol.h
    out = []
    for si, ei, ri in zip(s.tolist(), e.tolist(), r.tolist(), strict=True):
        rs = int(h.surface[ri])
        cand = sol._pair_candidates((si, rs), surfs[si].vertices, surfs[rs].vertices, [si, rs])
        pts = np.concatenate([h.origin[n] + UNIT[:, :1] * h.u[n] + UNIT[:, 1:] * h.v[n] for n in (ei, ri)])
        ok = culling.boxes_overlap(pts.min(0)[None], pts.max(0)[None], sol.tri_lo[cand], sol.tri_hi[cand])[0]
        out.append(np.asarray(cand, np.int64)[ok])
    return out


class Capture:
    """A backend that records the candidates a query hands it (no rays)."""

    queries, per_channel = True, False

    def __init__(self):
        self.got = []

    def fill(self, solver, V, x, e_idx, r_idx, need, per_link, counts, light_pos, channels=False):
        self.got.append((np.asarray(need), LinkCandidates.of(per_link)))


@pytest.mark.parametrize("chunk", [None, 97])
def test_query_candidates_equal_the_per_pair_loop_float64(setup, monkeypatch, chunk):
    """query_visibility's per-link candidates (through link_candidates, in entry chunks or not) are exactly the
    per-pair loop's, for links of many surface pairs at once (the batched shaft test) and per pair."""
    sol, surfs, s, e, r = setup
    if chunk:
        monkeypatch.setattr(solver_mod, "LINK_ENTRY_CHUNK", chunk)
    ref = reference(sol, surfs, s, e, r)
    cap = Capture()
    real, sol.vis = sol.vis, cap
    try:
        sol._pair_cache = {}  # the query fills its pairs itself (fill_pair_candidates: >= 16 new pairs)
        sol.query_visibility(e, r, s)
        ((need, per_link),) = cap.got
        np.testing.assert_array_equal(need, np.nonzero([len(c) for c in ref])[0])
        for li in range(len(s)):
            np.testing.assert_array_equal(per_link[li], ref[li])
        cap.got.clear()
        sol.query_visibility(e[:5], r[:5], s[:5])  # few pairs: per pair (cached now)
        ((need5, per5),) = cap.got
        for li in range(5):
            np.testing.assert_array_equal(per5[li], ref[li])
    finally:
        sol.vis = real
    assert sum(len(c) for c in ref) > 1000 and sum(len(c) == 0 for c in ref) > 10
    rs = sol.h.surface[r].tolist()
    pair_total = sum(len(sol._pair_cache[(si, ri)]) for si, ri in zip(s.tolist(), rs, strict=True))
    assert sum(len(c) for c in ref) < 0.9 * pair_total  # the links' boxes cull: the box test is exercised


def test_link_candidates_empty_and_all_culled_float64(setup):
    """No link, links whose pairs have no candidates, and boxes meeting none: empty runs, right lengths."""
    sol, *_ = setup
    groups = LinkCandidates.of([np.zeros(0, np.int64), np.array([0, 1, 2])])
    c = sol.link_candidates(np.zeros(0, np.int64), groups, np.zeros((0, 3)), np.zeros((0, 3)))
    assert len(c) == 0 and len(c.flat) == 0
    far = np.full((2, 3), 1e6)
    c = sol.link_candidates(np.array([0, 1]), groups, far, far + 1)
    np.testing.assert_array_equal(c.counts, [0, 0])


def test_ray_row_pieces_give_the_same_v_float32(setup, monkeypatch):
    """V of a ray query with each candidate width in power-of-two row pieces equals V with one padded call per
    width (the float32 kernel, every entry bit for bit)."""
    sol, surfs, s, e, r = setup
    V_new = sol.query_visibility(e, r, s)
    monkeypatch.setattr(backends, "row_pieces", lambda n, minimum=16: [n] if n else [])
    V_one = sol.query_visibility(e, r, s)
    assert V_new.shape == (len(s), len(sol.st_q) + len(sol.st_t))
    np.testing.assert_array_equal(V_new, V_one)
    assert np.sum(V_new < 1) > 100  # occluded points were tested
