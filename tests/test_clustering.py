"""Tests of wavjax.clustering (BVH over surfaces, first links between clusters). Geometry in float64.

References: exact geometry (a wall that closes the shaft between two boxes blocks it, one with a gap
or a coplanar back face does not), the unclustered galerkin solve of the same scene (dropped links are
blocked, so the radiosity must be the same to rounding), the closed-box energy balance, and the
furnace's closed form B = E / (1 - rho).
"""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest
from conftest import tol

import wavjax as wj
from wavjax import clustering
from wavjax.config import ConfigError
from wavjax.reference.exact import furnace_radiosity
from wavjax.scenes import box_faces, furnace_box, rectangle

TOL = {k: tol("float64", f"clustering_{k}") for k in ("same", "balance", "furnace")}


def _room(i: int, width: float = 2.0) -> list:
    """A closed box of `width` (inward faces) with an outward cube on the floor and a lamp, shifted along x."""
    x0 = i * (width + 0.1)
    faces = box_faces((x0, 0, 0), (x0 + width, 2, 2), inward=True, prefix=f"r{i}_", reflectance=(0.6, 0.5, 0.4))
    faces += box_faces(
        (x0 + 0.7, 0.7, 0), (x0 + 1.3, 1.3, 0.6), inward=False, prefix=f"r{i}_cube_", reflectance=(0.5,) * 3,
        skip=("bottom",),
    )  # fmt: skip
    faces.append(
        rectangle(
            (x0 + 1, 1, 1.99), (0.25, 0, 0), (0, -0.25, 0), reflectance=(0, 0, 0), emission=(50,) * 3, name=f"r{i}_lamp"
        )
    )
    return faces


def _arrays(surfaces):
    vmax = max(len(s.vertices) for s in surfaces)
    verts = np.stack(
        [np.concatenate([s.vertices, s.vertices[-1:].repeat(vmax - len(s.vertices), 0)]) for s in surfaces]
    )
    normals = np.stack([s.normal for s in surfaces])
    areas = np.array([s.area for s in surfaces])
    return verts, normals, areas


def test_bvh_structure_float64():
    surfs = _room(0) + _room(1) + _room(2) + _room(3)
    verts, normals, areas = _arrays(surfs)
    bvh = clustering.build_bvh(verts, normals, areas, 1e-9)
    leaf = bvh.left < 0
    assert leaf.sum() == len(surfs) and len(bvh.lo) == 2 * len(surfs) - 1
    assert sorted(bvh.leaf_surface[leaf].tolist()) == list(range(len(surfs)))  # each surface in one leaf
    inner = np.nonzero(~leaf)[0]
    for kid in (bvh.left[inner], bvh.right[inner]):  # children inside their parent, ranges split the parent's
        assert np.all(bvh.lo[kid] >= bvh.lo[inner]) and np.all(bvh.hi[kid] <= bvh.hi[inner])
    assert np.all(bvh.count[bvh.left[inner]] + bvh.count[bvh.right[inner]] == bvh.count[inner])
    # every shell blocker has its node's box in front of it
    for node, s in zip(*np.nonzero(bvh.shell >= 0), strict=True):
        surf = bvh.shell[node, s]
        c = bvh.lo[node] + clustering._CORNERS * (bvh.hi[node] - bvh.lo[node])
        assert np.all((c - verts[surf, 0]) @ normals[surf] >= -1e-9)
    # a closed room's six walls are the blockers of its cluster (median splits: rooms 0-1 | 2-3, then one room each)
    walls = {
        i for i, s in enumerate(surfs) if s.name.startswith("r0_") and "cube" not in s.name and "lamp" not in s.name
    }
    room0 = [
        n
        for n in range(len(bvh.lo))
        if bvh.count[n] == 12 and set(bvh.order[bvh.first[n] : bvh.first[n] + 12]) == set(range(12))
    ]
    assert room0 and set(bvh.shell[room0[0]].tolist()) == walls


def _two_leaf_bvh(a_lo, a_hi, b_lo, b_hi, wall):
    """A BVH whose leaves 1 and 2 stand for boxes a and b, `wall` a blocker of the one lying in front of it."""
    verts, normals, _ = _arrays([wall])
    bvh = clustering.BVH(
        lo=np.array([a_lo, a_lo, b_lo], float), hi=np.array([a_hi, a_hi, b_hi], float),
        left=np.array([-1, -1, -1]), right=np.array([-1, -1, -1]), first=np.zeros(3, int), count=np.ones(3, int),
        order=np.zeros(1, int), shell=np.full((3, clustering.SHELL), -1),
    )  # fmt: skip
    for node in (1, 2):
        corners = bvh.lo[node] + clustering._CORNERS * (bvh.hi[node] - bvh.lo[node])
        if np.all((corners - verts[0, 0]) @ normals[0] >= -1e-9):
            bvh.shell[node, 0] = 0
    assert np.sum(bvh.shell >= 0) == 1
    return bvh, verts, normals


@pytest.mark.parametrize(
    "a_hi, wall, blocks",
    [
        # the wall x = 2 facing box a = [0,2]^3 (touching it) closes every segment to b = [2.1,4]x[0,2]^2
        (2.0, rectangle((2, 0, 0), (0, 0, 2), (0, 2, 0), name="w"), True),
        # facing b, it blocks a box a strictly behind it; one touching its back is refused (a surface of a in
        # the wall's plane could face b)
        (1.9, rectangle((2, 0, 0), (0, 2, 0), (0, 0, 2), name="w"), True),
        (2.0, rectangle((2, 0, 0), (0, 2, 0), (0, 0, 2), name="w"), False),
        # a wall 1 cm short of the ceiling: segments pass above it
        (2.0, rectangle((2, 0, 0), (0, 0, 1.99), (0, 2, 0), name="w"), False),
        # a wall in the gap, 1 cm narrower than the boxes
        (1.9, rectangle((2.05, 0, 0), (0, 0, 2), (0, 1.99, 0), name="w"), False),
    ],
)
def test_blocked_wall_float64(a_hi, wall, blocks):
    bvh, verts, normals = _two_leaf_bvh((0, 0, 0), (a_hi, 2, 2), (2.1, 0, 0), (4, 2, 2), wall)
    for a, b in ((1, 2), (2, 1)):  # the test is symmetric
        assert bool(clustering.blocked(bvh, np.array([a]), np.array([b]), verts, normals, 1e-9)[0]) == blocks


def test_coplanar_back_face_is_no_blocker_float64():
    # a thin wall made of two coplanar faces back to back: its far face sends light to the other side
    front = rectangle((2, 0, 0), (0, 0, 2), (0, 2, 0), name="front")
    back = rectangle((2, 0, 0), (0, 2, 0), (0, 0, 2), name="back")
    floor = rectangle((0, 0, 0), (2, 0, 0), (0, 2, 0), name="floor")
    verts, normals, areas = _arrays([front, back, floor])
    bvh = clustering.build_bvh(verts, normals, areas, 1e-9)
    assert 0 not in bvh.shell[0].tolist()
    verts, normals, areas = _arrays([front, floor])
    assert 0 in clustering.build_bvh(verts, normals, areas, 1e-9).shell[0].tolist()


def test_cluster_pairs_rooms_float64():
    surfs = _room(0) + _room(1) + _room(2) + _room(3)
    verts, normals, _ = _arrays(surfs)
    bvh = clustering.build_bvh(verts, normals, np.array([s.area for s in surfs]), 1e-9)
    s, r, stats = clustering.cluster_pairs(bvh, verts, normals, 1e-9)
    room = np.arange(len(surfs)) // 12
    assert np.all(room[s] == room[r]) and np.all(s != r)  # every cross-room pair dropped as blocked
    # every pair of a room that faces each other survives (those blocked inside a room face away: the cube's
    # faces block pairs on opposite sides of it, which a one-sided face cannot light anyway)
    scene = wj.Scene(surfs)
    kept = set(zip(s.tolist(), r.tolist(), strict=True))
    facing = {(a, b) for a in range(48) for b in range(48) if a != b and a // 12 == b // 12 and _faces(scene, a, b)}
    assert facing <= kept and len(facing) > 0
    assert stats["blocked"] > 0 and stats["surface_pairs"] == len(s)
    assert len(np.unique(s * len(surfs) + r)) == len(s)


@cache
def _two_rooms():
    scene = wj.Scene(_room(0) + _room(1), name="two_rooms")
    out = {}
    for cl in (True, False):
        cfg = wj.SolverConfig(method="galerkin", basis="M1", dtype="float64", eps=2e-2, min_area=5e-2, clustering=cl)
        out[cl] = wj.solve(scene, cfg)
    return scene, out


def test_clustered_galerkin_radiosity_equals_unclustered_float64():
    scene, sol = _two_rooms()
    B = {
        cl: np.concatenate([s.radiosity(s.surface_points(i, 5), i).ravel() for i in range(len(scene.surfaces))])
        for cl, s in sol.items()
    }
    assert np.max(np.abs(B[True] - B[False])) <= TOL["same"] * np.max(np.abs(B[False]))


def test_clustered_galerkin_equals_unclustered_float64():
    scene, sol = _two_rooms()
    st, su = sol[True].stats, sol[False].stats
    assert st["converged"] and su["converged"]
    cs = st["galerkin"]["clustering"]
    assert cs["blocked"] > 0 and su["galerkin"]["clustering"] is None
    # the unclustered solve keeps each cross-room pair as one root link, accepted with nothing delivered
    assert su["stored_links"] - st["stored_links"] == 2 * 12 * 12 - sum(
        1 for a in range(24) for b in range(24) if a // 12 != b // 12 and not _faces(scene, a, b)
    )
    # the dropped links delivered nothing: the energy books of both solves agree to rounding
    emitted = np.asarray(su["emitted_power"])
    for key in ("absorbed_power", "escaped_power", "balance_residual"):
        assert np.all(np.abs(np.subtract(st[key], su[key])) <= TOL["same"] * emitted), key


def _faces(scene, a: int, b: int) -> bool:
    """The unclustered solve's pair test: some vertex of each in front of the other, the emitter active."""
    sa, sb = scene.surfaces[a], scene.surfaces[b]
    fa = np.max((sb.vertices - sa.vertices[0]) @ sa.normal) > 1e-9
    fb = np.max((sa.vertices - sb.vertices[0]) @ sb.normal) > 1e-9
    return fa and fb and (sa.is_emitter or np.any(sa.reflectance > 0))


def test_clustered_furnace_float64():
    # a closed box: nothing is blocked, clustering must leave the closed form and the balance intact
    rho = 0.9
    # M3 as in test_galerkin's furnace: an M1 galerkin solve's balance residual exceeds 1e-8 of the emitted power
    cfg = wj.SolverConfig(method="galerkin", dtype="float64", basis="M3", eps=1e-3, min_area=1e-2, clustering=True)
    sol = wj.solve(furnace_box(rho=rho), cfg)
    ref = furnace_radiosity(1.0, rho)
    for i in range(6):
        B = sol.radiosity(sol.surface_points(i, 5), i)
        assert np.max(np.abs(B / ref - 1.0)) < TOL["furnace"], i
    s = sol.stats
    assert s["galerkin"]["clustering"]["blocked"] == 0 and s["galerkin"]["clustering"]["surface_pairs"] == 30
    emitted = np.asarray(s["emitted_power"])
    assert np.all(np.abs(np.asarray(s["balance_residual"])) <= TOL["balance"] * emitted)
    assert np.all(np.abs(np.asarray(s["escaped_power"])) <= TOL["furnace"] * emitted)


def test_shooter_receivers_rooms_float64():
    # the per-shot cluster test: no surface of another closed room is kept, every surface of the shooter's
    # room that faces it is
    surfs = _room(0) + _room(1) + _room(2) + _room(3)
    verts, normals, areas = _arrays(surfs)
    bvh = clustering.build_bvh(verts, normals, areas, 1e-9)
    scene = wj.Scene(surfs)
    room = np.arange(len(surfs)) // 12
    for shooter in range(len(surfs)):
        keep = clustering.shooter_receivers(bvh, shooter, verts, normals, 1e-9)
        assert not np.any(keep & (room != room[shooter])), shooter
        mine = [b for b in range(len(surfs)) if b != shooter and room[b] == room[shooter]]
        facing = [b for b in mine if _faces(scene, shooter, b)]
        assert np.all(keep[facing]), shooter
    with pytest.raises(ValueError, match="shooter"):
        clustering.shooter_receivers(bvh, len(surfs), verts, normals, 1e-9)


def test_shooter_blockers_keep_every_first_hit_float64():
    # rays from a shooter against the kept surfaces and the blocking walls hit what they hit in the whole scene
    from wavjax.energy_occluded import _cosine_directions, closest_hits
    from wavjax.geometry import triangulate_surface

    surfs = _room(0) + _room(1) + _room(2) + _room(3)
    verts, normals, areas = _arrays(surfs)
    bvh = clustering.build_bvh(verts, normals, areas, 1e-9)
    tris = [triangulate_surface(s) for s in surfs]
    owner = np.concatenate([np.full(len(t), i) for i, t in enumerate(tris)])
    tris = np.concatenate(tris)
    rng = np.random.default_rng(0)
    for shooter in (5, 12 + 11, 36 + 2):  # a wall, a lamp, a wall of the last room
        keep, walls = clustering.shooter_receivers(bvh, shooter, verts, normals, 1e-9, blockers=True)
        seen = keep.copy()
        seen[walls] = True
        assert len(walls) > 0 and not np.all(seen)
        v = surfs[shooter].vertices
        w = rng.dirichlet(np.ones(len(v)), 2000)
        o = w @ v
        d = _cosine_directions(np.broadcast_to(surfs[shooter].normal, (2000, 3)), rng)
        hit = {}
        for name, sel in (("all", owner != shooter), ("kept", (owner != shooter) & seen[owner])):
            j, _ = closest_hits(o, d, tris[sel], 1e-9)
            hit[name] = np.where(j >= 0, owner[sel][np.maximum(j, 0)], -1)
        assert np.all(hit["all"] >= 0) and np.array_equal(hit["all"], hit["kept"]), shooter


@pytest.mark.slow  # two full shooting solves (compilation dominates)
def test_clustered_shooting_equals_unclustered_float64():
    # shots skip the receivers behind another room's walls: they received nothing, so the radiosity and the
    # energy books are those of the unclustered shooting solve ("scene" area scale: the oracle is unchanged)
    scene = wj.Scene(_room(0) + _room(1), name="two_rooms")
    sol = {}
    for cl in (True, False):
        cfg = wj.SolverConfig(method="shooting", basis="M1", dtype="float64", eps=2e-2, min_area=5e-2, clustering=cl)
        sol[cl] = wj.solve(scene, cfg)
    st, su = sol[True].stats, sol[False].stats
    assert st["patches"] == su["patches"] and st["shots"] == su["shots"]
    assert st["links"] < su["links"] and st["skipped_receivers"] > su["skipped_receivers"]
    B = {
        cl: np.concatenate([x.radiosity(x.surface_points(i, 5), i).ravel() for i in range(len(scene.surfaces))])
        for cl, x in sol.items()
    }
    assert np.max(np.abs(B[True] - B[False])) <= TOL["same"] * np.max(np.abs(B[False]))
    emitted = np.asarray(su["emitted_power"])
    for key in ("absorbed_power", "escaped_power"):
        assert np.all(np.abs(np.subtract(st[key], su[key])) <= TOL["same"] * emitted), key


def test_clustering_is_validated():
    with pytest.raises(ConfigError, match="clustering"):
        wj.SolverConfig(clustering="yes")
    with pytest.raises(ValueError, match="no surfaces"):
        clustering.build_bvh(np.zeros((0, 4, 3)), np.zeros((0, 3)), np.zeros(0), 1e-9)


def _bookcase(x0, y0, prefix, shelves, books, depth=0.35, width=0.9, height=2.0):
    """Sides, back, boards and books of a bookcase against the west wall (as in the office room)."""
    t, wood = 0.02, (0.55, 0.4, 0.25)

    def box(lo, hi, name, skip=("bottom",), rho=wood):
        return box_faces(lo, hi, inward=False, prefix=f"{prefix}{name}_", reflectance=rho, skip=skip)

    out = box((x0, y0, 0.0), (x0 + depth, y0 + t, height), "side0")
    out += box((x0, y0 + width - t, 0.0), (x0 + depth, y0 + width, height), "side1")
    out += box((x0, y0 + t, 0.0), (x0 + t, y0 + width - t, height), "back", skip=("bottom", "west"))
    levels = np.linspace(0.05, height - t, shelves + 1)
    for k, z in enumerate(levels):
        out += box((x0 + t, y0 + t, z), (x0 + depth, y0 + width - t, z + t), f"board{k}", () if k else ("bottom",))
    for k, z in enumerate(levels[:-1]):
        for b in range(books):
            y = y0 + 0.05 + (width - 0.15) * b / books
            out += box((x0 + 0.04, y, z + t), (x0 + 0.3, y + 0.05, z + t + 0.3), f"book{k}_{b}", rho=(0.4,) * 3)
    return out


def _shelf_room(i: int, shelves: int = 3, books: int = 2) -> list:
    """A closed 3 x 3 x 2.5 m room (inward faces) with two bookcases side by side and a lamp, shifted along x."""
    x0 = i * 3.1
    faces = box_faces((x0, 0, 0), (x0 + 3, 3, 2.5), inward=True, prefix=f"r{i}_", reflectance=(0.6, 0.5, 0.4))
    faces += _bookcase(x0 + 0.01, 0.5, f"r{i}_A_", shelves, books) + _bookcase(
        x0 + 0.01, 1.6, f"r{i}_B_", shelves, books
    )
    lamp = rectangle((x0 + 1.5, 1.5, 2.49), (0.25, 0, 0), (0, -0.25, 0), reflectance=(0, 0, 0), emission=(50,) * 3)
    return faces + [lamp]


def _facing(verts, normals, tol=1e-9):
    """f[s, r]: some vertex of each surface in front of the other's plane, s != r."""
    off = np.einsum("nc,nc->n", normals, verts[:, 0])
    front = (np.einsum("rvk,sk->srv", verts, normals) - off[:, None, None]).max(axis=-1) > tol
    out = front & front.T
    np.fill_diagonal(out, False)
    return out


def _ray_unblocked(surfs, s: np.ndarray, r: np.ndarray) -> np.ndarray:
    """b[P]: whether some of the 25 segments between 5 points of surface s[i] (its centroid and its corners moved
    20 % towards it) and 5 of r[i] reaches r[i] before any triangle of the scene (brute force, every triangle;
    the segment's own ends are on s and r, so hits within 1e-7 of either end are theirs)."""
    from wavjax.energy_occluded import closest_hits
    from wavjax.geometry import triangulate_surface

    tris = np.concatenate([triangulate_surface(x) for x in surfs])
    pts = []
    for x in surfs:
        v = x.vertices
        c = v.mean(axis=0)
        pts.append(np.concatenate([c[None], c + 0.8 * (v - c)])[:5])
    pts = np.stack(pts)  # f[n, 5, 3]
    o = np.repeat(pts[s], 5, axis=1).reshape(-1, 3)  # pair-major, 25 segments per pair
    d = np.tile(pts[r], (1, 5, 1)).reshape(-1, 3) - o
    _, t = closest_hits(o, d, tris, 1e-7)
    return np.any((t >= 1 - 1e-7).reshape(len(s), 25), axis=1)


def test_cluster_pairs_drop_no_unblocked_pair_float64():
    # brute force: every facing pair that the cluster links drop has all its sampled segments blocked by some
    # triangle of the scene (two closed rooms, two bookcases each); the inherited blockers drop at least as much
    surfs = _shelf_room(0) + _shelf_room(1)
    verts, normals, areas = _arrays(surfs)
    bvh = clustering.build_bvh(verts, normals, areas, 1e-9)
    facing = _facing(verts, normals)
    s, r, _ = clustering.cluster_pairs(bvh, verts, normals, 1e-9)
    kept = np.zeros_like(facing)
    kept[s, r] = True
    ds, dr = np.nonzero(facing & ~kept)
    assert len(ds) > facing.sum() // 3  # the cross-room pairs at least
    # every 6th dropped pair (a brute-force ray test of all 9,686 takes minutes), all of them blocked
    assert not np.any(_ray_unblocked(surfs, ds[::6], dr[::6]))
    # the reference sees through where it should: most kept facing pairs (one room, every 20th) are connected
    ks, kr = np.nonzero(facing & kept)
    assert np.mean(_ray_unblocked(surfs, ks[::20], kr[::20])) > 0.25


def test_inherited_blockers_drop_more_blocked_pairs_float64():
    # a wall of a cluster blocks for its sub-clusters too: with the ancestors' shells the cluster links drop pairs
    # inside one room (10,152 -> 9,914 facing pairs here) that the own-shell test keeps (the larger cluster was
    # split away from its wall); each newly dropped pair is blocked (rays), none the own-shell test dropped is back
    surfs = _shelf_room(0, shelves=5, books=3)
    verts, normals, areas = _arrays(surfs)
    bvh = clustering.build_bvh(verts, normals, areas, 1e-9)
    assert bvh.inherited.shape == (len(bvh.lo), clustering.INHERITED)
    own = clustering.BVH(**{**bvh.__dict__, "inherited": None})
    facing = _facing(verts, normals)
    got = {}
    for name, tree in (("inherited", bvh), ("own", own)):
        s, r, _ = clustering.cluster_pairs(tree, verts, normals, 1e-9)
        got[name] = np.zeros_like(facing)
        got[name][s, r] = True
        got[name] &= facing
    assert not np.any(got["inherited"] & ~got["own"])
    ns, nr = np.nonzero(got["own"] & ~got["inherited"])
    assert len(ns) > 0
    assert not np.any(_ray_unblocked(surfs, ns, nr))
    # every ancestor's shell surface has the node's box in front of it
    for node, j in zip(*np.nonzero(bvh.inherited >= 0), strict=True):
        c = bvh.lo[node] + clustering._CORNERS * (bvh.hi[node] - bvh.lo[node])
        w = bvh.inherited[node, j]
        assert np.all((c - verts[w, 0]) @ normals[w] >= -1e-9)


def test_galerkin_visibility_none_keeps_every_facing_pair_float64():
    # with visibility "none" nothing occludes: the cluster walls must not drop a link (the clustered solver's
    # first links are the unclustered ones); with an occluding backend the cross-room pairs are dropped
    from wavjax.galerkin import GalerkinSolver

    scene = wj.Scene(_room(0) + _room(1), name="two_rooms")
    links = {}
    for vis, cl in (("none", True), ("none", False), ("ray", True)):
        cfg = wj.SolverConfig(method="galerkin", basis="M1", dtype="float64", visibility=vis, clustering=cl)
        area, _ = GalerkinSolver(scene, cfg)._initial_links()
        links[vis, cl] = set(zip(area.e.tolist(), area.r.tolist(), strict=True))
    assert links["none", True] == links["none", False]
    room = np.arange(24) // 12
    h = GalerkinSolver(scene, wj.SolverConfig(method="galerkin", basis="M1", dtype="float64")).h
    cross = {(e, r) for e, r in links["none", True] if room[h.surface[e]] != room[h.surface[r]]}
    assert len(cross) > 0 and not (cross & links["ray", True])
