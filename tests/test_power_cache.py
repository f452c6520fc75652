"""The power rows the oracle keeps between Galerkin passes (``exact_power.area_rows``, ``cached_power_rows``;
``oracle.CACHE_ROWS``, ``transport.BlockCache.reuse_oracle``). All float64.

References: ``energy.area_link_power`` on the coefficients themselves (the direct power the oracle computed
before), ``exact_power.power_rows`` (the frozen transport's own rows) and the same Galerkin solve with both
caches off.
"""

from __future__ import annotations

import numpy as np
import pytest

import wavjax as wj
from wavjax import energy, exact_power, oracle
from wavjax.galerkin import GalerkinSolver
from wavjax.hierarchy import Hierarchy
from wavjax.quadrature import fine_square
from wavjax.scene import Scene, Surface
from wavjax.scenes import box_faces, rectangle
from wavjax.supports import SupportEdges

TOL = {
    "rows": 1e-12,  # rows . U against the direct power of U, relative to the largest (float64 rounding)
    "solve": 1e-10,  # B of the cached solve against the uncached one, relative to max |B| (1 ulp rows, GMRES)
}


def _hierarchy(k=3, q=3):
    """A lamp square facing down, a triangular floor (masked support), a wall at x = 1 facing -x (whole) and a
    roof above the lamp, behind its plane."""
    lamp = Surface(vertices=np.array([[0.0, 0, 1], [0, 1, 1], [1, 1, 1], [1, 0, 1]]), emission=(1.0,) * 3)
    floor = Surface(vertices=np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]), reflectance=(0.5,) * 3)
    wall = Surface(vertices=np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.8], [1.0, 1.0, 0.8], [1.0, 1.0, 0.0]]))
    roof = Surface(vertices=np.array([[0.0, 0, 1.2], [0, 1, 1.2], [1, 1, 1.2], [1, 0, 1.2]]))
    h = Hierarchy(Scene([lamp, floor, wall, roof]), k, q)
    h.split_regular_many(h.roots[:2])  # inner lamp and floor roots, their leaves (some masked)
    return h, SupportEdges(h)


def test_area_rows_times_U_are_the_direct_power_and_cached_float64(rng, x64):
    """float64, M3: FINE rows (fine masks of the source: a whole lamp, the masked floor) and LEAF rows (the
    same fine rule over the whole leaf, ``exact_power.leaf_square``) contracted with random coefficients equal
    ``energy.area_link_power`` of those coefficients to 1e-12 relative; asked again (with a repeated pair) they
    come from the cache bit for bit, each distinct pair held once; a receiver behind the source's plane gets
    NaN, as the direct power."""
    h, se = _hierarchy()
    k, q = h.k, h.q
    lamp, floor, wall, roof = (int(i) for i in h.roots)
    kids_l = np.nonzero(h.parent[: h.size] == lamp)[0]
    kids_f = np.nonzero((h.parent[: h.size] == floor) & ~h.empty[: h.size])[0]
    F, L = exact_power.FINE, exact_power.LEAF
    src = np.array([lamp, floor, lamp, kids_l[0], kids_f[1], kids_l[2], lamp, lamp])
    rec = np.array([floor, lamp, wall, floor, lamp, wall, floor, roof])
    rule = np.array([F, F, F, L, L, L, F, F], np.uint8)
    U = rng.uniform(-0.3, 0.3, (len(src), k * k, 3))
    U[:, 0] = 2.0
    rows = exact_power.area_rows(h, se, src, rec, rule, q)
    for r, (st, w) in ((F, fine_square(q)), (L, exact_power.leaf_square(q))):
        sel = np.nonzero(rule == r)[0]
        masks = se.fine_masks(src[sel]) if r == F else np.ones((len(sel), len(w)))  # LEAF: whole leaves
        ref = energy.area_link_power(h.geom(rec[sel]), h.geom(src[sel]), U[sel], masks, k, st, w)
        got = np.einsum("ma,mac->mc", rows[sel], U[sel])
        fin = np.isfinite(ref).all(axis=1)
        np.testing.assert_array_equal(np.isfinite(got).all(axis=1), fin)
        scale = np.abs(ref[fin]).max()
        np.testing.assert_allclose(got[fin], ref[fin], rtol=0, atol=TOL["rows"] * scale)
    assert np.isnan(rows[-1]).all()  # the roof lies behind the lamp's plane: Lambert's formula has no value
    assert np.isfinite(rows[:-1]).all()
    assert np.any(se.fine_masks(np.array([floor]))[0] < 1.0)  # the floor's masks are not all ones
    again = exact_power.area_rows(h, se, src, rec, rule, q)
    np.testing.assert_array_equal(again, rows)
    assert len(h._area_rows.keys) == len(src) - 1  # (lamp, floor, FINE) twice


def test_cached_power_rows_are_power_rows_float64(x64):
    """float64, M3: the power rows through the hierarchy's caches (FINE, LEAF by ``area_rows``; POLY,
    POLY_LEAF by ``pair_rows``), half of them made before by the oracle's calls, equal ``power_rows``' own within
    1e-12 relative, and the other half are kept in the caches (found when asked again)."""
    h, se = _hierarchy()
    q = h.q
    lamp, floor, wall, _ = (int(i) for i in h.roots)
    kids_l = np.nonzero(h.parent[: h.size] == lamp)[0]
    kids_f = np.nonzero((h.parent[: h.size] == floor) & ~h.empty[: h.size])[0]
    leaf_l = kids_l[h.n_children[kids_l] == 0]
    src = np.concatenate([leaf_l, leaf_l, kids_f[:2], [lamp]])
    rec = np.concatenate([np.full(len(leaf_l), wall), np.full(len(leaf_l), wall), [lamp, lamp], [floor]])
    rule = np.concatenate(
        [np.full(len(leaf_l), exact_power.FINE), np.full(len(leaf_l), exact_power.LEAF), [exact_power.POLY] * 2,
         [exact_power.POLY_LEAF]]
    ).astype(np.uint8)  # fmt: skip
    poly = (rule == exact_power.POLY) | (rule == exact_power.POLY_LEAF)
    first = np.arange(len(src)) % 2 == 0  # made by the "oracle" first
    a, p = first & ~poly, first & poly
    exact_power.area_rows(h, se, src[a], rec[a], rule[a], q)
    exact_power.pair_rows(h, se, src[p], rec[p], rule[p], q)
    hits = h._area_rows.hits + h._pair_rows.hits
    got = exact_power.cached_power_rows(h, se, src, rec, rule, q)
    assert h._area_rows.hits + h._pair_rows.hits - hits == int(first.sum())
    ref = exact_power.power_rows(h, src, rec, rule, h.k, q, se)
    assert np.isfinite(got).all()
    np.testing.assert_allclose(got, ref, rtol=0, atol=TOL["rows"] * np.abs(ref).max())
    hits = h._area_rows.hits + h._pair_rows.hits
    np.testing.assert_array_equal(exact_power.cached_power_rows(h, se, src, rec, rule, q), got)
    assert h._area_rows.hits + h._pair_rows.hits - hits == len(src)


def _box() -> Scene:
    """A closed 1 m box (inward faces), a triangular panel leaning on the back wall (a masked support), a block
    on the floor and a lamp under the ceiling."""
    faces = box_faces((0, 0, 0), (1, 1, 1), inward=True, prefix="", reflectance=(0.6, 0.5, 0.4))
    faces += box_faces(
        (0.2, 0.2, 0), (0.5, 0.5, 0.3), inward=False, prefix="cube_", reflectance=(0.5,) * 3, skip=("bottom",)
    )
    tri = np.array([[0.6, 0.95, 0.0], [0.95, 0.95, 0.0], [0.8, 0.7, 0.5]])
    faces.append(Surface(vertices=tri, reflectance=(0.7,) * 3, name="panel"))
    faces.append(
        rectangle((0.5, 0.5, 0.99), (0.15, 0, 0), (0, -0.15, 0), reflectance=(0, 0, 0), emission=(20,) * 3, name="lamp")
    )
    return Scene(faces, name="power_cache_box")


def _solve(scene, cfg, cached: bool):
    oracle.CACHE_ROWS = cached
    try:
        solver = GalerkinSolver(scene, cfg)
        solver.block_cache.reuse_oracle = cached
        return solver.run(), solver
    finally:
        oracle.CACHE_ROWS = True


@pytest.mark.slow  # two galerkin solves, each compiling its shapes: 7 min at load 14
def test_cached_power_rows_give_the_uncached_solve_float64(x64, monkeypatch):
    """float64, M2 galerkin on a closed box with a masked panel: with the oracle's rows kept between passes and
    reused by the operator, the solve makes the same patches, links and passes as with both off, and B equals
    it within 1e-10 of max |B| (rows . U and the operator's rows differ from the direct ones by rounding); the
    caches were used (pairs found in a later pass, power rows taken from the oracle)."""
    cfg = wj.SolverConfig(method="galerkin", basis="M2", eps=5e-2, min_area=2e-2, dtype="float64")
    scene = _box()
    # per-leaf power links: a LEVEL row is made on the partition of the rows the caches hold (the leaves the
    # oracle's checks saw, ``exact_power.made_partition``), so with the caches off it is another rule (its own
    # tests: tests/test_level_rows.py)
    monkeypatch.setattr(exact_power, "LEVEL_ROWS", False)
    off, _ = _solve(scene, cfg, False)
    on, solver = _solve(scene, cfg, True)
    for key in ("patches", "links", "passes"):
        assert on.stats[key] == off.stats[key], key
    assert on.stats["passes"] >= 2
    B0, B1 = off.hierarchy.B[: off.hierarchy.size], on.hierarchy.B[: on.hierarchy.size]
    np.testing.assert_allclose(B1, B0, rtol=0, atol=TOL["solve"] * np.abs(B0).max())
    assert solver.h._area_rows.hits > 0 and solver.block_cache.oracle_rows > 0
    assert getattr(off.hierarchy, "_area_rows", None) is None


def test_clipped_rules_made_together_equal_each_alone_float64():
    """float64: the clipped rules of a floor's 16 leaves (in front of, crossing and behind a face standing on it)
    and of the root, made in one ``polygon_power.clipped_rules`` call, equal ``clipped_rule`` one at a time on
    another hierarchy of the same scene, bit for bit; asked again they come from the cache."""
    from wavjax import polygon_power

    face = np.array([[0.3, 0.1, 0.0], [0.3, 0.1, 0.4], [0.3, 0.6, 0.4], [0.3, 0.6, 0.0]])
    floor = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])  # a triangle: masked supports, some leaves empty

    def tree():
        h = Hierarchy(Scene([Surface(vertices=floor, emission=(1.0,) * 3), Surface(vertices=face)]), 3, 3)
        h.split_regular_many(h.roots[:1])
        h.split_regular_many(np.nonzero(h.parent[: h.size] == h.roots[0])[0])
        return h

    h1, h2 = tree(), tree()
    nodes = np.nonzero(h1.surface[: h1.size] == 0)[0]
    r = int(h1.roots[1])
    pairs = [(int(i), r) for i in nodes] + [(int(nodes[0]), r)]
    together = polygon_power.clipped_rules(h1, pairs, 3)
    for (i, _), (st, w) in zip(pairs, together, strict=True):
        st2, w2 = polygon_power.clipped_rule(h2, i, r, 3)
        np.testing.assert_array_equal(st, st2)
        np.testing.assert_array_equal(w, w2)
    assert any(len(w) == 0 for _, w in together) and any(len(w) > 0 for _, w in together)
    again = polygon_power.clipped_rules(h1, pairs, 3)
    assert all(a[0] is b[0] for a, b in zip(again, together, strict=True))
