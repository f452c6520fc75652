"""Shaft candidates of many pairs at once (wavjax.visibility.culling.ShaftBatch), numpy float64.

Reference: ``culling.shaft_candidates`` pair by pair (the per-pair path the solver used), given every triangle not
owned by the pair's two polygons, as ``Solver._pair_candidates`` does (its sorted pre-search only narrows that
list to a superset of the box test). The batch must give exactly the same candidate sets, ascending, on: random
pairs of the furnished office room (facing pairs, as galerkin's first links, and arbitrary ones), the shafts of
tests/test_culling.py (random quads, a skewed shaft, a flat shaft), the coplanar strips of
tests/test_visibility_coplanar.py and a plate lying on a floor (the contact rule), and a non-convex polygon
(done per pair inside the batch, counted).
"""

from __future__ import annotations

import numpy as np
import pytest
from test_culling import random_quad

from wavjax.geometry import triangulate_surface
from wavjax.scenes.office import office_room
from wavjax.scenes.primitives import rectangle
from wavjax.visibility import culling

SQ = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])


def pad(polys):
    """Polygons padded by repeating their last vertex: f[S, V, 3], i[S]."""
    V = max(len(p) for p in polys)
    verts = np.stack([np.concatenate([p, np.repeat(p[-1:], V - len(p), 0)]) for p in polys]).astype(float)
    return verts, np.array([len(p) for p in polys])


def per_pair(polys, tris, owner, a, b):
    """The reference: shaft_candidates of each pair over the triangles not owned by its polygons."""
    out = []
    for i, j in zip(a.tolist(), b.tolist(), strict=True):
        ids = np.nonzero((owner != i) & (owner != j))[0]
        out.append(culling.shaft_candidates(polys[i], polys[j], tris[ids], ids))
    return out


def check_same(polys, tris, owner, a, b):
    verts, nv = pad(polys)
    flat, start, counts, fb = culling.ShaftBatch(verts, nv, tris, owner).candidates(a, b)
    ref = per_pair(polys, tris, owner, a, b)
    differ = [p for p in range(len(a)) if not np.array_equal(flat[start[p] : start[p] + counts[p]], ref[p])]
    assert differ == [], f"pairs {[(int(a[p]), int(b[p])) for p in differ[:5]]} differ from shaft_candidates"
    return ref, fb


@pytest.fixture(scope="module")
def office():
    surfs = office_room().surfaces
    polys = [s.vertices for s in surfs]
    tri = [triangulate_surface(s) for s in surfs]
    tris = np.concatenate(tri)
    owner = np.concatenate([np.full(len(t), i) for i, t in enumerate(tri)])
    normals = np.stack([s.normal for s in surfs])
    centres = np.stack([s.vertices.mean(axis=0) for s in surfs])
    return polys, tris, owner, normals, centres


def test_office_facing_pairs_same_candidates_float64(office):
    polys, tris, owner, normals, centres = office
    rng = np.random.default_rng(1)
    n = len(polys)
    a, b = rng.integers(0, n, 6000), rng.integers(0, n, 6000)

    # some vertex of b in front of a's plane and of a in front of b's (galerkin's first links)
    def front(x, y):
        return np.array([np.max((polys[j] - centres[i]) @ normals[i]) > 1e-9 for i, j in zip(x, y, strict=True)])

    keep = (a != b) & front(a, b) & front(b, a)
    a, b = a[keep][:400], b[keep][:400]
    assert len(a) == 400
    ref, fb = check_same(polys, tris, owner, a, b)
    assert sum(len(r) > 0 for r in ref) > 200  # the pairs do have candidates (and some have none)
    assert fb < 40  # the batch itself did most of them


def test_office_arbitrary_pairs_same_candidates_float64(office):
    """Any pairs, facing or not, coplanar ones included (the floor's parts, a wall's parts)."""
    polys, tris, owner, normals, _ = office
    rng = np.random.default_rng(2)
    n = len(polys)
    a, b = rng.integers(0, n, 300), rng.integers(0, n, 300)
    # pairs of polygons in one plane: a flat shaft, Qhull fails, the box test alone (done per pair)
    off = np.array([normals[i] @ polys[i][0] for i in range(n)])
    key = np.round(np.concatenate([normals, off[:, None]], axis=1), 9)
    _, grp = np.unique(key, axis=0, return_inverse=True)
    grp = grp.ravel()
    co = [(i, j) for g in np.unique(grp) for i in np.nonzero(grp == g)[0][:3] for j in np.nonzero(grp == g)[0][:3]]
    co = np.array([p for p in co if p[0] != p[1]][:60])
    assert len(co) >= 20
    a, b = np.concatenate([a[a != b], co[:, 0]]), np.concatenate([b[a != b], co[:, 1]])
    check_same(polys, tris, owner, a, b)


@pytest.mark.parametrize("seed", range(6))
def test_culling_random_shafts_same_candidates_float64(seed):
    """tests/test_culling.py's random quad shafts and triangles, both directions, and a quad with a triangle."""
    rng = np.random.default_rng(seed)
    polys = [random_quad(rng, [0, 0, 0]), random_quad(rng, [0, 0, 3])]
    polys.append(polys[1][:3] + [0.2, 0.1, 0.3])
    tris = rng.uniform(-1.5, 1.5, size=(300, 1, 3)) * [1, 1, 1.3] + [0, 0, 1.5] + 0.3 * rng.normal(size=(300, 3, 3))
    owner = np.full(len(tris), -1)
    ref, _ = check_same(polys, tris, owner, np.array([0, 1, 0, 2]), np.array([1, 0, 2, 0]))
    assert 5 < len(ref[0]) < len(tris)


def test_culling_fixed_shafts_same_candidates_float64():
    """tests/test_culling.py: the box shaft, the skewed shaft, the flat (coplanar) shaft."""
    polys = [SQ, SQ + [0, 0, 2.0], SQ + [2.0, 0, 2.0], SQ + [2.0, 0, 0]]
    tris = np.array(
        [
            [[0.2, 0.2, 1.0], [0.8, 0.2, 1.0], [0.5, 0.8, 1.0]],
            [[3.0, 3.0, 1.0], [4.0, 3.0, 1.0], [3.0, 4.0, 1.0]],
            [[1.2, -0.5, 1.0], [1.5, -0.5, 1.0], [1.5, 1.5, 1.0]],
            [[0.9, 0.9, 1.0], [3.0, 0.9, 1.0], [0.9, 3.0, 1.0]],
            [[2.6, 0.3, 0.3], [2.9, 0.3, 0.3], [2.9, 0.6, 0.3]],
            [[1.2, 0.5, -0.1], [1.8, 0.5, -0.1], [1.5, 0.5, 0.1]],
            [[1.2, 5.0, 0], [1.8, 5.0, 0], [1.5, 6.0, 0]],
        ]
    )
    owner = np.full(len(tris), -1)
    a, b = np.array([0, 1, 0, 2, 0, 3]), np.array([1, 0, 2, 0, 3, 0])
    ref, fb = check_same(polys, tris, owner, a, b)
    assert ref[0].tolist() == [0, 3] and 4 not in ref[2].tolist() and ref[4].tolist() == [5]
    assert fb >= 2  # the flat shafts (0, 3) and (3, 0) went per pair


def test_coplanar_strips_and_contact_plate_same_candidates_float64():
    """tests/test_visibility_coplanar.py's crossing strips beside a coplanar wall part and a post, and a
    ceiling above a floor with plates lying on it (gap 0) facing it and facing up: every ordered pair."""
    g = (0.5,) * 3
    surfs = [
        rectangle((0.5, 0.0, 0.5), (0.5, 0, 0), (0, 0, 0.005), reflectance=g, name="h"),
        rectangle((0.45, 0.0, 0.5), (0.005, 0, 0), (0, 0, 0.5), reflectance=g, name="v"),
        rectangle((0.5, 0.0, 0.25), (0.5, 0, 0), (0, 0, 0.245), reflectance=g, name="wall"),
        rectangle((0.7, -0.3, 0.5), (0, 0.05, 0), (0, 0, 0.5), reflectance=g, name="post"),
        rectangle((1.0, 1.0, -1.0), (1, 0, 0), (0, 1, 0), reflectance=g, name="floor"),  # z = -1, faces +z
        rectangle((1.0, 1.0, 1.0), (0, 1, 0), (1, 0, 0), reflectance=g, name="ceiling"),  # faces -z
        rectangle((0.8, 0.8, -1.0), (0, 0.2, 0), (0.2, 0, 0), reflectance=g, name="plate_under"),  # faces -z
        rectangle((1.3, 1.3, -1.0), (0.2, 0, 0), (0, 0.2, 0), reflectance=g, name="plate_up"),  # faces +z
    ]
    assert np.allclose(surfs[6].normal, (0, 0, -1)) and np.allclose(surfs[7].normal, (0, 0, 1))
    polys = [s.vertices for s in surfs]
    tri = [triangulate_surface(s) for s in surfs]
    tris = np.concatenate(tri)
    owner = np.concatenate([np.full(len(t), i) for i, t in enumerate(tri)])
    n = len(surfs)
    a, b = np.nonzero(~np.eye(n, dtype=bool))
    ref, _ = check_same(polys, tris, owner, a, b)
    contact = ref[int(np.nonzero((a == 5) & (b == 4))[0][0])]
    assert set(owner[contact].tolist()) == {6}  # the plate's underside is a contact occluder, the other plate not


def test_non_convex_polygon_goes_per_pair_float64():
    ell = np.array([[0.0, 0, 0], [2, 0, 0], [2, 1, 0], [1, 1, 0], [1, 2, 0], [0, 2, 0]])  # an L, faces +z
    top = ell[::-1] + [0, 0, 2.0]
    rng = np.random.default_rng(5)
    tris = rng.uniform(-0.5, 2.5, size=(200, 1, 3)) * [1, 1, 0.8] + [0, 0, 1.0] + 0.2 * rng.normal(size=(200, 3, 3))
    _, fb = check_same([ell, top, SQ + [0, 0, 2.0]], tris, np.full(200, -1), np.array([0, 2, 1]), np.array([1, 0, 2]))
    assert fb == 3


def test_bad_input_is_a_value_error():
    verts, nv = pad([SQ, SQ + [0, 0, 1.0]])
    with pytest.raises(ValueError, match="nverts"):
        culling.ShaftBatch(verts, np.array([4, 2]), np.zeros((0, 3, 3)), np.zeros(0))
    with pytest.raises(ValueError, match="tri_owner"):
        culling.ShaftBatch(verts, nv, np.zeros((2, 3, 3)), np.zeros(1))
    sb = culling.ShaftBatch(verts, nv, np.zeros((1, 3, 3)) + 0.5, np.zeros(1))
    with pytest.raises(ValueError, match="out of range"):
        sb.candidates(np.array([0]), np.array([2]))


def test_solver_fill_pair_candidates_matches_pair_candidates_float64():
    """Solver.fill_pair_candidates fills the pair cache with _pair_candidates' own arrays and counters."""
    import wavjax as wj
    from wavjax.solver import Solver

    surfs = list(office_room().surfaces)[:120]
    scene = wj.Scene(surfs, [wj.PointLight((1.0, 1.0, 2.5), (10.0,) * 3, name="light")])
    sol = Solver(scene, wj.SolverConfig(eps=0.1, min_area=0.1))
    rng = np.random.default_rng(3)
    s, r = rng.integers(0, len(surfs), 200), rng.integers(0, len(surfs), 200)
    s, r = s[s != r], r[s != r]
    fb = sol.fill_pair_candidates(s, r)
    got, counters = dict(sol._pair_cache), (sol.c.pairs_with_occluders, sol.c.pairs_without_occluders)
    assert (
        sol.c.pairs_batched == len(set(zip(s.tolist(), r.tolist(), strict=True))) and sol.c.pairs_batch_fallbacks == fb
    )
    sol._pair_cache, sol.c.pairs_with_occluders, sol.c.pairs_without_occluders = {}, 0, 0
    for a, b in zip(s.tolist(), r.tolist(), strict=True):
        sol._pair_candidates((a, b), surfs[a].vertices, surfs[b].vertices, [a, b])
    assert got.keys() == sol._pair_cache.keys()
    assert all(np.array_equal(got[k], sol._pair_cache[k]) for k in got)
    assert counters == (sol.c.pairs_with_occluders, sol.c.pairs_without_occluders) and counters[0] > 20


def test_overlaps_in_plane_many_equals_per_polygon_float64():
    """culling._overlaps_in_plane_many (the contact rule's GEOS test for many receivers at once) equals
    _overlaps_in_plane polygon by polygon: triangles in the planes of tilted quads and a pentagon, some
    overlapping, some sharing an edge only, some apart (numpy float64, exact booleans)."""
    rng = np.random.default_rng(11)
    polys = []
    for k in range(6):
        q = SQ * np.array([1 + 0.1 * k, 0.6 + 0.2 * k, 0]) + 0.2 * k  # rectangles of several shapes
        rot = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        polys.append(q @ rot.T + rng.normal(size=3))
    pent = np.array([[0, 0, 0], [1, 0, 0], [1.3, 0.8, 0], [0.5, 1.3, 0], [-0.3, 0.8, 0]], float)
    polys.append(pent)
    verts, nv = pad(polys)
    tris, which = [], []
    for j, p in enumerate(polys):
        o, u, v = p[0], p[1] - p[0], p[-1] - p[0]
        for _ in range(12):  # random triangles in the plane, inside, across and outside the polygon
            st = rng.uniform(-0.8, 1.8, size=(3, 2))
            tris.append(o + st[:, :1] * u + st[:, 1:] * v)
            which.append(j)
        tris.append(np.stack([p[1], p[0], p[0] - v]))  # sharing the edge p0-p1 only: no overlap
        which.append(j)
    tris, which = np.array(tris), np.array(which)
    order = rng.permutation(len(which))
    tris, which = tris[order], which[order]
    got = culling._overlaps_in_plane_many(tris, verts, nv, which)
    want = np.zeros(len(which), bool)
    for j in range(len(polys)):
        sel = which == j
        want[sel] = culling._overlaps_in_plane(tris[sel], polys[j])
    np.testing.assert_array_equal(got, want)
    assert 10 < want.sum() < len(want) - 10


@pytest.mark.parametrize("seed", range(3))
def test_grouped_blocks_random_scene_same_candidates_float64(seed):
    """A random scene (40 quads of random size and orientation in a 6 x 3 x 3 room, 1,500 small triangles, some
    owned by the quads): the batch with its triangle groups and plane-culled blocks (several cells / block /
    max_entries settings, chunks of a few pairs included) gives exactly shaft_candidates' sets pair by pair, and
    the block cull did drop blocks (the path is exercised)."""
    rng = np.random.default_rng(100 + seed)
    polys = []
    for _ in range(40):
        c = rng.uniform([0, 0, 0], [6, 3, 3])
        u, v = rng.normal(size=(2, 3))
        u *= rng.uniform(0.1, 0.8) / np.linalg.norm(u)
        v = np.cross(np.cross(u, v), u)
        v *= rng.uniform(0.1, 0.8) / np.linalg.norm(v)
        polys.append(np.array([c, c + u, c + u + v, c + v]))
    tris = rng.uniform([0, 0, 0], [6, 3, 3], size=(1500, 1, 3)) + 0.15 * rng.normal(size=(1500, 3, 3))
    owner = np.where(rng.uniform(size=1500) < 0.1, rng.integers(0, 40, 1500), -1)
    a, b = (x.ravel() for x in np.meshgrid(np.arange(40), np.arange(40)))
    keep = a != b
    a, b = a[keep][::7], b[keep][::7]
    verts, nv = pad(polys)
    ref = per_pair(polys, tris, owner, a, b)
    assert sum(len(r) for r in ref) > 1000
    for cells, block, max_entries in ((1, 1, 1 << 19), (4, 16, 1 << 19), (3, 5, 500), (8, 64, 2000)):
        sb = culling.ShaftBatch(verts, nv, tris, owner, max_entries=max_entries, cells=cells, block=block)
        flat, start, counts, _ = sb.candidates(a, b)
        differ = [p for p in range(len(a)) if not np.array_equal(flat[start[p] : start[p] + counts[p]], ref[p])]
        assert differ == [], f"cells {cells} block {block}: pairs {differ[:5]} differ from shaft_candidates"
        assert 0 < sb.blocks_dropped < sb.blocks_met


def test_block_cull_at_the_tolerance_float64():
    """Triangles on, just inside and just outside a side plane of a box shaft (unit squares at z = 0 and 2; the
    face x = 1), at the test's tolerance (1e-7 x the shaft's extent): one block per triangle (block = 1, its box
    is the triangle's), so the plane cull sees exactly the per-triangle test's borderline cases. Those the
    per-triangle test keeps (2 tolerances inside) are kept; those on the plane or half a tolerance inside are
    dropped, as shaft_candidates drops them."""
    tol = 1e-7 * 2.0
    xs = [1.0, 1.0 - 0.5 * tol, 1.0 - 2 * tol, 1.0 - 10 * tol, 1.0 + tol]
    tris = np.array([[[x, 0.2, 0.5], [x + 0.3, 0.4, 1.0], [x, 0.7, 1.5]] for x in xs])
    polys = [SQ, SQ + [0, 0, 2.0]]
    owner = np.full(len(tris), -1)
    verts, nv = pad(polys)
    ref = per_pair(polys, tris, owner, np.array([0, 1]), np.array([1, 0]))
    assert ref[0].tolist() == [2, 3] and ref[1].tolist() == [2, 3]
    sb = culling.ShaftBatch(verts, nv, tris, owner, cells=1, block=1)
    flat, start, counts, _ = sb.candidates(np.array([0, 1]), np.array([1, 0]))
    assert flat.tolist() == [2, 3, 2, 3] and counts.tolist() == [2, 2]
    assert sb.blocks_dropped >= 2  # the triangle outside the plane by a tolerance, in both directions


def test_bad_cells_or_block_is_a_value_error():
    verts, nv = pad([SQ, SQ + [0, 0, 1.0]])
    with pytest.raises(ValueError, match="cells"):
        culling.ShaftBatch(verts, nv, np.zeros((1, 3, 3)), np.zeros(1), cells=0)
    with pytest.raises(ValueError, match="block"):
        culling.ShaftBatch(verts, nv, np.zeros((1, 3, 3)), np.zeros(1), block=0)
