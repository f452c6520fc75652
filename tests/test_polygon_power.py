"""Exact power into and from masked supports (wavjax.polygon_power) and its power links. All float64.

References: a brute-force emitter integral of the point-to-polygon Lambert term (collapsed Gauss rule of
order 240 on an exact triangulation of the emitter's support: within 1e-8 of order 120 on these pairs),
``energy.area_link_power`` on the same rule for whole parallelograms, and energy conservation in closed boxes
whose walls are triangles (every form factor sum is one: a shot's power must all be delivered).
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from conftest import tol
from test_masked_emitters import _triangle_box

import wavjax as wj
from wavjax import exact_power
from wavjax.basis import legendre_2d
from wavjax.convergence import ConvergenceWarning
from wavjax.energy import _lambert_rows, area_link_power
from wavjax.polygon_power import _support_rule, link_power
from wavjax.quadrature import triangle_rule, triangulate
from wavjax.supports import support_edges
from wavjax.transport import freeze

ARITH = tol("float64", "arith")
SHOT_DELIVERY = tol("float64", "shot_delivery")
REPLAY = tol("float64", "frozen_replay")

TRI = shapely.Polygon([(0, 0), (1, 0), (0, 1)])
TRI2 = shapely.Polygon([(0, 0), (1, 0), (1, 1)])
PENT = shapely.Polygon([(0, 0), (1, 0), (1, 0.6), (0.5, 1), (0, 0.7)])
SQUARE = shapely.box(0, 0, 1, 1)
FLOOR = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])  # z = 0, facing +z
WALL = np.array([[0.0, 0, 0], [0, 1, 0], [0, 0, 1]])  # x = 0, facing +x: meets FLOOR along the y axis
SMALL_WALL = np.array([[0.0, 0.3, 0], [0, 0.2, 0], [0, 0, 0.2]])  # a small patch of WALL touching FLOOR
SMALL_FLOOR = np.array([[0.0, 0.3, 0], [0.2, 0, 0], [0, 0.2, 0]])
CEILING = np.array([[0.2, 0.1, 0.8], [0, 1, 0], [1, 0, 0]])  # z = 0.8, facing -z, apart from FLOOR


def _rule(sup, q):
    return _support_rule(SQUARE if sup is None else sup, q)


def _ours(rg, rsup, eg, esup, U, k, q, E=8):
    def edges(sup):
        e = support_edges(sup)
        out, ok = np.zeros((E, 4)), np.zeros(E)
        out[: len(e)], ok[: len(e)] = e, 1.0
        return out[None], ok[None]

    (re, rok), (ee, eok) = edges(rsup), edges(esup)
    (rs, rw), (es, ew) = _rule(rsup, q), _rule(esup, q)
    return link_power(rg[None], re, rok, rs[None], rw[None], eg[None], ee, eok, es[None], ew[None], U[None], k)[0]


def _brute(rg, rsup, eg, esup, U, k, n=240):
    """int_E U(y) F(y -> R) dy, F Lambert's formula to R's real polygon, on a collapsed rule of order n."""
    st, w = triangle_rule(triangulate(SQUARE if esup is None else esup), n)
    o, u, v = eg
    y = o + st[:, :1] * u + st[:, 1:] * v
    n_e = np.cross(u, v)
    A = np.linalg.norm(n_e)
    poly = np.asarray((SQUARE if rsup is None else rsup).exterior.coords)[:-1]
    ro, ru, rv = rg
    F = _lambert_rows(y[None], (ro + poly[:, :1] * ru + poly[:, 1:] * rv)[None], (n_e / A)[None])[0]
    F = np.where((y - ro) @ np.cross(ru, rv) > 0, F, 0.0)
    u_y = legendre_2d(k, st[:, 0], st[:, 1]) @ U / np.sqrt(A)
    return np.einsum("y,y,yc->c", w, F, u_y) * A


# (receiver, its support, emitter, its support, relative tolerance): patches that share an edge carry the
# form factor's logarithmic edge (largest errors measured over M1-M3: 3.8e-3 where the receiver's slanted
# edge ends on the shared one, 2.6e-3 from a whole square, <= 3.7e-4 otherwise); apart ones are smooth (4e-5)
PAIRS = {
    "tri_to_tri_sharing_an_edge": (WALL, TRI, FLOOR, TRI, 1e-3),
    "pentagon_to_tri_sharing_an_edge": (WALL, TRI, FLOOR, PENT, 1e-3),
    "tri_to_pentagon_sharing_an_edge": (WALL, PENT, FLOOR, TRI, 1e-3),
    "tri_to_slanted_tri_sharing_an_edge": (WALL, TRI2, FLOOR, TRI, 5e-3),
    "whole_to_tri_sharing_an_edge": (WALL, TRI, FLOOR, None, 5e-3),
    "tri_to_whole_sharing_an_edge": (WALL, None, FLOOR, TRI, 1e-3),
    "pentagon_to_small_adjacent_tri": (SMALL_WALL, TRI, FLOOR, PENT, 1e-3),
    "small_tri_to_adjacent_pentagon": (WALL, PENT, SMALL_FLOOR, TRI, 1e-3),
    "pentagon_to_facing_tri_apart": (CEILING, TRI, FLOOR, PENT, 1e-4),
    "tri_to_facing_pentagon_apart": (FLOOR, PENT, CEILING, TRI, 1e-4),
}


@pytest.mark.parametrize("name", sorted(PAIRS))
@pytest.mark.parametrize("k,q", [(1, 2), (2, 3), (3, 3)])
def test_polygon_power_matches_brute_force_float64(name, k, q, rng):
    """float64: the power from a masked emitter (random M1/M2/M3 coefficients, positive mean) into a masked
    receiver's real polygon matches the brute-force emitter integral to the pair's tolerance."""
    rg, rsup, eg, esup, rel = PAIRS[name]
    U = rng.uniform(-0.3, 0.3, (k * k, 3))
    U[0] = 2.0
    got, ref = _ours(rg, rsup, eg, esup, U, k, q), _brute(rg, rsup, eg, esup, U, k)
    assert np.all(np.abs(got - ref) <= rel * np.abs(ref).max()), (got - ref) / np.abs(ref).max()


def test_whole_parallelograms_equal_area_link_power_on_the_same_rule_float64(rng):
    """float64: whole supports (the unit square as a polygon) give energy.area_link_power's number on the same
    emitter and receiver rule, to rounding, over the emitter (apart) and over the receiver (a larger emitter)."""
    k, q = 3, 3
    st, w = _rule(None, q)
    U = rng.uniform(-0.3, 0.3, (k * k, 3))
    U[0] = 2.0
    big_floor = FLOOR * np.array([[1], [3], [3]])  # 9 times the wall: over the receiver in both
    for rg, eg in ((CEILING, FLOOR), (WALL, FLOOR), (WALL, big_floor)):
        ref = area_link_power(rg[None], eg[None], U[None], np.ones((1, len(w))), k, st, w)[0]
        got = _ours(rg, None, eg, None, U, k, q)
        np.testing.assert_allclose(got, ref, rtol=1e-12)


def test_padded_polygon_and_front_test_float64(rng):
    """float64: a triangle given with its last vertex repeated (a zero-length edge) sends the same power; a
    receiver partly behind the emitter's plane gets NaN (Lambert's formula does not apply), as area_link_power."""
    k, q = 2, 3
    U = rng.uniform(0.1, 1.0, (k * k, 3))
    padded = shapely.Polygon([(0, 0), (1, 0), (0, 1), (0, 1)])
    np.testing.assert_allclose(
        _ours(WALL, padded, FLOOR, TRI, U, k, q), _ours(WALL, TRI, FLOOR, TRI, U, k, q), rtol=ARITH
    )
    through = np.array([[0.5, 0, -0.5], [0, 1, 0], [0, 0, 1]])  # crosses the floor's plane
    assert np.isnan(_ours(through, TRI, FLOOR, TRI, U, k, q)).all()


@pytest.mark.slow  # three solves of 3 shots, 280-300 s each on a shared 2-core machine at load 15
@pytest.mark.parametrize("basis", ["M1", "M2", "M3"])
def test_closed_triangle_box_delivers_every_shot_float64(basis):
    """float64, visibility none, default eps: in a closed 1 m box whose faces are all triangles, each of the
    first three shots (the emitting triangle, then two reflecting triangles, non-constant unshot light) is
    delivered within 0.1 % of its power, the links onto masked receivers by their power links."""
    cfg = wj.SolverConfig(basis=basis, dtype="float64", visibility="none", min_area=4e-3, max_shots=3)
    with pytest.warns(ConvergenceWarning):
        sol = wj.solve(_triangle_box("top_a"), cfg.replace(record_links=True))
    assert len(sol.history) == 3
    for shot in sol.history:
        P, D = np.array(shot["shot_power"]), np.array(shot["delivered"])
        assert np.all(np.abs(D - P) <= SHOT_DELIVERY * P), (shot["shooter"], (D - P) / P)
    rules = set(np.concatenate([sl.power_rule for sl in sol.links]).tolist())
    assert exact_power.POLY in rules


@pytest.mark.slow  # one 4-shot solve, a freeze and a save/load, 60-190 s on a shared 2-core machine
def test_masked_power_links_replay_and_survive_save_float64(tmp_path):
    """float64, M2, closed triangle box, 4 shots: power links onto and from masked supports (POLY, POLY_LEAF)
    are recorded; the frozen transport's replay reproduces the solve, and a saved and loaded solution freezes
    to the same blocks."""
    from wavjax.solution import Solution

    cfg = wj.SolverConfig(basis="M2", eps=3e-2, min_area=1e-2, max_shots=4, record_links=True, dtype="float64")
    with pytest.warns(ConvergenceWarning):
        sol = wj.solve(_triangle_box("top_a"), cfg.replace(visibility="none"))
    rules = np.concatenate([sl.power_rule for sl in sol.links])
    assert {exact_power.POLY, exact_power.POLY_LEAF} <= set(rules.tolist())
    fr = freeze(sol)
    _, B = fr.replay()
    ref = sol.hierarchy.B[fr.leaves]
    assert np.abs(np.asarray(B) - ref).max() <= REPLAY * np.abs(ref).max()
    sol.save(tmp_path / "box")
    loaded = Solution.load(tmp_path / "box")
    for a, b in zip(sol.links, loaded.links, strict=True):
        np.testing.assert_array_equal(a.power_rule, b.power_rule)
    np.testing.assert_array_equal(np.asarray(freeze(loaded).K), np.asarray(fr.K))


@pytest.mark.slow  # a whole solve to shoot_tol, 360 s on a shared 2-core machine at load 15
def test_closed_triangle_box_whole_solve_escapes_under_1e3_float64():
    """float64, M1, visibility none, default eps, min_area 1e-2: the closed box of triangles solved to its
    shoot_tol lets less than 1e-3 of the emitted power escape (measured at min_area 4e-3: 3.3e-5 over 60 shots),
    and the independent energy check agrees."""
    cfg = wj.SolverConfig(basis="M1", dtype="float64", visibility="none", min_area=1e-2)
    st = wj.solve(_triangle_box("top_a"), cfg).stats
    assert st["converged"]
    lost = np.array(st["escaped_power"]) / np.array(st["emitted_power"])
    assert np.all(np.abs(lost) <= 1e-3), lost
    assert np.all(np.abs(st["energy_error"]) <= 1e-3), st["energy_error"]


@pytest.mark.parametrize("k,q", [(1, 2), (3, 3)])
def test_emitter_crossing_the_receivers_plane_float64(k, q, rng, x64):
    """float64: a triangle floor running under a block whose side face (standing on it, facing away from the
    block) receives: the power is that of the floor's part in front of the face (the part behind sees none
    of its front), matching the brute-force integral over that part within 5e-3, the tolerance of PAIRS where
    a receiver's edge ends on the shared line (measured 1.8e-3 M1, 1.9e-3 M3: the face's corners on the
    floor); without the clipped rule Lambert's formula has no value here (the emitter crosses the face's plane)."""
    from wavjax.hierarchy import Hierarchy
    from wavjax.scene import Scene, Surface
    from wavjax.supports import SupportEdges

    floor = Surface(vertices=np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]), reflectance=(0.5,) * 3, emission=(1.0,) * 3)
    face = np.array([[0.3, 0.1, 0.0], [0.3, 0.1, 0.4], [0.3, 0.6, 0.4], [0.3, 0.6, 0.0]])  # x = 0.3, facing -x
    wall = Surface(vertices=face, reflectance=(0.5,) * 3)
    assert wall.normal[0] < 0
    h = Hierarchy(Scene([floor, wall]), k, q)
    e, r = h.roots[[0]], h.roots[[1]]
    U = rng.uniform(-0.3, 0.3, (1, k * k, 3))
    U[0, 0] = 2.0
    got = exact_power.pair_power(h, SupportEdges(h), e, r, U, np.array([exact_power.POLY]), q)[0]
    eg, rg = h.geom(e)[0], h.geom(r)[0]
    g = np.array([eg[1, 0], eg[2, 0]])  # x = o_x + g . (s, t) on the floor's node
    p0 = g * (0.3 - eg[0, 0]) / (g @ g)
    d, inward = np.array([-g[1], g[0]]) / np.linalg.norm(g), -g / np.linalg.norm(g)
    front = shapely.Polygon([p0 - 9 * d, p0 + 9 * d, p0 + 9 * d + 9 * inward, p0 - 9 * d + 9 * inward])  # x <= 0.3
    esup = h.support[int(e[0])].intersection(front)
    rsup = h.support[int(r[0])]
    ref = _brute(rg, rsup, eg, esup, U[0], k)
    assert np.all(np.abs(got - ref) <= 5e-3 * np.abs(ref).max()), (got - ref) / np.abs(ref).max()


def test_pair_rows_cached_equal_the_direct_power_float64(rng, x64):
    """float64: pair_power through the cached rows of each basis function, asked twice and with a repeated
    pair, equals node_link_power on the coefficients themselves to 1e-12 relative, for POLY (apart, and
    crossing the receiver's plane: the clipped rule) and POLY_LEAF; a non-polygon rule gives NaN; the cache
    holds each distinct (source, receiver, rule) once."""
    from wavjax import polygon_power
    from wavjax.hierarchy import Hierarchy
    from wavjax.scene import Scene, Surface
    from wavjax.supports import SupportEdges

    k, q = 3, 3
    floor = Surface(vertices=np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]), reflectance=(0.5,) * 3, emission=(1.0,) * 3)
    face = np.array([[0.3, 0.1, 0.0], [0.3, 0.1, 0.4], [0.3, 0.6, 0.4], [0.3, 0.6, 0.0]])  # crosses under the floor
    ceiling = np.array([[0.0, 0, 0.8], [0, 1, 0.8], [1, 0, 0.8]])  # a triangle facing -z, apart
    top = np.array([[0.0, 0, 0.9], [0, 1, 0.9], [1, 1, 0.9], [1, 0, 0.9]])  # a whole square facing -z
    h = Hierarchy(
        Scene(
            [floor, Surface(vertices=face, reflectance=(0.5,) * 3), Surface(vertices=ceiling), Surface(vertices=top)]
        ),
        k,
        q,
    )
    se = SupportEdges(h)
    f, w, c, t = (int(i) for i in h.roots)
    P, PL = exact_power.POLY, exact_power.POLY_LEAF
    src = np.array([f, c, t, c, f])
    rec = np.array([w, f, f, f, c])
    rule = np.array([P, P, PL, P, exact_power.FINE], np.uint8)
    U = rng.uniform(-0.3, 0.3, (len(src), k * k, 3))
    U[:, 0] = 2.0

    def direct(i):
        s, r = src[[i]], rec[[i]]
        if polygon_power.crosses_plane(h, se, s, r)[0]:
            e_rule = polygon_power.gather_rule([polygon_power.clipped_rule(h, int(s[0]), int(r[0]), q)])
            return polygon_power.node_link_power(h, se, r, s, U[[i]], e_rule, q, e_cut=np.ones(1, bool))[0]
        e_rule = polygon_power.rules(h, s, "node" if rule[i] == P else "leaf", q)
        return polygon_power.node_link_power(h, se, r, s, U[[i]], e_rule, q)[0]

    assert polygon_power.crosses_plane(h, se, src[:1], rec[:1])[0]
    for _ in range(2):  # computed, then from the cache
        got = exact_power.pair_power(h, se, src, rec, U, rule, q)
        for i in range(4):
            ref = direct(i)
            assert np.all(np.isfinite(ref)) and np.abs(ref).max() > 0
            np.testing.assert_allclose(got[i], ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
        assert np.isnan(got[4]).all()
        assert len(h._pair_rows.keys) == 4  # (c, f, POLY) asked twice
    np.testing.assert_allclose(
        got[3], exact_power.pair_power(h, se, src[1:2], rec[1:2], U[3:4], rule[1:2], q)[0], rtol=1e-12
    )


def test_support_rules_of_many_supports_equal_each_alone_float64(rng):
    """float64: the support rules of many supports made together (each level's cells in one shapely call) are
    those of each support alone, to the bit, and their weights sum to the support's area (1e-12): whole,
    triangular, convex, holed (the square less a convex polygon) and empty supports."""
    from wavjax.polygon_power import _support_rules

    sups = [shapely.box(0, 0, 1, 1), shapely.Polygon([(0, 0), (1, 0), (0, 1)]), shapely.Polygon()]
    for i in range(40):
        p = shapely.convex_hull(shapely.MultiPoint(rng.random((int(rng.integers(3, 8)), 2))))
        sups.append(shapely.difference(shapely.box(0, 0, 1, 1), p) if i % 3 == 0 else p)
    together = _support_rules(sups, 3)
    for sp, (st, w) in zip(sups, together, strict=True):
        st1, w1 = _support_rule(sp, 3)
        np.testing.assert_array_equal(st, st1)
        np.testing.assert_array_equal(w, w1)
        assert abs(w.sum() - sp.area) <= 1e-12
