"""LEVEL power rows (``exact_power.level_rows``): one power link per exact link from an inner emitter, its row the
leaves' rows pushed up to the emitter's level. All float64.

References: the per-leaf power links of the same links (``exact_power.current(..., level=False)``, rows by
``exact_power.power_rows``) applied to the leaves' coefficients that the hierarchy's own splits pushed down from
the emitter's; the hierarchy's push-pull (``Hierarchy.push_pull``) for the pull the operator applies the row to;
a fresh ``wj.freeze`` of a Galerkin solution for the rows the solution keeps.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_galerkin import _closed_room

import wavjax as wj
from wavjax import exact_power
from wavjax.hierarchy import Hierarchy
from wavjax.scene import Scene, Surface
from wavjax.supports import SupportEdges

TOL = {
    "rows": 1e-12,  # LEVEL row . c against the per-leaf rows . pushed leaves, relative to the largest power
    "pull": 1e-12,  # pull of the pushed coefficients against c, relative to max |c|
    "partition": 5e-3,  # LEVEL rows on leaves one level finer, relative to the largest power (the rule's error)
    "freeze": 1e-8,  # a fresh freeze's B against the Galerkin solution's (the same rows, GMRES to 1e-11)
}


def _hierarchy(rng, k=3, q=3):
    """A lamp square facing down and a triangular floor (masked support) with random coefficients, both split
    unevenly (root, then two of its children: leaves at two depths, the floor's partly empty), a wall at x = 1
    facing -x (whole) and a
    wall at x = 0.5 facing +x whose plane the lamp's leaves cross (polygon rules clipped at it)."""
    lamp = Surface(vertices=np.array([[0.0, 0, 1], [0, 1, 1], [1, 1, 1], [1, 0, 1]]), emission=(1.0,) * 3)
    floor = Surface(vertices=np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]), reflectance=(0.5,) * 3)
    wall = Surface(vertices=np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.8], [1.0, 1.0, 0.8], [1.0, 1.0, 0.0]]))
    tilt = Surface(vertices=np.array([[0.5, 0.0, 0.2], [0.5, 1.0, 0.2], [0.5, 1.0, 0.8], [0.5, 0.0, 0.8]]))
    h = Hierarchy(Scene([lamp, floor, wall, tilt]), k, q)
    n2 = k * k
    c = rng.uniform(-0.3, 0.3, (2, n2, 3))
    c[:, 0] = 2.0
    h.B[h.roots[:2]] = c
    h.split_regular_many(h.roots[:2])
    for root in h.roots[:2]:
        kids = np.nonzero((h.parent[: h.size] == root) & ~h.empty[: h.size])[0]
        h.split_regular_many(kids[:2])
    return h, SupportEdges(h), c


def test_level_rows_deliver_the_per_leaf_power_of_the_emitters_function_float64(rng, x64):
    """float64, M3: for links from inner emitters (a whole lamp, a masked floor) onto whole, masked and crossing
    receivers, the LEVEL row . the emitter's coefficients equals the sum of its per-leaf power links' rows . the
    leaves' coefficients (pushed down by the splits) to 1e-12 relative, with the leaf rows computed or taken from
    the hierarchy's caches; the pull of the pushed coefficients (what the operator applies the row to) is the
    emitter's own."""
    h, se, c = _hierarchy(rng)
    lamp, floor, wall, tilt = (int(i) for i in h.roots)
    e = np.array([lamp, lamp, lamp, floor, floor])
    r = np.array([floor, wall, tilt, lamp, wall])
    src, rec, rule = exact_power.current(h, e, r)  # the per-leaf power links
    assert len(src) > len(e) and np.isin(rule, (exact_power.LEAF, exact_power.POLY, exact_power.POLY_LEAF)).all()
    assert (rule == exact_power.POLY_LEAF).any() and (rule == exact_power.POLY).any()
    rows = exact_power.power_rows(h, src, rec, rule, h.k, h.q, se)
    assert np.isfinite(rows).all()
    per_leaf = np.zeros((len(e), 3))
    link = np.concatenate([np.full(n, i) for i, n in enumerate(exact_power.refine.leaves_under(h, e)[0])])
    np.add.at(per_leaf, link, np.einsum("ma,mac->mc", rows, h.B[src]))
    s2, r2, rule2 = exact_power.current(h, e, r, level=True)
    assert np.array_equal(s2, e) and np.array_equal(r2, r) and (rule2 == exact_power.LEVEL).all()
    lv = exact_power.power_rows(h, s2, r2, rule2, h.k, h.q, se)
    cached = exact_power.cached_power_rows(h, se, s2, r2, rule2, h.q)
    scale = np.max(np.abs(per_leaf))
    for got in (lv, cached):
        level = np.einsum("ma,mac->mc", got, h.B[e])
        assert np.max(np.abs(level - per_leaf)) < TOL["rows"] * scale
    assert np.max(np.abs(cached - lv)) < TOL["rows"] * np.max(np.abs(lv))
    # the operator applies the row to the emitter's pulled coefficients: pull(push(c)) = c, masked splits too
    R = np.zeros_like(h.B[: h.size])
    R[h.roots[:2]] = c
    dB = h.push_pull(R, h.roots)
    assert np.max(np.abs(dB[h.roots[:2]] - c)) < TOL["pull"] * np.max(np.abs(c))


def test_cached_level_rows_use_the_leaves_the_checks_saw_float64(rng, x64):
    """float64, M3: once the leaves' rows are in the hierarchy's caches (as the oracle's checks leave them), leaves
    split afterwards need no new rows: the cached LEVEL rows take each split leaf's made row (no cache miss) and
    equal the rows on the earlier leaves bit for bit; on the new leaves they differ by the rule's error only."""
    h, se, _ = _hierarchy(rng)
    lamp, floor, wall, tilt = (int(i) for i in h.roots)
    e = np.array([lamp, lamp, lamp, floor, floor])
    r = np.array([floor, wall, tilt, lamp, wall])
    src, rec, rule = exact_power.current(h, e, r)
    exact_power.cached_power_rows(h, se, src, rec, rule, h.q)  # what the checks make
    s2, r2, rule2 = exact_power.current(h, e, r, level=True)
    before = exact_power.cached_power_rows(h, se, s2, r2, rule2, h.q)
    misses = sum(getattr(h, a).misses for a in ("_pair_rows", "_area_rows"))
    # split every leaf of both emitters once more: their coefficients pushed by the splits
    counts, under = exact_power.refine.leaves_under(h, h.roots[:2])
    h.split_regular_many(under)
    assert exact_power.refine.leaves_under(h, h.roots[:2])[0].sum() > counts.sum()
    after = exact_power.level_rows(h, se, s2, r2, h.q, cached=True)
    assert sum(getattr(h, a).misses for a in ("_pair_rows", "_area_rows")) == misses
    assert np.array_equal(after, before)
    # on the new leaves: the same integral by the leaves' rules on a finer partition, within the q x q rule's error
    # one level coarser (2.5e-3 of the largest power here, on the lamp's leaves 0.2 m from the wall)
    fresh = exact_power.level_rows(h, se, s2, r2, h.q)
    scale = np.max(np.abs(np.einsum("ma,mac->mc", fresh, h.B[e])))
    assert np.max(np.abs(np.einsum("ma,mac->mc", after - fresh, h.B[e]))) < TOL["partition"] * scale


def _assert_freezes_and_agrees(scene, sol, other, eps: float) -> None:
    """A fresh ``freeze`` of sol gives its B to TOL["freeze"] on every reflector, and sol agrees with other within
    the modes' tolerance (3 eps relative L2 per surface)."""
    from wavjax.reference.converged import relative_l2

    fr = wj.freeze(sol)
    for i, srf in enumerate(scene.surfaces):
        if srf.is_emitter:
            continue
        pts = sol.surface_points(i, 6)
        ref = sol.radiosity(pts, i)
        B = np.asarray(fr.radiosity(fr.locate(pts, i)))
        assert np.max(np.abs(B - ref)) < TOL["freeze"] * np.max(np.abs(ref)), srf.name
        assert relative_l2(ref, other.radiosity(pts, i)) < 3 * eps, srf.name


@pytest.mark.slow  # two galerkin solves of a closed room
def test_galerkin_with_level_rows_freezes_to_itself_and_agrees_with_per_leaf_float64(x64, monkeypatch):
    """float64: a Galerkin solve with LEVEL rows keeps them on its links, so a fresh ``freeze`` gives its B to
    1e-8; against the per-leaf power links, B agrees within the modes' tolerance (3 eps relative L2 per surface)
    and the energy balance holds."""
    scene = _closed_room()
    cfg = wj.SolverConfig(method="galerkin", dtype="float64", eps=1e-2, min_area=1e-2)
    monkeypatch.setattr(exact_power, "LEVEL_ROWS", False)
    leaf = wj.solve(scene, cfg)
    monkeypatch.setattr(exact_power, "LEVEL_ROWS", True)
    lev = wj.solve(scene, cfg)
    rules = np.concatenate([sl.power_rule for sl in lev.links if sl.power_rule is not None])
    assert (rules == exact_power.LEVEL).any()
    _assert_freezes_and_agrees(scene, lev, leaf, cfg.eps)
    s = lev.stats
    emitted = np.asarray(s["emitted_power"])
    assert s["converged"] and np.all(np.abs(np.asarray(s["balance_residual"])) <= 1e-8 * emitted)


@pytest.mark.slow  # two galerkin solves of a closed room
def test_galerkin_skips_the_last_solve_after_a_handful_of_refined_links_float64(x64, monkeypatch):
    """float64: with ``galerkin.SKIP_REFINED`` set, a pass refining at most that fraction of the links ends the
    solve on the last linear solve's B: stats say how many links were skipped, a fresh ``freeze`` of the solution
    (the links that were solved) gives its B to 1e-8, and B agrees with the solve that re-solves within the modes'
    tolerance (3 eps relative L2 per surface)."""
    from wavjax import galerkin

    scene = _closed_room()
    cfg = wj.SolverConfig(method="galerkin", dtype="float64", eps=1e-2, min_area=1e-2)
    full = wj.solve(scene, cfg)
    hist = [p["refined"] for p in full.history]
    links = [p["links"] for p in full.history]
    # the smallest later pass's refinements as a fraction of its links: the threshold that skips it
    frac = min(r / n for r, n in zip(hist[2:], links[2:], strict=True) if r > 0)
    monkeypatch.setattr(galerkin, "SKIP_REFINED", frac)
    skip = wj.solve(scene, cfg)
    g = skip.stats["galerkin"]
    assert g["skipped"] > 0 and skip.stats["converged"] and skip.stats["passes"] < full.stats["passes"]
    _assert_freezes_and_agrees(scene, skip, full, cfg.eps)


def test_level_tol_is_the_links_share_of_eps_of_the_emitted_power_float64():
    """float64: ``level_tol`` is LEVEL_SHARE * eps * emitted / leaving per channel (0 where nothing is emitted), so
    links within it, summed, move at most LEVEL_SHARE * eps of the emitted power; bad input is a ValueError."""
    tol = exact_power.level_tol(1e-2, [2.0, 1.0, 0.0], [2000.0, 4.0, 0.0], share=0.5)
    assert np.allclose(tol, [0.5 * 1e-2 * 2 / 2000, 0.5 * 1e-2 / 4, 0.0], rtol=1e-15, atol=0)
    assert np.array_equal(exact_power.level_tol(1e-2, [1.0], [2.0]), [exact_power.LEVEL_SHARE * 1e-2 / 2])
    # a set of links, each within its tolerance, moves at most share * eps * emitted per channel
    rng = np.random.default_rng(3)
    P_leaf = rng.uniform(0.1, 1.0, (50, 3))
    leaving, emitted = P_leaf.sum(axis=0), np.array([0.02, 0.05, 0.1])
    tol = exact_power.level_tol(1e-3, emitted, leaving)
    P_level = P_leaf * (1 + 0.999 * tol * rng.choice([-1.0, 1.0], (50, 3)))  # within it (rounding apart)
    assert exact_power.level_ok(P_leaf, P_level, tol, np.ones(50, bool)).all()
    moved = np.abs(P_level - P_leaf).sum(axis=0)
    assert np.all(moved <= exact_power.LEVEL_SHARE * 1e-3 * emitted * (1 + 1e-12))
    for bad in (dict(eps=0.0), dict(eps=np.nan), dict(share=-1.0)):
        args = dict(eps=1e-2, emitted=[1.0], leaving=[1.0], share=None) | bad
        with pytest.raises(ValueError, match="level_tol"):
            exact_power.level_tol(**args)
    with pytest.raises(ValueError, match="same channels"):
        exact_power.level_tol(1e-2, [1.0, 1.0], [1.0])
    with pytest.raises(ValueError, match="non-negative"):
        exact_power.level_tol(1e-2, [1.0], [-1.0])


def test_level_ok_takes_a_row_within_the_switch_and_keeps_it_within_the_tolerance_float64():
    """float64: a link without a LEVEL row takes one within LEVEL_SWITCH of tol, one that has it keeps it within
    tol (relative to the per-leaf power, every channel); a channel with no per-leaf power takes none; NaN never."""
    tol = np.array([1e-3, 1e-3, 1e-3])
    s = exact_power.LEVEL_SWITCH
    P_leaf = np.ones((5, 3))
    P_level = np.ones((5, 3))
    P_level[0] += 0.99 * s * 1e-3  # within the switch
    P_level[1] -= 1.01 * s * 1e-3  # past the switch, within tol
    P_level[2, 1] += 1.01e-3  # past tol in one channel
    P_level[3, 2] = np.nan
    P_leaf[4, 0], P_level[4, 0] = 0.0, 1e-30  # no power in a channel: none may come
    assert exact_power.level_ok(P_leaf, P_level, tol).tolist() == [True, False, False, False, False]
    kept = np.ones(5, bool)
    assert exact_power.level_ok(P_leaf, P_level, tol, kept).tolist() == [True, True, False, False, False]
    P_level[4, 0] = 0.0
    assert exact_power.level_ok(P_leaf, P_level, tol)[4]


def test_current_takes_a_level_choice_per_link_float64(rng, x64):
    """float64: ``current(..., level=b[L])`` gives the LEVEL power link of each chosen link from an inner emitter
    and the per-leaf ones of the others (leaf emitters ignore the choice): the same links as ``level=True`` on the
    chosen and ``level=False`` on the rest."""
    h, _, _ = _hierarchy(rng)
    lamp, floor, wall, tilt = (int(i) for i in h.roots)
    leaf = int(np.nonzero((h.n_children[: h.size] == 0) & ~h.empty[: h.size])[0][0])
    e = np.array([lamp, lamp, floor, leaf, floor])
    r = np.array([floor, wall, wall, tilt, lamp])
    pick = np.array([True, False, True, True, False])
    got = exact_power.current(h, e, r, level=pick)
    on = exact_power.current(h, e[pick], r[pick], level=True)
    off = exact_power.current(h, e[~pick], r[~pick], level=False)
    key = lambda t: sorted(zip(*(np.asarray(x).tolist() for x in t), strict=True))  # noqa: E731
    assert key(got) == sorted(key(on) + key(off))
    assert int((got[2] == exact_power.LEVEL).sum()) == 2  # the lamp -> floor and floor -> wall links


@pytest.mark.slow  # two galerkin solves of a stiff closed box
def test_level_rows_move_at_most_their_share_of_eps_in_a_stiff_furnace_float64(x64, monkeypatch):
    """float64, closed furnace at rho 0.99 (bounces amplify a link's error 100x), eps 1e-3: the LEVEL links of the
    solve move at most LEVEL_SHARE * eps of the emitted power (stats), the escaped power stays within the per-leaf
    solve's plus that bound, B within 1 % of E / (1 - rho), and the energy balance holds."""
    from wavjax.reference.exact import furnace_radiosity
    from wavjax.scenes import furnace_box

    cfg = wj.SolverConfig(method="galerkin", dtype="float64", eps=1e-3, min_area=1e-2)
    monkeypatch.setattr(exact_power, "LEVEL_ROWS", False)
    leaf = wj.solve(furnace_box(rho=0.99), cfg)
    monkeypatch.setattr(exact_power, "LEVEL_ROWS", True)
    lev = wj.solve(furnace_box(rho=0.99), cfg)
    s, g = lev.stats, lev.stats["galerkin"]
    emitted = np.asarray(s["emitted_power"])
    bound = exact_power.LEVEL_SHARE * cfg.eps * emitted
    assert g["level_links"] > 0 and s["converged"]
    assert np.all(np.asarray(g["level_change"]) <= bound)
    assert np.all(np.asarray(s["escaped_power"]) <= np.asarray(leaf.stats["escaped_power"]) + bound)
    assert np.all(np.abs(np.asarray(s["balance_residual"])) <= 1e-8 * emitted)
    ref = furnace_radiosity(1.0, 0.99)
    for i in range(6):
        assert np.max(np.abs(lev.radiosity(lev.surface_points(i, 5), i) / ref - 1.0)) < 1e-2, i


@pytest.mark.slow  # two galerkin solves of a closed room
def test_emitter_checks_on_the_made_partition_freeze_to_themselves_and_agree_float64(x64, monkeypatch):
    """float64, closed room, eps 3e-2, LEVEL rows on: with ``oracle.MADE_PARTITION`` (the emitter check sums the
    rows an earlier check made instead of the present leaves) the solve makes fewer power rows than the default
    one (measured 47,330 against 81,090), a fresh ``freeze`` gives its B to 1e-8, B agrees with the default solve
    within the modes' tolerance (3 eps relative L2 per surface; measured 1.5e-4), its LEVEL links move at most
    LEVEL_SHARE * eps of the emitted power and the energy balance holds."""
    from wavjax import oracle

    scene = _closed_room()
    cfg = wj.SolverConfig(method="galerkin", dtype="float64", eps=3e-2, min_area=1e-2)
    sols, made_rows = {}, {}
    for flag in (False, True):
        monkeypatch.setattr(oracle, "MADE_PARTITION", flag)
        sols[flag] = sol = wj.solve(scene, cfg)
        h = sol.hierarchy
        made_rows[flag] = sum(len(getattr(h, a).keys) for a in ("_area_rows", "_pair_rows") if hasattr(h, a))
    assert made_rows[True] < made_rows[False], made_rows
    made = sols[True]
    _assert_freezes_and_agrees(scene, made, sols[False], cfg.eps)
    s, g = made.stats, made.stats["galerkin"]
    emitted = np.asarray(s["emitted_power"])
    assert g["level_links"] > 0 and s["converged"]
    assert np.all(np.asarray(g["level_change"]) <= exact_power.LEVEL_SHARE * cfg.eps * emitted)
    assert np.all(np.abs(np.asarray(s["balance_residual"])) <= 1e-8 * emitted)


def test_block_cache_keeps_put_rows_for_the_next_build_float64(rng):
    """``BlockCache.put_rows`` / ``rows_of``: rows put are found bit for bit by (source, receiver, rule), rows
    already held are kept (not replaced), other keys and another row width are not found."""
    from wavjax.transport import BlockCache

    bc = BlockCache()
    lv = exact_power.LEVEL
    a = rng.normal(size=(2, 9))
    bc.put_rows([5, 3], [7, 7], [lv, lv], a)
    bc.put_rows([3, 8], [7, 7], [lv, lv], rng.normal(size=(2, 9)) + 10)  # (3, 7) is held: kept
    got, found = bc.rows_of([3, 5, 9, 5], [7, 7, 7, 7], [lv, lv, lv, exact_power.LEAF], 9)
    assert found.tolist() == [True, True, False, False]
    assert np.array_equal(got[0], a[1]) and np.array_equal(got[1], a[0]) and np.isnan(got[2:]).all()
    assert bc.rows_of([8], [7], [lv], 9)[1].all() and not bc.rows_of([8], [7], [lv], 4)[1].any()
